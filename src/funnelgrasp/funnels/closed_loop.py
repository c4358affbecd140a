"""The analysed closed loops as one compiled, batched kernel; Theorem 1's loop (plant + GAC + observer).

The kernel steps any loop whose rates :func:`_rates` knows (``MODE_*``): the
approach loop below and the stabilization loop of :mod:`.stabilization`, one
RK4 body compiled once per loop (:func:`simulate_approach_batch`,
:func:`simulate_stabilize_batch`). :class:`BatchedLoop` is what both offer
(rates, equilibrium, linearisation, state map, batched simulation).

The paper's eq. (20) in the continuous time its Theorem 1 is about: the finger
(the plant kernel's own derivative), the Grasp Approach Controller (16)–(17)
holding a fixed target, and the Nicosia–Tomei observer in the one form this
package implements (:func:`~funnelgrasp.controllers.observer.observer_rates`).
No sampling, no noise: the object of a domain-of-attraction estimate.

Closed-loop state ``X`` (length :data:`N_CLOSED_LOOP`)::

    [q_p, q_d, q̇_p, q̇_d, x̂₁_p, x̂₁_d, x̂₂_p, x̂₂_d, ε_p, ε_d]

(angles [rad], rates [rad/s], integrator [N·m]). Theorem 1's coordinates
``z = [x̃₁, x₂, z₁, z₂, ε̃]`` are ``X`` less the equilibrium ``X*`` (with
``x̃₁ = q − q_ref``, ``z₁ = x̂₁ − q``, ``z₂ = x̂₂ − q̇``, ``ε̃ = ε − ε*``):
:meth:`ClosedLoop.to_z` and :meth:`ClosedLoop.from_z` map between them.

Gains travel in one float array (columns ``G_*``) so that a batch of closed
loops is one call. The joint torque may be bounded (``torque_bound``; Theorem 1
has none) and a constant unknown torque ``τ_e`` may act on the plant (the
observer does not know it; the equilibrium then moves, see
:meth:`ClosedLoop.equilibrium`). The integrator has no anti-windup here: the
theorem's loop has none.
"""

from __future__ import annotations

import abc
import enum
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numba
import numpy as np
import numpy.typing as npt
from scipy.optimize import fsolve

from funnelgrasp.controllers.approach import FIG2_TARGET, approach_feedback
from funnelgrasp.controllers.force import force_feedback
from funnelgrasp.controllers.gains import TABLE_II, diagonal_gain
from funnelgrasp.controllers.observer import observer_rates
from funnelgrasp.plant import FingerModel, FingerParams, kernel, pack_plant_params

__all__ = [
    "N_CLOSED_LOOP",
    "STATE_NAMES",
    "BatchedLoop",
    "ClosedLoop",
    "LoopRuns",
    "Outcome",
    "observer_reference_rates",
    "reference_rates",
]

Array = npt.NDArray[np.float64]

N_CLOSED_LOOP = 10
STATE_NAMES = (
    "q_p",
    "q_d",
    "qdot_p",
    "qdot_d",
    "q_hat_p",
    "q_hat_d",
    "qdot_hat_p",
    "qdot_hat_d",
    "integrator_p",
    "integrator_d",
)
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

#: the linear part of X ↦ z: z₁ = x̂₁ − q and z₂ = x̂₂ − q̇ (the rest as they are)
Z_OF_X = np.eye(N_CLOSED_LOOP)
Z_OF_X[4:8, 0:4] = -np.eye(4)


class Outcome(enum.IntEnum):
    """How a closed-loop run ended (the codes :class:`LoopRuns` holds)."""

    #: neither converged nor diverged within the horizon
    UNDECIDED = 0
    #: entered the terminal set
    CONVERGED = 1
    #: left the divergence bounds (or became NaN)
    DIVERGED = 2


# the codes as plain integers for the compiled kernel
_UNDECIDED, _CONVERGED, _DIVERGED = (int(o) for o in Outcome)


