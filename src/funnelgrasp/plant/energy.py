"""The plant's energy balance, compiled: what catches a diverging integration early.

The plant is passive. Its stored energy ``E`` (finger kinetic and spring
energy, the contact's elastic energy ``k δⁿ⁺¹ / (n + 1)`` per link, the
object's kinetic and slide-spring energy; :meth:`FingerPlant.energy
<funnelgrasp.plant.system.FingerPlant.energy>`) obeys

    dE/dt = q̇ᵀ (J_aᵀ F_a + τ + J_eᵀ F_e) − q̇ᵀ D q̇ − P_contact − c_s ṡ²,

the tendon's, motors' and disturbance's power less the joint dampers', the
contact's (Hunt–Crossley damping and friction) and the slide damper's
dissipation, each of which is never negative. So over any interval the
energy gained cannot exceed the inputs' work, and an integration that gains
more is creating energy: an RK4 step past its stability limit does exactly
that (a mode's amplitude grows by ``|R(λh)| > 1`` each step), long before the
state leaves the kernel's coarse bounds (:data:`~funnelgrasp.plant.kernel.MAX_RATE`).

The inputs' work needs no quadrature where they are held over a step: a
constant tension does ``F_a r·Δq`` (``q_a = r·q``), constant torques ``τ·Δq``;
of a constant disturbance (the env's pushes) only the term in ``cos q_d``
depends on the path, taken by the trapezoid rule. The check is one-sided on
purpose: the dissipation is not integrated (that would cost a term in each
of RK4's stages), so an integration that loses energy it should keep is
not caught, but divergence gains energy, and that is caught. Where there is
nothing to dissipate (no joint damping and no object) the balance is an
equality, and a loss is caught too.
"""

from __future__ import annotations

import math

import numba

from funnelgrasp.plant import kernel
from funnelgrasp.plant.params import FingerParams

__all__ = [
    "ENERGY_TOLERANCE",
    "action_energy",
    "input_work",
    "stored_energy",
]

#: Energy an episode may gain beyond its inputs' work over any stretch of it,
#: as a fraction of its energy scale (the larger of the energy its largest
#: action stores in the springs and the most it has held). At the default step
#: an undamped finger keeps its balance to about 1e-8 of that per second
#: (tests/sim/test_accuracy.py), and with the default damping no normal episode
#: gains anything at all (tests/envs/test_divergence.py); a mode past RK4's
#: stability limit gains this within a few of its e-folding times, before the
#: state is far from the truth.
ENERGY_TOLERANCE = 1e-3

_inline = numba.njit(cache=True, fastmath=False, nogil=True, inline="always")


@_inline
def _elastic(penetration, p, row):
    """Hunt–Crossley elastic energy ``k δⁿ⁺¹ / (n + 1)`` [J] at a penetration [m]."""
    if penetration <= 0.0:
        return 0.0
    exponent = p[row, kernel.P_CONTACT_EXPONENT]
    if exponent == 1.5:  # Hertz: avoid pow, as the force law does
        power = penetration * penetration * math.sqrt(penetration)
    else:
        power = penetration ** (exponent + 1.0)
    return p[row, kernel.P_CONTACT_STIFFNESS] * power / (exponent + 1.0)


