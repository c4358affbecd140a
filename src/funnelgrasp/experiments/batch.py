"""Many episodes of a switching controller at once, over the batched env.

:func:`run_batch` runs the episodes of the funnel supervisor or a switching
baseline ``N`` at a time: one :class:`~funnelgrasp.envs.core.FingerBatch` of
``N`` fingers, one :class:`BatchEstimator` forming every episode's estimate
``ξ̂``, one :class:`ControllerBank` holding every episode's controller state
(the grasp's five control laws), and the switching rules decided where they
may fire. Each finger runs one episode after another on its own clock: when
an episode ends, its finger is reset with the next seed, so the batch stays
full until the seeds run out.

The per-step work is compiled (:mod:`.batch_kernel`): the controllers' laws
and the estimate row by row, each with the arithmetic the single path
gives its episode alone, and the funnel rule's containment tests and dwell.
The rules are the policies' own: for the few episodes where a rule may
switch (a domain left, a dwell over, a timetable or an event due) the
policy's own :meth:`~.policy.SwitchingPolicy._decide` is asked, with that
episode's state lent to it.

Every episode's record is the one it gets alone (``tests/test_batch.py``,
episode by episode, bit for bit).
"""

from __future__ import annotations

import copy
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers.actuation import TendonActuation
from funnelgrasp.controllers.approach import GraspApproachController
from funnelgrasp.controllers.base import clamp_integrator
from funnelgrasp.controllers.estimators import (
    OBSERVER_DT,
    NonlinearObserver,
    measured_contact_torque,
)
from funnelgrasp.controllers.force import (
    ContactForceController,
)
from funnelgrasp.controllers.grasp import GraspControllers
from funnelgrasp.controllers.manipulation import (
    ManipulationController,
)
from funnelgrasp.envs.core import FingerBatch
from funnelgrasp.envs.pushes import PushConfig, PushSchedule
from funnelgrasp.experiments import batch_kernel
from funnelgrasp.experiments.episode import STEADY_WINDOW, episode_record
from funnelgrasp.funnels.estimate import FEATURES, GraspEstimator
from funnelgrasp.plant import FingerModel
from funnelgrasp.sim.closed_loop import Measurement
from funnelgrasp.supervisors.baselines import (
    ApproachOnly,
    EventSwitching,
    TimedSwitching,
)
from funnelgrasp.supervisors.policy import Switch, SwitchingPolicy
from funnelgrasp.supervisors.supervisor import FunnelSupervisor
from funnelgrasp.tasks import (
    OBS_FORCE,
    OBS_FORCE_REFERENCE,
    OBS_MANIPULATING,
    OBS_PHASE,
    OBS_Q,
    OBS_TARGET,
    PHASES,
)

__all__ = [
    "FUNNEL_KINDS",
    "KINDS",
    "LEARNED",
    "AgentBank",
    "BatchEstimator",
    "ControllerBank",
    "batchable",
    "batchable_funnel",
    "pack_model",
    "run_batch",
]

Array = npt.NDArray[np.float64]

#: the grasp's controllers, by :meth:`GraspControllers.build`'s names
KINDS = GraspControllers.NAMES
#: the kind of a funnel whose controller is a trained agent
LEARNED = "learned"
#: the grasp funnels' controllers (:func:`~funnelgrasp.funnels.grasp_funnels`)
FUNNEL_KINDS = {
    "preshape": "preshape",
    "approach": "close",
    "hold": "hold",
    "stabilize": "stabilize",
    "manipulate": "manipulate",
    "learned-approach": LEARNED,
}
_FORCE, _CONFIRMED, _MANIPULATING = (
    FEATURES.index(name) for name in ("force", "touch_confirmed", "manipulating")
)


class BatchEstimator:
    """:class:`~funnelgrasp.funnels.estimate.GraspEstimator` for ``N`` episodes at once.

    The same filters and features, each episode on its own clock
    (:func:`.batch_kernel.estimate_step`); the
    look-back of ``confirm_touch`` keeps, per episode, the newest free sample
    and its age instead of the history (the newest sample at most
    ``history − 1`` samples old whose filtered force is free is what the
    history's reverse search finds).

    Args:
        single: The estimator whose settings it shares.
        n: Episodes.
    """

    def __init__(self, single: GraspEstimator, n: int) -> None:
        """Allocate; every episode starts fresh."""
        self.single = single
        self.n = n
        self.force = np.zeros(n)
        self.speed = np.zeros(n)
        self.touch_point = np.full((n, 2), np.nan)
        self._free_q = np.zeros((n, 2))
        self._free_age = np.full(n, np.inf)
        self._t = np.full(n, np.nan)  # NaN: the episode's first sample is next
        self.estimate = np.zeros((n, len(FEATURES)))
        self._model = pack_model(single.model, single.tendon)

    def reset(self, rows: npt.NDArray[np.intp]) -> None:
        """Forget the episodes of ``rows`` (``GraspEstimator.reset``)."""
        self.force[rows] = 0.0
        self.speed[rows] = 0.0
        self.touch_point[rows] = np.nan
        self._free_age[rows] = np.inf
        self._t[rows] = np.nan

    def update(self, t: Array, obs: Array, velocity: Array) -> Array:
        """Every episode's estimate ``(N, 11)`` at its time ``t`` (``GraspEstimator.update``).

        ``velocity``: the running controllers' velocity estimates ``(N, 2)``
        (an episode's first sample reads speed 0: no controller runs yet).
        """
        single = self.single
        phases = obs.shape[1] > OBS_MANIPULATING  # a task with phases
        columns = _COLUMNS if phases else _COLUMNS_WITHOUT_PHASES
        self.estimate = np.empty((self.n, len(FEATURES)))  # the rules may keep the last
        batch_kernel.estimate_step(
            np.ascontiguousarray(t, dtype=np.float64),
            obs,
            columns,
            np.ascontiguousarray(velocity, dtype=np.float64),
            self._t,
            self.force,
            self.speed,
            self.touch_point,
            self._free_q,
            self._free_age,
            self._model,
            single.slide_direction,
            single.force_time_constant,
            single.speed_time_constant,
            single.touch_force,
            self.estimate,
        )
        return self.estimate

    def confirm_touch(self, i: int) -> None:
        """Episode ``i``'s touch is confirmed now (``GraspEstimator.confirm_touch``)."""
        if not np.isnan(self.touch_point[i, 0]):
            return
        if self._free_age[i] < self.single._history.maxlen:
            self.touch_point[i] = self.single.model.fingertip_position(self._free_q[i])

    def touch_point_of(self, i: int) -> Array | None:
        """Episode ``i``'s touch point [m], ``None`` before one is confirmed."""
        point = self.touch_point[i]
        return None if np.isnan(point[0]) else point.copy()


