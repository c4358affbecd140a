"""The supervisor's estimate ``ξ̂``, compiled over rows: one home for every feature.

:class:`~funnelgrasp.funnels.estimate.GraspEstimator` (one episode) and the
batched runner (many) both keep their episodes' estimator state in an
:class:`EstimateRows` and form the estimate with :func:`estimate_rows`, so an
episode's estimate is the same alone or among many. :func:`pose_features` and
:func:`state_features` are the pose features (the rest tension and the
distance off the rest path) of any pose, the true state's included.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers import kernel
from funnelgrasp.controllers.manipulation import slide_travel
from funnelgrasp.tasks import (
    OBS_FORCE,
    OBS_FORCE_REFERENCE,
    OBS_MANIPULATING,
    OBS_PHASE,
    OBS_Q,
    OBS_TARGET,
)

__all__ = [
    "N_FEATURES",
    "EstimateRows",
    "confirm_touch_rows",
    "estimate_rows",
    "observation_columns",
    "pose_features",
    "state_features",
]

Array = npt.NDArray[np.float64]
#: the estimate's length (``FEATURES``)
N_FEATURES = 11


def observation_columns(width: int) -> npt.NDArray[np.int64]:
    """The columns :func:`estimate_rows` reads of an observation of ``width`` values.

    ``q``'s first, the force, ``F_ref``, ``s*``, the manipulation flag and
    the first phase flag (``-1`` for the last two: a task without phases).
    """
    phases = width > OBS_MANIPULATING
    return np.array(
        [
            OBS_Q.start,
            OBS_FORCE,
            OBS_FORCE_REFERENCE,
            OBS_TARGET,
            OBS_MANIPULATING if phases else -1,
            OBS_PHASE if phases else -1,
        ],
        dtype=np.int64,
    )


@numba.njit(cache=True, inline="always")
def pose_features(model, q_p, q_d):
    """``(rest tension [N], off path [rad])`` of one pose.

    The tension whose rest pose ``q_rest + K⁻¹ J_aᵀ F`` is nearest ``q``
    (``(q − q_rest)ᵀ P / |P|²``, ``P = K⁻¹ J_aᵀ``), and the distance of ``q``
    from that rest pose.
    """
    rest_tension = (
        (q_p - model[kernel.M_REST_P]) * model[kernel.M_PATH_P]
        + (q_d - model[kernel.M_REST_D]) * model[kernel.M_PATH_D]
    ) / model[kernel.M_PATH_SQUARED]
    off_p = q_p - (model[kernel.M_REST_P] + rest_tension * model[kernel.M_PATH_P])
    off_d = q_d - (model[kernel.M_REST_D] + rest_tension * model[kernel.M_PATH_D])
    return rest_tension, math.sqrt(off_p * off_p + off_d * off_d)


@numba.njit(cache=True)
def state_features(q, qdot, model, out):
    """The pose features and the speed of states ``out`` ``(k, 3)``: ``(rest tension, off path, |q̇|)``."""
    for i in range(q.shape[0]):
        out[i, 0], out[i, 1] = pose_features(model, q[i, 0], q[i, 1])
        out[i, 2] = math.sqrt(qdot[i, 0] * qdot[i, 0] + qdot[i, 1] * qdot[i, 1])


@numba.njit(cache=True)
def estimate_rows(
    rows,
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
    settings,
    estimate,
):
    """The estimate of rows ``rows[j]`` at ``t[j]`` from observation ``obs[j]``: ``estimate[i]``.

    Args:
        rows: The rows ``(k,)``.
        t: Their times [s] ``(k,)``.
        obs: Their observations ``(k, m)``, read at ``columns``
            (:func:`observation_columns`).
        columns: The observation's columns.
        velocity: Their controllers' velocity estimates ``(k, 2)`` [rad/s]
            (NaN: no controller runs yet, speed 0).
        last_t: Each row's last sample time (NaN: the episode's first), updated.
        force: The filtered force [N], updated.
        speed: The filtered speed [rad/s], updated.
        touch_point: The touch point ``(N, 2)`` [m] (NaN before one).
        free_q: The newest pose whose filtered force was free ``(N, 2)``, updated.
        free_age: Its age in samples ``(N,)``, updated.
        model: The finger's constants (:func:`~funnelgrasp.controllers.kernel.pack_model`).
        settings: ``[force τ [s], speed τ [s], touch force [N], slide x, slide y]``.
        estimate: Every row's estimate ``(N, 11)``, written.
    """
    q_column, force_column, reference_column, target_column = columns[:4]
    manipulating_column, phase_column = columns[4], columns[5]
    force_time_constant, speed_time_constant = settings[0], settings[1]
    touch_force, slide_x, slide_y = settings[2], settings[3], settings[4]
    for j in range(rows.size):
        i = rows[j]
        q_p, q_d = obs[j, q_column], obs[j, q_column + 1]
        measured = obs[j, force_column]
        v_p, v_d = velocity[j, 0], velocity[j, 1]
        now = 0.0 if math.isnan(v_p) else math.sqrt(v_p * v_p + v_d * v_d)
        if math.isnan(last_t[i]):
            force[i], speed[i] = measured, now
        else:
            span = t[j] - last_t[i]
            force[i] = kernel.low_pass(force[i], measured, span, force_time_constant)
            speed[i] = kernel.low_pass(speed[i], now, span, speed_time_constant)
        last_t[i] = t[j]
        if force[i] <= touch_force:
            free_q[i, 0], free_q[i, 1] = q_p, q_d
            free_age[i] = 0.0
        else:
            free_age[i] += 1.0
        rest_tension, off_path = pose_features(model, q_p, q_d)
        travel = 0.0
        if not math.isnan(touch_point[i, 0]):
            travel = slide_travel(
                model, q_p, q_d, touch_point[i, 0], touch_point[i, 1], slide_x, slide_y
            )
        manipulating, past_approach = _phase_flags(
            obs, j, manipulating_column, phase_column
        )
        reference, target = obs[j, reference_column], obs[j, target_column]
        row = estimate[i]  # in funnels.estimate.FEATURES' order
        row[0], row[1], row[2], row[3] = rest_tension, off_path, speed[i], force[i]
        row[4], row[5], row[6] = travel, reference, target
        row[7], row[8] = manipulating, past_approach
        row[9], row[10] = force[i] - reference, travel - target


@numba.njit(cache=True, inline="always")
def _phase_flags(obs, j, manipulating_column, phase_column):
    """``(manipulating, touch confirmed)`` of observation ``j`` (both 0 for a task without phases).

    The touch counts as confirmed once the task is past its approach (its
    stabilize or its manipulate phase).
    """
    if manipulating_column < 0:
        return 0.0, 0.0
    later = max(obs[j, phase_column + 1], obs[j, phase_column + 2])
    return obs[j, manipulating_column], 1.0 if later > 0.5 else 0.0


@numba.njit(cache=True)
def confirm_touch_rows(rows, touch_point, free_q, free_age, history, model):
    """A contact is confirmed now in rows ``rows``: each one's touch point, if it has none.

    The fingertip at the newest sample of the last ``history`` whose
    filtered force was free; unchanged where the episode has a touch point or
    no free sample is that recent.
    """
    for j in range(rows.size):
        i = rows[j]
        if not math.isnan(touch_point[i, 0]) or not (free_age[i] < history):
            continue
        touch_point[i, 0], touch_point[i, 1] = kernel.fingertip(
            model, free_q[i, 0], free_q[i, 1]
        )


class EstimateRows:
    """The estimator state of ``n`` episodes (one per row).

    Attributes:
        last_t: Each row's last sample time [s] (NaN: its first is next).
        force: The filtered force [N].
        speed: The filtered speed [rad/s].
        touch_point: The touch point ``(n, 2)`` [m] (NaN: none yet).
        free_q: The newest free pose ``(n, 2)`` [rad].
        free_age: Its age [samples] (``inf``: none).
        estimate: The newest estimate ``(n, 11)``.
    """

    def __init__(self, n: int) -> None:
        """Allocate; every row starts fresh."""
        self.n = n
        self.last_t = np.full(n, np.nan)
        self.force = np.zeros(n)
        self.speed = np.zeros(n)
        self.touch_point = np.full((n, 2), np.nan)
        self.free_q = np.zeros((n, 2))
        self.free_age = np.full(n, np.inf)
        self.estimate = np.zeros((n, N_FEATURES))

    def reset(self, rows: npt.ArrayLike) -> None:
        """Forget the episodes of ``rows``."""
        self.last_t[rows] = np.nan
        self.force[rows] = 0.0
        self.speed[rows] = 0.0
        self.touch_point[rows] = np.nan
        self.free_age[rows] = np.inf
