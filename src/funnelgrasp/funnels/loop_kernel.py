"""The analysed closed loops' compiled kernel: their rates and batched RK4, in numba.

One kernel steps every loop whose rates :func:`_rates` knows (``MODE_*``):
Theorem 1's approach loop
(:class:`~funnelgrasp.funnels.closed_loop.ClosedLoop`) and the stabilization
loop (:class:`~funnelgrasp.funnels.stabilization.StabilizationLoop`), one RK4
body compiled once per loop (:func:`simulate_approach_batch`,
:func:`simulate_stabilize_batch`); :func:`rates_batch` evaluates the rates
alone. Each run ends with an :class:`Outcome` code.

The loops are the running controllers' laws
(:func:`~funnelgrasp.controllers.approach.approach_feedback`,
:func:`~funnelgrasp.controllers.force.force_feedback`,
:func:`~funnelgrasp.controllers.observer.observer_rates`) on the plant kernel's
own derivative, in continuous time: no sampling, no noise. Gains travel in one
float array (columns ``G_*``, :data:`N_GAINS` of them) so that a batch of
closed loops is one call; states are rows of up to :data:`N_KERNEL` entries.
The joint torque may be bounded (``G_TORQUE_BOUND``; Theorem 1 has none) and a
constant unknown torque (``G_TAU_E``) may act on the plant (the observer does
not know it). The approach loop's integrator has no anti-windup: the theorem's
loop has none.

The Python classes over the kernel (checked arguments, equilibria,
linearisation, the map to Theorem 1's ``z``) are in :mod:`.closed_loop`.
"""

from __future__ import annotations

import enum
import math

import numba
import numpy as np

from funnelgrasp.controllers.approach import approach_feedback
from funnelgrasp.controllers.force import force_feedback
from funnelgrasp.controllers.observer import observer_rates
from funnelgrasp.plant import kernel

__all__ = [
    "G_FORCE_REF",
    "G_KCD",
    "G_KCI",
    "G_KCP",
    "G_KFD",
    "G_KFI",
    "G_KFP",
    "G_KOD",
    "G_KOP",
    "G_MODE",
    "G_TARGET",
    "G_TAU_E",
    "G_TENSION_MAX",
    "G_TORQUE_BOUND",
    "MODE_APPROACH",
    "MODE_STABILIZE",
    "N_GAINS",
    "N_KERNEL",
    "Outcome",
    "rates_batch",
    "simulate_approach_batch",
    "simulate_stabilize_batch",
]

#: the widest closed-loop state the kernel carries (the stabilization loop with a
#: movable object: 8 finger/observer states, the integrator, the object's s and ṡ)
N_KERNEL = 11
# gain columns (each pair: proximal, distal). The observer and the unknown torque
# share their columns across loops; the controller's columns depend on G_MODE.
G_KOD, G_KOP, G_TAU_E = 6, 8, 12
G_KCP, G_KCD, G_KCI, G_TARGET, G_TORQUE_BOUND = 0, 2, 4, 10, 14  # approach (GAC)
G_KFP, G_KFD, G_KFI, G_FORCE_REF, G_TENSION_MAX = 0, 2, 4, 10, 14  # stabilization
G_MODE = 15
N_GAINS = 16
MODE_APPROACH, MODE_STABILIZE = 0.0, 1.0


class Outcome(enum.IntEnum):
    """How a closed-loop run ended (the codes :class:`~funnelgrasp.funnels.closed_loop.LoopRuns` holds)."""

    #: neither converged nor diverged within the horizon
    UNDECIDED = 0
    #: entered the terminal set
    CONVERGED = 1
    #: left the divergence bounds (or became NaN)
    DIVERGED = 2


# the codes as plain integers for the compiled kernel
_UNDECIDED, _CONVERGED, _DIVERGED = (int(o) for o in Outcome)


@numba.njit(cache=True, inline="always")
def _free_plant_rates(
    q_p, q_d, v_p, v_d, slide, slide_rate, cos_p, sin_p, cos_d, sin_d, u, i, p, row
):
    """The plant kernel's ``ẋ`` 6-tuple of sample ``i`` without contact or disturbance, input ``u[i]``.

    ``slide, slide_rate`` are the object's ``s`` [m] and ``ṡ`` [m/s]; the sines
    and cosines are of ``q_p`` and ``q_d``.
    """
    return kernel.derivative_trig(
        0.0,
        q_p,
        q_d,
        v_p,
        v_d,
        slide,
        slide_rate,
        cos_p,
        sin_p,
        cos_d,
        sin_d,
        u,
        i,
        p,
        row,
        False,
        False,
        False,
    )