#: :func:`.batch_kernel.estimate_step`'s observation columns: q's first, the
#: force, F_ref, s*, the manipulation flag and the first phase flag (-1: none)
_COLUMNS = np.array(
    [
        OBS_Q.start,
        OBS_FORCE,
        OBS_FORCE_REFERENCE,
        OBS_TARGET,
        OBS_MANIPULATING,
        OBS_PHASE,
    ]
)
_COLUMNS_WITHOUT_PHASES = np.array([*_COLUMNS[:4], -1, -1])


class _EstimatorRow:
    """Episode ``i`` of a :class:`BatchEstimator` as the rules see an estimator."""

    def __init__(self, batch: BatchEstimator, i: int) -> None:
        self.batch, self.i = batch, i

    def confirm_touch(self) -> None:
        self.batch.confirm_touch(self.i)

    @property
    def touch_point(self) -> Array | None:
        return self.batch.touch_point_of(self.i)


@dataclass
class _Gains:
    """What one controller kind's law needs, read off a controller it builds."""

    kind: str
    integrator_limit: float
    force_time_constant: float
    K_p: Array  # K_cp, K_fp or unused
    K_d: Array  # K_cd, K_fd or K_sd
    K_i: Array  # K_ci, K_fi or unused
    rates: tuple[float | None, float | None] = (None, None)
    target: Array | None = None  # the approach's goal pose
    duration: float = 0.0  # minimum jerk: its length; manipulation: move_time
    speed: float | None = None  # the close's ramp
    K_sp: float = 0.0
    K_si: float = 0.0
    K_band: float = 0.0
    K_band_i: float = 0.0
    guard_band: tuple[float, float] = (0.0, 0.0)
    slide_direction: Array | None = None
    # what every kind shares in the bank, which must hold for each: the finger
    # and the observer's gains (packed), the tendon's bound, no fixed start
    observer: Array | None = None
    tension_max: float = 0.0
    start: Array | None = None


def _gains_of(controller: Any, kind: str) -> _Gains:
    """The settings of one of the grasp's controllers (tendon mode, the observer)."""
    if controller.tendon is None or not isinstance(
        controller.estimator, NonlinearObserver
    ):
        raise ValueError(
            f"the batched runner needs the grasp's tendon-mode controllers with the "
            f"observer, got {type(controller).__name__} for {kind!r}"
        )
    observer = controller.estimator
    common = {
        "kind": kind,
        "integrator_limit": controller.integrator_limit,
        "force_time_constant": controller.force_time_constant,
        "observer": np.concatenate([observer._p.ravel(), observer.K_od, observer.K_op]),
        "tension_max": controller.tendon.tension_max,
        "start": getattr(controller, "start", None),
    }
    if kind == LEARNED:  # an agent: no law, only the observer's and the handover's
        zeros = np.zeros(2)
        return _Gains(K_p=zeros, K_d=zeros, K_i=zeros, **common)
    if isinstance(controller, GraspApproachController):
        return _Gains(
            K_p=controller.K_cp,
            K_d=controller.K_cd,
            K_i=controller.K_ci,
            target=np.broadcast_to(controller.target, (2,)).copy(),
            duration=controller.duration,
            speed=controller.speed,
            **common,
        )
    if isinstance(controller, ContactForceController):
        return _Gains(
            K_p=controller.K_fp,
            K_d=controller.K_fd,
            K_i=controller.K_fi,
            rates=controller._rates,
            **common,
        )
    if isinstance(controller, ManipulationController):
        return _Gains(
            K_p=np.zeros(2),
            K_d=controller.K_sd,
            K_i=np.zeros(2),
            duration=controller.move_time,
            K_sp=controller.K_sp,
            K_si=controller.K_si,
            K_band=controller.K_band,
            K_band_i=controller.K_band_i,
            guard_band=controller.guard_band,
            slide_direction=controller.slide_direction,
            **common,
        )
    raise ValueError(f"no batched law for {type(controller).__name__}")


def _pack_gains(gains: _Gains) -> Array:
    """One kind's settings as :mod:`.batch_kernel`'s gains row (NaN: a setting that is ``None``)."""
    row = np.zeros(batch_kernel.N_GAINS)
    row[batch_kernel.G_K_P : batch_kernel.G_K_P + 2] = gains.K_p
    row[batch_kernel.G_K_D : batch_kernel.G_K_D + 2] = gains.K_d
    row[batch_kernel.G_K_I : batch_kernel.G_K_I + 2] = gains.K_i
    if gains.target is not None:
        row[batch_kernel.G_TARGET : batch_kernel.G_TARGET + 2] = gains.target
    if gains.slide_direction is not None:
        row[batch_kernel.G_SLIDE : batch_kernel.G_SLIDE + 2] = gains.slide_direction
    raising, lowering = gains.rates
    row[batch_kernel.G_INTEGRATOR_LIMIT] = gains.integrator_limit
    row[batch_kernel.G_FORCE_TIME_CONSTANT] = gains.force_time_constant
    row[batch_kernel.G_DURATION] = gains.duration
    row[batch_kernel.G_SPEED] = np.nan if gains.speed is None else gains.speed
    row[batch_kernel.G_RAISING] = np.nan if raising is None else raising
    row[batch_kernel.G_LOWERING] = np.nan if lowering is None else lowering
    row[batch_kernel.G_K_SP] = gains.K_sp
    row[batch_kernel.G_K_SI] = gains.K_si
    row[batch_kernel.G_K_BAND] = gains.K_band
    row[batch_kernel.G_K_BAND_I] = gains.K_band_i
    row[batch_kernel.G_GUARD_LOW], row[batch_kernel.G_GUARD_HIGH] = gains.guard_band
    row[batch_kernel.G_LAW] = _LAW_OF[gains.kind]
    return row


