"""The batched runner's per-step work, compiled: the controllers, the estimate, the rule's wake.

:mod:`~funnelgrasp.experiments.batch` keeps every episode's state as arrays;
these loops advance them one control period, each row with the arithmetic
its episode has alone, operation by operation:

- :func:`controllers_step` is :meth:`PIDController.update` of each row's
  controller (the observer over the last period, the measured contact
  torque, the kind's law: :func:`~funnelgrasp.controllers.approach.approach_law`
  with its reference, :func:`~funnelgrasp.controllers.force.force_law` with
  its ramp, :func:`~funnelgrasp.controllers.manipulation.manipulation_law`;
  the tendon's map and the integrator's guard and clamp; for an agent in a
  funnel's place, the observer and the contact torque, its tension asked
  after);
- :func:`estimate_step` is :meth:`GraspEstimator.update` of each row;
- :func:`funnel_wake` is the funnel rule's containment tests and its dwell.

The single path computes with numpy on one row. Elementwise numpy agrees with
these scalar operations bit for bit (``sin``, ``cos``, ``sqrt``; the
exponential of a float is Python's ``math.exp`` on both sides); three things
need care, each done here as the single path does it:

- a matrix or dot product of a 2-vector (``q @ d``) goes to BLAS, which on
  hardware with fused multiply-add forms ``fma(a₁, b₁, a₀ b₀)``
  (:func:`dot2`);
- Python's power of a float is the C library's ``pow``; numba calls it for
  an exponent it cannot see at compile time (the exponents are passed in);
- reductions of two numbers (``np.sum``, ``np.linalg.norm`` along an axis)
  are the plain ``a + b``.

``tests/test_batch.py`` checks every episode's record against the single
path, bit for bit.
"""

from __future__ import annotations

import functools
import math

import numba
import numpy as np
from numba import types
from numba.extending import intrinsic

from funnelgrasp.controllers.estimators import observer_rk4

__all__ = [
    "G_DURATION",
    "G_FORCE_TIME_CONSTANT",
    "G_GUARD_HIGH",
    "G_GUARD_LOW",
    "G_INTEGRATOR_LIMIT",
    "G_K_BAND",
    "G_K_BAND_I",
    "G_K_SI",
    "G_K_SP",
    "G_LAW",
    "G_LOWERING",
    "G_RAISING",
    "G_SPEED",
    "LAW_APPROACH",
    "LAW_FORCE",
    "LAW_LEARNED",
    "LAW_MANIPULATE",
    "N_GAINS",
    "N_MODEL",
    "controllers_step",
    "dot2",
    "dots",
    "estimate_step",
    "fma",
    "funnel_wake",
    "record_step",
    "state_features",
]

# the columns of a kind's gains row (``ControllerBank``'s packed ``_Gains``):
# K_p, K_d, K_i, the approach's target and the slide direction are pairs
G_K_P, G_K_D, G_K_I, G_TARGET, G_SLIDE = 0, 2, 4, 6, 8
(
    G_INTEGRATOR_LIMIT,
    G_FORCE_TIME_CONSTANT,
    G_DURATION,
    G_SPEED,  # NaN: no ramp (the minimum-jerk move)
    G_RAISING,  # NaN: a step that way
    G_LOWERING,
    G_K_SP,
    G_K_SI,
    G_K_BAND,
    G_K_BAND_I,
    G_GUARD_LOW,
    G_GUARD_HIGH,
    G_LAW,
) = range(10, 23)
N_GAINS = 23
LAW_APPROACH, LAW_FORCE, LAW_MANIPULATE = 0, 1, 2
#: an agent in a funnel's place: the observer and the contact torque only (the
#: agent's tension is asked after the step's laws)
LAW_LEARNED = 3

# the finger's constants the laws read (``ControllerBank``'s packed model)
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
    M_TENSION_MAX,
    M_CONTACT_FAR,  # J_c's distal application distance (the fingertip)
    M_PATH_P,  # the rest path K⁻¹ J_aᵀ
    M_PATH_D,
    M_PATH_SQUARED,  # |K⁻¹ J_aᵀ|²
) = range(15)
N_MODEL = 15


