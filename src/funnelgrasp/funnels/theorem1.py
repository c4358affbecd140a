"""Theorem 1 in code: the bounds it needs, its gain conditions (21)–(23), and tuning.

Units. The conditions compare quantities of different units as printed:
(21) sets a damping gain [N·m·s/rad] against an inertia [kg·m²] and
``α_c Δ_{x1}`` [kg·m²]; (22)–(23) set ``K_cp`` [N·m/rad] against ``K_ci``
[N·m/(rad·s)]. They hold in one system of units only, with the time unit
fixed; we evaluate them in SI (seconds), as the paper's Table II is given.
Whether they hold says nothing about the domain's size: that is what
:func:`tune_for_domain` measures, by Monte Carlo, while raising ``K_od``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from funnelgrasp.funnels.closed_loop import ClosedLoop
from funnelgrasp.funnels.montecarlo import montecarlo_radius, terminal_set
from funnelgrasp.plant import FingerModel, FingerParams

__all__ = [
    "KOD_LADDER",
    "GainCondition",
    "GainConditions",
    "RegionBounds",
    "TuningResult",
    "gain_conditions",
    "region_bounds",
    "tune_for_domain",
]

Array = npt.NDArray[np.float64]

#: the K_od ladder [1/s] the domain sweep measures and tune_for_domain climbs
KOD_LADDER = (20.0, 50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0)


@dataclass(frozen=True)
class RegionBounds:
    """``M_max``, ``M_min`` and ``α_c`` over the region ``{q : |q| ≤ Δ_{x1}}``.

    Attributes:
        delta_x1: ``Δ_{x1}`` [rad].
        mass_max: Largest eigenvalue of ``M`` over the region [kg·m²].
        mass_min: Smallest eigenvalue of ``M`` over the region [kg·m²].
        alpha_c: ``max ‖C(q, q̇)‖₂ / ‖q̇‖`` over the region [kg·m²].
    """

    delta_x1: float
    mass_max: float
    mass_min: float
    alpha_c: float

    def as_dict(self) -> dict[str, float]:
        """For the JSON records (units in the keys)."""
        return {
            "delta_x1_rad": self.delta_x1,
            "M_max_kg_m2": self.mass_max,
            "M_min_kg_m2": self.mass_min,
            "alpha_c_kg_m2": self.alpha_c,
        }


def region_bounds(
    params: FingerParams | None, delta_x1: float, points: int = 721
) -> RegionBounds:
    """``M_max``, ``M_min`` and ``α_c`` over ``{q : |q| ≤ Δ_{x1}}``.

    ``M`` depends on ``q_d`` only, so the region is swept along ``|q_d| ≤ Δ``.
    ``M_min`` is the *smallest* eigenvalue over the region (the paper prints
    "max", docs/paper-deviations.md). ``α_c`` is ``max ‖C(q, q̇)‖₂ / ‖q̇‖``
    over the region and all directions of ``q̇`` (``C`` is linear in ``q̇``).

    Args:
        params: The finger.
        delta_x1: ``Δ_{x1}`` [rad].
        points: Grid points along ``q_d`` (and along the direction of ``q̇``).
    """
    if not (delta_x1 > 0 and math.isfinite(delta_x1)):
        raise ValueError(
            f"delta_x1 must be positive and finite [rad], got {delta_x1!r}"
        )
    model = FingerModel(params)
    q_d = np.linspace(-delta_x1, delta_x1, points)
    q = np.stack([np.zeros_like(q_d), q_d], axis=-1)
    eigenvalues = np.linalg.eigvalsh(model.mass_matrix(q))
    angles = np.linspace(0.0, math.pi, points)
    directions = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    grid_q = np.broadcast_to(q[:, None, :], (points, points, 2))
    grid_qdot = np.broadcast_to(directions[None, :, :], (points, points, 2))
    coriolis = model.coriolis_matrix(grid_q, grid_qdot)
    return RegionBounds(
        delta_x1=float(delta_x1),
        mass_max=float(eigenvalues[:, 1].max()),
        mass_min=float(eigenvalues[:, 0].min()),
        alpha_c=float(np.linalg.norm(coriolis, ord=2, axis=(-2, -1)).max()),
    )


@dataclass(frozen=True)
class GainCondition:
    """One of Theorem 1's gain conditions: a gain's smallest eigenvalue above a bound.

    Attributes:
        gain: The gain's smallest eigenvalue (``λ_min(K_cd)`` or ``λ_min(K_cp)``).
        bound: The right-hand side it must exceed.
    """

    gain: float
    bound: float

    @property
    def holds(self) -> bool:
        """``gain > bound``."""
        return self.gain > self.bound


@dataclass(frozen=True)
class GainConditions:
    """Conditions (21)–(23) of Theorem 1 for one loop's gains.

    Attributes:
        region: The bounds of ``M`` and ``C`` over the region.
        eq21: ``λ_min(K_cd) > M_max − d_min + α_c Δ_{x1}``.
        eq22: ``λ_min(K_cp) > max(λ_max(K_ci), δ₁)``.
        delta_1: ``δ₁`` of (23).
    """

    region: RegionBounds
    eq21: GainCondition
    eq22: GainCondition
    delta_1: float

    #: the conditions compare quantities of different units, as printed
    units = (
        "SI, as printed: (21) sets N·m·s/rad against kg·m², (22) N·m/rad "
        "against N·m/(rad·s)"
    )

    @property
    def holds(self) -> bool:
        """Both conditions hold."""
        return self.eq21.holds and self.eq22.holds

    def as_dict(self) -> dict[str, object]:
        """For the JSON records."""
        return {
            **self.region.as_dict(),
            "eq21": {
                "lambda_min_K_cd": self.eq21.gain,
                "bound": self.eq21.bound,
                "holds": self.eq21.holds,
            },
            "eq23_delta_1": self.delta_1,
            "eq22": {
                "lambda_min_K_cp": self.eq22.gain,
                "bound": self.eq22.bound,
                "holds": self.eq22.holds,
            },
            "holds": self.holds,
            "units": self.units,
        }


def gain_conditions(loop: ClosedLoop, delta_x1: float) -> GainConditions:
    """Conditions (21)–(23) of Theorem 1 for the loop's gains, each side and the verdict."""
    region = region_bounds(loop.params, delta_x1)
    d_min = float(np.min(loop.params.damping))
    kcd_min, kcp_min = float(np.min(loop.K_cd)), float(np.min(loop.K_cp))
    kci_max = float(np.max(loop.K_ci))
    delta_1 = region.mass_max - d_min + kci_max - kcd_min
    return GainConditions(
        region=region,
        eq21=GainCondition(
            kcd_min, region.mass_max - d_min + region.alpha_c * delta_x1
        ),
        eq22=GainCondition(kcp_min, max(kci_max, delta_1)),
        delta_1=delta_1,
    )