#: each kind's law in :func:`.batch_kernel.controllers_step`
_LAW_OF = {
    "preshape": batch_kernel.LAW_APPROACH,
    "close": batch_kernel.LAW_APPROACH,
    "hold": batch_kernel.LAW_FORCE,
    "stabilize": batch_kernel.LAW_FORCE,
    "manipulate": batch_kernel.LAW_MANIPULATE,
    LEARNED: batch_kernel.LAW_LEARNED,
}


def pack_model(model: FingerModel, tendon: TendonActuation) -> Array:
    """The finger's constants :mod:`.batch_kernel`'s laws read."""
    p = model.params
    row = np.zeros(batch_kernel.N_MODEL)
    row[batch_kernel.M_L_P], row[batch_kernel.M_L_D] = p.l_p, p.l_d
    row[batch_kernel.M_K_P : batch_kernel.M_K_P + 2] = p.stiffness
    row[batch_kernel.M_REST_P : batch_kernel.M_REST_P + 2] = p.q_rest
    row[batch_kernel.M_TENDON_P : batch_kernel.M_TENDON_P + 2] = tendon.jacobian
    row[batch_kernel.M_DIRECTION_P : batch_kernel.M_DIRECTION_P + 2] = tendon._direction
    row[batch_kernel.M_TENSION_MAX] = tendon.tension_max
    row[batch_kernel.M_CONTACT_FAR] = p.l_d  # the paper's a_d: the fingertip
    path = tendon.rest_path
    row[batch_kernel.M_PATH_P : batch_kernel.M_PATH_P + 2] = path
    row[batch_kernel.M_PATH_SQUARED] = float(path @ path)
    return row


class ControllerBank:
    """The grasp's controllers for ``N`` episodes: every episode's state as arrays.

    Each episode runs one of :data:`KINDS` (``mode``); :meth:`start` starts a
    kind for some episodes exactly as :meth:`SwitchingPolicy.switch` starts a
    controller (reset at the measurement, then the bumpless take-over from the
    one that ran), and :meth:`update` is :meth:`PIDController.update` for
    every running episode, each with its kind's law
    (:func:`.batch_kernel.controllers_step`).

    Args:
        plan: The grasp's controllers.
        n: Episodes.
    """

    def __init__(self, plan: GraspControllers, n: int, learned: Any = None) -> None:
        """Read each kind's settings and allocate the state."""
        self.plan = plan
        self.model = plan.model
        built = {kind: _build(plan, kind) for kind in KINDS}
        self.kinds = list(KINDS)
        self.agent = None
        if learned is not None:  # a funnel's agent: one kind more
            built[LEARNED] = learned
            self.kinds.append(LEARNED)
            self.agent = AgentBank(learned.policy, n)
        self.gains = [_gains_of(built[kind], kind) for kind in self.kinds]
        # per kind: its integrator's clamp [N·m], and whether it filters the force
        self._filters = np.array([g.force_time_constant > 0 for g in self.gains])
        self._observer = built["preshape"].estimator
        self.tendon = built["preshape"].tendon
        self._packed_gains = np.array([_pack_gains(g) for g in self.gains])
        self._packed_model = pack_model(self.model, self.tendon)
        self.n = n
        self.mode = np.full(n, -1)
        self.observer = np.zeros((n, 4))  # x̂₁, x̂₂
        self.last_q = np.zeros((n, 2))
        self.integrator = np.zeros((n, 2))
        self.torque = np.zeros((n, 2))
        self.contact_torque = np.zeros((n, 2))
        self.force = np.zeros(n)  # the force each law reads (filtered or raw) [N]
        self.started_at = np.zeros(n)  # when each episode's controller started [s]
        self.last_t = np.zeros(n)
        # the approach's reference: from start to goal
        self.q_start = np.zeros((n, 2))
        # the force laws': F_ref, and the ramp's start
        self.force_reference = np.zeros(n)
        self.force_start = np.zeros(n)
        # the manipulation's: s*, the anchor, ŝ at the start
        self.target = np.zeros(n)
        self.anchor = np.zeros((n, 2))
        self.displacement_start = np.zeros(n)

    def start(
        self,
        rows: npt.NDArray[np.intp],
        kind: int,
        t: Array,
        q: Array,
        measured_force: Array,
        obs: Array,
        touch_point: Array | None,
    ) -> None:
        """Start ``KINDS[kind]`` for episodes ``rows`` at their times ``t`` (reset, then take-over).

        Args:
            rows: The episodes.
            kind: Index into :data:`KINDS`.
            t: Their times [s] ``(len(rows),)``.
            q: Their measured angles ``(len(rows), 2)``.
            measured_force: Their measured force ``(len(rows),)``.
            obs: Their observations (``F_ref``, ``s*``).
            touch_point: For the manipulation: where each touched ``(len(rows), 2)``
                (``NaN`` rows: the fingertip now).
        """
        gains = self.gains[kind]
        previous = self.mode[rows]
        carried = previous >= 0
        # reset: the integrator, the torque, the estimator at the measurement
        self.integrator[rows] = 0.0
        held_torque = self.torque[rows]
        self.torque[rows] = 0.0
        self.contact_torque[rows] = measured_contact_torque(
            self.model, q, measured_force
        )
        observer = np.zeros((rows.size, 4))
        observer[:, 0:2] = q
        # take-over: the velocity estimate carries over
        observer[carried, 2:4] = self.observer[rows[carried], 2:4]
        self.observer[rows] = observer
        self.last_q[rows] = q
        self.last_t[rows] = t
        self.started_at[rows] = t
        force = measured_force.astype(np.float64)
        filtered = carried & self._filters[previous]
        force[filtered] = self.force[rows[filtered]]  # the filtered force carries over
        self.force[rows] = force
        # the tendon's integrator carries the tension held
        direction = self.tendon._direction
        if carried.any():
            held = batch_kernel.dots(held_torque[carried], direction)
            spring = batch_kernel.dots(self.model.spring_torque(q[carried]), direction)
            self.integrator[rows[carried]] = clamp_integrator(
                self.tendon.torque(held - spring), gains.integrator_limit
            )
        self.mode[rows] = kind
        name = gains.kind
        if (
            name == LEARNED
        ):  # the agent starts from the tension held (LearnedController)
            self.torque[rows[carried]] = held_torque[carried]
            tension = np.full(rows.size, np.nan)  # NaN: as an episode starts
            tension[carried] = batch_kernel.dots(held_torque[carried], direction)
            self.agent.start(rows, tension)
        elif name in ("preshape", "close"):
            self.q_start[rows] = q
        elif name in ("hold", "stabilize"):
            self.force_reference[rows] = (
                self.plan.hold_force
                if name == "hold"
                else obs[:, OBS_FORCE_REFERENCE].astype(np.float64)
            )
            self.force_start[rows] = self.force[rows]
        else:  # the manipulation
            tip = self.model.fingertip_position(q)
            anchor = (
                tip
                if touch_point is None
                else np.where(np.isnan(touch_point), tip, touch_point)
            )
            self.anchor[rows] = anchor
            self.target[rows] = obs[:, OBS_TARGET].astype(np.float64)
            self.displacement_start[rows] = batch_kernel.dots(
                self.model.fingertip_position(q) - anchor, gains.slide_direction
            )

    def update(
        self,
        rows: npt.NDArray[np.intp],
        t: Array,
        q: Array,
        measured_force: Array,
        obs: Array | None = None,
    ) -> Array:
        """The tension ``(len(rows),)`` [N] for episodes ``rows`` at their times ``t``.

        ``obs``: the rows' observations (what an agent of kind :data:`LEARNED` reads).

        Raises:
            RuntimeError: If a row runs no controller (:meth:`start` first).
        """
        if (self.mode[rows] < 0).any():  # not an assert: it must hold under -O
            raise RuntimeError("Call start before update: a row runs no controller")
        tension = np.empty(rows.size)
        observer = self._observer
        batch_kernel.controllers_step(
            np.ascontiguousarray(rows, dtype=np.intp),
            np.ascontiguousarray(t, dtype=np.float64),
            np.ascontiguousarray(q, dtype=np.float64),
            np.ascontiguousarray(measured_force, dtype=np.float64),
            self.mode,
            self.observer,
            self.last_q,
            self.last_t,
            self.torque,
            self.contact_torque,
            self.force,
            self.integrator,
            self.started_at,
            self.q_start,
            self.force_reference,
            self.force_start,
            self.target,
            self.anchor,
            self.displacement_start,
            self._packed_gains,
            self._packed_model,
            observer._p,
            observer.K_od,
            observer.K_op,
            OBSERVER_DT,
            3.0,  # the minimum-jerk share's powers, unseen by the compiler
            2.0,
            tension,
        )
        if self.agent is not None:  # the agents' tensions (LearnedController.update)
            mine = self.mode[rows] == len(self.kinds) - 1
            if mine.any():
                acting = rows[mine]
                tension[mine] = self.agent.act(acting, obs[mine])
                self.torque[acting] = self.tendon.torque(tension[mine])
        return tension