class LoopRuns(NamedTuple):
    """The ends of a batch of closed-loop runs (:meth:`BatchedLoop.simulate`).

    Attributes:
        x_end: Final closed-loop states ``(N, n_states)``.
        outcome: :class:`Outcome` code of each run ``(N,)``.
        steps: RK4 steps each run took ``(N,)``.
    """

    x_end: Array
    outcome: npt.NDArray[np.int64]
    steps: npt.NDArray[np.int64]

    @property
    def converged(self) -> npt.NDArray[np.bool_]:
        """Which runs entered the terminal set."""
        return self.outcome == Outcome.CONVERGED

    @property
    def diverged(self) -> npt.NDArray[np.bool_]:
        """Which runs diverged."""
        return self.outcome == Outcome.DIVERGED


#: [rad/s] a rate or velocity estimate beyond this is divergence
MAX_RATE = kernel.MAX_RATE
#: [N·m] an integrator beyond this is divergence
MAX_INTEGRATOR = 1e3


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
    object has ``s = ṡ = 0``). See :class:`StabilizationLoop`.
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
    k1 = _rates(s, g, p, row, u, i, width, mode)
    for k in range(N_KERNEL):
        total[k] = k1[k]
        stage[k] = s[k] + 0.5 * dt * k1[k]
    k2 = _rates(stage, g, p, row, u, i, width, mode)
    for k in range(N_KERNEL):
        total[k] += 2.0 * k2[k]
        stage[k] = s[k] + 0.5 * dt * k2[k]
    k3 = _rates(stage, g, p, row, u, i, width, mode)
    for k in range(N_KERNEL):
        total[k] += 2.0 * k3[k]
        stage[k] = s[k] + dt * k3[k]
    k4 = _rates(stage, g, p, row, u, i, width, mode)
    for k in range(N_KERNEL):
        s[k] += dt / 6.0 * (total[k] + k4[k])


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