@dataclass
class TuningResult:
    """What :func:`tune_for_domain` found."""

    achieved: bool
    radius: float
    loop: ClosedLoop
    conditions: GainConditions
    history: list[dict[str, float]] = field(default_factory=list)
    message: str = ""


def tune_for_domain(
    radius: float,
    loop: ClosedLoop | None = None,
    delta_x1: float | None = None,
    directions: str = "full",
    samples: int = 100,
    seed: int = 0,
    kod_ladder: Sequence[float] = KOD_LADDER,
    margin: float = 1.1,
    progress: Callable[[str], None] | None = None,
    **montecarlo: float,
) -> TuningResult:
    """Gains meeting (21)–(23), then ``K_od`` raised until the measured domain reaches ``radius``.

    Theorem 1's tuning sequence: ``K_cd`` first (21), then ``K_cp`` (22), each
    raised to ``margin`` times its bound where it falls short; then ``K_od``
    climbs ``kod_ladder`` and each loop's Monte-Carlo radius
    (:func:`~funnelgrasp.funnels.montecarlo.montecarlo_radius`, ``samples``
    per shell, ``seed``) is compared with ``radius``.

    Args:
        radius: The wanted radius in the scaled coordinates.
        loop: The starting loop (Table II gains by default).
        delta_x1: ``Δ_{x1}`` [rad] for the conditions; the target's largest
            angle plus one scaled radius of angle by default.
        directions: ``"full"`` or ``"observer"``.
        samples: Samples per shell.
        seed: Seed of every estimate.
        kod_ladder: ``K_od`` values tried, in order [1/s].
        margin: Factor above a condition's bound when a gain is raised.
        progress: Called with a line per ``K_od``.
        **montecarlo: Passed to :func:`montecarlo_radius` (``horizon``, ``dt``, ...).

    Returns:
        A :class:`TuningResult`; ``achieved`` False (with the message) when no
        ``K_od`` on the ladder reaches ``radius``.
    """
    if not (radius > 0 and math.isfinite(radius)):
        raise ValueError(
            f"radius must be positive and finite (scaled units), got {radius!r}"
        )
    loop = loop or ClosedLoop()
    if delta_x1 is None:
        delta_x1 = float(np.max(np.abs(loop.target))) + 0.1 * radius
    conditions = gain_conditions(loop, delta_x1)
    if not conditions.eq21.holds:
        loop = replace(loop, K_cd=margin * conditions.eq21.bound)
    conditions = gain_conditions(loop, delta_x1)
    if not conditions.eq22.holds:
        loop = replace(loop, K_cp=margin * conditions.eq22.bound)
    conditions = gain_conditions(loop, delta_x1)
    history: list[dict[str, float]] = []
    for kod in kod_ladder:
        candidate = replace(loop, K_od=kod)
        estimate = montecarlo_radius(
            candidate,
            terminal_set(candidate, seed=seed),
            samples,
            seed,
            directions,
            r_max=2.0 * radius,
            **montecarlo,
        )
        history.append({"kod": kod, "radius": estimate.radius})
        if progress is not None:
            progress(f"K_od={kod:g}: radius {estimate.radius:.4g} (want {radius:g})")
        if estimate.radius >= radius:
            return TuningResult(True, estimate.radius, candidate, conditions, history)
    return TuningResult(
        False,
        max(h["radius"] for h in history),
        candidate,
        conditions,
        history,
        f"no K_od up to {kod_ladder[-1]:g} 1/s gives a {directions} radius of {radius:g}",
    )
