"""The controllers' compiled runtime: every law, the observer, the tendon map, over rows.

One controller of one finger is one *row*; a batch of ``N`` episodes is ``N``
rows, and a controller alone is a batch of one. Every row's state lives in a
:class:`ControllerRows` (arrays with one row per controller) and one control
period of any set of rows is three compiled passes that
:class:`~funnelgrasp.controllers.base.PIDController` (for its own rows) and
the batched runner (for the rows of many episodes) both call:

1. :func:`advance_rows`: the velocity estimator over the last period (the
   Nicosia–Tomei observer, :func:`~.observer.observer_rk4`, or the
   numerical differentiator), the measured contact torque and the force the
   law reads (low-pass filtered or raw);
2. a *law* (:class:`Law`): a scalar function of one row with a fixed
   signature, called for each row by :func:`law_rows` — the GAC's
   (:data:`APPROACH_LAW`), the contact force controller's
   (:data:`FORCE_LAW`), the manipulation's (:data:`MANIPULATION_LAW`) or a
   user's (:func:`register_law`);
3. :func:`finish_rows`: the elasticity compensation, the integrator, the
   actuator (the tendon's least-squares tension, clipped, or the joint
   torques, clipped) and the anti-windup.

A row computes with the same operations whether it runs alone or among many
(plain scalar arithmetic, no matrix products, no reductions across rows), so
its numbers do not depend on the batch it runs in, on any CPU.

The signature of a law's feedback (one row)::

    feedback(t, q_p, q_d, v_p, v_d, force, gains, memory, model)
        -> (torque_p, torque_d, rate_p, rate_d)

``t`` [s], the measured angles [rad], the velocity estimate [rad/s], the
force the law reads [N], the law's gains (a float vector, its own layout),
the row's memory (a float vector of :data:`N_MEMORY` the law keeps: its
reference, its start, what its records show) and the finger's constants
(:func:`pack_model`, columns ``M_*``); it returns the feedback torque the
design adds to the elasticity compensation and the integrator [N·m], and the
integrator's rate [N·m/s]. Its start (once, when the controller starts)::

    start(t, q_p, q_d, force, references, gains, memory, model) -> None

writes the memory from the row's references (a float vector of
:data:`N_REFERENCES`, NaN where not given: a target, ``F_ref``, ``s*``, a
touch point). A law whose functions are numba-compiled runs compiled; a plain
Python function with the same signature runs row by row in Python (the
controller says so, :attr:`Law.compiled`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
import numpy.typing as npt
from numba.core.registry import CPUDispatcher

from funnelgrasp.controllers.observer import observer_rk4

__all__ = [
    "ESTIMATOR_NUMDIFF",
    "ESTIMATOR_OBSERVER",
    "H_BOUND",
    "H_CUTOFF",
    "H_ESTIMATOR",
    "H_FORCE_TIME_CONSTANT",
    "H_GUARD",
    "H_INTEGRATOR_LIMIT",
    "H_K_OD",
    "H_K_OP",
    "H_MODE",
    "LAWS",
    "MODE_JOINT_TORQUE",
    "MODE_TENDON",
    "M_CONTACT_FAR",
    "M_DIRECTION_D",
    "M_DIRECTION_P",
    "M_K_D",
    "M_K_P",
    "M_L_D",
    "M_L_P",
    "M_PATH_D",
    "M_PATH_P",
    "M_PATH_SQUARED",
    "M_REST_D",
    "M_REST_P",
    "M_TENDON_D",
    "M_TENDON_P",
    "N_HEADER",
    "N_LAW_GAINS",
    "N_MEMORY",
    "N_MODEL",
    "N_REFERENCES",
    "N_SETTINGS",
    "ControllerRows",
    "Law",
    "advance_rows",
    "begin_rows",
    "contact_row",
    "fingertip",
    "finish_rows",
    "law_rows",
    "law_start_rows",
    "low_pass",
    "minimum_jerk_share",
    "pack_model",
    "register_law",
    "tendon_guard",
    "tendon_rows",
    "tendon_step",
    "tendon_tension",
]

Array = npt.NDArray[np.float64]

# -- a row's settings: the header every law shares, then the law's own gains -------
(
    H_MODE,  # MODE_TENDON or MODE_JOINT_TORQUE
    H_BOUND,  # the actuator's bound: tension [N] or joint torque [N·m]
    H_INTEGRATOR_LIMIT,  # the integrator's clamp [N·m]
    H_FORCE_TIME_CONSTANT,  # the force filter's time constant [s]; 0: raw
    H_ESTIMATOR,  # ESTIMATOR_OBSERVER or ESTIMATOR_NUMDIFF
    H_K_OD,  # the observer's K_od [1/s] (two columns)
    _H_K_OD_D,
    H_K_OP,  # its K_op [N·m/rad] (two columns)
    _H_K_OP_D,
    H_CUTOFF,  # the differentiator's filter cut-off [rad/s]; NaN: none
    H_GUARD,  # 1: the anti-windup guards the integrator; 0: a plain projection
) = range(11)
N_HEADER = 11
#: the most gains a law may have
N_LAW_GAINS = 20
N_SETTINGS = N_HEADER + N_LAW_GAINS
#: what a law keeps per row (its start, its reference, its records)
N_MEMORY = 12
#: what a law is started from per row (a target, ``F_ref``, ``s*``, a touch point)
N_REFERENCES = 4
MODE_TENDON, MODE_JOINT_TORQUE = 0.0, 1.0
ESTIMATOR_OBSERVER, ESTIMATOR_NUMDIFF = 0.0, 1.0

# -- the finger's constants the laws read (pack_model) ------------------------------
(
    M_L_P,
    M_L_D,
    M_K_P,
    M_K_D,
    M_REST_P,
    M_REST_D,
    M_TENDON_P,  # J_a
    M_TENDON_D,
    M_DIRECTION_P,  # J_a / |J_a|²
    M_DIRECTION_D,
    M_CONTACT_FAR,  # J_c's distal application distance a_d (the fingertip: l_d)
    M_PATH_P,  # the rest path K⁻¹ J_aᵀ [rad/N]
    M_PATH_D,
    M_PATH_SQUARED,  # |K⁻¹ J_aᵀ|²
) = range(14)
N_MODEL = 14


def pack_model(params: Any) -> Array:
    """The finger's constants ``(N_MODEL,)`` the laws read, from a ``FingerParams``."""
    p = params
    row = np.zeros(N_MODEL)
    row[M_L_P], row[M_L_D] = p.l_p, p.l_d
    row[M_K_P], row[M_K_D] = p.k_p, p.k_d
    row[M_REST_P], row[M_REST_D] = p.q_p0, p.q_d0
    row[M_TENDON_P], row[M_TENDON_D] = p.r_p, p.r_d
    squared = p.r_p * p.r_p + p.r_d * p.r_d
    row[M_DIRECTION_P], row[M_DIRECTION_D] = p.r_p / squared, p.r_d / squared
    row[M_CONTACT_FAR] = p.l_d  # the paper's a_d: the fingertip
    path_p, path_d = p.r_p / p.k_p, p.r_d / p.k_d
    row[M_PATH_P], row[M_PATH_D] = path_p, path_d
    row[M_PATH_SQUARED] = path_p * path_p + path_d * path_d
    return row