@numba.njit(cache=True, inline="always")
def _estimate_rates(x, g, p, row, m11, m12, m22, hh, q_p, q_d, tau_p, tau_d):
    """``d/dt [x̂₁, x̂₂]`` of the loop's observer at the measurement ``y = (q_p, q_d)`` [rad].

    ``m11, m12, m22, hh`` are :func:`~funnelgrasp.plant.kernel.mass_terms` at
    ``q``; ``tau_p, tau_d`` the torque the observer knows [N·m]; the estimate
    is ``x[4:8]`` and the gains ``g``'s ``G_KOD``, ``G_KOP``.
    """
    return observer_rates(
        p,
        row,
        m11,
        m12,
        m22,
        hh,
        q_p,
        q_d,
        tau_p,
        tau_d,
        g[G_KOD],
        g[G_KOD + 1],
        g[G_KOP],
        g[G_KOP + 1],
        x[4],
        x[5],
        x[6],
        x[7],
    )


@numba.njit(cache=True, inline="always")
def _approach_rates(x, g, p, row, u, i):
    """``Ẋ`` of the GAC loop for sample ``i`` as an :data:`N_KERNEL`-tuple (last entry 0)."""
    q_p, q_d, v_p, v_d = x[0], x[1], x[2], x[3]
    cos_p, sin_p = math.cos(q_p), math.sin(q_p)
    cos_d, sin_d = math.cos(q_d), math.sin(q_d)
    # GAC (16)-(17): elasticity compensation + PID on the measured angles and x̂₂,
    # the running controller's own law (its gains at the same columns: K_cp,
    # K_cd, K_ci), with a fixed target
    error_p = q_p - g[G_TARGET]
    error_d = q_d - g[G_TARGET + 1]
    feedback_p, feedback_d, rate_p, rate_d = approach_feedback(
        error_p, error_d, x[6], x[7], g
    )
    tau_p = p[row, kernel.P_K_P] * (q_p - p[row, kernel.P_Q_P0]) + feedback_p + x[8]
    tau_d = p[row, kernel.P_K_D] * (q_d - p[row, kernel.P_Q_D0]) + feedback_d + x[9]
    bound = g[G_TORQUE_BOUND]
    tau_p = min(max(tau_p, -bound), bound)
    tau_d = min(max(tau_d, -bound), bound)
    # the plant, through the plant kernel's own derivative (free motion; the
    # callers zero u, so only the joint torques are written)
    u[i, 1] = tau_p + g[G_TAU_E]
    u[i, 2] = tau_d + g[G_TAU_E + 1]
    _, _, a_p, a_d, _, _ = _free_plant_rates(
        q_p, q_d, v_p, v_d, 0.0, 0.0, cos_p, sin_p, cos_d, sin_d, u, i, p, row
    )
    # the observer measures y = q and knows the applied torque (no contact here)
    m11, m12, m22, hh = kernel.mass_terms(p, row, cos_d, sin_d)
    o0, o1, o2, o3 = _estimate_rates(
        x, g, p, row, m11, m12, m22, hh, q_p, q_d, tau_p, tau_d
    )
    return (
        v_p,
        v_d,
        a_p,
        a_d,
        o0,
        o1,
        o2,
        o3,
        rate_p,
        rate_d,
        0.0,
    )


@numba.njit(cache=True, inline="always")
def _fingertip_normal(p, row, cos_d):
    """``(lever_p, lever_d, n_p, n_d)``: ``J_cᵀ [0, 1]`` [m] and its unit vector ``n``.

    The joint-space direction of a fingertip force perpendicular to the
    distal link (``cos_d`` of ``q_d``).
    """
    lever_p = p[row, kernel.P_L_D] + p[row, kernel.P_L_P] * cos_d
    lever_d = p[row, kernel.P_L_D]
    norm = math.sqrt(lever_p * lever_p + lever_d * lever_d)
    return lever_p, lever_d, lever_p / norm, lever_d / norm


