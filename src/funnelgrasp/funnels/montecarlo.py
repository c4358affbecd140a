"""Monte-Carlo estimates of a domain of attraction: shells, bisection, confidence.

Initial states lie on shells ``|w| = r`` of the scaled coordinates
``w = z / scale`` (:class:`~funnelgrasp.funnels.lyapunov.Scaling`): in all
directions of the loop's state (``"full"``) or in the observer-error directions ``z₁, z₂`` alone
(``"observer"``: the true state at rest on the target, the estimate wrong).
A sample *converges* when it enters a sampled terminal set, a small level
set of the linearisation's Lyapunov function on which ``V̇ < 0`` held at every
sampled point (:func:`~funnelgrasp.funnels.lyapunov.sampled_level`); inside
it, by that evidence, the trajectory does not leave, so no fixed horizon
decides. A sample that leaves the
divergence bounds stops at once (*diverged*); one that does neither within the
horizon is *undecided* and counts as not converged.

The radius is found by doubling from ``r_start`` until a shell fails, then
bisecting. It assumes the domain is star-shaped along the sampled shells, as
every shell method does. When all ``N`` samples of a shell converge, the
fraction of that shell which fails is below ``1 − 0.05^{1/N}`` with 95 %
confidence (about ``3/N``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.funnels.closed_loop import (
    N_CLOSED_LOOP,
    BatchedLoop,
)
from funnelgrasp.funnels.lyapunov import (
    LevelEstimate,
    QuadraticLyapunov,
    quadratic_lyapunov,
)

__all__ = [
    "DIRECTIONS",
    "MonteCarloEstimate",
    "TerminalSet",
    "confidence_bound",
    "failing_points",
    "montecarlo_radius",
    "shell_points",
    "terminal_set",
]

Array = npt.NDArray[np.float64]

#: which components of ``w`` a shell spans (``None``: all of them); the observer
#: errors are columns 4-7 in every loop
DIRECTIONS = {"full": slice(0, None), "observer": slice(4, 8)}


def confidence_bound(samples: int, confidence: float = 0.95) -> float:
    """Largest failing fraction of a shell consistent (at ``confidence``) with 0 failures in ``samples``."""
    return 1.0 - (1.0 - confidence) ** (1.0 / samples)


def shell_points(
    rng: np.random.Generator,
    n: int,
    radius: float,
    directions: str = "full",
    n_states: int = N_CLOSED_LOOP,
) -> Array:
    """``n`` points ``(n, n_states)`` uniform on the shell ``|w| = radius`` spanned by ``directions``."""
    if directions not in DIRECTIONS:
        raise ValueError(
            f"directions must be one of {tuple(DIRECTIONS)}, got {directions!r}"
        )
    w = np.zeros((n, n_states))
    span = DIRECTIONS[directions]
    unit = rng.normal(size=w[:, span].shape)
    unit /= np.linalg.norm(unit, axis=1, keepdims=True)
    w[:, span] = radius * unit
    return w


@dataclass
class TerminalSet:
    """``{w : wᵀ P w ≤ rho}``, a fraction of a sampled level of the linearisation's ``V``."""

    lyapunov: QuadraticLyapunov
    rho: float
    sampled: LevelEstimate

    def contains(self, w: Array) -> npt.NDArray[np.bool_]:
        """Whether scaled points ``(N, n_states)`` lie inside."""
        return self.lyapunov.value(np.atleast_2d(w)) <= self.rho

    def as_dict(self) -> dict[str, object]:
        """For the JSON records."""
        return {"rho": self.rho, "sampled_level": self.sampled.as_dict()}


def terminal_set(
    loop: BatchedLoop,
    lyapunov: QuadraticLyapunov | None = None,
    fraction: float = 0.1,
    samples: int = 2000,
    seed: int = 0,
) -> TerminalSet:
    """A terminal set: ``fraction`` of the largest sampled level of the linearisation's ``V``.

    Raises:
        ValueError: If sampling finds no level (``V̇ ≥ 0`` near the equilibrium).
    """
    lyapunov = lyapunov or quadratic_lyapunov(loop)
    level = lyapunov.sampled_level(samples, seed)
    if level.rho <= 0.0:
        raise ValueError(
            "no sampled level of the linearisation's Lyapunov function: "
            "V̇ ≥ 0 at sampled points of every level tried"
        )
    return TerminalSet(lyapunov, fraction * level.rho, level)


@dataclass
class MonteCarloEstimate:
    """The largest shell radius on which all samples converged, with its evidence."""

    radius: float
    directions: str
    samples: int
    seed: int
    capped: bool
    confidence_95: float
    horizon: float
    dt: float
    check_every: int
    shells: list[dict[str, float | int]] = field(default_factory=list)

    def as_dict(self) -> dict[str, object]:
        """For the JSON records."""
        return {
            "radius": self.radius,
            "directions": self.directions,
            "samples": self.samples,
            "seed": self.seed,
            "capped": self.capped,
            "failing_fraction_below_95": self.confidence_95,
            "horizon_s": self.horizon,
            "dt_s": self.dt,
            "check_every": self.check_every,
            "shells": self.shells,
        }