# -- scalar pieces every law and the analyses share -----------------------------------
@numba.njit(cache=True, inline="always")
def low_pass(previous, measured, span, time_constant):
    """A first-order low-pass filter over ``span`` [s], exact for an input held that long.

    ``previous + (1 − e^{−span/τ}) (measured − previous)``.
    """
    return previous + (1.0 - math.exp(-span / time_constant)) * (measured - previous)


@numba.njit(cache=True, inline="always")
def minimum_jerk_share(elapsed, duration):
    """``s(τ) = 10τ³ − 15τ⁴ + 6τ⁵`` at ``τ = elapsed / duration`` clipped to [0, 1]."""
    tau = min(max(elapsed / duration, 0.0), 1.0)
    return tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau)


@numba.njit(cache=True, inline="always")
def contact_row(model, q_d):
    """``J_cᵀ [0, 1]`` ``(lever_p, lever_d)`` [m]: the joint direction of a fingertip force.

    The paper's contact model: a force perpendicular to the distal link at
    ``a_d`` (the fingertip).
    """
    far = model[M_CONTACT_FAR]
    return far + model[M_L_P] * math.cos(q_d), far


@numba.njit(cache=True, inline="always")
def fingertip(model, q_p, q_d):
    """The fingertip ``p(q)`` [m]."""
    angle = q_p + q_d
    x = model[M_L_P] * math.cos(q_p) + model[M_L_D] * math.cos(angle)
    y = model[M_L_P] * math.sin(q_p) + model[M_L_D] * math.sin(angle)
    return x, y


