"""The System-of-Funnels supervisor: sequential composition, checked and run.

``FunnelSupervisor([f₀, f₁, …, fₙ])`` composes funnels in priority order: a
later funnel is closer to the task's goal, and ``fᵢ`` *prepares* ``fᵢ₊₁`` when
``fᵢ``'s goal lies inside ``fᵢ₊₁``'s domain (Burridge, Rizzi and Koditschek,
1999). :meth:`FunnelSupervisor.verify` decides every such relation exactly (linear
programs over the boxes), with the measured margins, counts goal samples
beside, and reports each one.

At run time, at every sample:

1. the estimate ``ξ̂`` is formed (:class:`~.estimate.GraspEstimator`);
2. the active funnel keeps running while its domain, shrunk by the margin,
   contains ``ξ̂``;
3. a higher funnel takes over when its domain contains ``ξ̂`` with the margin
   *plus the entry band*, for ``dwell`` seconds in a row (hysteresis and a
   dwell time: noise must move the estimate across the band, and keep it
   there, to cause a switch);
4. when the active funnel's domain stops containing ``ξ̂`` (a push, a lost
   contact), control falls back at once to the highest funnel *below* it
   whose domain contains it with the margin; if none below does, the highest
   funnel above whose domain contains it takes over at once (the active
   funnel cannot run on outside its domain; the entry band and the dwell are
   for switches by choice);
5. when no domain contains it, the funnel whose domain is *nearest* runs (the
   one whose worst-violated bound is violated least, in units of the margin;
   the active one stays unless another is nearer by ``1 + entry_band``
   margins), and the switch log says so.

A running funnel's domain therefore always contains the estimate with the
margin, except in case 5. Switches are bumpless: the new controller starts
from the previous one's velocity estimate and tension. Every switch is logged with its time, from, to and reason.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers.base import PIDController
from funnelgrasp.controllers.grasp import GraspControllers
from funnelgrasp.funnels.estimate import (
    FEATURE_UNITS,
    FEATURES,
    FLAGS,
    GraspEstimator,
    margin_vector,
    world_of,
)
from funnelgrasp.funnels.estimate_kernel import EstimateRows
from funnelgrasp.funnels.evidence import (
    MissingEvidence,
    Sensors,
    Setting,
    differences,
    measure_command,
)
from funnelgrasp.funnels.funnel import (
    PROPOSAL,
    FunnelLike,
    controller_record,
    evidence_kind,
)
from funnelgrasp.funnels.grasp import grasp_funnels
from funnelgrasp.supervisors import rules
from funnelgrasp.supervisors.policy import SwitchingPolicy
from funnelgrasp.tasks import ObjectRanges

__all__ = ["PROPOSED_MARGIN", "FunnelSupervisor", "Relation", "VerifyReport"]

Array = npt.NDArray[np.float64]

#: Proposed margins, about the estimate's error under the default sensors, for
#: a chain of funnels that carry no measured ones (pass ``margin=PROPOSED_MARGIN``:
#: the records then show these margins for every funnel). ``funnelgrasp
#: funnels`` runs its error episodes on them before it measures the margins.
PROPOSED_MARGIN: dict[str, float] = {
    "rest_tension": 0.02,
    "off_path": 0.005,
    "speed": 0.3,
    "force": 0.03,
    "force_error": 0.03,
    "travel": 5e-4,
    "travel_error": 5e-4,
}


@dataclass(frozen=True)
class Relation:
    """A goal inside a domain shrunk by a margin: found exactly, illustrated by samples.

    ``kind`` is ``"prepares"`` (``source``'s goal inside ``destination``'s
    domain shrunk by the *entry* margin, the larger of ``(1 + entry_band) ×``
    the source's margin — the handover is decided while the source runs — and
    the destination's own, which it must hold once it runs) or ``"keeps"`` (a
    funnel's goal inside its own domain shrunk by its margin: it runs on at
    its goal).

    Attributes:
        kind: ``"prepares"`` or ``"keeps"``.
        source: The funnel whose goal is checked.
        destination: The funnel whose domain must contain it.
        holds: Every point of the goal (within the world's bounds,
            :data:`~.estimate.WORLD`) lies in the shrunk domain, by linear
            programs (:meth:`~.estimate.Box.within`).
        tightest: The feature with the least slack, in units of the widest
            margin any funnel has on it (a flag both boxes pin is left out
            unless the relation fails on it).
        slack: That least slack [the feature's unit] (negative: outside).
        counterexample: The goal's point farthest out on that feature when the
            relation fails ``{feature: value}``, else ``None``.
        samples: Goal points drawn uniformly (evidence beside the exact check).
        inside: How many of them lie inside.
        seed: Seed of the samples.
        source_evidence: The kind of the source's evidence
            (:func:`~funnelgrasp.funnels.funnel.evidence_kind`): that it reaches
            its goal from its domain.
        destination_evidence: The kind of the destination's evidence.
    """

    kind: str
    source: str
    destination: str
    holds: bool
    tightest: str
    slack: float
    counterexample: dict[str, float] | None
    samples: int
    inside: int
    seed: int
    source_evidence: str = "proposal"
    destination_evidence: str = "proposal"

    @property
    def rests_on(self) -> str:
        """``"proof"`` if both funnels' evidence is a certificate, else ``"samples"`` (or ``"proposal"``).

        The inclusion itself is decided exactly either way; what the relation
        means (the source reaches its goal, the destination reaches its own
        from there) is only as strong as the funnels' evidence.
        """
        kinds = {self.source_evidence, self.destination_evidence}
        if "proposal" in kinds:
            return "proposal"
        return "proof" if kinds == {"certificate"} else "samples"

    def __str__(self) -> str:
        """One line."""
        verdict = "holds" if self.holds else "FAILS"
        unit = FEATURE_UNITS[self.tightest]
        what = (
            f"{self.source} prepares {self.destination}"
            if self.kind == "prepares"
            else f"{self.source} keeps its goal"
        )
        line = (
            f"{what}: {verdict} (least slack {self.slack:.3g} {unit} on "
            f"{self.tightest}; {self.inside}/{self.samples} goal samples inside)"
        )
        if not math.isfinite(self.slack):
            line += "; the goal is unbounded on it"
        if self.counterexample is not None:
            shown = ", ".join(f"{k}={v:.3g}" for k, v in self.counterexample.items())
            line += f"; e.g. {shown}"
        evidence = (
            self.source_evidence
            if self.kind == "keeps"
            else f"{self.source_evidence}, {self.destination_evidence}"
        )
        return line + f"; rests on {self.rests_on} ({evidence})"


@dataclass(frozen=True)
class VerifyReport:
    """Every relation of a sequence, and the margins (per funnel) they were checked with.

    Attributes:
        relations: Each relation, decided.
        margin: Each funnel's margins.
        evidence_holds: Whether the funnels' evidence holds for the env the
            supervisor was checked against (:meth:`FunnelSupervisor.check`).
        not_holding: Why it does not (empty if it does).
    """

    relations: tuple[Relation, ...]
    margin: dict[str, dict[str, float]]
    evidence_holds: bool = True
    not_holding: str = ""

    @property
    def ok(self) -> bool:
        """All relations hold."""
        return all(r.holds for r in self.relations)

    @property
    def failing(self) -> list[Relation]:
        """The relations that fail."""
        return [r for r in self.relations if not r.holds]

    def __str__(self) -> str:
        """One line per relation, then the verdict."""
        lines = [str(r) for r in self.relations]
        if not self.ok:
            lines.append(
                "NOT verified: "
                + ", ".join(f"{r.source} → {r.destination}" for r in self.failing)
            )
        elif self.evidence_holds:
            lines.append("sequential composition verified")
        else:
            lines.append(
                "sequential composition verified on evidence that does not hold "
                f"here: {self.not_holding}"
            )
        return "\n".join(lines)

    def as_dict(self) -> dict[str, Any]:
        """For the JSON records."""
        relations = []
        for relation in self.relations:
            record = {**asdict(relation), "rests_on": relation.rests_on}
            if not math.isfinite(record["slack"]):  # JSON has no infinities
                record["slack"] = None
            relations.append(record)
        return {
            "ok": self.ok,
            "evidence_holds": self.evidence_holds,
            "not_holding": self.not_holding,
            "margin": self.margin,
            "relations": relations,
        }


class FunnelSupervisor(SwitchingPolicy):
    """Runs the highest-priority funnel whose domain contains the estimate.

    Args:
        funnels: Funnels in priority order (the first is the root and the last
            is closest to the task's goal); :func:`grasp_funnels` for
            ``sensors`` if ``None``.
        control_dt: The environment's control period [s].
        margin: Per-feature margins on the estimate ``{feature: value}`` for
            every funnel; if ``None``, each funnel's measured margins (its
            ``evidence["margin"]``: quantiles of the estimate's error while it
            runs, for the sensors it was measured with), and for a funnel
            without, the largest of the others'; features not named get 0.
            A chain in which no funnel carries measured margins needs them
            given.
        entry_band: Extra margin to *enter* a higher funnel, as a multiple of
            ``margin`` [-] (the hysteresis band).
        dwell: How long a higher funnel's domain must contain the estimate
            before it takes over [s].
        estimator: Forms the estimate; a default :class:`GraspEstimator` if ``None``.
        controllers: The grasp's controllers (for :func:`grasp_funnels`).
        sensors: ``(joint noise, force sensor)`` the grasp's funnels'
            evidence must hold for (:func:`grasp_funnels`); the default
            sensors if ``None``.
        object_ranges: The objects (and references) it must hold for; the
            env's defaults if ``None``.
        evidence: Folders to look for the evidence in first
            (:func:`~funnelgrasp.funnels.evidence.evidence_folders`).
        off_evidence: When an env differs from what the evidence was measured
            for (:meth:`check`): ``"refuse"`` (raise, naming the command that
            measures it) or ``"mark"`` (run, the evidence marked as not
            holding, and :meth:`verify` says so).

    Raises:
        MissingEvidence: If ``funnels`` is ``None`` and no stored evidence
            holds for ``sensors`` and ``object_ranges`` (the message names the
            command that measures it).
        ValueError: If no margin is given and no funnel carries measured ones.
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
        sensors: Sensors | None = None,
        object_ranges: ObjectRanges | None = None,
        evidence: Sequence[str | Path] | None = None,
        off_evidence: str = "refuse",
    ) -> None:
        """Check the funnels and the switching settings."""
        super().__init__(controllers, control_dt)
        if off_evidence not in OFF_EVIDENCE:
            raise ValueError(
                f"off_evidence must be one of {OFF_EVIDENCE}, got {off_evidence!r}"
            )
        self.off_evidence = off_evidence
        if funnels is None:
            funnels = grasp_funnels(
                self.controllers,
                sensors=sensors,
                object_ranges=object_ranges,
                evidence=evidence,
            )
        funnels = list(funnels)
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
        self.margin = _funnel_margins(funnels, margin)
        self._margins = np.array([margin_vector(self.margin[f.name]) for f in funnels])
        widest = self._margins.max(axis=0)
        # distances are counted in margins (in the feature's unit where it has none)
        self._scale = np.where(widest > 0, widest, 1.0)
        if not (entry_band >= 0 and math.isfinite(entry_band)):
            raise ValueError(f"entry_band must be non-negative [-], got {entry_band!r}")
        if not (dwell >= 0 and math.isfinite(dwell)):
            raise ValueError(f"dwell must be non-negative [s], got {dwell!r}")
        self.entry_band = float(entry_band)
        self.dwell = float(dwell)
        self.estimator = estimator or GraspEstimator(self.controllers.params)
        self._shrunk: dict[tuple[int, int, float], tuple[Array, Array]] = {}
        self._rule: rules.Rule | None = None
        #: each funnel's evidence as the composition uses it: a proposal where
        #: its controller is no longer the one it was measured with
        self.evidence_of = [_current_evidence(f) for f in funnels]
        setting = _measured_setting(self.evidence_of)
        #: what the world allows: the objects the evidence was measured on, or
        #: those of the env the supervisor was checked against
        self.world = world_of(
            ObjectRanges.from_dict(setting["objects"]) if setting else object_ranges
        )
        self.evidence_holds = True
        self.not_holding = ""

    # -- evidence and env ----------------------------------------------------------
    def check(self, env: Any) -> list[str]:
        """Check the env the supervisor is to run on against what its evidence holds for.

        The sensors, the objects and their references, the limits, the
        controllers, the finger and the step of ``env`` (a Gymnasium env or a
        batch) against the setting each measured funnel's evidence was
        measured in. :meth:`verify` then reasons over the env's references.

        Returns:
            The parts that differ (``[]``: the evidence holds).

        Raises:
            MissingEvidence: If a part differs and ``off_evidence`` is
                ``"refuse"``, naming the parts and the command that measures
                evidence for this env.
        """
        config = getattr(getattr(env, "unwrapped", env), "config", None)
        if config is None:  # a single env: its batch holds the configuration
            config = env.unwrapped.batch.config
        setting = Setting.of_env(config, self.controllers)
        wanted = setting.record()
        stored = _measured_setting(self.evidence_of)
        changed = [] if stored is None else differences(stored, wanted)
        self.world = world_of(config.object_ranges)
        self._rule = None
        if changed:
            why = (
                f"measured with other {', '.join(changed)} than the env's "
                f"(for it: `{measure_command(setting)}`)"
            )
            if self.off_evidence == "refuse":
                raise MissingEvidence(
                    f"the funnels' evidence was {why}; or run it with the evidence "
                    "marked as not holding: FunnelSupervisor(off_evidence='mark')"
                )
            self.mark_not_holding(why)
        return changed

    def mark_not_holding(self, why: str) -> None:
        """Run with the evidence marked as not holding (:meth:`verify` and the records say so)."""
        self.evidence_holds = False
        self.not_holding = why

    # -- composition -----------------------------------------------------------
    def verify(self, samples: int = 2000, seed: int = 0) -> VerifyReport:
        """Check every handover of the chain, and that each funnel keeps its goal.

        For each consecutive pair, the first funnel's goal must lie inside the
        next one's domain shrunk by the handover's margin (the larger of
        ``(1 + entry_band) ×`` the first one's margin and the next one's own,
        :meth:`_entry`); each goal must lie inside its own domain shrunk by
        its margin. Both are decided exactly by linear
        programs over the goal box (:meth:`~.estimate.Box.within`); ``samples``
        points drawn from each goal are counted beside as evidence. Each
        relation records the kinds of the two funnels' evidence and whether it
        therefore rests on proof or on samples (:attr:`Relation.rests_on`): the
        inclusion is exact, but a domain measured by simulated starts is
        sampled evidence.
        """
        if samples < 1:
            raise ValueError(f"samples must be at least 1, got {samples!r}")
        count = len(self.funnels)
        checks = [
            ("prepares", k, k + 1, self._entry(k, k + 1)) for k in range(count - 1)
        ] + [("keeps", k, k, self._margins[k]) for k in range(count)]
        relations = []
        for n, (kind, i, j, margin) in enumerate(checks):
            source, destination = self.funnels[i], self.funnels[j]
            exact = source.goal.within(
                destination.domain, margin, self._scale, self.world
            )
            # a flag both boxes pin to one value has no slack worth reporting:
            # report the least slack among the other bounds (all bounds count
            # for the verdict)
            judged = np.where(
                _pinned(source.goal, destination.domain), np.inf, exact.slack
            )
            if exact.holds and np.any(np.isfinite(judged)):
                tightest = int(np.argmin(judged / self._scale))
            else:
                tightest = int(np.argmin(exact.slack / self._scale))
            points = source.goal.sample(
                samples, np.random.default_rng([seed, n]), world=self.world
            )
            inside = destination.domain.contains(points, margin)
            example = None
            if not exact.holds and math.isfinite(exact.slack[tightest]):
                example = {
                    name: float(v)
                    for name, v in zip(FEATURES, exact.worst, strict=True)
                }
            relations.append(
                Relation(
                    kind,
                    source.name,
                    destination.name,
                    exact.holds,
                    FEATURES[tightest],
                    float(exact.slack[tightest]),
                    example,
                    samples,
                    int(inside.sum()),
                    seed,
                    evidence_kind(self.evidence_of[i]),
                    evidence_kind(self.evidence_of[j]),
                )
            )
        return VerifyReport(
            tuple(relations), self.margin, self.evidence_holds, self.not_holding
        )

    def _entry(self, source: int, destination: int) -> Array:
        """The margin of a handover from funnel ``source`` into ``destination``.

        The larger of ``(1 + entry_band)`` × the source's margin (the estimate
        is formed while the source runs) and the destination's own (which it
        must hold from its first sample).
        """
        return np.maximum(
            (1.0 + self.entry_band) * self._margins[source], self._margins[destination]
        )

    def _margin_of(self, index: int, active: int, extra: float = 0.0) -> Array:
        """The margin funnel ``index``'s domain is checked with while ``active`` runs."""
        if active < 0:  # before the first controller: each funnel's own
            return (1.0 + extra) * self._margins[index]
        if index == active:
            return self._margins[index]
        return np.maximum((1.0 + extra) * self._margins[active], self._margins[index])

    # -- run time --------------------------------------------------------------
    @property
    def active_index(self) -> int:
        """Position of the running funnel in :attr:`funnels` (-1 before the episode starts)."""
        name = self.active
        return -1 if name == "" else self._position(name)

    def contains(self, index: int, estimate: Array, extra: float = 0.0) -> bool:
        """Whether funnel ``index``'s domain contains ``estimate`` with its margin now.

        The running funnel's own domain is checked with its own margin;
        another's with the larger of ``(1 + extra)`` × the running one's and
        its own (:meth:`_entry`'s rule). The readable statement of the test
        the compiled rule makes (:func:`~.rules.funnel_decide`).
        """
        low, high = self.shrunk_domain(index, self.active_index, extra)
        return bool(np.all((estimate >= low) & (estimate <= high)))

    def shrunk_domain(
        self, index: int, active: int, extra: float
    ) -> tuple[Array, Array]:
        """Funnel ``index``'s domain shrunk by its margin while ``active`` runs ``(low, high)``.

        :meth:`contains`'s bounds (the margin is :meth:`_margin_of`'s for
        that pair; ``active`` −1 before the first controller), remembered.
        """
        key = (index, active, extra)
        bounds = self._shrunk.get(key)
        if bounds is None:
            margin = margin_vector(self._margin_of(index, active, extra))
            bounds = self._shrunk[key] = self.funnels[index].domain._shrunk(margin)
        return bounds

    def _position(self, name: str) -> int:
        for k, funnel in enumerate(self.funnels):
            if funnel.name == name:
                return k
        raise ValueError(
            f"name must be one of the funnels {[f.name for f in self.funnels]}, got {name!r}"
        )

    def choices(self) -> tuple[str, ...]:
        """The funnels' names, in priority order."""
        return tuple(f.name for f in self.funnels)

    def estimator_settings(self) -> GraspEstimator:
        """The supervisor's estimator."""
        return self.estimator

    def build_row(
        self, name: str, obs: Array, estimator: GraspEstimator
    ) -> PIDController:
        """A fresh controller for funnel ``name``, from the observation and the estimate.

        Raises:
            ValueError: If no funnel has that name.
        """
        return self.funnels[self._position(name)].controller(obs, estimator)

    def build(
        self, name: str, obs: Array, touch_point: Array | None = None
    ) -> PIDController:
        """:meth:`build_row` with the supervisor's estimator (its touch point set, if given)."""
        estimator = GraspEstimator(self.estimator.params)
        estimator.__dict__.update(self.estimator.__dict__)
        estimator.rows = EstimateRows(1)
        if touch_point is not None:
            estimator.rows.touch_point[0] = touch_point
        return self.build_row(name, obs, estimator)

    def _needs_contact(self, index: int) -> bool:
        """Whether funnel ``index``'s domain holds only states in contact.

        A positive lower bound on the force, or a task past its approach (the
        touch confirmed, the manipulation asked for): the handover into such a
        funnel confirms the touch (where the contact began).
        """
        bounds = self.funnels[index].domain.bounds
        low = bounds.get("force", (-math.inf, math.inf))[0]
        flags = (
            bounds.get(f, (0.0, 1.0))[0] for f in ("touch_confirmed", "manipulating")
        )
        return low > 0 or any(flag >= 1.0 for flag in flags)

    def rule(self) -> rules.Rule:
        """The funnels' rule (:func:`~.rules.funnel_decide`) with this chain's tables."""
        if self._rule is None:
            count = len(self.funnels)
            shrunk = []
            for extra in (0.0, self.entry_band):
                pairs = [
                    [self.shrunk_domain(k, a, extra) for k in range(count)]
                    for a in range(-1, count)
                ]
                shrunk += [
                    np.array([[low for low, _ in row] for row in pairs]),
                    np.array([[high for _, high in row] for row in pairs]),
                ]
            margins = np.array(
                [
                    [margin_vector(self._margin_of(k, a)) for k in range(count)]
                    for a in range(-1, count)
                ]
            )
            self._rule = rules.Rule(
                "funnels",
                rules.funnel_decide,
                rules.pack_funnel_params(
                    tuple(shrunk),
                    margins,
                    self._scale,
                    [self._needs_contact(k) for k in range(count)],
                    self.entry_band,
                    self.dwell,
                ),
                self.choices(),
            )
        return self._rule

    def reason_text(
        self, reason: int, detail: int, source: str, destination: str, estimate: Array
    ) -> str:
        """The funnels' reasons in words (rules 1–5 of the module)."""
        if reason == rules.REASON_START_CONTAINS:
            return "start: its domain contains the estimate"
        if reason == rules.REASON_NEAREST:
            return f"no domain contains the estimate; the nearest is {destination}'s"
        if reason == rules.REASON_HIGHER:
            return "its domain contains the estimate"
        feature = FEATURES[detail]
        why = (
            f"left {source}'s domain ({feature} = {estimate[detail]:.3g} "
            f"{FEATURE_UNITS[feature]})"
        )
        if reason == rules.REASON_LEFT_ABOVE:
            return f"{why}; none below holds, {destination}'s does"
        return why

    def violation(self, index: int, estimate: Array) -> float:
        """How far ``estimate`` lies outside funnel ``index``'s domain: its worst bound, in margins.

        Infinite where it violates a bound on a feature without a margin.
        """
        margin = self._margin_of(index, self.active_index)
        slack = self.funnels[index].domain.slack(estimate, margin)
        # a bound without margin is a condition, not a distance (the task asking
        # for manipulation): a funnel that violates one is never near
        if np.any((slack < 0) & (margin == 0) & np.isfinite(slack)):
            return math.inf
        return float(np.max(-slack / self._scale))

    def nearest(self, estimate: Array) -> int:
        """The funnel whose domain is nearest ``estimate`` (least :meth:`violation`)."""
        return int(
            np.argmin([self.violation(k, estimate) for k in range(len(self.funnels))])
        )

    def evidence(self) -> dict[str, Any]:
        """The funnels' boxes, margins and evidence, for the records (whether it holds here too)."""
        return {
            f.name: {
                "domain": f.domain.as_dict(),
                "goal": f.goal.as_dict(),
                "margin": self.margin[f.name],
                # the summary: the stored starts stay in the evidence file
                "evidence": {k: v for k, v in evidence.items() if k != "starts"},
                "holds": self.evidence_holds,
                "not_holding": self.not_holding,
            }
            for f, evidence in zip(self.funnels, self.evidence_of, strict=True)
        }