@intrinsic
def fma(typingctx, a, b, c):
    """``a b + c`` rounded once (the hardware's fused multiply-add)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return sig, codegen


@numba.njit(cache=True, inline="always")
def dot2(a0, a1, b0, b1):
    """``[a₀, a₁] · [b₀, b₁]`` as numpy's product of one row with BLAS: ``fma(a₁, b₁, a₀ b₀)``."""
    return fma(a1, b1, a0 * b0)


@functools.cache
def blas_agrees() -> bool:
    """Whether numpy's product of one row with a 2-vector is :func:`dot2`'s form here.

    With a BLAS that fuses the multiply-add (OpenBLAS on x86-64 with FMA, the
    project's machines) it is; elsewhere the single path's products round
    otherwise, and the batched runner is not used (asked once per process,
    on numbers that tell the two forms apart).
    """
    rng = np.random.default_rng(0)
    rows, vector = rng.normal(size=(256, 2)), rng.normal(size=2)
    numpy_form = np.array([(row[None] @ vector)[0] for row in rows])
    return bool(np.array_equal(numpy_form, dots(rows, vector)))


@numba.njit(cache=True)
def dots(a, b):
    """``a @ b`` of rows ``a`` ``(k, 2)`` and ``b`` ``(2,)``, each as numpy's product of one row."""
    out = np.empty(a.shape[0])
    for k in range(a.shape[0]):
        out[k] = dot2(a[k, 0], a[k, 1], b[0], b[1])
    return out


@numba.njit(cache=True, inline="always")
def _low_pass(previous, measured, span, time_constant):
    """:func:`~funnelgrasp.controllers.base.low_pass`."""
    return previous + (1.0 - math.exp(-span / time_constant)) * (measured - previous)


@numba.njit(cache=True, inline="always")
def _minimum_jerk_share(elapsed, duration, three, two):
    """:func:`~funnelgrasp.controllers.reference.minimum_jerk_share` (``three``, ``two``: 3.0, 2.0)."""
    tau = min(max(elapsed / duration, 0.0), 1.0)
    return math.pow(tau, three) * (10 - 15 * tau + 6 * math.pow(tau, two))


@numba.njit(cache=True, inline="always")
def _contact_row(model, q_d):
    """``J_c``'s distal row ``[a_d + l_p cos q_d, a_d]`` (the fingertip's force's joint direction)."""
    far = model[M_CONTACT_FAR]
    return far + model[M_L_P] * math.cos(q_d), far


@numba.njit(cache=True, inline="always")
def _fingertip(model, q_p, q_d):
    """The fingertip ``p(q)`` [m]."""
    angle = q_p + q_d
    x = model[M_L_P] * math.cos(q_p) + model[M_L_D] * math.cos(angle)
    y = model[M_L_P] * math.sin(q_p) + model[M_L_D] * math.sin(angle)
    return x, y


