"""The compiled per-step task logic: measurement, reward terms, termination, observation.

One call (:func:`step_serial`, or :func:`step_parallel` for large batches) steps every env
has advanced, so a single env pays a few microseconds per step and a vector
env of 1024 pays no Python loop. Per-env task state lives in one array with
the named columns ``S_*``; outputs in one array with the columns ``O_*``
(one dispatch with few arguments is what keeps a single step cheap).
"""

from __future__ import annotations

import numba
import numpy as np

from funnelgrasp.plant import kernel
from funnelgrasp.plant.energy import ENERGY_TOLERANCE, input_work, stored_energy
from funnelgrasp.plant.sensors import N_SENSOR_CONFIG, read_one
from funnelgrasp.tasks import (
    OBS_FORCE,
    OBS_FORCE_REFERENCE,
    OBS_PHASE,
    OBS_Q_D,
    OBS_Q_P,
    OBS_TARGET,
    OBS_VELOCITY,
)

__all__ = [
    "B_ACTION_HIGH",
    "B_ACTION_LOW",
    "B_OBS_HIGH",
    "B_OBS_LOW",
    "C_DT",
    "C_ENERGY_FLOOR",
    "C_LAST_PHASE",
    "C_LIMITS",
    "C_NOISE",
    "C_N_SUBSTEPS",
    "C_OBSERVE_VELOCITY",
    "C_SUBSTEP",
    "C_TENDON",
    "C_WEIGHTS",
    "FORCE_CAP",
    "GAP_CAP",
    "GAP_SCALE",
    "L_APPROACH_DWELL",
    "L_BAND_HIGH",
    "L_BAND_LOW",
    "L_DWELL",
    "L_FORCE_TOL",
    "L_IMPACT",
    "L_LOST",
    "L_POSITION_TOL",
    "L_QD_HIGH",
    "L_QD_LOW",
    "L_QP_HIGH",
    "L_QP_LOW",
    "L_SAFETY",
    "L_TOUCH",
    "N_CONFIG",
    "N_OUTPUTS",
    "N_TASK_STATE",
    "O_FORCE",
    "O_Q_D",
    "O_Q_P",
    "O_REASON",
    "O_REWARD",
    "POSITION_CAP",
    "POSITION_SCALE",
    "R_DIVERGED",
    "R_FORCE_LIMIT",
    "R_IMPACT",
    "R_JOINT_LIMIT",
    "R_LOST_CONTACT",
    "R_NONE",
    "R_SUCCESS",
    "S_CREATED",
    "S_CREATED_LOW",
    "S_DWELL",
    "S_ENERGY",
    "S_ENERGY_SCALE",
    "S_FORCE_REFERENCE",
    "S_LOST",
    "S_PEAK_FORCE",
    "S_PHASE",
    "S_Q_D_START",
    "S_Q_P_START",
    "S_SINE_PHASE",
    "S_STEPS",
    "S_TARGET",
    "W_BAND",
    "W_CTRL",
    "W_DISTANCE",
    "W_FAILURE",
    "W_FORCE",
    "W_IMPACT",
    "W_POSITION",
    "W_SUCCESS",
    "assemble_observation",
    "begin_balance",
    "begin_episodes",
    "finish_one",
    "finish_step",
    "measure",
    "measure_one",
    "observe_row",
    "prepare_inputs",
    "prepare_inputs_masked",
    "step_parallel",
    "step_parallel_masked",
    "step_serial",
    "step_serial_masked",
]