def _is_agent(policy: Any) -> bool:
    """Whether ``policy`` is a trained agent (:class:`~funnelgrasp.rl.policy.SB3Policy`).

    Asked without importing the agents' module (and SB3 and torch with it):
    an agent exists only once it is imported.
    """
    module = sys.modules.get("funnelgrasp.rl.policy")
    return module is not None and type(policy) is module.SB3Policy


class AgentBank:
    """A trained agent for ``N`` episodes: each one's held action and commanded tension.

    :meth:`act` is :meth:`SB3Policy.predict` of every running episode: the
    action held for ``hold`` steps, then a new one from the observation (the
    commanded tension appended for a rate agent, normalised), each row asked
    of the model on its own (:meth:`SB3Policy.unit_actions`: the numbers
    SB3's ``predict`` gives one observation).

    Args:
        policy: The agent (its model, statistics and bounds are read).
        n: Episodes.
    """

    def __init__(self, policy: Any, n: int) -> None:
        """Allocate; every episode starts without an action."""
        self.policy = policy
        self.held = np.zeros(n, dtype=np.float32)  # the action held [N]
        self.since = np.zeros(n, dtype=np.int64)  # steps it acted (0: none yet)
        self.rate = None
        if policy.rate is not None:  # each episode's integrator, the agent's settings
            self.rate = copy.copy(policy.rate)
            self.rate.tension = np.full(n, policy.rate.low)

    def reset(self, rows: npt.NDArray[np.intp]) -> None:
        """New episodes in ``rows`` (``predict``'s ``episode_start``)."""
        self.since[rows] = 0
        if self.rate is not None:
            self.rate.reset(rows)

    def start(self, rows: npt.NDArray[np.intp], tension: Array) -> None:
        """Begin mid-episode in ``rows`` from the tensions held [N] (``SB3Policy.start``; NaN: none)."""
        self.reset(rows)
        if self.rate is not None:
            given = ~np.isnan(tension)
            self.rate.tension[rows[given]] = np.clip(
                tension[given], self.rate.low, self.rate.high
            )

    def act(self, rows: npt.NDArray[np.intp], obs: Array) -> npt.NDArray[np.float32]:
        """The tensions ``(len(rows),)`` [N] of episodes ``rows`` for their observations ``obs``."""
        from funnelgrasp.envs.sb3 import rescale_action  # SB3's: loaded with the agent

        policy = self.policy
        since = self.since[rows]
        holds = (since > 0) & (since < policy.hold)
        self.since[rows[holds]] += 1
        deciding = rows[~holds]
        if deciding.size:
            seen = obs[~holds].astype(np.float32)
            if self.rate is not None:
                seen = self.rate.observe(seen, deciding)
            if policy.normalization is not None:
                seen = policy.normalization.normalize_obs(seen)
            unit = policy.unit_actions(seen)
            if self.rate is not None:
                action = self.rate.step(unit, deciding)
            else:
                action = rescale_action(unit, policy.action_low, policy.action_high)
            self.held[deciding] = action[:, 0].astype(np.float32)
            self.since[deciding] = 1
        return self.held[rows]