@numba.njit(cache=True)
def controllers_step(
    rows,
    t,
    q,
    measured,
    mode,
    observer,
    last_q,
    last_t,
    torque,
    contact_torque,
    force,
    integrator,
    started_at,
    q_start,
    force_reference,
    force_start,
    target,
    anchor,
    displacement_start,
    gains,
    model,
    plant,
    K_od,
    K_op,
    observer_dt,
    three,
    two,
    tension_out,
):
    """:meth:`PIDController.update` of episode ``rows[j]`` at time ``t[j]``: tensions into ``tension_out``.

    ``q``, ``measured`` and ``t`` are the rows' (indexed by ``j``); every other
    array is the bank's (indexed by episode), updated in place.
    """
    held = np.empty((1, 2))
    for j in range(rows.size):
        i = rows[j]
        g = gains[mode[i]]
        span = t[j] - last_t[i]
        q_p, q_d = q[j, 0], q[j, 1]
        # the observer, over the last period, with what acted then
        if span > 0.0:
            steps = max(1, math.ceil(span / observer_dt - 1e-9))
            held[0, 0] = torque[i, 0] + contact_torque[i, 0]
            held[0, 1] = torque[i, 1] + contact_torque[i, 1]
            observer_rk4(
                observer[i : i + 1],
                last_q[i : i + 1],
                q[j : j + 1],
                held,
                plant,
                K_od,
                K_op,
                span / steps,
                steps,
            )
        last_q[i, 0], last_q[i, 1] = q_p, q_d
        v_p, v_d = observer[i, 2], observer[i, 3]
        contact_p, contact_d = _contact_row(model, q_d)
        contact_torque[i, 0] = -measured[j] * contact_p
        contact_torque[i, 1] = -measured[j] * contact_d
        law = int(g[G_LAW])
        if law == LAW_LEARNED:
            last_t[i] = t[j]
            tension_out[j] = math.nan
            continue
        if law != LAW_APPROACH:  # the force laws read the force through their filter
            time_constant = g[G_FORCE_TIME_CONSTANT]
            if time_constant > 0:
                force[i] = _low_pass(force[i], measured[j], span, time_constant)
            else:
                force[i] = measured[j]
        if law == LAW_APPROACH:
            start_p, start_d = q_start[i, 0], q_start[i, 1]
            goal_p, goal_d = g[G_TARGET], g[G_TARGET + 1]
            if not math.isnan(g[G_SPEED]):  # the ramp
                delta_p, delta_d = goal_p - start_p, goal_d - start_d
                length = math.sqrt(delta_p * delta_p + delta_d * delta_d)
                travelled = g[G_SPEED] * max(t[j] - started_at[i], 0.0)
                share = min(1.0, travelled / max(length, 1e-300))
                ref_p = start_p + share * delta_p
                ref_d = start_d + share * delta_d
            else:  # the minimum-jerk move
                share = _minimum_jerk_share(
                    t[j] - started_at[i], g[G_DURATION], three, two
                )
                ref_p = start_p + share * (goal_p - start_p)
                ref_d = start_d + share * (goal_d - start_d)
            error_p, error_d = q_p - ref_p, q_d - ref_d
            feedback_p = -g[G_K_P] * error_p - g[G_K_D] * v_p
            feedback_d = -g[G_K_P + 1] * error_d - g[G_K_D + 1] * v_d
            rate_p = -g[G_K_I] * error_p
            rate_d = -g[G_K_I + 1] * error_d
        else:
            norm = math.sqrt(contact_p * contact_p + contact_d * contact_d)
            normal_p, normal_d = contact_p / norm, contact_d / norm
            if law == LAW_FORCE:
                reference = force_reference[i]
                raising, lowering = g[G_RAISING], g[G_LOWERING]
                if not (math.isnan(raising) and math.isnan(lowering)):  # the ramp
                    elapsed = max(t[j] - started_at[i], 0.0)
                    up = math.inf if math.isnan(raising) else raising * elapsed
                    down = math.inf if math.isnan(lowering) else lowering * elapsed
                    start = force_start[i]
                    reference = start + min(max(reference - start, -down), up)
                force_error = force[i] - reference
                error_p, error_d = force_error * normal_p, force_error * normal_d
                feedback_p = -g[G_K_P] * error_p - g[G_K_D] * v_p
                feedback_d = -g[G_K_P + 1] * error_d - g[G_K_D + 1] * v_d
                rate_p = -g[G_K_I] * error_p
                rate_d = -g[G_K_I + 1] * error_d
                along = rate_p * normal_p + rate_d * normal_d
                rate_p, rate_d = along * normal_p, along * normal_d
            else:  # LAW_MANIPULATE
                slide_x, slide_y = g[G_SLIDE], g[G_SLIDE + 1]
                tip_x, tip_y = _fingertip(model, q_p, q_d)
                displacement = dot2(
                    tip_x - anchor[i, 0], tip_y - anchor[i, 1], slide_x, slide_y
                )
                if g[G_DURATION] > 0:
                    share = _minimum_jerk_share(
                        t[j] - started_at[i], g[G_DURATION], three, two
                    )
                    begin = displacement_start[i]
                    reference = begin + share * (target[i] - begin)
                else:
                    reference = target[i]
                error = displacement - reference
                # g = Jᵀ d, J the fingertip's Jacobian (columns q_p, q_d)
                angle = q_p + q_d
                column_d_x = model[M_L_D] * -math.sin(angle)
                column_d_y = model[M_L_D] * math.cos(angle)
                column_p_x = model[M_L_P] * -math.sin(q_p) + column_d_x
                column_p_y = model[M_L_P] * math.cos(q_p) + column_d_y
                push_p = column_p_x * slide_x + column_p_y * slide_y
                push_d = column_d_x * slide_x + column_d_y * slide_y
                value = force[i]
                outside = value - min(max(value, g[G_GUARD_LOW]), g[G_GUARD_HIGH])
                k_sp, k_band = g[G_K_SP], g[G_K_BAND]
                feedback_p = (
                    -k_sp * error * push_p
                    - g[G_K_D] * v_p
                    - k_band * outside * normal_p
                )
                feedback_d = (
                    -k_sp * error * push_d
                    - g[G_K_D + 1] * v_d
                    - k_band * outside * normal_d
                )
                k_si, k_band_i = g[G_K_SI], g[G_K_BAND_I]
                rate_p = -k_si * error * push_p - k_band_i * outside * normal_p
                rate_d = -k_si * error * push_d - k_band_i * outside * normal_d
        # the elasticity compensation, the feedback and the integrator, to the tendon
        design_p = model[M_K_P] * (q_p - model[M_REST_P]) + feedback_p
        design_d = model[M_K_D] * (q_d - model[M_REST_D]) + feedback_d
        design_p += integrator[i, 0]
        design_d += integrator[i, 1]
        last_t[i] = t[j]
        direction_p, direction_d = model[M_DIRECTION_P], model[M_DIRECTION_D]
        unclipped = dot2(design_p, design_d, direction_p, direction_d)
        tension_max = model[M_TENSION_MAX]
        tension = min(max(unclipped, 0.0), tension_max)
        # the integrator grows along J_aᵀ only, and not further into a bound
        along = dot2(span * rate_p, span * rate_d, direction_p, direction_d)
        if (unclipped <= 0.0 and along < 0.0) or (
            unclipped >= tension_max and along > 0.0
        ):
            along = 0.0
        tendon_p, tendon_d = model[M_TENDON_P], model[M_TENDON_D]
        torque[i, 0], torque[i, 1] = tension * tendon_p, tension * tendon_d
        sum_p = integrator[i, 0] + along * tendon_p
        sum_d = integrator[i, 1] + along * tendon_d
        scale = min(
            1.0, g[G_INTEGRATOR_LIMIT] / max(max(abs(sum_p), abs(sum_d)), 1e-300)
        )
        integrator[i, 0], integrator[i, 1] = sum_p * scale, sum_d * scale
        tension_out[j] = tension