# task-state columns
(
    S_PHASE,
    S_FORCE_REFERENCE,
    S_TARGET,
    S_PEAK_FORCE,
    S_DWELL,
    S_LOST,
    S_SINE_PHASE,
    S_STEPS,
    S_ENERGY,
    S_CREATED,
    S_CREATED_LOW,
    S_ENERGY_SCALE,
    S_Q_P_START,
    S_Q_D_START,
) = range(14)
N_TASK_STATE = 14
# output columns: the kernel's contact outputs first, then these
(O_Q_P, O_Q_D, O_FORCE, O_REWARD, O_REASON) = range(
    kernel.N_CONTACT_OUTPUTS, kernel.N_CONTACT_OUTPUTS + 5
)
N_OUTPUTS = kernel.N_CONTACT_OUTPUTS + 5
# configuration vector: the sensors (plant.sensors), limits (14), weights (8), then these
C_NOISE = 0
C_LIMITS = N_SENSOR_CONFIG
(
    L_TOUCH,
    L_IMPACT,
    L_FORCE_TOL,
    L_POSITION_TOL,
    L_BAND_LOW,
    L_BAND_HIGH,
    L_DWELL,
    L_LOST,
    L_SAFETY,
    L_QP_LOW,
    L_QP_HIGH,
    L_QD_LOW,
    L_QD_HIGH,
    L_APPROACH_DWELL,
) = range(C_LIMITS, C_LIMITS + 14)
(W_DISTANCE, W_IMPACT, W_FORCE, W_POSITION, W_BAND, W_CTRL, W_SUCCESS, W_FAILURE) = (
    range(8)
)
C_WEIGHTS = C_LIMITS + 14
(
    C_DT,
    C_LAST_PHASE,
    C_OBSERVE_VELOCITY,
    C_TENDON,
    C_SUBSTEP,
    C_N_SUBSTEPS,
    C_ENERGY_FLOOR,
) = range(C_WEIGHTS + 8, C_WEIGHTS + 15)
N_CONFIG = C_WEIGHTS + 15
# rows of the bounds array: action low/high, observation low/high (zero-padded)
(B_ACTION_LOW, B_ACTION_HIGH, B_OBS_LOW, B_OBS_HIGH) = range(4)
# termination codes, in the order of TERMINATION_REASONS
(
    R_NONE,
    R_SUCCESS,
    R_JOINT_LIMIT,
    R_FORCE_LIMIT,
    R_IMPACT,
    R_LOST_CONTACT,
    R_DIVERGED,
) = range(7)
#: [m] approach: the gap that costs one unit of reward per second, and its cap
GAP_SCALE = 0.05
GAP_CAP = 0.2
#: [m] manipulate: the position error that costs one unit per second, and its cap
POSITION_SCALE = 0.01
POSITION_CAP = 0.05
#: [N] cap of every force error in the reward
FORCE_CAP = 5.0
_EPS = 1e-12


@numba.njit(cache=True, inline="always")
def measure_one(x, p, task, keys, config, out, i):
    """Contact forces and noisy sensor readings of env ``i`` (after a reset or step)."""
    kernel.contact_one(x, p, out, i)
    counter = np.int64(task[i, S_STEPS])
    q_p, q_d, force = read_one(
        x[i, 0],
        x[i, 1],
        out[i, kernel.C_FINGERTIP_FORCE],
        counter * config[C_DT],
        keys[i],
        counter,
        task[i, S_SINE_PHASE],
        config,
        C_NOISE,
    )
    out[i, O_Q_P] = q_p
    out[i, O_Q_D] = q_d
    out[i, O_FORCE] = force


@numba.njit(cache=True)
def measure(x, p, task, keys, config, out):
    """:func:`measure_one` for every env."""
    for i in range(x.shape[0]):
        measure_one(x, p, task, keys, config, out, i)


@numba.njit(cache=True, inline="always")
def _record_balance(x, task, energy, i):
    """Store env ``i``'s energy and joint angles: the next step's balance starts here."""
    task[i, S_ENERGY] = energy
    task[i, S_Q_P_START] = x[i, 0]
    task[i, S_Q_D_START] = x[i, 1]


@numba.njit(cache=True, inline="always")
def _begin_balance_one(x, p, task, out, config, i):
    """Start env ``i``'s energy balance (after its reset's :func:`measure_one`)."""
    energy = stored_energy(x, p, out, i)
    task[i, S_CREATED] = 0.0
    task[i, S_CREATED_LOW] = 0.0
    task[i, S_ENERGY_SCALE] = max(config[C_ENERGY_FLOOR], energy)
    _record_balance(x, task, energy, i)


@numba.njit(cache=True)
def begin_balance(x, p, task, out, config, indices):
    """Start the energy balance of the envs ``indices`` (after their reset's :func:`measure`)."""
    for k in range(indices.shape[0]):
        _begin_balance_one(x, p, task, out, config, indices[k])