def batchable(policy: Any) -> bool:
    """Whether :func:`run_batch` runs ``policy``: a switching policy over the grasp's controllers or an agent.

    The funnel supervisor over funnels whose controllers are the grasp's
    (built and compared: the same laws, gains, references, finger, observer
    and tendon bound) or one trained agent in the approach's place, the event
    switcher, the timetable and the approach alone, and a trained agent
    (:class:`~funnelgrasp.rl.policy.SB3Policy`, in tendon mode); not a policy
    with a controller of its own. Nothing, where this machine's numpy rounds
    its products of 2-vectors otherwise than the compiled step does
    (:func:`.batch_kernel.blas_agrees`): the batch would not give the single
    path's episodes.
    """
    if not batch_kernel.blas_agrees():
        return False
    if _is_agent(policy):
        return policy.action_low.shape == (1,)  # the tendon's tension
    if not isinstance(policy, SwitchingPolicy):
        return False
    if type(policy.controllers) is not GraspControllers:
        return False
    if isinstance(policy, FunnelSupervisor):
        if type(policy) is not FunnelSupervisor or type(policy.estimator) is not (
            GraspEstimator
        ):
            return False
        names = [getattr(funnel, "name", None) for funnel in policy.funnels]
        learned = sum(FUNNEL_KINDS.get(name) == LEARNED for name in names)
        return learned <= 1 and all(
            _grasp_funnel(policy, funnel) for funnel in policy.funnels
        )
    return type(policy) in (EventSwitching, TimedSwitching, ApproachOnly)


#: an observation to build controllers from: ``F_ref`` and ``s*`` set apart
_PROBE = np.zeros(16)
_PROBE[OBS_FORCE_REFERENCE], _PROBE[OBS_TARGET] = 0.7, 0.004


def _grasp_funnel(policy: FunnelSupervisor, funnel: Any) -> bool:
    """Whether ``funnel`` builds the grasp's controller of its name."""
    return batchable_funnel(funnel, policy.controllers)


def batchable_funnel(funnel: Any, controllers: GraspControllers | None = None) -> bool:
    """Whether :class:`ControllerBank` runs ``funnel``'s controller: the grasp's of its name.

    Args:
        funnel: A funnel (its ``name`` and ``controller(obs, estimator)``).
        controllers: The grasp's controllers it must build (its kind
            :data:`FUNNEL_KINDS` names, with the same laws, gains and
            references; or a trained agent the bank runs, for
            ``learned-approach``); the defaults if ``None``.
    """
    kind = FUNNEL_KINDS.get(getattr(funnel, "name", None))
    if kind is None:
        return False
    plan = GraspControllers() if controllers is None else controllers
    if kind == LEARNED:
        learned = sys.modules.get("funnelgrasp.rl.funnel")  # loaded with such a funnel
        try:
            built = funnel.controller(_PROBE, GraspEstimator(plan.params))
        except (TypeError, ValueError, AttributeError):
            return False
        if learned is None or type(built) is not learned.LearnedController:
            return False
        shared = _gains_of(built, LEARNED), _gains_of(_build(plan, "preshape"), LEARNED)
        return (
            _is_agent(built.policy)
            and batchable(built.policy)
            and all(
                np.array_equal(getattr(shared[0], name), getattr(shared[1], name))
                for name in ("observer", "tension_max", "start")
            )
        )
    try:
        built = funnel.controller(_PROBE, GraspEstimator(plan.params))
        expected = _build(plan, kind)
        same = _same(_gains_of(built, kind), _gains_of(expected, kind))
    except (TypeError, ValueError, AttributeError):
        return False
    if kind in ("hold", "stabilize"):
        reference = plan.hold_force if kind == "hold" else _PROBE[OBS_FORCE_REFERENCE]
        same = same and np.array_equal(built.force_reference, reference)
    if kind == "manipulate":
        same = same and np.array_equal(built.target, _PROBE[OBS_TARGET])
    return same and type(built) is type(expected)


def _build(plan: GraspControllers, kind: str) -> Any:
    """The grasp's controller ``kind`` for :data:`_PROBE`."""
    return plan.build(kind, _PROBE)


def _same(a: _Gains, b: _Gains) -> bool:
    """Two controllers' settings are the same (arrays by value)."""
    for name in vars(a):
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if x is None or y is None or not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True


