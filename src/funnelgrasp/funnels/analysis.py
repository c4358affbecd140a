"""An analysis of one closed loop's domain of attraction; its results are evidence for a funnel.

A :class:`LoopAnalysis` takes a closed loop (controller + observer + plant,
continuous time: Theorem 1's loop or the stabilization loop), its terminal
*goal* set (a sampled level set of the linearisation's Lyapunov function) and
a list of :class:`DomainEstimate` (sampled Lyapunov levels, Monte-Carlo radii).
Membership is tested on closed-loop states ``X`` (:mod:`.closed_loop`) in the
scaled coordinates ``w = z / scale`` of a documented
:class:`~funnelgrasp.funnels.lyapunov.Scaling`, with a margin in the same
units. The estimates are of the loop's model, not a funnel a supervisor runs:
a funnel may cite them as its evidence. At run time the true state is
unknown, so a caller passes its estimate and a margin that covers the
estimation error.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.funnels.closed_loop import BatchedLoop, ClosedLoop
from funnelgrasp.funnels.lyapunov import (
    QuadraticLyapunov,
    Scaling,
    quadratic_lyapunov,
)
from funnelgrasp.funnels.montecarlo import TerminalSet, montecarlo_radius, terminal_set
from funnelgrasp.funnels.stabilization import StabilizationLoop

__all__ = [
    "DomainEstimate",
    "LoopAnalysis",
    "approach_analysis",
    "stabilization_analysis",
]

Array = npt.NDArray[np.float64]
KINDS = ("lyapunov", "montecarlo")


@dataclass
class DomainEstimate:
    """One estimate of a domain and how it was obtained.

    Attributes:
        kind: ``"lyapunov"`` (the level set ``{V ≤ level}`` of the
            linearisation's ``V``) or ``"montecarlo"`` (the ball ``|w| ≤ radius``).
        radius: Radius of the largest scaled ball inside the estimate.
        level: The sampled level ``ρ`` (``lyapunov`` only).
        directions: Which directions the estimate covers (``"full"`` or
            ``"observer"``); only ``"full"`` estimates decide membership.
        samples: Sampled points (per shell for Monte Carlo).
        seed: Seed of the samples.
        evidence: Everything else (shells, rounds, confidence).
    """

    kind: str
    radius: float
    samples: int
    seed: int
    directions: str = "full"
    level: float | None = None
    evidence: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        """Check the kind."""
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")

    def as_dict(self) -> dict[str, Any]:
        """For the JSON records."""
        return asdict(self)


class LoopAnalysis:
    """A closed loop's domain of attraction, analysed: its goal set, its sampled Lyapunov level and Monte-Carlo radii.

    Args:
        name: The loop's name (``"approach"``, ``"stabilize"``).
        loop: The closed loop.
        scaling: Units of the scaled coordinates.
        goal_fraction: The goal set is this fraction of the largest sampled
            level of the linearisation's Lyapunov function.
        seed: Seed of the goal set's sampled level.
    """

    def __init__(
        self,
        name: str,
        loop: BatchedLoop,
        scaling: Scaling | None = None,
        goal_fraction: float = 1.0,
        seed: int = 0,
    ) -> None:
        """Build the Lyapunov function and the sampled goal set."""
        self.name = name
        self.loop = loop
        self.scaling = scaling or Scaling()
        self.lyapunov: QuadraticLyapunov = quadratic_lyapunov(loop, self.scaling)
        self.goal: TerminalSet = terminal_set(
            loop, self.lyapunov, fraction=goal_fraction, seed=seed
        )
        self.domains: list[DomainEstimate] = []

    def __repr__(self) -> str:
        """Name and estimates."""
        domains = ", ".join(
            f"{d.kind}/{d.directions} r={d.radius:.3g}" for d in self.domains
        )
        return f"LoopAnalysis({self.name!r}, [{domains}])"

    # ------------------------------------------------------------ state map
    @property
    def equilibrium(self) -> Array:
        """The closed-loop equilibrium ``X*`` (the goal set's centre)."""
        return self.loop.equilibrium()

    def state_map(self, x: npt.ArrayLike) -> Array:
        """Theorem 1's ``z`` of closed-loop states ``X`` (``(..., n_states)``)."""
        return self.loop.to_z(x)

    def scaled(self, x: npt.ArrayLike) -> Array:
        """Scaled coordinates ``w = z / scale`` of closed-loop states."""
        return self.state_map(x) / self.scaling.of(self.loop)

    # ------------------------------------------------------------ membership
    def goal_contains(self, x: npt.ArrayLike) -> npt.NDArray[np.bool_] | bool:
        """Whether closed-loop states lie in the goal set (a sampled level set)."""
        w = np.atleast_2d(self.scaled(x))
        inside = self.goal.contains(w)
        return inside if np.ndim(x) > 1 else bool(inside[0])

    def contains(
        self, x: npt.ArrayLike, margin: float = 0.0
    ) -> npt.NDArray[np.bool_] | bool:
        """Whether the ball of scaled radius ``margin`` around ``x`` lies in a domain estimate.

        Any ``"full"`` estimate may vouch: the Monte-Carlo ball ``|w| ≤ r``, or
        the sampled level set ``{V ≤ ρ}`` (a ball of radius ``m`` around
        ``w`` is inside when ``√V(w) + m √λ_max(P) ≤ √ρ``). The goal set always
        counts (a sampled level too). Without estimates only the goal set does.
        """
        if not (margin >= 0 and math.isfinite(margin)):
            raise ValueError(
                f"margin must be non-negative (scaled units), got {margin!r}"
            )
        w = np.atleast_2d(self.scaled(x))
        norm = np.linalg.norm(w, axis=1)
        value = self.lyapunov.value(w)
        stretch = math.sqrt(float(np.linalg.eigvalsh(self.lyapunov.P)[-1]))
        inside = np.sqrt(value) + margin * stretch <= math.sqrt(self.goal.rho)
        for domain in self.domains:
            if domain.directions != "full":
                continue
            if domain.kind == "montecarlo":
                inside |= norm + margin <= domain.radius
            elif domain.level is not None:
                inside |= np.sqrt(value) + margin * stretch <= math.sqrt(domain.level)
        return inside if np.ndim(x) > 1 else bool(inside[0])

    # ------------------------------------------------------------ estimates
    def estimate_lyapunov(self, samples: int = 2000, seed: int = 0) -> DomainEstimate:
        """Sample the largest level of the linearisation's ``V`` and add it as an estimate."""
        level = self.lyapunov.sampled_level(samples, seed)
        radius = math.sqrt(level.rho / float(np.linalg.eigvalsh(self.lyapunov.P)[-1]))
        estimate = DomainEstimate(
            "lyapunov",
            radius,
            level.samples,
            seed,
            level=level.rho,
            evidence={"sampled_level": level.as_dict()},
        )
        self.domains.append(estimate)
        return estimate

    def estimate_montecarlo(
        self, samples: int, seed: int, directions: str = "full", **options: Any
    ) -> DomainEstimate:
        """Bisect on shells (:func:`montecarlo_radius`) and add the estimate."""
        result = montecarlo_radius(
            self.loop, self.goal, samples, seed, directions, **options
        )
        estimate = DomainEstimate(
            "montecarlo",
            result.radius,
            samples,
            seed,
            directions=directions,
            evidence=result.as_dict(),
        )
        self.domains.append(estimate)
        return estimate


def approach_analysis(loop: ClosedLoop | None = None, **kwargs: Any) -> LoopAnalysis:
    """The analysis of Theorem 1's loop: GAC + observer holding a target (Table II gains by default).

    Args:
        loop: The closed loop; ``ClosedLoop(**kwargs)`` if ``None``.
        **kwargs: :class:`ClosedLoop` arguments (``target``, ``K_od``, ...).
    """
    return LoopAnalysis("approach", loop if loop is not None else ClosedLoop(**kwargs))


def stabilization_analysis(
    loop: StabilizationLoop | None = None, **kwargs: Any
) -> LoopAnalysis:
    """The analysis of the stabilization loop: force controller (tendon) + observer pressing on an object.

    Args:
        loop: The closed loop; ``StabilizationLoop(**kwargs)`` if ``None``
            (the middle object of the environment's ranges, ``F_ref`` 0.35 N).
        **kwargs: :class:`StabilizationLoop` arguments (``obj``,
            ``force_reference``, ``K_od``, ...).
    """
    return LoopAnalysis(
        "stabilize", loop if loop is not None else StabilizationLoop(**kwargs)
    )