class BatchedLoop(abc.ABC):
    """What every analysed closed loop offers on top of the compiled kernel.

    Subclasses set :attr:`state_names`, :attr:`units` (the :class:`Scaling`
    unit of each column of ``z``), :attr:`z_of_x` (the linear part of
    ``X ↦ z``), :attr:`limits` (``(2, n_states)``: lower and upper bounds per
    column; leaving them stops a sample as diverged), the packed
    ``gains`` and ``packed_params``, and :meth:`equilibrium`.
    """

    state_names: tuple[str, ...]
    units: tuple[str, ...]
    z_of_x: Array
    limits: Array
    gains: Array
    packed_params: Array
    params: FingerParams
    model: FingerModel
    disturbance: tuple[float, float]

    @property
    def n_states(self) -> int:
        """Length of the closed-loop state ``X``."""
        return len(self.state_names)

    @abc.abstractmethod
    def equilibrium(self) -> Array:
        """The closed-loop equilibrium ``X*``."""

    @abc.abstractmethod
    def config(self) -> dict[str, object]:
        """The loop's gains and settings, for the JSON records."""

    def _pack_gains(
        self, controller: tuple[tuple[int, str, str], ...], mode: int
    ) -> None:
        """Validate into :attr:`gains` the controller's gains, the observer's and ``τ_e``.

        Args:
            controller: ``(column, attribute, unit)`` of each controller gain
                (diagonal, non-negative); the observer's ``K_od`` and ``K_op``
                (positive) and the ``disturbance`` are every loop's.
            mode: ``MODE_*`` of the loop.
        """
        self.gains = np.zeros(N_GAINS)
        gains = [(column, name, unit, False) for column, name, unit in controller]
        gains += [(G_KOD, "K_od", "1/s", True), (G_KOP, "K_op", "N·m/rad", True)]
        for column, name, unit, positive in gains:
            value = diagonal_gain(name, getattr(self, name), unit, positive=positive)
            setattr(self, name, value)
            self.gains[column : column + 2] = value
        disturbance = np.asarray(self.disturbance, dtype=np.float64)
        if disturbance.shape != (2,) or not np.all(np.isfinite(disturbance)):
            raise ValueError(
                f"disturbance must be 2 finite torques [N·m], got {self.disturbance!r}"
            )
        self.gains[G_TAU_E : G_TAU_E + 2] = disturbance
        self.gains[G_MODE] = mode

    def _states(self, x: npt.ArrayLike, name: str) -> Array:
        states = np.ascontiguousarray(np.atleast_2d(x), dtype=np.float64)
        if states.ndim != 2 or states.shape[-1] != self.n_states:
            raise ValueError(
                f"{name} must have {self.n_states} columns {self.state_names}, "
                f"got shape {states.shape}"
            )
        return states

    def rates(self, x: npt.ArrayLike) -> Array:
        """``Ẋ`` at states ``x`` ``(N, n_states)`` (or one state), from the compiled kernel."""
        states = self._states(x, "x")
        out = np.empty_like(states)
        rates_batch(states, self.gains, self.packed_params, out)
        return out if np.ndim(x) > 1 else out[0]

    def z_rates(self, x: npt.ArrayLike) -> Array:
        """``ż`` at closed-loop states ``x`` (``z`` is affine in ``X``)."""
        return self.rates(np.atleast_2d(x)) @ self.z_of_x.T

    def _solve_equilibrium(self, guess: Array) -> Array:
        """:func:`scipy.optimize.fsolve` on ``Ẋ = 0`` from ``guess``.

        Raises:
            RuntimeError: If the solver does not converge.
        """
        solution, _, flag, message = fsolve(
            self.rates, guess, full_output=True, xtol=1e-13
        )
        if flag != 1 or np.max(np.abs(self.rates(solution))) > 1e-8:
            raise RuntimeError(f"no closed-loop equilibrium found: {message}")
        return solution

    def jacobian(self, step: float = 1e-6) -> Array:
        """``∂Ẋ/∂X`` at the equilibrium, by central differences."""
        x_star = self.equilibrium()
        n = self.n_states
        probes = np.repeat(x_star[None, :], 2 * n, axis=0)
        for k in range(n):
            probes[2 * k, k] += step
            probes[2 * k + 1, k] -= step
        values = self.rates(probes)
        return ((values[0::2] - values[1::2]) / (2.0 * step)).T

    def to_z(self, x: npt.ArrayLike) -> Array:
        """Theorem 1's ``z`` of closed-loop states (``X − X*`` with the estimates as errors)."""
        return (np.asarray(x, dtype=np.float64) - self.equilibrium()) @ self.z_of_x.T

    def from_z(self, z: npt.ArrayLike) -> Array:
        """Closed-loop states of ``z`` (the inverse of :meth:`to_z`)."""
        return (
            np.asarray(z, dtype=np.float64) @ np.linalg.inv(self.z_of_x).T
            + self.equilibrium()
        )

    def simulate(
        self,
        x0: npt.ArrayLike,
        horizon: float,
        dt: float = 1e-5,
        terminal: npt.ArrayLike | None = None,
        rho: float | None = None,
        check_every: int = 100,
    ) -> LoopRuns:
        """Batched RK4 from ``x0`` ``(N, n_states)`` until the terminal set, divergence or ``horizon``.

        Args:
            x0: Initial closed-loop states.
            horizon: Longest simulated time [s].
            dt: RK4 step [s] (1e-5: 100 kHz).
            terminal: ``T`` of the terminal set ``(X − X*)ᵀ T (X − X*) ≤ rho``;
                ``None`` (with ``rho``) runs every sample to the horizon.
            rho: The terminal set's level.
            check_every: Steps between terminal-set checks.

        Raises:
            ValueError: On a non-positive ``dt`` or ``horizon``, or ``terminal``
                given without ``rho`` (or the reverse).
        """
        states = self._states(x0, "x0")
        if not (dt > 0 and horizon > 0):
            raise ValueError(
                f"dt and horizon must be positive [s], got {dt!r}, {horizon!r}"
            )
        return self._integrate(
            states,
            self.equilibrium(),
            terminal,
            rho,
            math.ceil(horizon / dt - 1e-9),
            dt,
            check_every,
        )

    def _integrate(
        self,
        states: Array,
        x_star: Array,
        terminal: npt.ArrayLike | None,
        rho: float | None,
        max_steps: int,
        dt: float,
        check_every: int,
    ) -> LoopRuns:
        """The loop's simulation kernel (:func:`_simulate`) on checked ``states`` around ``x_star``."""
        if (terminal is None) != (rho is None):
            raise ValueError(
                "terminal and rho must be given together (or neither: run to the "
                f"horizon), got terminal={terminal!r}, rho={rho!r}"
            )
        if terminal is None:  # a level below every value: no run ever enters
            terminal, rho = np.zeros((self.n_states,) * 2), -1.0
        terminal = np.ascontiguousarray(terminal, dtype=np.float64)
        x_end = np.empty_like(states)
        outcome = np.empty(states.shape[0], dtype=np.int64)
        steps = np.empty(states.shape[0], dtype=np.int64)
        approach = self.gains[G_MODE] == MODE_APPROACH
        simulate = simulate_approach_batch if approach else simulate_stabilize_batch
        simulate(
            states,
            self.gains,
            self.packed_params,
            float(dt),
            int(max_steps),
            int(check_every),
            np.ascontiguousarray(x_star, dtype=np.float64),
            terminal,
            float(rho),
            self.limits,
            x_end,
            outcome,
            steps,
        )
        return LoopRuns(x_end, outcome, steps)