@numba.njit(cache=True, inline="always")
def _check_balance(x, p, status, applied, task, config, out, i):
    """Flag env ``i`` as diverged if its step created energy (plant.energy).

    ``S_CREATED`` accumulates the energy gained beyond the inputs' work since
    the reset; ``S_CREATED_LOW`` is its lowest value before this step, so
    their difference is the most gained over any stretch that ends now
    (dissipation earlier in the episode cannot hide a gain later). It may not
    exceed ``ENERGY_TOLERANCE`` of the episode's energy scale. A plant with
    nothing to dissipate (no joint damping, no object) must also not lose
    more than that: its balance is an equality.
    """
    if status[i] != kernel.STATUS_OK:
        return
    energy = stored_energy(x, p, out, i)
    q_p0, q_d0 = task[i, S_Q_P_START], task[i, S_Q_D_START]
    if config[C_TENDON] != 0.0:
        work = input_work(q_p0, q_d0, x, applied[i, 0], 0.0, 0.0, p, i)
    else:
        work = input_work(q_p0, q_d0, x, 0.0, applied[i, 0], applied[i, 1], p, i)
    created = task[i, S_CREATED] + (energy - task[i, S_ENERGY]) - work
    low = task[i, S_CREATED_LOW]
    scale = max(task[i, S_ENERGY_SCALE], energy)
    row = i if p.shape[0] > 1 else 0
    conservative = (
        p[row, kernel.P_D_P] == 0.0
        and p[row, kernel.P_D_D] == 0.0
        and p[row, kernel.P_HAS_OBJECT] == 0.0
    )
    allowed = ENERGY_TOLERANCE * scale
    # not (a <= b): a NaN energy fails too
    if not (created - low <= allowed) or (conservative and not -created <= allowed):
        status[i] = kernel.STATUS_DIVERGED
    task[i, S_CREATED] = created
    task[i, S_CREATED_LOW] = min(low, created)
    task[i, S_ENERGY_SCALE] = scale
    _record_balance(x, task, energy, i)


@numba.njit(cache=True, inline="always")
def _failure(q_p, q_d, status, proximal_force, force, lim):
    """The failure code of a state, or ``R_NONE``."""
    if status != kernel.STATUS_OK:
        return R_DIVERGED
    if max(proximal_force, force) > lim[L_SAFETY]:
        return R_FORCE_LIMIT
    if not (
        lim[L_QP_LOW] <= q_p <= lim[L_QP_HIGH]
        and lim[L_QD_LOW] <= q_d <= lim[L_QD_HIGH]
    ):
        return R_JOINT_LIMIT
    return R_NONE


@numba.njit(cache=True, inline="always")
def _approach_shaping(i, force, dt, config, out, terms):
    """Write env ``i``'s approach shaping terms: the gap to the object and the impact.

    The deeper link's gap [m] and the fingertip force above the impact limit
    [N], each capped, as rates per second times the control period ``dt`` [s].
    """
    lim = config  # the limits and weights are columns of config, read in place
    deepest = max(
        out[i, kernel.C_PENETRATION],
        out[i, kernel.CONTACT_PER_LINK + kernel.C_PENETRATION],
    )
    gap = min(max(-deepest, 0.0), GAP_CAP)
    terms[i, W_DISTANCE] = -config[C_WEIGHTS + W_DISTANCE] * gap / GAP_SCALE * dt
    excess = min(max(force - lim[L_IMPACT], 0.0), FORCE_CAP)
    terms[i, W_IMPACT] = -config[C_WEIGHTS + W_IMPACT] * excess * dt


@numba.njit(cache=True, inline="always")
def _stabilize_shaping(i, force, dt, task, config, terms):
    """Write env ``i``'s stabilization shaping term; return its force error [N].

    The error of the fingertip force against the reference, capped, as a
    rate per second times the control period ``dt`` [s].
    """
    error = abs(force - task[i, S_FORCE_REFERENCE])
    terms[i, W_FORCE] = -config[C_WEIGHTS + W_FORCE] * min(error, FORCE_CAP) * dt
    return error


@numba.njit(cache=True, inline="always")
def _manipulate_shaping(i, x, force, dt, task, config, terms):
    """Write env ``i``'s manipulation shaping terms; return ``(error, outside)``.

    The object's position error [m] against the target and the force outside
    the band [N], each capped, as rates per second times the control period
    ``dt`` [s].
    """
    lim = config  # the limits and weights are columns of config, read in place
    error = abs(x[i, 4] - task[i, S_TARGET])
    terms[i, W_POSITION] = (
        -config[C_WEIGHTS + W_POSITION] * min(error, POSITION_CAP) / POSITION_SCALE * dt
    )
    outside = max(lim[L_BAND_LOW] - force, 0.0) + max(force - lim[L_BAND_HIGH], 0.0)
    terms[i, W_BAND] = -config[C_WEIGHTS + W_BAND] * min(outside, FORCE_CAP) * dt
    return error, outside