#: what a supervisor does with an env its evidence was not measured for
OFF_EVIDENCE = ("refuse", "mark")


def _current_evidence(funnel: FunnelLike) -> dict[str, Any]:
    """A funnel's evidence, or a proposal if its controller is no longer the one measured.

    The measured evidence records the law and gains of the controller it was
    measured with (:func:`~funnelgrasp.funnels.funnel.controller_record`); a
    funnel whose controller was replaced since carries a proposal, its
    margins kept, until it is measured again.
    """
    evidence = funnel.evidence if isinstance(funnel.evidence, dict) else {}
    measured = evidence.get("controller")
    if measured is None or evidence_kind(evidence) == "proposal":
        return evidence
    if _same_record(measured, controller_record(funnel)):
        return evidence
    return {
        **PROPOSAL,
        "margin": evidence.get("margin"),
        "why": "its controller is not the one its evidence was measured with",
    }


def _same_record(a: Any, b: Any) -> bool:
    """Two controller records equal to 9 significant digits (what the fingerprint keeps)."""
    text = [json.dumps(_rounded(x), sort_keys=True) for x in (a, b)]
    return text[0] == text[1]


def _rounded(value: Any) -> Any:
    if isinstance(value, float):
        return float(f"{value:.9g}")
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_rounded(v) for v in value]
    return value