class _Episodes:
    """What :func:`run_batch` records of each episode (``run_episode``'s metrics)."""

    def __init__(self, n: int, window: int) -> None:
        self.force_reference = np.zeros(n)
        self.target = np.zeros(n)
        self.contact_at = np.full(n, np.nan)
        self.peak = np.zeros(n)
        self.effort = np.zeros(n)
        self.window = window
        self.stabilize_errors = np.zeros((n, window))  # a ring of the newest
        self.stabilize_count = np.zeros(n, dtype=np.int64)

    def reset(self, rows: npt.NDArray[np.intp], obs: Array) -> None:
        """New episodes in ``rows``, whose first observations are ``obs``."""
        self.force_reference[rows] = obs[:, OBS_FORCE_REFERENCE]
        self.target[rows] = obs[:, OBS_TARGET]
        self.contact_at[rows] = np.nan
        self.peak[rows] = 0.0
        self.effort[rows] = 0.0
        self.stabilize_count[rows] = 0

    def record(
        self, batch: FingerBatch, running: npt.NDArray[np.bool_], bound: float
    ) -> None:
        """After a step: the metrics of the episodes still ``running``."""
        batch_kernel.record_step(
            running,
            batch.contact_force,
            batch.time,
            batch.applied_action,
            batch.phase,
            batch.limits.touch_force,
            bound,
            batch.control_dt,
            -1 if batch.task == "free" else _STABILIZE,
            self.contact_at,
            self.peak,
            self.effort,
            self.force_reference,
            self.stabilize_errors,
            self.stabilize_count,
        )

    def steady_error(self, i: int) -> float | None:
        """The mean ``|F − F_ref|`` over row ``i``'s last window in stabilize."""
        count = int(self.stabilize_count[i])
        if count == 0:
            return None
        kept = min(count, self.window)
        order = (np.arange(count - kept, count)) % self.window  # oldest first
        return float(np.mean(self.stabilize_errors[i, order]))


_STABILIZE = PHASES.index("stabilize")
#: steps between two questions to ``run_batch``'s ``stop``
STOP_EVERY = 50


def run_batch(
    policy: SwitchingPolicy,
    batch: FingerBatch,
    seeds: Sequence[int],
    *,
    pushes: PushConfig | None = None,
    on_episode: Callable[[int, dict[str, Any]], None] | None = None,
    stop: Callable[[], bool] | None = None,
) -> list[dict[str, Any]]:
    """The episodes of ``policy`` reset with ``seeds``, ``batch.num_envs`` at a time.

    Each finger runs one episode after another: when an episode ends, its
    finger is reset with the next seed not yet begun, so the batch stays full
    until the seeds run out. Each record is the one
    :func:`~funnelgrasp.experiments.evaluate.run_episode` gives for the same
    seed on the single env.

    Args:
        policy: A policy :func:`batchable` accepts (its settings are read; it
            is lent each episode's state while a rule is decided, and left as
            it was).
        batch: At most ``len(seeds)`` fingers in tendon mode (``make_batch``,
            truncating as the single env's time limit does).
        seeds: Episode ``k`` resets with ``seeds[k]``.
        pushes: Push each episode as :class:`~funnelgrasp.envs.pushes.Pushes`
            with this configuration does.
        on_episode: Called with ``(k, record)`` as each episode ends (in the
            order they end).
        stop: Asked every :data:`STOP_EVERY` steps; ``True`` stops the run as
            Ctrl-C does (the episodes ended so far have been handed on).

    Returns:
        The records in the order of ``seeds``.

    Raises:
        KeyboardInterrupt: When ``stop()`` says so.
        ValueError: If the policy is not batchable or the batch does not fit.
    """
    if not batchable(policy):
        raise ValueError(
            "policy must be the funnel supervisor over the grasp's funnels, a "
            f"switching baseline or a trained agent, got {type(policy).__name__}"
        )
    if not 1 <= batch.num_envs <= max(1, len(seeds)):
        raise ValueError(
            f"batch must hold 1 to {len(seeds)} fingers (the seeds), got {batch.num_envs}"
        )
    if batch.action_mode != "tendon":
        raise ValueError(f"batch must be in tendon mode, got {batch.action_mode!r}")
    records: list[dict[str, Any] | None] = [None] * len(seeds)
    if not seeds:
        return []
    run = _BatchRun(policy, batch, [int(s) for s in seeds], pushes)
    saved = dict(vars(policy))  # what lending episodes' state to it overwrites
    try:
        while run.running.any():
            if stop is not None and run.steps_taken % STOP_EVERY == 0 and stop():
                raise KeyboardInterrupt
            for k, record in run.advance():
                records[k] = record
                if on_episode is not None:
                    on_episode(k, record)
    finally:
        vars(policy).clear()
        vars(policy).update(saved)
    return [r for r in records if r is not None]


