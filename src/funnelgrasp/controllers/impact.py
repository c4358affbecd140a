"""How fast the fingertip may close on an unknown object: the impact of the contact law.

At the first touch the fingertip meets the object with the normal speed ``v``;
over the few milliseconds of the impact the finger's springs and the tendon
barely act, so the impact is that of the finger's *effective mass* at the
fingertip along the contact normal, ``m = 1 / (nᵀ J M⁻¹ Jᵀ n)``, on the
Hunt–Crossley contact ``F = k δⁿ (1 + λ δ̇)``:

``m δ̈ = −k δⁿ (1 + λ δ̇)``, ``δ(0) = 0``, ``δ̇(0) = v``.

The peak of ``F`` grows like ``v^{2n/(n+1)} k^{1/(n+1)}`` (``v^1.2 k^0.4`` for
Hertz), so the stiffest, most damped object sets the closing speed:
:func:`closing_speed_limit` is the largest ``v`` whose impact stays under a
force budget. The budget is a share of the task's impact bound; the rest is
for what follows the impact before the force controller takes over (the
sensor's filter and the handover's dwell, during which the close still
pushes) and for that controller's overshoot, and is measured, not designed
(docs/supervisor.md).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import numpy.typing as npt
from scipy.integrate import solve_ivp

from funnelgrasp.checks import check_positive
from funnelgrasp.plant import FingerModel
from funnelgrasp.tasks import ObjectRanges, closing_direction

__all__ = [
    "close_speed",
    "closing_speed_limit",
    "effective_mass",
    "impact_peak_force",
]


def impact_peak_force(
    speed: float,
    stiffness: float,
    damping: float,
    effective_mass: float,
    exponent: float = 1.5,
) -> float:
    """The largest Hunt–Crossley force of a mass meeting a fixed surface at ``speed``.

    Args:
        speed: Normal closing speed at the touch [m/s].
        stiffness: ``k`` [N/mⁿ].
        damping: ``λ`` [s/m].
        effective_mass: The mass that meets the surface [kg].
        exponent: ``n`` [-].

    Returns:
        The peak normal force [N] (0 for a zero speed).
    """
    if speed == 0.0:
        return 0.0
    speed = check_positive("speed", speed, "m/s")
    stiffness = check_positive("stiffness", stiffness, "N/m^n")
    mass = check_positive("effective_mass", effective_mass, "kg")
    if not (damping >= 0 and math.isfinite(damping)):
        raise ValueError(f"damping must be non-negative [s/m], got {damping!r}")

    def force(depth: float, rate: float) -> float:
        return max(
            0.0, stiffness * max(depth, 0.0) ** exponent * (1.0 + damping * rate)
        )

    def rhs(_: float, y: npt.NDArray[np.float64]) -> list[float]:
        return [y[1], -force(y[0], y[1]) / mass]

    def rebound(_: float, y: npt.NDArray[np.float64]) -> float:
        return y[1]  # the deepest point: the force peaks near it

    rebound.terminal = True  # type: ignore[attr-defined]
    # the undamped impact lasts about 3 δ_max / v; integrate well past it
    depth = ((exponent + 1) * mass * speed**2 / (2 * stiffness)) ** (1 / (exponent + 1))
    span = 20.0 * depth / speed
    solution = solve_ivp(
        rhs,
        (0.0, span),
        [0.0, speed],
        events=rebound,
        max_step=span / 2000,
        rtol=1e-9,
        atol=1e-12,
    )
    return float(max(force(d, r) for d, r in solution.y.T))


def effective_mass(
    model: FingerModel, q: npt.ArrayLike, normal: npt.ArrayLike
) -> float:
    """The finger's mass at the fingertip along ``normal`` at pose ``q``: ``1 / (nᵀ J M⁻¹ Jᵀ n)`` [kg]."""
    q = np.asarray(q, dtype=np.float64)
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    jacobian = model.fingertip_jacobian(q)
    mobility = jacobian @ np.linalg.solve(model.mass_matrix(q[None])[0], jacobian.T)
    return float(1.0 / (n @ mobility @ n))


def closing_speed_limit(
    budget: float,
    stiffness: float,
    damping: float,
    effective_mass: float,
    exponent: float = 1.5,
) -> float:
    """The largest normal closing speed whose impact peak stays under ``budget`` [m/s].

    The peak grows with the speed (:func:`impact_peak_force`); bisection to
    0.1 % of the speed. A pure function of its numbers, each limit is
    computed once per process (every grasp controller asks for the same ones).
    """
    arguments = (budget, stiffness, damping, effective_mass, exponent)
    if all(isinstance(value, (int, float)) for value in arguments):
        return _cached_speed_limit(*arguments)
    return _speed_limit(*arguments)


def _speed_limit(
    budget: float,
    stiffness: float,
    damping: float,
    effective_mass: float,
    exponent: float,
) -> float:
    """:func:`closing_speed_limit`, computed."""
    budget = check_positive("budget", budget, "N")
    low, high = 0.0, 1.0
    while (
        impact_peak_force(high, stiffness, damping, effective_mass, exponent) < budget
    ):
        high *= 2.0
    while high - low > 1e-3 * high:
        middle = 0.5 * (low + high)
        peak = impact_peak_force(middle, stiffness, damping, effective_mass, exponent)
        low, high = (middle, high) if peak < budget else (low, middle)
    return low


_cached_speed_limit = functools.lru_cache(maxsize=4096)(_speed_limit)


def close_speed(
    model: FingerModel,
    budget: float,
    ranges: ObjectRanges,
    points: int = 11,
) -> float:
    """The joint speed along the tendon's rest path that keeps every impact under ``budget`` [rad/s].

    The objects of ``ranges`` are touched at rest poses of tension in
    ``ranges.touch_tension``; at each, the fingertip moves at
    ``|J dq*/dF| / |dq*/dF|`` metres per radian of the path, along the closing
    direction, with the effective mass there. The worst corner of the
    stiffness and damping ranges is taken (the peak grows with the stiffness;
    the damping both raises the force at a depth and stops the mass sooner,
    so both of its ends are checked), and the worst touch pose.

    Args:
        model: The finger.
        budget: The largest impact force the close may cause [N].
        ranges: The objects (their touch tensions, stiffness, damping).
        points: Touch poses checked across the touch tensions.
    """
    path = model.tendon_jacobian() / model.params.stiffness  # dq*/dF_a
    slowest = math.inf
    for tension in np.linspace(*ranges.touch_tension, points):
        q = model.static_equilibrium(tension)
        normal = closing_direction(model, tension)
        tip_per_radian = float(
            np.linalg.norm(model.fingertip_jacobian(q) @ path) / np.linalg.norm(path)
        )
        mass = effective_mass(model, q, normal)
        for damping in ranges.contact_damping:
            limit = closing_speed_limit(
                budget, ranges.contact_stiffness[1], damping, mass
            )
            slowest = min(slowest, limit / tip_per_radian)
    return slowest
