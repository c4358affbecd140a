"""The largest RK4 step the finger and its objects allow: their fastest mode.

The plant is integrated with fixed-step classical RK4
(:mod:`funnelgrasp.plant.kernel`). RK4 applied to ``ẋ = λ x`` multiplies ``x``
by ``R(λh) = 1 + z + z²/2 + z³/6 + z⁴/24`` (``z = λh``) each step, so a mode
grows without bound, whatever the physics, once ``|R(λh)| > 1``: on the
imaginary axis (an undamped oscillation) at ``|z| = 2√2 ≈ 2.83``, on the
negative real axis (a pure damping rate) at ``|z| ≈ 2.785``, and in between at
radii of the same size (:func:`rk4_stability_radius`).

The modes are those of the plant linearised about rest at every distal angle
``q_d`` of the joint range (the mass matrix depends on it; ``q_p`` only turns
the whole finger): joint springs and dampers against the links' inertia, and,
with an object, the Hunt–Crossley contact linearised at a force ``F`` the task
can reach (its stiffness ``dF/dδ = n k^{1/n} F^{(n−1)/n}`` grows with the
force, its damping is ``∂F/∂δ̇ = λ F``), acting at the worst point of either
link (the fingertip in any direction of its half-plane, the rest of the links
along their normals), against the object's slide when the object is movable
(the slide taken along the contact normal: the worst case).

The regularised friction is left out on purpose: its slope ``μ F / v_ε`` is a
smoothing of Coulomb's law (about 5000 N·s/m at 5 N and the default 1 mm/s),
which would demand microsecond steps, while its force stays bounded by
``μ F`` and only ever dissipates; what an under-resolved stick does is
bounded chatter, which the env's energy balance would flag if it ever created
energy (:mod:`funnelgrasp.plant.energy`).

:data:`SAFETY_FACTOR` takes half of the linear limit: the linearisation holds
at rest and at the force it is taken at, while a run moves through its
configurations at speed (Coriolis and centrifugal terms), presses harder
within a step than the force limit that ends the episode (a Hertz contact
stiffens as ``F^{1/3}``), and at ``|z|`` near 1 RK4 already loses a large
part of a mode's energy per step (``|R(i y)|² = 1 − y⁶/72 + y⁸/576``), so the
fast mode is not resolved even where it is stable.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from funnelgrasp.plant.model import FingerModel
from funnelgrasp.plant.params import FingerParams

__all__ = [
    "SAFETY_FACTOR",
    "ContactBounds",
    "FastestMode",
    "check_physics_dt",
    "fastest_mode",
    "rk4_stability_radius",
]

#: fraction of RK4's linear stability limit a step may use (see the module's text)
SAFETY_FACTOR = 0.5
#: distal angles [rad] sampled across the joint range (the ends, 0 and π added)
_N_ANGLES = 49
#: contact points along each link, and fingertip normal directions
_N_POINTS = 9
_N_DIRECTIONS = 13

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ContactBounds:
    """The stiffest contact an env's objects can make, as the stability check needs it.

    Attributes:
        stiffness: Largest Hunt–Crossley ``k`` [N/mⁿ].
        damping: Largest Hunt–Crossley ``λ`` [s/m].
        exponent: Hunt–Crossley ``n`` [-].
        force: The largest normal force the task reaches [N] (its force limit).
        mass: The lightest movable object's mass [kg]; ``inf`` if every object
            is fixed.
        slide_stiffness: Largest slide spring [N/m] (movable objects).
        slide_damping: Largest slide damper [N·s/m] (movable objects).
    """

    stiffness: float
    damping: float
    exponent: float
    force: float
    mass: float = math.inf
    slide_stiffness: float = 0.0
    slide_damping: float = 0.0

    @property
    def linear_stiffness(self) -> float:
        """``dF/dδ`` [N/m] of ``F = k δⁿ`` at :attr:`force`."""
        n = self.exponent
        return n * self.stiffness ** (1.0 / n) * self.force ** ((n - 1.0) / n)

    @property
    def linear_damping(self) -> float:
        """``∂F/∂δ̇ = λ k δⁿ`` [N·s/m] at :attr:`force`."""
        return self.damping * self.force


@dataclass(frozen=True)
class FastestMode:
    """The mode that limits the RK4 step, and the limit.

    Attributes:
        rate: Its eigenvalue's magnitude ``|λ|`` [rad/s].
        source: What the mode comes from, in words.
        max_dt: The largest step that resolves it, with :data:`SAFETY_FACTOR` [s].
    """

    rate: float
    source: str
    max_dt: float


def _rk4_gain(z: npt.NDArray[np.complex128]) -> Array:
    return np.abs(1.0 + z * (1.0 + z / 2.0 * (1.0 + z / 3.0 * (1.0 + z / 4.0))))


def rk4_stability_radius(angle: npt.ArrayLike) -> Array:
    """Where the ray ``ρ e^{iθ}`` first leaves RK4's stability region ``|R| ≤ 1``.

    Args:
        angle: ``θ`` [rad] in ``[π/2, π]`` (the left half-plane, where a
            passive plant's eigenvalues lie); ``π/2`` gives ``2√2``, ``π``
            gives about 2.785.

    Returns:
        ``ρ`` [-], the largest ``|λ h|`` that is stable along the ray.
    """
    theta = np.clip(np.asarray(angle, dtype=np.float64), np.pi / 2, np.pi)
    direction = np.exp(1j * theta)
    # a scan finds the first exit (the region is not a disk), bisection refines it
    radii = np.linspace(0.0, 3.2, 321)
    gain = _rk4_gain(radii[:, None] * direction.ravel()[None, :])
    # RK4 damps a pure oscillation (|R(iy)| < 1 below 2√2), so nothing exits early
    first = np.argmax(gain > 1.0 + 1e-12, axis=0)
    low, high = radii[first - 1], radii[first]
    for _ in range(50):
        middle = 0.5 * (low + high)
        unstable = _rk4_gain(middle * direction.ravel()) > 1.0 + 1e-12
        high = np.where(unstable, middle, high)
        low = np.where(unstable, low, middle)
    return low.reshape(theta.shape)


def _angles(q_d_range: tuple[float, float]) -> Array:
    low, high = q_d_range
    grid = np.linspace(low, high, _N_ANGLES)
    # cos q_d = ±1 makes the mass matrix its most nearly singular: always look there
    extra = [a for a in (0.0, np.pi, -np.pi) if low <= a <= high]
    return np.unique(np.concatenate([grid, extra]))


def _contact_directions(params: FingerParams, q_d: Array) -> Array:
    """``g = Jᵀ n`` ``(A, G, 2)`` [m/rad]: joint images of contact normals at every angle.

    With ``q_p = 0``: the proximal link's points along its normal, the distal
    link's along its normal, and the fingertip in its half-plane of directions.
    """
    a_p = np.linspace(0.0, params.l_p, _N_POINTS)
    a_d = np.linspace(0.0, params.l_d, _N_POINTS)
    phi = np.linspace(-np.pi / 2, np.pi / 2, _N_DIRECTIONS)
    cos_d = np.cos(q_d)[:, None]
    proximal = np.stack(np.broadcast_arrays(a_p[None, :], 0.0 * cos_d), axis=-1)
    distal = np.stack(
        np.broadcast_arrays(params.l_p * cos_d + a_d, a_d[None, :] + 0.0 * cos_d), -1
    )
    tip_d = params.l_d * np.cos(phi)[None, :]
    tip_p = params.l_p * np.cos(q_d[:, None] - phi[None, :]) + tip_d
    tip = np.stack(np.broadcast_arrays(tip_p, tip_d), axis=-1)
    return np.concatenate([proximal, distal, tip], axis=1)


def _eigenvalues(mass: Array, damping: Array, stiffness: Array) -> Array:
    """Eigenvalues ``(..., 2m)`` of ``M ẍ + C ẋ + K x = 0`` for stacks of ``(m, m)``."""
    size = mass.shape[-1]
    inverse = np.linalg.inv(mass)
    system = np.zeros((*mass.shape[:-2], 2 * size, 2 * size))
    system[..., :size, size:] = np.eye(size)
    system[..., size:, :size] = -inverse @ stiffness
    system[..., size:, size:] = -inverse @ damping
    return np.linalg.eigvals(system)


def _step_limits(eigenvalues: Array) -> Array:
    """The largest stable step [s] of each eigenvalue (before the safety factor)."""
    rate = np.abs(eigenvalues)
    # a passive linearisation has no growing mode: a positive real part is round-off
    angle = np.angle(np.where(eigenvalues.imag < 0, eigenvalues.conj(), eigenvalues))
    angle = np.where(eigenvalues.real > 0, np.pi / 2, angle)
    with np.errstate(divide="ignore"):
        return np.where(rate > 0, rk4_stability_radius(angle) / rate, np.inf)


#: the stability radius lies in [2.61, 2.83] along every ray of the left
#: half-plane, so no eigenvalue below this fraction of the largest can limit
_CANDIDATE_FRACTION = 0.9


def _limiting(eigenvalues: Array) -> tuple[float, float]:
    """``(rate, max_dt)`` of the eigenvalue that limits the step most."""
    values = eigenvalues.ravel()
    rates = np.abs(values)
    candidates = values[rates >= _CANDIDATE_FRACTION * rates.max()]
    limits = _step_limits(candidates)
    k = int(np.argmin(limits))
    return float(np.abs(candidates[k])), SAFETY_FACTOR * float(limits[k])


@functools.lru_cache(maxsize=256)
def fastest_mode(
    params: FingerParams,
    contact: ContactBounds | None = None,
    q_d_range: tuple[float, float] = (-np.pi, np.pi),
) -> FastestMode:
    """The plant's mode that limits the RK4 step, and the largest step it allows.

    Args:
        params: The finger.
        contact: The stiffest contact of the objects, or ``None`` (no object).
        q_d_range: Distal angles the finger may take [rad] (its joint limits).

    Returns:
        The limiting mode: its rate, where it comes from, and ``max_dt``.
    """
    model = FingerModel(params)
    q_d = _angles(q_d_range)
    q = np.stack([np.zeros_like(q_d), q_d], axis=-1)
    mass = model.mass_matrix(q)
    damping = np.broadcast_to(np.diag(params.damping), mass.shape)
    stiffness = np.broadcast_to(np.diag(params.stiffness), mass.shape)
    rate, max_dt = _limiting(_eigenvalues(mass, damping, stiffness))
    best = FastestMode(rate, "the joint springs and dampers against the links", max_dt)
    if contact is None:
        return best
    g = _contact_directions(params, q_d)  # (A, G, 2)
    movable = math.isfinite(contact.mass)
    size = 3 if movable else 2
    # the object's slide along the contact normal: its coordinate enters g as -1
    g_full = np.concatenate([g, -np.ones((*g.shape[:2], 1))], -1) if movable else g
    outer = g_full[..., :, None] * g_full[..., None, :]
    mass_full = np.zeros((*g.shape[:2], size, size))
    mass_full[..., :2, :2] = mass[:, None]
    base_k = np.zeros((size, size))
    base_c = np.zeros((size, size))
    base_k[:2, :2] = np.diag(params.stiffness)
    base_c[:2, :2] = np.diag(params.damping)
    if movable:
        mass_full[..., 2, 2] = contact.mass
        base_k[2, 2] = contact.slide_stiffness
        base_c[2, 2] = contact.slide_damping
    eigenvalues = _eigenvalues(
        mass_full,
        base_c + contact.linear_damping * outer,
        base_k + contact.linear_stiffness * outer,
    )
    contact_rate, contact_dt = _limiting(eigenvalues)
    if contact_dt < best.max_dt:
        obj = f", a {contact.mass:.3g} kg object on its slide" if movable else ""
        source = (
            f"the contact of the stiffest object (k = {contact.stiffness:.3g} N/m^"
            f"{contact.exponent:g}, λ = {contact.damping:.3g} s/m, linearised at "
            f"{contact.force:.3g} N: {contact.linear_stiffness:.3g} N/m, "
            f"{contact.linear_damping:.3g} N·s/m) against the links{obj}"
        )
        best = FastestMode(contact_rate, source, contact_dt)
    return best


def check_physics_dt(
    physics_dt: float,
    params: FingerParams,
    contact: ContactBounds | None = None,
    q_d_range: tuple[float, float] = (-np.pi, np.pi),
) -> FastestMode:
    """Refuse a ``physics_dt`` whose RK4 steps cannot resolve the plant's fastest mode.

    Args:
        physics_dt: The largest RK4 step [s].
        params: The finger.
        contact: The stiffest contact of the objects, or ``None`` (no object).
        q_d_range: Distal angles the finger may take [rad].

    Returns:
        The limiting mode (see :func:`fastest_mode`).

    Raises:
        ValueError: If ``physics_dt`` exceeds the mode's ``max_dt``; the message
            names the mode, its rate and the largest step that would do.
    """
    mode = fastest_mode(params, contact, tuple(float(a) for a in q_d_range))
    if physics_dt > mode.max_dt:
        # rounded down, so that the step the message names is accepted
        unit = 10.0 ** (math.floor(math.log10(mode.max_dt)) - 2)
        named = math.floor(mode.max_dt / unit) * unit
        raise ValueError(
            f"physics_dt = {physics_dt:.3g} s is too long for this finger and objects: "
            f"its fastest mode ({mode.rate:.4g} rad/s, from {mode.source}) needs "
            f"physics_dt <= {named:.3g} s (RK4's stability limit times "
            f"{SAFETY_FACTOR})"
        )
    return mode