@dataclass
class ClosedLoop(BatchedLoop):
    """The GAC + observer closed loop of Theorem 1 holding a fixed target.

    Args:
        params: The finger.
        target: ``q_ref`` [rad], ``(2,)``.
        K_cp: Proportional gain [N·m/rad] (Table II: 5.8).
        K_cd: Damping gain [N·m·s/rad] (Table II: 0.03).
        K_ci: Integral gain [N·m/(rad·s)] (Table II: 1).
        K_od: Observer position-injection gain [1/s] (Table II: 500).
        K_op: Observer velocity-injection gain [N·m/rad] (Table II: 5.8).
        disturbance: Constant unknown joint torque ``τ_e`` [N·m], ``(2,)``.
        torque_bound: Joint-torque bound [N·m]; ``inf`` (Theorem 1) by default.
    """

    params: FingerParams = field(default_factory=FingerParams)
    target: tuple[float, float] = FIG2_TARGET
    K_cp: npt.ArrayLike = TABLE_II.K_cp
    K_cd: npt.ArrayLike = TABLE_II.K_cd
    K_ci: npt.ArrayLike = TABLE_II.K_ci
    K_od: npt.ArrayLike = TABLE_II.K_od
    K_op: npt.ArrayLike = TABLE_II.K_op
    disturbance: tuple[float, float] = (0.0, 0.0)
    torque_bound: float = math.inf

    state_names = STATE_NAMES
    units = (
        ("angle",) * 2
        + ("rate",) * 2
        + ("angle",) * 2
        + ("rate",) * 2
        + ("torque",) * 2
    )
    z_of_x = Z_OF_X
    limits = np.array([-1.0, 1.0])[:, None] * np.array(
        [kernel.MAX_ANGLE] * 2
        + [MAX_RATE] * 2
        + [kernel.MAX_ANGLE] * 2
        + [MAX_RATE] * 2
        + [MAX_INTEGRATOR] * 2
    )

    def __post_init__(self) -> None:
        """Validate and pack the gains."""
        self._pack_gains(
            (
                (G_KCP, "K_cp", "N·m/rad"),
                (G_KCD, "K_cd", "N·m·s/rad"),
                (G_KCI, "K_ci", "N·m/(rad·s)"),
            ),
            MODE_APPROACH,
        )
        target = np.asarray(self.target, dtype=np.float64)
        if target.shape != (2,) or not np.all(np.isfinite(target)):
            raise ValueError(
                f"target must be 2 finite angles [rad], got {self.target!r}"
            )
        if not (self.torque_bound > 0):
            raise ValueError(
                f"torque_bound must be positive [N·m] (inf: none), got {self.torque_bound!r}"
            )
        self.gains[G_TARGET : G_TARGET + 2] = target
        self.gains[G_TORQUE_BOUND] = self.torque_bound
        self.model = FingerModel(self.params)
        self.packed_params = pack_plant_params(self.params)[None, :]
        self._equilibrium: Array | None = None

    def equilibrium(self) -> Array:
        """The closed-loop equilibrium ``X*``, solved numerically from the nominal one.

        Without a disturbance it is the target at rest, a perfect estimate and a
        zero integrator. A constant ``τ_e`` biases the velocity estimate at rest
        and the integrator holds what the observer's bias asks for
        (docs/paper-deviations.md §7); :func:`scipy.optimize.fsolve` finds it.

        Raises:
            RuntimeError: If the solver does not converge.
        """
        if self._equilibrium is None:
            guess = np.zeros(N_CLOSED_LOOP)
            guess[0:2] = guess[4:6] = self.gains[G_TARGET : G_TARGET + 2]
            guess[8:10] = -self.gains[G_TAU_E : G_TAU_E + 2]
            self._equilibrium = self._solve_equilibrium(guess)
        return self._equilibrium.copy()

    def config(self) -> dict[str, object]:
        """The gains and settings, for the JSON records."""
        return {
            "loop": "approach",
            "target": list(self.target),
            "K_cp": self.K_cp.tolist(),
            "K_cd": self.K_cd.tolist(),
            "K_ci": self.K_ci.tolist(),
            "K_od": self.K_od.tolist(),
            "K_op": self.K_op.tolist(),
            "disturbance": list(self.disturbance),
            # JSON has no infinity: null is "unbounded" (Theorem 1's loop)
            "torque_bound": None
            if math.isinf(self.torque_bound)
            else self.torque_bound,
        }