@numba.njit(cache=True, inline="always")
def _tension_command(x, g, p, row, q_p, q_d, feedback_p, feedback_d, r_p, r_d, jj):
    """``(unclipped, tension)`` [N]: the force controller's tendon tension, before and after its bounds.

    The design torque (elasticity compensation plus the force law's feedback,
    :func:`~funnelgrasp.controllers.force.force_feedback`) as its
    least-squares tension through ``r`` (``jj = |r|²``) plus the integrator
    ``x[8]`` (a tension here), clipped to ``[0, tension_max]``.
    """
    design_p = p[row, kernel.P_K_P] * (q_p - p[row, kernel.P_Q_P0]) + feedback_p
    design_d = p[row, kernel.P_K_D] * (q_d - p[row, kernel.P_Q_D0]) + feedback_d
    unclipped = (r_p * design_p + r_d * design_d) / jj + x[8]
    return unclipped, min(max(unclipped, 0.0), g[G_TENSION_MAX])


@numba.njit(cache=True, inline="always")
def _contact_accelerations(contact, cos_p, sin_p, cos_a, sin_a, m11, m12, m22, p, row):
    """``(q̈_p, q̈_d, s̈)`` [rad/s², m/s²] the contact adds, for a :func:`~funnelgrasp.plant.kernel.link_contacts` result.

    ``m11, m12, m22`` are the mass terms at ``q_d``
    (:func:`~funnelgrasp.plant.kernel.mass_terms`); the disk's slide takes
    the contact's push.
    """
    load_p, load_d, push = kernel.contact_load(
        contact, cos_p, sin_p, cos_a, sin_a, p, row
    )
    inverse_det = 1.0 / (m11 * m22 - m12 * m12)
    return (
        (m22 * load_p - m12 * load_d) * inverse_det,
        (m11 * load_d - m12 * load_p) * inverse_det,
        p[row, kernel.P_INVERSE_MASS] * push,
    )


@numba.njit(cache=True, inline="always")
def _integrator_rate(rate_p, rate_d, g, r_p, r_d, jj, unclipped):
    """``ẇ`` [N/s]: the force controller's integrator rate as a tension, with anti-windup.

    The force law's rate (−K_fi F̃ n, kept along n) along J_aᵀ as a tension,
    ``ẇ = J_a · rate / |J_a|²``, and not further into a clipped bound (the
    running controller's guard, stated for a tension-valued integrator).
    """
    w_rate = (r_p * rate_p + r_d * rate_d) / jj
    if (unclipped <= 0.0 and w_rate < 0.0) or (
        unclipped >= g[G_TENSION_MAX] and w_rate > 0.0
    ):
        w_rate = 0.0
    return w_rate