@numba.njit(cache=True, inline="always")
def _score(i, x, status, effort, task, config, out, terms):
    """Update env ``i``'s task state, write its reward terms, return its termination code.

    Shaping terms are rates per second times the control period, each capped,
    so a whole episode's shaping is bounded (about 5 per second at most) and a
    failure (−100 by default) always costs more than any run that does not fail.
    """
    # config is read in place (no slices: see plant.sensors.read_one)
    lim = config
    dt = config[C_DT]
    for k in range(terms.shape[1]):
        terms[i, k] = 0.0
    terms[i, W_CTRL] = -config[C_WEIGHTS + W_CTRL] * effort * dt
    force = out[i, kernel.C_FINGERTIP_FORCE]
    code = _failure(x[i, 0], x[i, 1], status[i], out[i, kernel.C_NORMAL], force, lim)
    touching = force > lim[L_TOUCH]
    task[i, S_PEAK_FORCE] = max(task[i, S_PEAK_FORCE], force)
    completed = False
    phase = task[i, S_PHASE]
    # the phases' timers are updated here: a helper that branched on task or
    # config would count their references on every step
    if phase == 0.0:
        _approach_shaping(i, force, dt, config, out, terms)
        task[i, S_DWELL] = task[i, S_DWELL] + dt if touching else 0.0
        if task[i, S_PEAK_FORCE] > lim[L_IMPACT] and code == R_NONE:
            code = R_IMPACT
        completed = task[i, S_DWELL] >= lim[L_APPROACH_DWELL] - _EPS
    elif phase == 1.0:
        error = _stabilize_shaping(i, force, dt, task, config, terms)
        inside = error <= max(lim[L_FORCE_TOL], 0.1 * task[i, S_FORCE_REFERENCE])
        task[i, S_DWELL] = task[i, S_DWELL] + dt if inside else 0.0
        completed = task[i, S_DWELL] >= lim[L_DWELL] - _EPS
    elif phase == 2.0:
        error, outside = _manipulate_shaping(i, x, force, dt, task, config, terms)
        task[i, S_LOST] = task[i, S_LOST] + dt if not touching else 0.0
        if task[i, S_LOST] >= lim[L_LOST] - _EPS and code == R_NONE:
            code = R_LOST_CONTACT
        inside = error <= lim[L_POSITION_TOL] and outside == 0.0
        task[i, S_DWELL] = task[i, S_DWELL] + dt if inside else 0.0
        completed = task[i, S_DWELL] >= lim[L_DWELL] - _EPS
    if code != R_NONE:  # a failure: no bonus, no next phase
        terms[i, W_FAILURE] = -config[C_WEIGHTS + W_FAILURE]
    elif completed:
        terms[i, W_SUCCESS] = config[C_WEIGHTS + W_SUCCESS]
        if phase == config[C_LAST_PHASE]:
            code = R_SUCCESS
        else:  # the next phase of the full task starts now
            task[i, S_PHASE] = phase + 1.0
            task[i, S_DWELL] = 0.0
            task[i, S_PEAK_FORCE] = 0.0
    return code


@numba.njit(cache=True, inline="always")
def observe_row(x, task, out, config, bounds, obs, i):
    """Write env ``i``'s clipped float32 observation into ``obs[i]``."""
    obs[i, OBS_Q_P] = out[i, O_Q_P]
    obs[i, OBS_Q_D] = out[i, O_Q_D]
    obs[i, OBS_FORCE] = out[i, O_FORCE]
    obs[i, OBS_FORCE_REFERENCE] = task[i, S_FORCE_REFERENCE]
    obs[i, OBS_TARGET] = task[i, S_TARGET]
    for k in range(3):
        obs[i, OBS_PHASE + k] = 1.0 if task[i, S_PHASE] == k else 0.0
    if config[C_OBSERVE_VELOCITY] != 0.0:
        obs[i, OBS_VELOCITY] = x[i, 2]
        obs[i, OBS_VELOCITY + 1] = x[i, 3]
    for k in range(obs.shape[1]):
        obs[i, k] = min(max(obs[i, k], bounds[B_OBS_LOW, k]), bounds[B_OBS_HIGH, k])


