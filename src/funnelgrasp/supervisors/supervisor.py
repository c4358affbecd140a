"""The System-of-Funnels supervisor: sequential composition, checked and run (DESIGN §5).

``FunnelSupervisor([f₀, f₁, …, fₙ])`` composes funnels in priority order: a
later funnel is closer to the task's goal, and ``fᵢ`` *prepares* ``fᵢ₊₁`` when
``fᵢ``'s goal lies inside ``fᵢ₊₁``'s domain (Burridge, Rizzi and Koditschek,
1999). :meth:`FunnelSupervisor.verify` checks every such relation on samples of
the goal, with the runtime margin, and reports each one.

At run time, at every sample:

1. the estimate ``ξ̂`` is formed (:class:`~.estimate.GraspEstimator`);
2. the active funnel keeps running while its domain, shrunk by the margin,
   contains ``ξ̂``;
3. a higher funnel takes over when its domain contains ``ξ̂`` with the margin
   *plus the entry band*, for ``dwell`` seconds in a row (hysteresis and a
   dwell time: noise must move the estimate across the band, and keep it
   there, to cause a switch);
4. when the active funnel's domain stops containing ``ξ̂`` (a push, a lost
   contact), control falls back at once to the highest funnel whose domain
   contains it with the margin;
5. when no domain contains it, the funnel whose domain is *nearest* runs (the
   one whose worst-violated bound is violated least, in units of the margin;
   the active one stays unless another is nearer by ``1 + entry_band``
   margins), and the switch log says so.

A running funnel's domain therefore always contains the estimate with the
margin, except in case 5. Switches are bumpless: the new controller starts
from the previous one's velocity estimate and tension. Every switch is logged with its time, from, to and reason.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers.base import PIDController
from funnelgrasp.sim.closed_loop import Measurement
from funnelgrasp.supervisors.estimate import (
    FEATURE_UNITS,
    FEATURES,
    GraspEstimator,
    margin_vector,
)
from funnelgrasp.supervisors.funnels import FunnelLike, grasp_funnels
from funnelgrasp.supervisors.policy import GraspControllers, SwitchingPolicy

__all__ = ["DEFAULT_MARGIN", "FunnelSupervisor", "PreparesRelation", "VerifyReport"]

Array = npt.NDArray[np.float64]

#: Margins on the estimate under the default sensors. ``funnelgrasp funnels``
#: measures the estimate's error per running funnel (docs/supervisor.md): the
#: margins cover its 99th percentile for the pose features, and for speed and
#: force in steady free motion; impacts and the observer's bias in contact
#: exceed them (the contact funnels' wide speed bounds and the dwell absorb it).
DEFAULT_MARGIN: dict[str, float] = {
    "closure": 0.02,
    "off_path": 0.005,
    "speed": 0.3,
    "force": 0.03,
    "force_error": 0.03,
    "travel": 5e-4,
    "travel_error": 5e-4,
}


@dataclass(frozen=True)
class PreparesRelation:
    """Whether ``source``'s goal lies inside ``destination``'s domain, on samples.

    Attributes:
        source: The funnel whose goal is sampled.
        destination: The funnel whose domain must contain it.
        holds: Every sample lies inside the domain shrunk by the margin.
        samples: Goal samples drawn.
        inside: How many of them lie inside.
        seed: Seed of the samples.
        tightest: The feature with the least slack over the samples, in
            units of its margin (of its unit where the margin is 0).
        slack: That least slack [the feature's unit] (negative: outside).
        violated: ``{feature: samples outside on it}`` for every feature
            some sample violates.
        counterexample: A goal sample outside the domain ``{feature: value}``,
            or ``None``.
    """

    source: str
    destination: str
    holds: bool
    samples: int
    inside: int
    seed: int
    tightest: str
    slack: float
    counterexample: dict[str, float] | None
    violated: dict[str, int]

    def __str__(self) -> str:
        """One line."""
        verdict = "holds" if self.holds else "FAILS"
        unit = FEATURE_UNITS[self.tightest]
        line = (
            f"{self.source} prepares {self.destination}: {verdict} "
            f"({self.inside}/{self.samples} goal samples inside; least slack "
            f"{self.slack:.3g} {unit} on {self.tightest})"
        )
        if self.violated:
            line += "; outside on " + ", ".join(
                f"{k} ({n})" for k, n in self.violated.items()
            )
        if self.counterexample is not None:
            shown = ", ".join(f"{k}={v:.3g}" for k, v in self.counterexample.items())
            line += f"; e.g. {shown}"
        return line


@dataclass(frozen=True)
class VerifyReport:
    """Every prepares relation of a sequence, and the margin they were checked with."""

    relations: tuple[PreparesRelation, ...]
    margin: dict[str, float]

    @property
    def ok(self) -> bool:
        """All relations hold."""
        return all(r.holds for r in self.relations)

    @property
    def failing(self) -> list[PreparesRelation]:
        """The relations that fail."""
        return [r for r in self.relations if not r.holds]

    def __str__(self) -> str:
        """One line per relation, then the verdict."""
        lines = [str(r) for r in self.relations]
        lines.append(
            "sequential composition verified"
            if self.ok
            else "NOT verified: "
            + ", ".join(f"{r.source} → {r.destination}" for r in self.failing)
        )
        return "\n".join(lines)

    def as_dict(self) -> dict[str, Any]:
        """For the JSON records."""
        return {
            "ok": self.ok,
            "margin": self.margin,
            "relations": [asdict(r) for r in self.relations],
        }


class FunnelSupervisor(SwitchingPolicy):
    """Runs the highest-priority funnel whose domain contains the estimate.

    Args:
        funnels: Funnels in priority order (the first is the root and the last
            is closest to the task's goal); :func:`grasp_funnels` if ``None``.
        control_dt: The environment's control period [s].
        margin: Per-feature margins on the estimate ``{feature: value}``
            (:data:`DEFAULT_MARGIN` if ``None``); features not named get 0.
        entry_band: Extra margin to *enter* a higher funnel, as a multiple of
            ``margin`` [-] (the hysteresis band).
        dwell: How long a higher funnel's domain must contain the estimate
            before it takes over [s].
        estimator: Forms the estimate; a default :class:`GraspEstimator` if ``None``.
        controllers: The grasp's controllers (for :func:`grasp_funnels`).
    """

    def __init__(
        self,
        funnels: Sequence[FunnelLike] | None = None,
        control_dt: float = 1e-3,
        margin: Mapping[str, float] | None = None,
        entry_band: float = 1.0,
        dwell: float = 0.005,
        estimator: GraspEstimator | None = None,
        controllers: GraspControllers | None = None,
    ) -> None:
        """Check the funnels and the switching settings."""
        super().__init__(controllers, control_dt)
        funnels = list(grasp_funnels(self.controllers) if funnels is None else funnels)
        if not funnels:
            raise ValueError("funnels must hold at least one funnel, got none")
        for k, funnel in enumerate(funnels):
            if not isinstance(funnel, FunnelLike):
                raise TypeError(
                    f"funnels[{k}] must have name, domain, goal, evidence and "
                    f"controller(obs, estimator), got {type(funnel).__name__}"
                )
        names = [f.name for f in funnels]
        if len(set(names)) != len(names):
            raise ValueError(f"funnel names must be unique, got {names}")
        self.funnels = funnels
        self.margin = dict(DEFAULT_MARGIN if margin is None else margin)
        self._margin = margin_vector(self.margin)
        # distances are counted in margins (in the feature's unit where it has none)
        self._scale = np.where(self._margin > 0, self._margin, 1.0)
        if not (entry_band >= 0 and math.isfinite(entry_band)):
            raise ValueError(f"entry_band must be non-negative [-], got {entry_band!r}")
        if not (dwell >= 0 and math.isfinite(dwell)):
            raise ValueError(f"dwell must be non-negative [s], got {dwell!r}")
        self.entry_band = float(entry_band)
        self.dwell = float(dwell)
        self.estimator = estimator or GraspEstimator(self.controllers.params)
        self.estimate = np.zeros(len(FEATURES))
        self._index = -1
        self._candidate = -1
        self._candidate_since = 0.0

    # -- composition -----------------------------------------------------------
    def verify(self, samples: int = 2000, seed: int = 0) -> VerifyReport:
        """Check that each funnel's goal lies inside the next one's domain, on samples.

        ``samples`` points are drawn uniformly from each goal
        (:meth:`~.estimate.Box.sample`) and tested against the next domain
        shrunk by the runtime margin; the report gives, per relation, how many
        were inside, the feature with the least slack and a counterexample.
        """
        if samples < 1:
            raise ValueError(f"samples must be at least 1, got {samples!r}")
        relations = []
        for k, (source, destination) in enumerate(
            zip(self.funnels, self.funnels[1:], strict=False)
        ):
            rng = np.random.default_rng([seed, k])
            points = source.goal.sample(samples, rng)
            inside = destination.domain.contains(points, self._margin)
            slack = destination.domain.slack(points, self._margin)
            worst = slack.min(axis=0)
            tightest = int(np.argmin(worst / self._scale))
            violated = {
                name: int(n)
                for name, n in zip(FEATURES, (slack < 0).sum(axis=0), strict=True)
                if n
            }
            outside = np.flatnonzero(~inside)
            example = None
            if outside.size:
                point = points[outside[0]]
                example = {name: float(point[j]) for j, name in enumerate(FEATURES)}
            relations.append(
                PreparesRelation(
                    source.name,
                    destination.name,
                    bool(inside.all()),
                    samples,
                    int(inside.sum()),
                    seed,
                    FEATURES[tightest],
                    float(worst[tightest]),
                    example,
                    violated,
                )
            )
        return VerifyReport(tuple(relations), dict(self.margin))

    # -- run time --------------------------------------------------------------
    def contains(self, index: int, estimate: Array, extra: float = 0.0) -> bool:
        """Whether funnel ``index``'s domain contains ``estimate`` with ``(1 + extra) ×`` the margin."""
        return bool(
            self.funnels[index].domain.contains(estimate, (1.0 + extra) * self._margin)
        )

    def _build(self, name: str, obs: Array) -> PIDController:
        funnel = next(f for f in self.funnels if f.name == name)
        return funnel.controller(obs, self.estimator)

    def switch(
        self, name: str, reason: str, obs: Array, measurement: Measurement
    ) -> None:
        """Start funnel ``name`` (bumpless, :meth:`SwitchingPolicy.switch`).

        At a handover into contact the estimator first confirms the touch, so
        that the manipulation's travel is measured from where the contact began.
        """
        index = next(k for k, f in enumerate(self.funnels) if f.name == name)
        if self._needs_contact(index) and not (
            self._index >= 0 and self._needs_contact(self._index)
        ):
            self.estimator.confirm_touch()
        super().switch(name, reason, obs, measurement)
        self._index = index

    def _needs_contact(self, index: int) -> bool:
        """Whether funnel ``index``'s domain holds only states in contact."""
        low = self.funnels[index].domain.bounds.get("force", (-math.inf, math.inf))[0]
        return low > 0

    def _choose(self, obs: Array, measurement: Measurement) -> tuple[str, str] | None:
        if self.active == "":
            self.estimator.reset()
            self._index = -1
            self._candidate = -1
        estimator = None if self.controller is None else self.controller.estimator
        self.estimate = estimate = self.estimator.update(self.time, obs, estimator)
        containing = [k for k in range(len(self.funnels)) if self.contains(k, estimate)]
        best = containing[-1] if containing else None
        if self._index < 0 or self._index not in containing:
            self._candidate = -1
            if best is None:
                nearest = self.nearest(estimate)
                if nearest == self._index or (
                    self._index >= 0
                    and self._violation(self._index, estimate)
                    <= self._violation(nearest, estimate) + 1.0 + self.entry_band
                ):  # hysteresis here too: the active one stays unless clearly farther
                    return None
                return (
                    self.funnels[nearest].name,
                    f"no domain contains the estimate; the nearest is {self.funnels[nearest].name}'s",
                )
            if self._index < 0:
                return self.funnels[
                    best
                ].name, "start: its domain contains the estimate"
            why = self._left(self._index, estimate)
            return self.funnels[best].name, f"left {self.active}'s domain ({why})"
        # the active funnel still applies: a higher one must earn the switch
        higher = [
            k
            for k in containing
            if k > self._index and self.contains(k, estimate, self.entry_band)
        ]
        if not higher:
            self._candidate = -1
            return None
        top = higher[-1]
        if top != self._candidate:
            self._candidate, self._candidate_since = top, self.time
        if self.time - self._candidate_since + 1e-12 < self.dwell:
            return None
        self._candidate = -1
        return self.funnels[top].name, "its domain contains the estimate"

    def _violation(self, index: int, estimate: Array) -> float:
        """How far ``estimate`` lies outside funnel ``index``'s domain: its worst bound, in margins."""
        slack = self.funnels[index].domain.slack(estimate, self._margin)
        return float(np.max(-slack / self._scale))

    def nearest(self, estimate: Array) -> int:
        """The funnel whose domain is nearest ``estimate`` (least :meth:`_violation`)."""
        return int(
            np.argmin([self._violation(k, estimate) for k in range(len(self.funnels))])
        )

    def _left(self, index: int, estimate: Array) -> str:
        """Which feature put the estimate outside funnel ``index``'s domain."""
        slack = self.funnels[index].domain.slack(estimate, self._margin)
        j = int(np.argmin(slack))
        return f"{FEATURES[j]} = {estimate[j]:.3g} {FEATURE_UNITS[FEATURES[j]]}"

    def evidence(self) -> dict[str, Any]:
        """The funnels' boxes and evidence, for the records."""
        return {
            f.name: {
                "domain": f.domain.as_dict(),
                "goal": f.goal.as_dict(),
                "evidence": f.evidence,
            }
            for f in self.funnels
        }