@numba.njit(cache=True, inline="always")
def _pose_features(model, q_p, q_d):
    """:meth:`GraspEstimator.pose_features` of one pose: ``(rest tension [N], off path [rad])``."""
    rest_tension = (
        dot2(
            q_p - model[M_REST_P],
            q_d - model[M_REST_D],
            model[M_PATH_P],
            model[M_PATH_D],
        )
        / model[M_PATH_SQUARED]
    )
    off_p = q_p - (model[M_REST_P] + rest_tension * model[M_TENDON_P] / model[M_K_P])
    off_d = q_d - (model[M_REST_D] + rest_tension * model[M_TENDON_D] / model[M_K_D])
    return rest_tension, math.sqrt(off_p * off_p + off_d * off_d)


@numba.njit(cache=True)
def state_features(q, qdot, model, out):
    """The true state's pose features and speed ``out`` ``(k, 3)``, each row as one state alone.

    ``(rest tension [N], off path [rad], |q̇| [rad/s])``: ``pose_features`` of
    the pose and the norm of the velocity (numpy's of one ``(2,)`` row: BLAS's
    dot of it with itself).
    """
    for i in range(q.shape[0]):
        out[i, 0], out[i, 1] = _pose_features(model, q[i, 0], q[i, 1])
        out[i, 2] = math.sqrt(dot2(qdot[i, 0], qdot[i, 1], qdot[i, 0], qdot[i, 1]))