@numba.njit(cache=True, inline="always")
def tendon_tension(design_p, design_d, model):
    """``J_a τ / |J_a|²`` [N]: the least-squares tension of a torque design (not clipped)."""
    return design_p * model[M_DIRECTION_P] + design_d * model[M_DIRECTION_D]


@numba.njit(cache=True, inline="always")
def tendon_step(design_p, design_d, increment_p, increment_d, bound, guard, model):
    """A torque design through the tendon: ``(unclipped, tension, increment_p, increment_d)``.

    The tension ``clip(J_a τ / |J_a|², 0, F_max)`` and the integrator's
    increment kept along ``J_aᵀ`` and dropped where the tension is clipped and
    it would push further into the bound (``guard``: 0 for a plain projected
    joint-space PID, which winds up on what the tendon cannot act on).
    """
    unclipped = tendon_tension(design_p, design_d, model)
    tension = min(max(unclipped, 0.0), bound)
    increment_p, increment_d = tendon_guard(
        unclipped, increment_p, increment_d, bound, guard, model
    )
    return unclipped, tension, increment_p, increment_d


@numba.njit(cache=True, inline="always")
def tendon_guard(unclipped, increment_p, increment_d, bound, guard, model):
    """The tendon-mode integrator's increment: along ``J_aᵀ``, not into a clipped bound.

    ``unclipped``: the design's unclipped tension [N]; ``guard`` 0: the
    increment as given (a plain projected joint-space PID).
    """
    if guard == 0.0:
        return increment_p, increment_d
    along = tendon_tension(increment_p, increment_d, model)  # the tension it adds
    if (unclipped <= 0.0 and along < 0.0) or (unclipped >= bound and along > 0.0):
        along = 0.0
    return along * model[M_TENDON_P], along * model[M_TENDON_D]


@numba.njit(cache=True)
def tendon_rows(design, increment, unclipped, bound, guard, model, out):
    """The tendon over rows: ``out[i] = (unclipped, tension, increment_p, increment_d)``.

    The unclipped tension of ``design[i]`` (:func:`tendon_step`), or, where
    ``unclipped[i]`` is not NaN, that one given for the guard.
    """
    for i in range(design.shape[0]):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = tendon_step(
            design[i, 0], design[i, 1], increment[i, 0], increment[i, 1], bound,
            guard, model,
        )  # fmt: skip
        if not math.isnan(unclipped[i]):
            out[i, 2], out[i, 3] = tendon_guard(
                unclipped[i], increment[i, 0], increment[i, 1], bound, guard, model
            )


@numba.njit(cache=True, inline="always")
def _clamp(sum_p, sum_d, limit):
    """The integrator scaled so that no entry exceeds ``limit`` (its direction kept)."""
    scale = min(1.0, limit / max(max(abs(sum_p), abs(sum_d)), 1e-300))
    return sum_p * scale, sum_d * scale