def reference_rates(loop: ClosedLoop, x: npt.ArrayLike) -> Array:
    """``Ẋ`` of one state ``(N_CLOSED_LOOP,)`` written out in numpy on :class:`FingerModel`.

    An independent statement of the same closed loop, for tests and for the
    ``solve_ivp`` reference of the benchmark.
    """
    x = np.asarray(x, dtype=np.float64)
    model = loop.model
    q, qdot, q_hat, qdot_hat, integrator = x[0:2], x[2:4], x[4:6], x[6:8], x[8:10]
    target = np.asarray(loop.target, dtype=np.float64)
    spring = model.spring_torque(q)
    error = q - target
    tau = np.clip(
        spring - loop.K_cp * error - loop.K_cd * qdot_hat + integrator,
        -loop.torque_bound,
        loop.torque_bound,
    )
    qddot = model.forward_dynamics(q, qdot, tau + np.asarray(loop.disturbance))
    return np.concatenate(
        [
            qdot,
            qddot,
            *observer_reference_rates(loop, q, q_hat, qdot_hat, tau),
            -loop.K_ci * error,
        ]
    )


def observer_reference_rates(
    loop: BatchedLoop, q: Array, q_hat: Array, qdot_hat: Array, torque: Array
) -> tuple[Array, Array]:
    """``(dx̂₁/dt, dx̂₂/dt)`` of the observer in numpy, knowing the joint ``torque`` [N·m].

    The reference statements' observer (the kernels call
    :func:`~funnelgrasp.controllers.observer.observer_rates`).
    """
    model = loop.model
    innovation = q - q_hat
    observer_force = (
        torque
        - model.coriolis_matrix(q, qdot_hat) @ qdot_hat
        - loop.params.damping * qdot_hat
        - model.spring_torque(q)
        + loop.K_op * innovation
    )
    return (
        qdot_hat + loop.K_od * innovation,
        np.linalg.solve(model.mass_matrix(q), observer_force),
    )