@numba.njit(cache=True)
def begin_episodes(
    indices,
    q,
    qdot,
    force_reference,
    target,
    noise_key,
    noise_phase,
    start_phase,
    x,
    p,
    status,
    task,
    keys,
    config,
    bounds,
    applied,
    out,
    terms,
    obs,
):
    """Start the episodes of the envs ``indices`` (row ``k`` of the starts for env ``indices[k]``).

    Writes each env's start state, references and noise stream, clears its
    clock, flags, terms and action, then measures it, starts its energy
    balance and observes it: one call for all the envs a reset starts (their
    parameter rows ``p`` already written).
    """
    for k in range(indices.shape[0]):
        i = indices[k]
        for j in range(x.shape[1]):
            x[i, j] = 0.0
        x[i, 0], x[i, 1] = q[k, 0], q[k, 1]
        x[i, 2], x[i, 3] = qdot[k, 0], qdot[k, 1]
        status[i] = kernel.STATUS_OK
        for j in range(task.shape[1]):
            task[i, j] = 0.0
        task[i, S_PHASE] = start_phase
        task[i, S_FORCE_REFERENCE] = force_reference[k]
        task[i, S_TARGET] = target[k]
        task[i, S_SINE_PHASE] = noise_phase[k]
        keys[i] = noise_key[k]
        for j in range(terms.shape[1]):
            terms[i, j] = 0.0
        for j in range(out.shape[1]):
            out[i, j] = 0.0
        for j in range(applied.shape[1]):
            applied[i, j] = 0.0
        measure_one(x, p, task, keys, config, out, i)
        _begin_balance_one(x, p, task, out, config, i)
        observe_row(x, task, out, config, bounds, obs, i)


@numba.njit(cache=True)
def assemble_observation(x, task, out, config, bounds, obs):
    """:func:`observe_row` for every env."""
    for i in range(obs.shape[0]):
        observe_row(x, task, out, config, bounds, obs, i)


@numba.njit(cache=True, inline="always")
def finish_one(x, p, status, applied, task, keys, config, bounds, out, terms, obs, i):
    """After the physics, env ``i``: count the step, measure, score, observe."""
    task[i, S_STEPS] += 1.0
    measure_one(x, p, task, keys, config, out, i)
    _check_balance(x, p, status, applied, task, config, out, i)
    effort = 0.0
    for k in range(applied.shape[1]):
        effort += (applied[i, k] / bounds[B_ACTION_HIGH, k]) ** 2
    code = _score(i, x, status, effort, task, config, out, terms)
    reward = 0.0
    for k in range(terms.shape[1]):
        reward += terms[i, k]
    out[i, O_REWARD] = reward
    out[i, O_REASON] = code
    observe_row(x, task, out, config, bounds, obs, i)


@numba.njit(cache=True)
def prepare_inputs(action, bounds, applied, tendon, u):
    """Clip the actions into ``applied`` and write the plant inputs ``u``.

    Returns:
        False if ``action`` holds a NaN or infinite value (nothing is changed then).
    """
    for i in range(action.shape[0]):
        for k in range(action.shape[1]):
            if not np.isfinite(action[i, k]):
                return False
    for i in range(action.shape[0]):
        for k in range(action.shape[1]):
            applied[i, k] = min(
                max(action[i, k], bounds[B_ACTION_LOW, k]), bounds[B_ACTION_HIGH, k]
            )
        if tendon:
            u[i, 0] = applied[i, 0]
        else:
            u[i, 1] = applied[i, 0]
            u[i, 2] = applied[i, 1]
    return True


@numba.njit(cache=True)
def finish_step(x, p, status, applied, task, keys, config, bounds, out, terms, obs):
    """:func:`finish_one` for every env."""
    for i in range(x.shape[0]):
        finish_one(
            x, p, status, applied, task, keys, config, bounds, out, terms, obs, i
        )


@numba.njit(cache=True)
def step_serial(
    action, applied, u, x, p, status, task, keys, config, bounds, out, terms, obs
):
    """One env step of a small batch in one call: clip, integrate, measure, score, observe.

    Few arguments on purpose (unboxing each costs more than the step of a
    single finger): scalars travel in ``config``, bounds in ``bounds``. (The
    threaded kernel is called from Python instead: a cached function that
    calls a parallel one crashes numba.)

    Returns:
        False if ``action`` holds a NaN or infinite value (nothing is changed then).
    """
    if not prepare_inputs(action, bounds, applied, config[C_TENDON] != 0.0, u):
        return False
    kernel.rk4_serial(
        x, u, p, 0.0, config[C_SUBSTEP], np.int64(config[C_N_SUBSTEPS]), x, status
    )
    finish_step(x, p, status, applied, task, keys, config, bounds, out, terms, obs)
    return True