# -- the three passes of a control period ---------------------------------------------
@numba.njit(cache=True)
def advance_rows(
    rows,
    t,
    q,
    measured,
    settings,
    estimate,
    last_q,
    last_t,
    torque,
    contact_torque,
    force,
    plant,
    model,
    observer_dt,
    span,
):
    """The estimators of rows ``rows[j]`` to time ``t[j]``, the contact torque and the force.

    The observer integrates over the last period with what acted then (the
    torque applied and the contact torque measured at the last sample, both
    held; the measurement moving linearly to the new one); the differentiator
    takes the difference quotient. ``span[j]`` receives the period [s].

    Args:
        rows: The rows ``(k,)``.
        t: Their times [s] ``(k,)``.
        q: Their measured angles ``(k, 2)`` [rad].
        measured: Their measured forces ``(k,)`` [N].
        settings: Every row's settings ``(N, N_SETTINGS)``.
        estimate: Every row's estimator state ``(N, 4)`` (``[x̂₁, x̂₂]``, or
            the last measurement and the velocity), updated.
        last_q: Every row's last measured angles ``(N, 2)``, updated.
        last_t: Every row's last sample time ``(N,)``, updated.
        torque: The torque each row applied since its last sample ``(N, 2)``.
        contact_torque: The measured contact torque at its last sample, updated.
        force: The force each law reads ``(N,)`` [N], updated.
        plant: The finger's packed parameters ``(1, N_PARAMS)`` (the observer's model).
        model: :func:`pack_model`.
        observer_dt: The observer's largest RK4 step [s].
        span: Out: each row's period ``(k,)`` [s].
    """
    held = np.empty((1, 2))
    for j in range(rows.size):
        i = rows[j]
        s = settings[i]
        elapsed = t[j] - last_t[i]
        span[j] = elapsed
        q_p, q_d = q[j, 0], q[j, 1]
        if s[H_ESTIMATOR] == ESTIMATOR_OBSERVER:
            if elapsed > 0.0:
                steps = max(1, math.ceil(elapsed / observer_dt - 1e-9))
                held[0, 0] = torque[i, 0] + contact_torque[i, 0]
                held[0, 1] = torque[i, 1] + contact_torque[i, 1]
                observer_rk4(
                    estimate[i : i + 1],
                    last_q[i : i + 1],
                    q[j : j + 1],
                    held,
                    plant,
                    s[H_K_OD : H_K_OD + 2],
                    s[H_K_OP : H_K_OP + 2],
                    elapsed / steps,
                    steps,
                )
        else:
            _differentiate(estimate, i, q_p, q_d, elapsed, s[H_CUTOFF])
        last_q[i, 0], last_q[i, 1] = q_p, q_d
        last_t[i] = t[j]
        lever_p, lever_d = contact_row(model, q_d)
        contact_torque[i, 0] = -measured[j] * lever_p
        contact_torque[i, 1] = -measured[j] * lever_d
        time_constant = s[H_FORCE_TIME_CONSTANT]
        if time_constant > 0.0:
            force[i] = low_pass(force[i], measured[j], elapsed, time_constant)
        else:
            force[i] = measured[j]


@numba.njit(cache=True, inline="always")
def _differentiate(estimate, i, q_p, q_d, elapsed, cutoff):
    """The numerical differentiator of row ``i``: a backward difference, filtered (cut-off NaN: raw)."""
    if elapsed > 0.0:
        raw_p = (q_p - estimate[i, 0]) / elapsed
        raw_d = (q_d - estimate[i, 1]) / elapsed
        if math.isnan(cutoff):
            estimate[i, 2], estimate[i, 3] = raw_p, raw_d
        else:
            alpha = elapsed * cutoff / (1.0 + elapsed * cutoff)
            estimate[i, 2] += alpha * (raw_p - estimate[i, 2])
            estimate[i, 3] += alpha * (raw_d - estimate[i, 3])
    estimate[i, 0], estimate[i, 1] = q_p, q_d


@numba.njit
def _law_rows_compiled(
    feedback, rows, t, q, estimate, force, settings, memory, model, out
):
    """:func:`law_rows` of a compiled law (compiled once per law and process)."""
    for j in range(rows.size):
        i = rows[j]
        out[j, 0], out[j, 1], out[j, 2], out[j, 3] = feedback(
            t[j],
            q[j, 0],
            q[j, 1],
            estimate[i, 2],
            estimate[i, 3],
            force[i],
            settings[i, N_HEADER:],
            memory[i],
            model,
        )


@numba.njit
def _start_rows_compiled(start, rows, t, q, force, references, settings, memory, model):
    """:func:`law_start_rows` of a compiled law."""
    for j in range(rows.size):
        i = rows[j]
        start(
            t[j],
            q[j, 0],
            q[j, 1],
            force[i],
            references[j],
            settings[i, N_HEADER:],
            memory[i],
            model,
        )