@numba.njit(cache=True)
def estimate_step(
    t,
    obs,
    columns,
    velocity,
    last_t,
    force,
    speed,
    touch_point,
    free_q,
    free_age,
    model,
    slide,
    force_time_constant,
    speed_time_constant,
    touch_force,
    estimate,
):
    """:meth:`GraspEstimator.update` of every episode: ``estimate`` ``(N, 11)`` in place.

    Args (per episode ``i``): ``t`` its time [s]; ``obs`` its observation,
    read at ``columns``: ``q``'s first, the force, ``F_ref``, ``s*``, the
    manipulation flag and the first phase flag (``-1`` for the last two: a
    task without phases); ``velocity`` its controller's estimate (speed 0 at
    its first sample, ``last_t`` NaN); the filters' state ``last_t``,
    ``force``, ``speed``, the touch point (NaN before one), the newest free
    pose and its age, updated in place.
    """
    q_column, force_column, reference_column, target_column = columns[:4]
    manipulating_column, phase_column = columns[4], columns[5]
    for i in range(t.size):
        q = obs[i, q_column : q_column + 2]
        measured = obs[i, force_column]
        q_p, q_d = q[0], q[1]
        first = math.isnan(last_t[i])
        if first:
            force[i] = measured
            speed[i] = 0.0
        else:
            v_p, v_d = velocity[i, 0], velocity[i, 1]
            # the norm of the (1, 2) estimate: BLAS's dot of it with itself
            now = math.sqrt(dot2(v_p, v_d, v_p, v_d))
            span = t[i] - last_t[i]
            force[i] = _low_pass(force[i], measured, span, force_time_constant)
            speed[i] = _low_pass(speed[i], now, span, speed_time_constant)
        last_t[i] = t[i]
        if force[i] <= touch_force:
            free_q[i, 0], free_q[i, 1] = q_p, q_d
            free_age[i] = 0.0
        else:
            free_age[i] += 1.0
        rest_tension, off_path = _pose_features(model, q_p, q_d)
        travel = 0.0
        if not math.isnan(touch_point[i, 0]):
            tip_x, tip_y = _fingertip(model, q_p, q_d)
            travel = dot2(
                tip_x - touch_point[i, 0], tip_y - touch_point[i, 1], slide[0], slide[1]
            )
        manipulating = past_approach = 0.0
        if manipulating_column >= 0:
            manipulating = obs[i, manipulating_column]
            # the stabilize or the manipulate phase
            later = max(obs[i, phase_column + 1], obs[i, phase_column + 2])
            past_approach = 1.0 if later > 0.5 else 0.0
        reference, target = obs[i, reference_column], obs[i, target_column]
        row = estimate[i]
        row[0] = rest_tension
        row[1] = off_path
        row[2] = speed[i]
        row[3] = force[i]
        row[4] = travel
        row[5] = reference
        row[6] = target
        row[7] = manipulating
        row[8] = past_approach
        row[9] = force[i] - reference
        row[10] = travel - target


@numba.njit(cache=True)
def _violation(estimate, i, low, high, margin, scale):
    """:meth:`FunnelSupervisor.violation` of row ``i`` for one funnel's shrunk box and margin."""
    worst = -math.inf
    for f in range(estimate.shape[1]):
        slack = min(estimate[i, f] - low[f], high[f] - estimate[i, f])
        # a bound without margin is a condition, not a distance
        if slack < 0 and margin[f] == 0 and math.isfinite(slack):
            return math.inf
        worst = max(worst, -slack / scale[f])
    return worst


@numba.njit(cache=True, inline="always")
def _inside(estimate, i, low, high):
    """Whether row ``i`` lies in the box ``[low, high]`` (``contains``'s test)."""
    for f in range(estimate.shape[1]):  # noqa: SIM110 (numba: no generator in all())
        if not (low[f] <= estimate[i, f] <= high[f]):
            return False
    return True


@numba.njit(cache=True)
def _nearest_is_clearly_nearer(estimate, i, a, low, high, margins, scale, band):
    """Rule 5 (no domain holds row ``i``): whether the nearest funnel replaces ``a``."""
    nearest, least = 0, math.inf
    for k in range(low.shape[0]):
        v = _violation(estimate, i, low[k], high[k], margins[k], scale)
        if k == 0 or v < least:  # the first of the least, as argmin
            nearest, least = k, v
    if nearest == a:
        return False
    mine = _violation(estimate, i, low[a], high[a], margins[a], scale)
    return not mine <= least + 1.0 + band