@numba.njit(cache=True, inline="always")
def _stabilize_rates(x, g, p, row, u, i, movable):
    """``Ẋ`` of the contact-force loop (tendon mode) for sample ``i``, an :data:`N_KERNEL`-tuple.

    ``X = [q, q̇, x̂₁, x̂₂, w, s, ṡ]`` with ``w`` the integrator as a tension
    [N] and the object's slide coordinate last (``movable`` only; a fixed
    object has ``s = ṡ = 0``). See
    :class:`~funnelgrasp.funnels.stabilization.StabilizationLoop`.
    """
    q_p, q_d, v_p, v_d = x[0], x[1], x[2], x[3]
    slide = x[9] if movable else 0.0
    slide_rate = x[10] if movable else 0.0
    cos_p, sin_p = math.cos(q_p), math.sin(q_p)
    cos_d, sin_d = math.cos(q_d), math.sin(q_d)
    cos_a = cos_p * cos_d - sin_p * sin_d
    sin_a = sin_p * cos_d + cos_p * sin_d
    # the sensor: the distal link's normal force
    contact = kernel.link_contacts(
        cos_p, sin_p, cos_a, sin_a, v_p, v_d, slide, slide_rate, p, row, False
    )
    force = contact[kernel.C_FINGERTIP_FORCE]
    error = force - g[G_FORCE_REF]  # F̃
    # n ∝ J_cᵀ [0, 1] (fingertip force perpendicular to the distal link)
    lever_p, lever_d, n_p, n_d = _fingertip_normal(p, row, cos_d)
    # the running controller's law along n
    feedback_p, feedback_d, rate_p, rate_d = force_feedback(
        error, n_p, n_d, x[6], x[7], g
    )
    # one tendon: the least-squares tension of the design plus the integrator
    r_p, r_d = p[row, kernel.P_R_P], p[row, kernel.P_R_D]
    jj = r_p * r_p + r_d * r_d
    unclipped, tension = _tension_command(
        x, g, p, row, q_p, q_d, feedback_p, feedback_d, r_p, r_d, jj
    )
    u[i, 0] = tension
    u[i, 1] = g[G_TAU_E]
    u[i, 2] = g[G_TAU_E + 1]
    # the plant: the kernel's derivative without contact, plus the contact
    # evaluated once above (the sensor and the dynamics see the same contact)
    _, _, a_p, a_d, s_rate, s_accel = _free_plant_rates(
        q_p, q_d, v_p, v_d, slide, slide_rate, cos_p, sin_p, cos_d, sin_d, u, i, p, row
    )
    m11, m12, m22, hh = kernel.mass_terms(p, row, cos_d, sin_d)
    load_p, load_d, load_s = _contact_accelerations(
        contact, cos_p, sin_p, cos_a, sin_a, m11, m12, m22, p, row
    )
    a_p += load_p
    a_d += load_d
    s_accel += load_s
    # the observer knows the tendon's torque and the measured force's, modelled
    # at the fingertip perpendicular to the distal link (a_d = l_d)
    known_p = r_p * tension - force * lever_p
    known_d = r_d * tension - force * lever_d
    o0, o1, o2, o3 = _estimate_rates(
        x, g, p, row, m11, m12, m22, hh, q_p, q_d, known_p, known_d
    )
    w_rate = _integrator_rate(rate_p, rate_d, g, r_p, r_d, jj, unclipped)
    return (v_p, v_d, a_p, a_d, o0, o1, o2, o3, w_rate, s_rate, s_accel)


@numba.njit(cache=True, inline="always")
def _rates(x, g, p, row, u, i, width, mode):
    """``Ẋ`` of sample ``i`` of the loop ``mode`` names; ``u[i]`` (zeroed) is scratch.

    In the simulation kernels ``mode`` is a constant, so each loop's step
    compiles alone (a run-time branch to both halves the approach's speed).
    """
    if mode == MODE_APPROACH:
        return _approach_rates(x, g, p, row, u, i)
    return _stabilize_rates(x, g, p, row, u, i, width > 9)


@numba.njit(cache=True)
def rates_batch(x, g, p, out):
    """``Ẋ`` of every row of ``x`` ``(N, width)`` into ``out`` (gains ``g`` ``(N_GAINS,)``)."""
    u = np.zeros((x.shape[0], kernel.N_INPUTS))
    width = x.shape[1]
    for i in range(x.shape[0]):
        row = i if p.shape[0] > 1 else 0
        r = _rates(x[i], g, p, row, u, i, width, int(g[G_MODE]))
        for k in range(width):
            out[i, k] = r[k]


@numba.njit(cache=True, inline="always")
def _finite(s, limits):
    """Whether a state is strictly inside its bounds ``limits`` ``(2, N_KERNEL)`` (NaN is not)."""
    for k in range(N_KERNEL):  # noqa: SIM110 (numba compiles no generators)
        if not (limits[0, k] < s[k] < limits[1, k]):
            return False
    return True


@numba.njit(cache=True, inline="always")
def _in_terminal_set(s, x_star, terminal, rho, width):
    """Whether ``(s − x_star)ᵀ terminal (s − x_star) ≤ rho`` over the first ``width`` entries."""
    value = 0.0
    for a in range(width):
        da = s[a] - x_star[a]
        row = 0.0
        for b in range(width):
            row += terminal[a, b] * (s[b] - x_star[b])
        value += da * row
    return value <= rho