@numba.njit(cache=True)
def finish_rows(rows, q, span, feedback, settings, torque, integrator, model, action):
    """The design, the actuator and the integrator of rows ``rows[j]``: ``action[j]``.

    ``design = K (y − q_rest) + feedback + ε``. Tendon mode: the tension
    ``clip(J_a τ / |J_a|², 0, F_max)`` (``action[j, 0]``), and the
    integrator's increment kept along ``J_aᵀ`` and dropped where the tension is
    clipped and it would push further into the bound (the guard: a plain
    projected joint-space PID winds up on what the tendon cannot act on).
    Joint-torque mode: the torques clipped to ``±bound`` and a joint's
    increment dropped where its torque is at the bound and it pushes further.
    Both: the integrator clamped by scaling (its direction kept).

    Args:
        rows: The rows ``(k,)``.
        q: Their measured angles ``(k, 2)`` [rad].
        span: Their periods ``(k,)`` [s] (:func:`advance_rows`).
        feedback: The laws' outputs ``(k, 4)``: torque, integrator rate.
        settings: Every row's settings ``(N, N_SETTINGS)``.
        torque: Every row's applied torque ``(N, 2)`` [N·m], written.
        integrator: Every row's integrator ``(N, 2)`` [N·m], updated.
        model: :func:`pack_model`.
        action: Out ``(k, 2)``: the tension (column 0) or the joint torques.
    """
    for j in range(rows.size):
        i = rows[j]
        s = settings[i]
        bound = s[H_BOUND]
        design_p = model[M_K_P] * (q[j, 0] - model[M_REST_P]) + feedback[j, 0]
        design_d = model[M_K_D] * (q[j, 1] - model[M_REST_D]) + feedback[j, 1]
        design_p += integrator[i, 0]
        design_d += integrator[i, 1]
        increment_p, increment_d = span[j] * feedback[j, 2], span[j] * feedback[j, 3]
        if s[H_MODE] == MODE_TENDON:
            _, tension, increment_p, increment_d = tendon_step(
                design_p, design_d, increment_p, increment_d, bound, s[H_GUARD], model
            )
            torque[i, 0] = tension * model[M_TENDON_P]
            torque[i, 1] = tension * model[M_TENDON_D]
            action[j, 0], action[j, 1] = tension, 0.0
        else:
            torque_p = min(max(design_p, -bound), bound)
            torque_d = min(max(design_d, -bound), bound)
            if (design_p >= bound and increment_p > 0.0) or (
                design_p <= -bound and increment_p < 0.0
            ):
                increment_p = 0.0
            if (design_d >= bound and increment_d > 0.0) or (
                design_d <= -bound and increment_d < 0.0
            ):
                increment_d = 0.0
            torque[i, 0], torque[i, 1] = torque_p, torque_d
            action[j, 0], action[j, 1] = torque_p, torque_d
        integrator[i, 0], integrator[i, 1] = _clamp(
            integrator[i, 0] + increment_p,
            integrator[i, 1] + increment_d,
            s[H_INTEGRATOR_LIMIT],
        )


@numba.njit(cache=True)
def begin_rows(
    rows,
    t,
    q,
    measured,
    previous,
    settings,
    estimate,
    last_q,
    last_t,
    torque,
    contact_torque,
    force,
    integrator,
    model,
):
    """Start rows ``rows[j]`` at ``t[j]``: a reset, then the bumpless take-over from ``previous[j]``.

    The reset zeroes the integrator and the applied torque and starts the
    estimator at the measurement (at rest). The take-over, where
    ``previous[j, 0]`` is a mode (``-1``: nothing ran before), carries what
    the previous controller had: its velocity estimate (``previous[j, 1:3]``),
    its filtered force if it filtered (``previous[j, 3]``, ``previous[j, 4]``
    its time constant), and, both in tendon mode, the tension it held
    (``previous[j, 5:7]``: its applied torque): the integrator starts at what
    makes the first tension that one plus the new law's own feedback — the
    held tension less the spring compensation's, along ``J_aᵀ``, clamped.
    Without it, a handover drops the tension a previous integrator held (the
    force controller's, several newtons) in one sample.
    """
    for j in range(rows.size):
        i = rows[j]
        q_p, q_d = q[j, 0], q[j, 1]
        carried = previous[j, 0] >= 0.0
        integrator[i, 0], integrator[i, 1] = 0.0, 0.0
        torque[i, 0], torque[i, 1] = 0.0, 0.0
        lever_p, lever_d = contact_row(model, q_d)
        contact_torque[i, 0] = -measured[j] * lever_p
        contact_torque[i, 1] = -measured[j] * lever_d
        estimate[i, 0], estimate[i, 1] = q_p, q_d
        estimate[i, 2], estimate[i, 3] = 0.0, 0.0
        last_q[i, 0], last_q[i, 1] = q_p, q_d
        last_t[i] = t[j]
        force[i] = measured[j]
        if not carried:
            continue
        estimate[i, 2], estimate[i, 3] = previous[j, 1], previous[j, 2]
        if previous[j, 4] > 0.0:  # the filtered force, not a raw sample
            force[i] = previous[j, 3]
        if previous[j, 0] == MODE_TENDON and settings[i, H_MODE] == MODE_TENDON:
            held = tendon_tension(previous[j, 5], previous[j, 6], model)
            spring = tendon_tension(
                model[M_K_P] * (q_p - model[M_REST_P]),
                model[M_K_D] * (q_d - model[M_REST_D]),
                model,
            )
            carry = held - spring
            integrator[i, 0], integrator[i, 1] = _clamp(
                carry * model[M_TENDON_P],
                carry * model[M_TENDON_D],
                settings[i, H_INTEGRATOR_LIMIT],
            )