def _measured_setting(evidence: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """The setting the measured funnels' evidence holds for (``None``: none is measured)."""
    for record in evidence:
        source = record.get("source")
        setting = source.get("setting") if isinstance(source, dict) else None
        if setting is not None and evidence_kind(record) != "proposal":
            return setting
    return None


def _pinned(goal: Any, domain: Any) -> Array:
    """Per feature, whether it is a flag both boxes bound to one and the same value."""
    pinned = np.zeros(len(FEATURES), dtype=bool)
    for k, name in enumerate(FEATURES):
        if name not in FLAGS:
            continue
        a = goal.bounds.get(name)
        b = domain.bounds.get(name)
        pinned[k] = a is not None and b is not None and a[0] == a[1] == b[0] == b[1]
    return pinned


def _funnel_margins(
    funnels: Sequence[FunnelLike], margin: Mapping[str, float] | None
) -> dict[str, dict[str, float]]:
    """Each funnel's margins ``{name: {feature: value}}`` (see :class:`FunnelSupervisor`)."""
    if margin is not None:
        margin_vector(margin)  # checks the names and the values
        return {f.name: dict(margin) for f in funnels}
    measured = {
        f.name: dict(f.evidence["margin"])
        for f in funnels
        if isinstance(f.evidence, Mapping) and "margin" in f.evidence
    }
    if not measured:
        raise ValueError(
            "margin must be given when no funnel carries measured margins "
            "(evidence['margin']); the grasp's funnels carry them "
            "(funnelgrasp.funnels.grasp_funnels), or pass e.g. "
            "margin=PROPOSED_MARGIN and say so"
        )
    widest = np.max([margin_vector(m) for m in measured.values()], axis=0)
    fallback = {
        name: float(value)
        for name, value in zip(FEATURES, widest, strict=True)
        if value
    }
    return {f.name: measured.get(f.name, fallback) for f in funnels}