class _BatchRun:
    """The state of :func:`run_batch`'s fingers, and one step of them all."""

    def __init__(
        self,
        policy: SwitchingPolicy,
        batch: FingerBatch,
        seeds: list[int],
        pushes: PushConfig | None,
    ) -> None:
        n = batch.num_envs
        self.policy, self.batch, self.seeds = policy, batch, seeds
        self.bound = float(batch.action_high.max())
        self.metrics = _Episodes(n, max(1, round(STEADY_WINDOW / batch.control_dt)))
        self.pushes = pushes
        self.schedules = (
            None
            if pushes is None
            else [PushSchedule(pushes, batch.control_dt) for _ in range(n)]
        )
        # each schedule's push as arrays: its steps [first, last), its force and
        # the force acting now; the phase it last saw (PHASES' index)
        self._push_steps = np.full((n, 2), -1, dtype=np.int64)
        self._push_force = np.zeros(n)
        self._push_applied = np.zeros(n)
        self._phase = np.full(n, -1, dtype=np.int64)
        self.agent = AgentBank(policy, n) if _is_agent(policy) else None
        self.supervisor = policy if isinstance(policy, FunnelSupervisor) else None
        self.bank = None
        if self.agent is None:
            learned = None
            if self.supervisor is not None:
                learned = next(
                    (
                        funnel.controller(
                            _PROBE, GraspEstimator(policy.controllers.params)
                        )
                        for funnel in self.supervisor.funnels
                        if FUNNEL_KINDS[funnel.name] == LEARNED
                    ),
                    None,
                )
            self.bank = ControllerBank(policy.controllers, n, learned)
        if self.agent is not None:
            self.names, self.kinds = [], []
        elif self.supervisor is not None:
            self.names = [f.name for f in self.supervisor.funnels]
            self.kinds = [
                self.bank.kinds.index(FUNNEL_KINDS[name]) for name in self.names
            ]
            self.shrunk = _shrunk_domains(self.supervisor)
            self.margins = _margins(self.supervisor)
        else:
            self.names = list(KINDS)
            self.kinds = list(range(len(KINDS)))
        source = getattr(policy, "estimator", None)
        self.estimator = None if source is None else BatchEstimator(source, n)
        self.episode = np.zeros(n, dtype=np.int64)  # the index into seeds each runs
        self.steps = np.zeros(n, dtype=np.int64)  # each episode's steps so far
        self.active = np.full(n, -1)  # index into names
        self._mode_names = np.array([*self.names, ""])
        self.candidate = np.full(n, -1)
        self.candidate_since = np.zeros(n)
        self._wake_rows = np.zeros(n, dtype=bool)
        self.touch_points: list[Array | None] = [None] * n
        self.switches: list[list[Switch]] = [[] for _ in range(n)]
        self.running = np.ones(n, dtype=bool)
        self.next_episode = 0
        self.steps_taken = 0
        self.obs = np.zeros((n, batch.observation_low.size))
        self._begin(np.arange(n))

    def _begin(self, rows: npt.NDArray[np.intp]) -> None:
        """Reset the fingers ``rows`` with the next seeds: new episodes there."""
        take = self.next_episode
        self.next_episode += rows.size
        self.episode[rows] = np.arange(take, take + rows.size)
        seeds = [self.seeds[k] for k in self.episode[rows].tolist()]
        batch = self.batch
        batch.reset_seeded(rows.tolist(), seeds)
        self.obs[rows] = batch.observation()[rows]
        self.metrics.reset(rows, self.obs[rows])
        if self.schedules is not None:
            phases = batch.info()["phase"]
            self._phase[rows] = batch.phase[rows]
            for i, seed in zip(rows.tolist(), seeds, strict=True):
                self.schedules[i].reset(seed, str(phases[i]))
                self._sync_push(i)
        if self.estimator is not None:
            self.estimator.reset(rows)
        if self.agent is not None:
            self.agent.reset(rows)
        else:
            self.bank.mode[rows] = -1  # nothing carries over from the last episode
        self.steps[rows] = 0
        self.active[rows] = -1
        self.candidate[rows] = -1
        for i in rows.tolist():
            self.touch_points[i] = None
            self.switches[i] = []

    def advance(self) -> list[tuple[int, dict[str, Any]]]:
        """One control period of every running finger: the ``(k, record)`` of episodes that end."""
        action = np.zeros((self.batch.num_envs, 1), dtype=np.float32)
        if self.agent is not None:
            live = np.flatnonzero(self.running)
            action[live, 0] = self.agent.act(live, self.obs[live])
        else:
            t = (
                self.steps * self.policy.control_dt
            )  # each episode's clock, the policy's
            q, measured = self.obs[:, OBS_Q], self.obs[:, OBS_FORCE]
            estimate = None
            if self.estimator is not None:
                estimate = self.estimator.update(
                    t, self.obs, self.bank.observer[:, 2:4]
                )
            self._switch(t, estimate)
            live = np.flatnonzero(self.running)
            tension = self.bank.update(
                live, t[live], q[live], measured[live], self.obs[live]
            )
            action[live, 0] = tension.astype(np.float32)
        if self.schedules is not None:
            self._push(live)
        # the fingers whose episodes are over and have no seed left wait
        waiting = None if live.size == self.running.size else self.running
        obs, _, terminated, truncated = self.batch.step(action, active=waiting)
        self.metrics.record(self.batch, self.running, self.bound)
        ended = self.running & (terminated | truncated)
        info = self.batch.info() if ended.any() else None
        if self.schedules is not None:  # a phase begun draws its push
            phases = self.batch.phase
            times = self.batch.time
            for i in live[phases[live] != self._phase[live]].tolist():
                self._phase[i] = phases[i]
                phase = PHASES[phases[i]] if phases[i] >= 0 else "free"
                self.schedules[i].after_step(phase, float(times[i]))
                self._sync_push(i)
        self.obs = obs.astype(np.float64)
        self.steps += 1
        self.steps_taken += 1
        finished = [
            (int(self.episode[i]), self._record(info, i))
            for i in np.flatnonzero(ended).tolist()
        ]
        rows = np.flatnonzero(ended)
        fresh = rows[: max(0, len(self.seeds) - self.next_episode)]
        if fresh.size:
            self._begin(fresh)
        self.running[rows[fresh.size :]] = False  # no seed left for them
        return finished

    def _switch(self, t: Array, estimate: Array | None) -> None:
        """Ask the rule where it may fire; start the chosen controllers, grouped by kind."""
        starts: dict[int, list[int]] = {}
        for i in np.flatnonzero(self._wake(t, estimate)).tolist():
            choice = self._decide(i, float(t[i]), estimate)
            if choice is None:
                continue
            name, reason = choice
            to = self.names.index(name)
            before = int(self.active[i])
            supervisor = self.supervisor
            if supervisor is not None:  # FunnelSupervisor.switch's touch
                if supervisor._needs_contact(to) and not (
                    before >= 0 and supervisor._needs_contact(before)
                ):
                    self.estimator.confirm_touch(i)
                self.touch_points[i] = self.estimator.touch_point_of(i)
            source = self.names[before] if before >= 0 else ""
            self.switches[i].append(Switch(float(t[i]), source, name, reason))
            self.active[i] = to
            starts.setdefault(self.kinds[to], []).append(i)
        for kind, started in starts.items():
            rows = np.asarray(started, dtype=np.intp)
            touch = np.array(
                [
                    np.full(2, np.nan)
                    if self.touch_points[i] is None
                    else self.touch_points[i]
                    for i in started
                ]
            )
            obs = self.obs[rows]
            self.bank.start(
                rows, kind, t[rows], obs[:, OBS_Q], obs[:, OBS_FORCE], obs, touch
            )

    def _wake(self, t: Array, estimate: Array | None) -> npt.NDArray[np.bool_]:
        """The running fingers where the rule may switch now; the others keep on.

        A superset (:meth:`_decide` asks the rule itself): an episode's first
        sample; for the funnels, wherever the active domain does not hold the
        estimate or a higher one has held it for the dwell
        (:func:`.batch_kernel.funnel_wake`, which counts the dwell as the rule
        does); for the baselines, wherever a timetable's time or an event's
        threshold is passed.
        """
        running, active = self.running, self.active
        wake = self.steps == 0
        policy = self.policy
        if self.supervisor is not None:
            own_low, own_high, entry_low, entry_high = self.shrunk
            batch_kernel.funnel_wake(
                estimate,
                active,
                running,
                wake,
                t,
                own_low,
                own_high,
                entry_low,
                entry_high,
                self.margins,
                self.supervisor._scale,
                float(self.supervisor.entry_band),
                float(self.supervisor.dwell),
                self.candidate,
                self.candidate_since,
                self._wake_rows,
            )
            return self._wake_rows
        mode = self._mode_names[active]  # -1: the last, ""
        wake |= (mode == "preshape") & (t >= policy.controllers.preshape_time)
        if isinstance(policy, TimedSwitching):
            wake |= (mode == "close") & (t >= policy.stabilize_at)
            wake |= (mode == "stabilize") & (t >= policy.manipulate_at)
        if isinstance(policy, EventSwitching):
            touch = estimate[:, _FORCE] > policy.touch_threshold
            wake |= np.isin(mode, ("preshape", "close")) & touch
            wake |= (mode == "hold") & (estimate[:, _CONFIRMED] > 0.5)
            wake |= np.isin(mode, ("hold", "stabilize")) & (
                estimate[:, _MANIPULATING] > 0.5
            )
        return running & wake

    def _decide(
        self, i: int, t: float, estimate: Array | None
    ) -> tuple[str, str] | None:
        """The policy's own rule for finger ``i``, with its episode's state lent to it."""
        policy = self.policy
        policy.active = self.names[self.active[i]] if self.active[i] >= 0 else ""
        policy.time = t
        policy.touch_point = self.touch_points[i]
        if self.supervisor is not None:
            policy._index = int(self.active[i])
            policy._candidate = int(self.candidate[i])
            policy._candidate_since = float(self.candidate_since[i])
        elif self.estimator is not None:
            policy.estimator = _EstimatorRow(self.estimator, i)
        obs = self.obs[i]
        measurement = Measurement(obs[None, OBS_Q].copy(), np.array([obs[OBS_FORCE]]))
        choice = policy._decide(None if estimate is None else estimate[i], measurement)
        self.touch_points[i] = policy.touch_point
        if self.supervisor is not None:
            self.candidate[i] = policy._candidate
            self.candidate_since[i] = policy._candidate_since
        return choice

    def _push(self, live: npt.NDArray[np.intp]) -> None:
        """The pushes that act during this step (``Pushes.step``: each schedule's ``force_at``)."""
        steps = self.steps[live]
        inside = (self._push_steps[live, 0] <= steps) & (
            steps < self._push_steps[live, 1]
        )
        force = np.where(inside, self._push_force[live], 0.0)
        for j in np.flatnonzero(force != self._push_applied[live]).tolist():
            i = int(live[j])
            self.batch.push(i, (0.0, float(force[j])))
            self.schedules[i].applied = self._push_applied[i] = float(force[j])

    def _sync_push(self, i: int) -> None:
        """Finger ``i``'s schedule's push window and force, and what acts, as arrays."""
        schedule = self.schedules[i]
        window = schedule.window
        first, last, force = (-1, -1, 0.0) if window is None else window
        self._push_steps[i] = first, last
        self._push_force[i] = force
        self._push_applied[i] = schedule.applied

    def _record(self, info: dict[str, np.ndarray], i: int) -> dict[str, Any]:
        """Finger ``i``'s episode's record, as ``run_episode`` writes it."""
        metrics = self.metrics
        contact_at = float(metrics.contact_at[i])
        position = float(info["object_position"][i])
        return episode_record(
            seed=self.seeds[int(self.episode[i])],
            termination_reason=str(info["termination_reason"][i]),
            phase=str(info["phase"][i]) if "phase" in info else "free",
            active=self.names[self.active[i]] if self.active[i] >= 0 else "",
            duration=float(info["time"][i]),
            time_to_contact=None if math.isnan(contact_at) else contact_at,
            peak_force=float(metrics.peak[i]),
            force_reference=float(metrics.force_reference[i]),
            steady_force_error=metrics.steady_error(i),
            manipulation_error=abs(position - float(metrics.target[i]))
            if self.batch.task in ("manipulate", "full")
            else None,
            control_effort=float(metrics.effort[i]),
            switches=[vars(s).copy() for s in self.switches[i]],
            pushes=[] if self.schedules is None else list(self.schedules[i].pushes),
        )