@numba.njit(cache=True)
def funnel_wake(
    estimate,
    active,
    running,
    first,
    t,
    own_low,
    own_high,
    entry_low,
    entry_high,
    margins,
    scale,
    entry_band,
    dwell,
    candidate,
    candidate_since,
    wake,
):
    """The rows where the funnel rule switches now: ``wake`` in place; its dwell counted here.

    A row is asked (:meth:`FunnelSupervisor._decide`) at its episode's first
    sample, where the active funnel's domain does not hold its estimate and
    another's does (a fall back, or a take-over), where no domain holds it
    and the nearest funnel is clearly nearer than the active one (rule 5's
    hysteresis), and where a higher funnel's domain has held it with the
    entry band for the dwell. Elsewhere the rule keeps the active funnel;
    what it records meanwhile, the candidate (the highest funnel entered)
    and since when, is done here as it does it.

    Args:
        estimate: Every row's estimate ``(N, 11)`` (a row with a NaN is asked).
        active: The running funnel of each row ``(N,)``.
        running: Which rows run ``(N,)``.
        first: Which rows are at their episode's first sample ``(N,)``.
        t: Each row's time [s] ``(N,)``.
        own_low: ``(F, F, 11)``: funnel ``k``'s domain while ``a`` runs (low).
        own_high: Its high bounds.
        entry_low: As ``own_low`` with the entry band.
        entry_high: As ``own_high`` with the entry band.
        margins: ``(F, F, 11)``: funnel ``k``'s margin while ``a`` runs.
        scale: The features' scale of a violation ``(11,)``.
        entry_band: The rule's entry band [-].
        dwell: The rule's dwell [s].
        candidate: Each row's candidate funnel (-1: none), updated.
        candidate_since: Since when [s], updated.
        wake: The rows to ask, written.
    """
    for i in range(estimate.shape[0]):
        wake[i] = False
        if not running[i]:
            continue
        if first[i] or np.isnan(estimate[i]).any():
            wake[i] = True
            continue
        a = active[i]
        low, high = own_low[a], own_high[a]
        top = -1
        others = False  # another funnel's domain holds the estimate
        for k in range(low.shape[0]):
            if k == a or not _inside(estimate, i, low[k], high[k]):
                continue
            others = True
            if k > a and _inside(estimate, i, entry_low[a, k], entry_high[a, k]):
                top = k
        if not _inside(estimate, i, low[a], high[a]):
            candidate[i] = -1
            wake[i] = others or _nearest_is_clearly_nearer(
                estimate, i, a, low, high, margins[a], scale, entry_band
            )
            continue
        if top < 0:
            candidate[i] = -1
            continue
        if top != candidate[i]:
            candidate[i], candidate_since[i] = top, t[i]
        wake[i] = not (t[i] - candidate_since[i] + 1e-12 < dwell)


@numba.njit(cache=True)
def record_step(
    running,
    force,
    time,
    applied,
    phase,
    touch_force,
    bound,
    control_dt,
    stabilize,
    contact_at,
    peak,
    effort,
    force_reference,
    errors,
    count,
):
    """After a step: ``run_episode``'s metrics of every running episode, in place.

    The first true touch's time (``contact_at``, NaN before), the peak force,
    the control effort ``∑ (a / a_max)² dt`` and, in the phase ``stabilize``
    (``-1``: a task without phases), ``|F − F_ref|`` into each row of the ring
    ``errors`` (``count`` written so far).
    """
    window = errors.shape[1]
    for i in range(running.size):
        if not running[i]:
            continue
        value = force[i]
        if math.isnan(contact_at[i]) and value > touch_force:
            contact_at[i] = time[i]
        peak[i] = max(peak[i], value)
        share = 0.0
        for k in range(applied.shape[1]):  # numpy's sum of the squares
            scaled = np.float64(applied[i, k]) / bound
            share += scaled * scaled
        effort[i] += share * control_dt
        if stabilize >= 0 and phase[i] == stabilize:
            errors[i, count[i] % window] = abs(value - force_reference[i])
            count[i] += 1