# -- laws: what a controller adds to the shared passes -------------------------------
@dataclass(frozen=True, eq=False)
class Law:
    """A control law: its feedback and its start over one row (see the module's signatures).

    Attributes:
        name: The registered name.
        feedback: ``feedback(t, q_p, q_d, v_p, v_d, force, gains, memory, model)``.
        start: ``start(t, q_p, q_d, force, references, gains, memory, model)``.
        gains: The names of its gains, in the order of its gain vector.
        memory: The names of its memory's columns (the first ones; at most
            :data:`N_MEMORY`).
        compiled: Whether both functions are numba-compiled (the fast path);
            otherwise the law runs row by row in Python.
        external: The law's action comes from elsewhere (a trained agent):
            the passes keep its estimator and its contact torque, and
            :func:`law_rows` is not called for it.
    """

    name: str
    feedback: Callable[..., tuple[float, float, float, float]]
    start: Callable[..., None]
    gains: tuple[str, ...]
    memory: tuple[str, ...]
    compiled: bool
    external: bool = False

    def gain_vector(self, values: dict[str, float]) -> Array:
        """The law's gain vector ``(N_LAW_GAINS,)`` from ``{name: value}`` (every gain named)."""
        missing = [name for name in self.gains if name not in values]
        extra = [name for name in values if name not in self.gains]
        if missing or extra:
            raise ValueError(
                f"gains of law {self.name!r} must be exactly {self.gains}, "
                f"missing {missing}, unknown {extra}"
            )
        vector = np.zeros(N_LAW_GAINS)
        for k, name in enumerate(self.gains):
            vector[k] = float(values[name])
        return vector

    def column(self, name: str) -> int:
        """The memory column ``name`` keeps (for the records)."""
        return self.memory.index(name)


#: the registered laws, by name
LAWS: dict[str, Law] = {}


def register_law(
    name: str,
    feedback: Callable[..., tuple[float, float, float, float]],
    start: Callable[..., None],
    gains: Sequence[str],
    memory: Sequence[str] = (),
    *,
    external: bool = False,
    replace: bool = False,
) -> Law:
    """Register a control law by name, so that controllers and the batched runner run it.

    Args:
        name: Its name (what the records say ran).
        feedback: Its feedback over one row (the module's signature); a
            ``numba.njit`` function runs compiled (compile it with
            ``cache=True`` so that each process loads it from disk), a plain
            Python function row by row.
        start: Its start over one row, compiled or not as ``feedback``.
        gains: The names of its gains (at most :data:`N_LAW_GAINS`).
        memory: The names of its memory's columns (at most :data:`N_MEMORY`).
        external: Its action comes from elsewhere (see :class:`Law`).
        replace: Replace a law already registered under ``name``.

    Raises:
        ValueError: If the name is taken (and ``replace`` is false), a
            function is not callable, one is compiled and the other not, or
            there are too many gains or memory columns.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"name must be a non-empty string, got {name!r}")
    if name in LAWS and not (replace or _same_code(LAWS[name].feedback, feedback)):
        raise ValueError(f"a law named {name!r} is registered already (replace=True)")
    for what, function in (("feedback", feedback), ("start", start)):
        if not callable(function):
            raise ValueError(f"{what} must be callable, got {function!r}")
    compiled = [isinstance(f, CPUDispatcher) for f in (feedback, start)]
    if compiled[0] != compiled[1]:
        raise ValueError(
            "feedback and start must both be numba-compiled or both plain Python, "
            f"got compiled={compiled} for law {name!r}"
        )
    gains, memory = tuple(gains), tuple(memory)
    if len(gains) > N_LAW_GAINS or len(memory) > N_MEMORY:
        raise ValueError(
            f"a law has at most {N_LAW_GAINS} gains and {N_MEMORY} memory columns, "
            f"got {len(gains)} and {len(memory)} for {name!r}"
        )
    law = Law(name, feedback, start, gains, memory, compiled[0], external)
    LAWS[name] = law
    return law


def _same_code(a: Any, b: Any) -> bool:
    """Whether two functions are one definition (a module loaded twice: a script and its import)."""
    code_a = getattr(getattr(a, "py_func", a), "__code__", None)
    code_b = getattr(getattr(b, "py_func", b), "__code__", None)
    return (
        code_a is not None
        and code_b is not None
        and (code_a.co_filename, code_a.co_firstlineno, code_a.co_name)
        == (code_b.co_filename, code_b.co_firstlineno, code_b.co_name)
    )


def law_rows(law: Law, rows: Any, t: Any, q: Any, state: ControllerRows) -> Array:
    """Law ``law``'s outputs ``(k, 4)`` for rows ``rows`` at ``t`` and measurement ``q``."""
    out = np.empty((rows.size, 4))
    if law.compiled:
        _law_rows_compiled(
            law.feedback,
            rows,
            t,
            q,
            state.estimate,
            state.force,
            state.settings,
            state.memory,
            state.model,
            out,
        )
        return out
    for j, i in enumerate(rows.tolist()):  # a plain-Python law: row by row
        out[j] = law.feedback(
            float(t[j]),
            float(q[j, 0]),
            float(q[j, 1]),
            float(state.estimate[i, 2]),
            float(state.estimate[i, 3]),
            float(state.force[i]),
            state.settings[i, N_HEADER:],
            state.memory[i],
            state.model,
        )
    return out