@numba.njit(cache=True, parallel=True)
def step_parallel(
    action, applied, u, x, p, status, task, keys, config, bounds, out, terms, obs
):
    """:func:`step_serial` for large batches: one threaded loop integrates and scores each env.

    Arrays are passed whole and indexed in place: slicing a shared array inside
    the threaded loop would count references on every call, from both threads.

    Returns:
        False if ``action`` holds a NaN or infinite value (nothing is changed then).
    """
    if not prepare_inputs(action, bounds, applied, config[C_TENDON] != 0.0, u):
        return False
    kernel.check_shapes(x, u, p, x, status)
    substep = config[C_SUBSTEP]
    n_substeps = np.int64(config[C_N_SUBSTEPS])
    for j in numba.prange(x.shape[0]):
        i = np.int64(j)
        kernel.advance(x, u, p, 0.0, substep, n_substeps, x, status, i)
        finish_one(
            x, p, status, applied, task, keys, config, bounds, out, terms, obs, i
        )
    return True


@numba.njit(cache=True)
def prepare_inputs_masked(action, active, bounds, applied, tendon, u):
    """:func:`prepare_inputs` for the rows where ``active`` is True only.

    The other rows' actions are not read (they may hold anything) and their
    ``applied`` and ``u`` rows are left as they are.

    Returns:
        False if an active row of ``action`` holds a NaN or infinite value
        (nothing is changed then).
    """
    for i in range(action.shape[0]):
        if active[i]:
            for k in range(action.shape[1]):
                if not np.isfinite(action[i, k]):
                    return False
    for i in range(action.shape[0]):
        if not active[i]:
            continue
        for k in range(action.shape[1]):
            applied[i, k] = min(
                max(action[i, k], bounds[B_ACTION_LOW, k]), bounds[B_ACTION_HIGH, k]
            )
        if tendon:
            u[i, 0] = applied[i, 0]
        else:
            u[i, 1] = applied[i, 0]
            u[i, 2] = applied[i, 1]
    return True


@numba.njit(cache=True)
def step_serial_masked(
    action,
    active,
    applied,
    u,
    x,
    p,
    status,
    task,
    keys,
    config,
    bounds,
    out,
    terms,
    obs,
):
    """:func:`step_serial` for the envs where ``active`` is True; the others are untouched.

    Each active env goes through the same per-env functions as in
    :func:`step_serial` (``kernel.advance``, then :func:`finish_one`), so its
    step is bit for bit the step it takes without a mask. (Separate from
    :func:`step_serial` so that the unmasked step keeps its arguments.)

    Returns:
        False if an active row of ``action`` holds a NaN or infinite value
        (nothing is changed then).
    """
    if not prepare_inputs_masked(
        action, active, bounds, applied, config[C_TENDON] != 0.0, u
    ):
        return False
    kernel.check_shapes(x, u, p, x, status)
    substep = config[C_SUBSTEP]
    n_substeps = np.int64(config[C_N_SUBSTEPS])
    for i in range(x.shape[0]):
        if active[i]:
            kernel.advance(x, u, p, 0.0, substep, n_substeps, x, status, i)
            finish_one(
                x, p, status, applied, task, keys, config, bounds, out, terms, obs, i
            )
    return True


@numba.njit(cache=True, parallel=True)
def step_parallel_masked(
    action,
    active,
    applied,
    u,
    x,
    p,
    status,
    task,
    keys,
    config,
    bounds,
    out,
    terms,
    obs,
):
    """:func:`step_serial_masked` for large batches, threaded as :func:`step_parallel`.

    Returns:
        False if an active row of ``action`` holds a NaN or infinite value
        (nothing is changed then).
    """
    if not prepare_inputs_masked(
        action, active, bounds, applied, config[C_TENDON] != 0.0, u
    ):
        return False
    kernel.check_shapes(x, u, p, x, status)
    substep = config[C_SUBSTEP]
    n_substeps = np.int64(config[C_N_SUBSTEPS])
    for j in numba.prange(x.shape[0]):
        i = np.int64(j)
        if active[i]:
            kernel.advance(x, u, p, 0.0, substep, n_substeps, x, status, i)
            finish_one(
                x, p, status, applied, task, keys, config, bounds, out, terms, obs, i
            )
    return True