@numba.njit(cache=True, inline="always")
def _rk4_step(s, stage, total, g, p, row, u, i, width, mode, dt):
    """One RK4 step of ``dt`` [s] of sample ``i``'s loop state ``s`` ``(N_KERNEL,)``, in place.

    ``stage`` and ``total`` ``(N_KERNEL,)`` are scratch (the stage state and
    the weighted sum of the rates); ``u[i]`` too (see :func:`_rates`).
    """
    # one call of the rates in a loop over the stages, not four: numba inlines
    # the rates' code at each call, and four copies take minutes to compile
    for k in range(N_KERNEL):
        stage[k] = s[k]
    for step in range(4):
        rate = _rates(stage, g, p, row, u, i, width, mode)
        advance = dt if step == 2 else 0.5 * dt
        for k in range(N_KERNEL):
            if step == 0:
                total[k] = rate[k]
            else:  # k1 + 2 k2 + 2 k3 + k4, summed in that order
                total[k] += (1.0 if step == 3 else 2.0) * rate[k]
            if step < 3:
                stage[k] = s[k] + advance * rate[k]
    for k in range(N_KERNEL):
        s[k] += dt / 6.0 * total[k]


@numba.njit(cache=True, inline="always")
def _simulate(
    x0,
    g,
    p,
    dt,
    max_steps,
    check_every,
    x_star,
    terminal,
    rho,
    limits,
    x_end,
    outcome,
    steps,
    mode,
):
    """RK4 from every row of ``x0`` until it enters the terminal set, diverges, or times out.

    The terminal set is ``{X : (X − X*)ᵀ T (X − X*) ≤ rho}``, checked every
    ``check_every`` steps; a state outside ``limits[0] < X < limits[1]``
    (``(2, width)``) has diverged (or left the workspace). Writes the final
    state, the outcome (:class:`Outcome`) and the number of steps taken.

    The step runs on all :data:`N_KERNEL` entries whatever the loop's width
    (fixed-length loops the compiler unrolls, 2.5× faster than loops over the
    width): the entries past the width start at 0 and every loop's rates keep
    them there (a fixed object's ``s`` and ``ṡ``, the approach's spare entry).
    """
    n, width = x0.shape
    u = np.zeros((n, kernel.N_INPUTS))
    bounds = np.full((2, N_KERNEL), np.inf)
    bounds[0, :] = -np.inf
    bounds[:, :width] = limits
    for j in numba.prange(n):
        i = np.int64(j)
        row = i if p.shape[0] > 1 else 0
        s = np.zeros(N_KERNEL)
        stage = np.zeros(N_KERNEL)
        total = np.zeros(N_KERNEL)
        for k in range(width):
            s[k] = x0[i, k]
        result = _UNDECIDED
        taken = 0
        if _in_terminal_set(s, x_star, terminal, rho, width):
            result = _CONVERGED
        while result == _UNDECIDED and taken < max_steps:
            _rk4_step(s, stage, total, g, p, row, u, i, width, mode, dt)
            taken += 1
            if not _finite(s, bounds):  # NaN fails every comparison too
                result = _DIVERGED
            elif taken % check_every == 0 and _in_terminal_set(
                s, x_star, terminal, rho, width
            ):
                result = _CONVERGED
        for k in range(width):
            x_end[i, k] = s[k]
        outcome[i] = result
        steps[i] = taken


@numba.njit(cache=True, parallel=True, nogil=True)
def simulate_approach_batch(
    x0,
    g,
    p,
    dt,
    max_steps,
    check_every,
    x_star,
    terminal,
    rho,
    limits,
    x_end,
    outcome,
    steps,
):
    """:func:`_simulate` for the approach loop (arguments as there)."""
    _simulate(
        x0,
        g,
        p,
        dt,
        max_steps,
        check_every,
        x_star,
        terminal,
        rho,
        limits,
        x_end,
        outcome,
        steps,
        MODE_APPROACH,
    )


@numba.njit(cache=True, parallel=True, nogil=True)
def simulate_stabilize_batch(
    x0,
    g,
    p,
    dt,
    max_steps,
    check_every,
    x_star,
    terminal,
    rho,
    limits,
    x_end,
    outcome,
    steps,
):
    """:func:`_simulate` for the stabilization loop (arguments as there)."""
    _simulate(
        x0,
        g,
        p,
        dt,
        max_steps,
        check_every,
        x_star,
        terminal,
        rho,
        limits,
        x_end,
        outcome,
        steps,
        MODE_STABILIZE,
    )