def law_start_rows(
    law: Law, rows: Any, t: Any, q: Any, references: Any, state: ControllerRows
) -> None:
    """Law ``law``'s start of rows ``rows`` (after :func:`begin_rows`)."""
    if law.compiled:
        _start_rows_compiled(
            law.start,
            rows,
            t,
            q,
            state.force,
            references,
            state.settings,
            state.memory,
            state.model,
        )
        return
    for j, i in enumerate(rows.tolist()):
        law.start(
            float(t[j]),
            float(q[j, 0]),
            float(q[j, 1]),
            float(state.force[i]),
            references[j],
            state.settings[i, N_HEADER:],
            state.memory[i],
            state.model,
        )


class ControllerRows:
    """The state of ``n`` controllers (one per row) and the finger they control.

    Args:
        n: Rows.
        plant: The finger's packed parameters ``(1, N_PARAMS)`` (the observer's model).
        model: :func:`pack_model` of the same finger.

    Attributes:
        law: Each row's law's name (``""``: none started).
        settings: ``(n, N_SETTINGS)``: the header (``H_*``) and the law's gains.
        estimate: ``(n, 4)``: the estimator's state (``[x̂₁, x̂₂]``).
        last_q: ``(n, 2)``: the last measured angles [rad].
        last_t: ``(n,)``: the last sample's time [s].
        torque: ``(n, 2)``: what the last action applies [N·m].
        contact_torque: ``(n, 2)``: the measured force's, at the last sample [N·m].
        integrator: ``(n, 2)``: ``ε`` [N·m].
        force: ``(n,)``: the (filtered) measured force the law reads [N].
        memory: ``(n, N_MEMORY)``: what each law keeps.
    """

    def __init__(self, n: int, plant: Array, model: Array) -> None:
        """Allocate; no row runs a law yet."""
        self.n = n
        self.plant = np.ascontiguousarray(plant, dtype=np.float64).reshape(1, -1)
        self.model = np.ascontiguousarray(model, dtype=np.float64)
        self.law = [""] * n
        self.settings = np.zeros((n, N_SETTINGS))
        self.estimate = np.zeros((n, 4))
        self.last_q = np.zeros((n, 2))
        self.last_t = np.zeros(n)
        self.torque = np.zeros((n, 2))
        self.contact_torque = np.zeros((n, 2))
        self.integrator = np.zeros((n, 2))
        self.force = np.zeros(n)
        self.memory = np.full((n, N_MEMORY), np.nan)

    def previous(self, rows: npt.NDArray[np.intp]) -> Array:
        """What rows ``rows`` hand over to the controller that starts next (:func:`begin_rows`)."""
        out = np.full((rows.size, 7), -1.0)
        running = np.array([self.law[i] != "" for i in rows.tolist()], dtype=bool)
        if running.any():
            r = rows[running]
            out[running, 0] = self.settings[r, H_MODE]
            out[running, 1:3] = self.estimate[r, 2:4]
            out[running, 3] = self.force[r]
            out[running, 4] = self.settings[r, H_FORCE_TIME_CONSTANT]
            out[running, 5:7] = self.torque[r]
        return out