@_inline
def stored_energy(x, p, contact, i):
    """Stored energy [J] of sample ``i``: finger, contact and object.

    Args:
        x: States ``(N, 6)``.
        p: Parameter rows ``(N, P)`` or ``(1, P)``.
        contact: Rows whose first :data:`~funnelgrasp.plant.kernel.N_CONTACT_OUTPUTS`
            columns are :func:`~funnelgrasp.plant.kernel.contact_one`'s outputs at
            ``x[i]`` (with the exact gaps).
        i: The sample.
    """
    row = i if p.shape[0] > 1 else 0
    m11, m12, m22, _ = kernel.mass_terms(p, row, math.cos(x[i, 1]), 0.0)
    v_p, v_d = x[i, 2], x[i, 3]
    deflect_p = x[i, 0] - p[row, kernel.P_Q_P0]
    deflect_d = x[i, 1] - p[row, kernel.P_Q_D0]
    energy = 0.5 * (
        m11 * v_p * v_p
        + 2.0 * m12 * v_p * v_d
        + m22 * v_d * v_d
        + p[row, kernel.P_K_P] * deflect_p * deflect_p
        + p[row, kernel.P_K_D] * deflect_d * deflect_d
    )
    if p[row, kernel.P_HAS_OBJECT] == 0.0:
        return energy
    distal = kernel.CONTACT_PER_LINK
    energy += _elastic(contact[i, kernel.C_PENETRATION], p, row)
    # both links at the knuckle make one contact, counted on the proximal link
    # (as the force law does): its energy is counted once too
    knuckle = (
        contact[i, distal + kernel.C_DISTANCE] == 0.0
        and contact[i, kernel.C_DISTANCE] == p[row, kernel.P_L_P]
        and contact[i, kernel.C_NORMAL] > 0.0
    )
    if not knuckle:
        energy += _elastic(contact[i, distal + kernel.C_PENETRATION], p, row)
    inverse_mass = p[row, kernel.P_INVERSE_MASS]
    if inverse_mass != 0.0:
        energy += 0.5 * (
            x[i, 5] * x[i, 5] / inverse_mass
            + p[row, kernel.P_SLIDE_STIFFNESS] * x[i, 4] * x[i, 4]
        )
    return energy


@_inline
def input_work(q_p0, q_d0, x, tension, torque_p, torque_d, p, i):
    """Work [J] of held inputs on sample ``i`` from joint angles ``(q_p0, q_d0)`` to ``x[i]``.

    The inputs are a tendon ``tension`` [N] and joint torques ``torque_p``,
    ``torque_d`` [N·m] (``u[:, 0:3]``), and the constant part of the
    disturbance in ``p`` if it starts at or before 0. The tendon's and the
    torques' work is exact; the disturbance's by the trapezoid rule in its
    ``cos q_d`` term. The fingertip force (``u[:, 3:5]``) and a time-varying
    disturbance are not counted: the env applies neither.
    """
    row = i if p.shape[0] > 1 else 0
    step_p = x[i, 0] - q_p0
    step_d = x[i, 1] - q_d0
    work = (torque_p + p[row, kernel.P_R_P] * tension) * step_p + (
        torque_d + p[row, kernel.P_R_D] * tension
    ) * step_d
    force_p = p[row, kernel.P_DIST_OFFSET_P]
    force_d = p[row, kernel.P_DIST_OFFSET_D]
    if (force_p != 0.0 or force_d != 0.0) and p[row, kernel.P_DIST_START] <= 0.0:
        b_d = p[row, kernel.P_DIST_B_D]
        mean_cos = 0.5 * (math.cos(q_d0) + math.cos(x[i, 1]))
        work += (
            p[row, kernel.P_DIST_B_P] * force_p
            + (b_d + p[row, kernel.P_L_P] * mean_cos) * force_d
        ) * step_p + b_d * force_d * step_d
    return work


def action_energy(params: FingerParams, tension: float, torque: float) -> float:
    """Spring energy [J] the largest action holds the finger at, at rest, without contact.

    The floor of an episode's energy scale: an episode that starts at rest
    still has this scale to measure its balance against.

    Args:
        params: The finger.
        tension: Largest tendon tension [N] (0 without a tendon).
        torque: Largest joint torque [N·m] (0 without motors).

    Returns:
        ``½ Σ τ_j² / k_j`` over the joints, with ``τ = r F_a`` or the torque.
    """
    tendon = tension**2 * (params.r_p**2 / params.k_p + params.r_d**2 / params.k_d)
    motors = torque**2 * (1.0 / params.k_p + 1.0 / params.k_d)
    return 0.5 * (tendon + motors)