def _shell(
    loop: BatchedLoop,
    seed: int,
    index: int,
    samples: int,
    radius: float,
    directions: str,
) -> Array:
    """The points of shell number ``index`` of a bisection (seeded by ``[seed, index]``)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, index]))
    return shell_points(rng, samples, radius, directions, loop.n_states)


def _largest_converging_radius(
    converges: Callable[[float], bool], r_start: float, r_max: float, bisections: int
) -> tuple[float, bool]:
    """Double from ``r_start`` until a shell fails (or ``r_max``), then bisect.

    Args:
        converges: Whether every sample of the shell of a radius converges
            (called once per shell, in the order of the search).
        r_start: First radius tried.
        r_max: Largest radius tried.
        bisections: Geometric bisection steps after the first failing shell.

    Returns:
        ``(radius, capped)``: the largest radius whose shell converged (0 if
        none), and whether even ``r_max`` converged.
    """
    lo, hi = 0.0, math.inf
    radius = r_start
    while radius <= r_max:
        if converges(radius):
            lo = radius
            radius *= 2.0
        else:
            hi = radius
            break
    if math.isinf(hi) and lo < r_max:
        if converges(r_max):
            lo = r_max
        else:
            hi = r_max
    capped = math.isinf(hi)
    if not capped:
        for _ in range(bisections):
            middle = math.sqrt(lo * hi) if lo > 0 else hi / 2.0
            if converges(middle):
                lo = middle
            else:
                hi = middle
    return lo, capped


def montecarlo_radius(
    loop: BatchedLoop,
    terminal: TerminalSet,
    samples: int,
    seed: int,
    directions: str = "full",
    r_start: float = 1.0,
    r_max: float = 1e3,
    bisections: int = 6,
    horizon: float = 10.0,
    dt: float = 1e-5,
    check_every: int = 100,
    progress: Callable[[str], None] | None = None,
) -> MonteCarloEstimate:
    """Bisect on the shell radius for the largest one on which all ``samples`` converge.

    Args:
        loop: The closed loop.
        terminal: The terminal set deciding convergence.
        samples: Samples per shell (``N``).
        seed: Seed; shell ``k`` uses ``SeedSequence([seed, k])``.
        directions: ``"full"`` or ``"observer"``.
        r_start: First radius tried; doubled while shells converge.
        r_max: Largest radius tried (a domain larger than it is reported as
            ``r_max`` with ``capped``).
        bisections: Bisection steps after the first failing shell.
        horizon: Longest simulated time per sample [s].
        dt: RK4 step [s].
        check_every: Steps between terminal-set checks.
        progress: Called with a line after each shell.
    """
    transform = terminal.lyapunov
    terminal_matrix = transform.terminal_matrix()
    shells: list[dict[str, float | int]] = []

    def shell_converges(radius: float) -> bool:
        w = _shell(loop, seed, len(shells), samples, radius, directions)
        x0 = transform.x_of_w(w)
        runs = loop.simulate(
            x0, horizon, dt, terminal_matrix, terminal.rho, check_every
        )
        converged = int(np.sum(runs.converged))
        diverged = int(np.sum(runs.diverged))
        shells.append(
            {
                "radius": radius,
                "converged": converged,
                "diverged": diverged,
                "undecided": samples - converged - diverged,
                "longest_time_s": float(runs.steps.max() * dt),
            }
        )
        if progress is not None:
            progress(
                f"r={radius:.4g}: {converged}/{samples} converged, {diverged} diverged"
            )
        return converged == samples

    lo, capped = _largest_converging_radius(shell_converges, r_start, r_max, bisections)
    return MonteCarloEstimate(
        radius=lo,
        directions=directions,
        samples=samples,
        seed=seed,
        capped=capped,
        confidence_95=confidence_bound(samples),
        horizon=horizon,
        dt=dt,
        check_every=check_every,
        shells=shells,
    )


def failing_points(
    loop: BatchedLoop,
    terminal: TerminalSet,
    evidence: Mapping[str, Any],
    max_points: int | None = None,
) -> Array:
    """The scaled points ``w`` that did not converge on the failing shells of an estimate.

    ``evidence`` is a :meth:`MonteCarloEstimate.as_dict` (a Monte-Carlo
    :class:`~funnelgrasp.funnels.analysis.DomainEstimate`'s ``evidence``): each
    failing shell is drawn again from its seed and simulated again with the
    estimate's horizon and step. Smallest shell first; empty when none failed.
    With ``max_points``, no further shell is simulated once that many are found.
    """
    samples = int(evidence["samples"])
    failed = sorted(
        (shell["radius"], index)
        for index, shell in enumerate(evidence["shells"])
        if shell["converged"] < samples
    )
    points = [np.zeros((0, loop.n_states))]
    for radius, index in failed:
        w = _shell(
            loop, int(evidence["seed"]), index, samples, radius, evidence["directions"]
        )
        runs = loop.simulate(
            terminal.lyapunov.x_of_w(w),
            evidence["horizon_s"],
            evidence["dt_s"],
            terminal.lyapunov.terminal_matrix(),
            terminal.rho,
            evidence["check_every"],
        )
        points.append(w[~runs.converged])
        if max_points is not None and sum(len(p) for p in points) >= max_points:
            break
    return np.concatenate(points)