def _shrunk_domains(policy: FunnelSupervisor) -> tuple[Array, Array, Array, Array]:
    """Every funnel's domain shrunk by its margin, for each funnel that may run.

    ``(own_low, own_high, entry_low, entry_high)``, each ``(funnels, funnels,
    11)``: row ``a``, column ``k`` is funnel ``k``'s bounds while funnel ``a``
    runs (:meth:`FunnelSupervisor.shrunk_domain`), with no extra margin and
    with the entry band.
    """
    count = len(policy.funnels)
    tables = []
    for extra in (0.0, policy.entry_band):
        pairs = [
            [policy.shrunk_domain(k, a, extra) for k in range(count)]
            for a in range(count)
        ]
        tables += [
            np.array([[low for low, _ in row] for row in pairs]),
            np.array([[high for _, high in row] for row in pairs]),
        ]
    return tuple(tables)


def _margins(policy: FunnelSupervisor) -> Array:
    """``(funnels, funnels, 11)``: funnel ``k``'s margin while ``a`` runs (``violation``'s)."""
    count = len(policy.funnels)
    running = policy._index
    try:
        table = []
        for active in range(count):
            policy._index = active
            table.append([policy._margin_of(k) for k in range(count)])
    finally:
        policy._index = running
    return np.array(table, dtype=np.float64)
