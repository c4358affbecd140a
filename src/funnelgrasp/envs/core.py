"""The batched episode engine shared by the single env, the vector env and SB3's VecEnv.

One :class:`FingerBatch` holds N fingers, each with its own unknown object,
references, noise stream and episode clock, and advances all of them with one
call into the compiled plant kernel. The single env is a batch of one, so the
vector env matches N single envs step for step by construction.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
from gymnasium.utils import seeding

from funnelgrasp.checks import check_array, check_finite_rows, check_range
from funnelgrasp.envs import step_kernel
from funnelgrasp.envs.config import FingerEnvConfig
from funnelgrasp.envs.episodes import (
    MATERIAL_FIELDS,
    EpisodeBatch,
    EpisodeSampler,
    object_from_row,
)
from funnelgrasp.envs.rendering import render_frame
from funnelgrasp.plant import DiskObject, FingerPlant, kernel
from funnelgrasp.plant.energy import action_energy
from funnelgrasp.plant.sensors import NoiseStream, compile_sensors
from funnelgrasp.tasks import (
    OBSERVATION_NAMES,
    PHASES,
    TARGET_BOUND,
    VELOCITY_NAMES,
    pose_pressing,
    task_spec,
)

__all__ = [
    "REWARD_TERMS",
    "TERMINATION_REASONS",
    "VELOCITY_BOUND",
    "FingerBatch",
]

Array = npt.NDArray[np.float64]

#: [rad/s] bound of observed velocities
VELOCITY_BOUND = 50.0
#: [rad] how far past the joint limits the observed angles' Box reaches (noise)
ANGLE_OBSERVATION_SLACK = 0.5

#: The named reward terms, each in ``info`` every step (zero where inactive).
REWARD_TERMS = (
    "reward_distance",
    "reward_impact",
    "reward_force",
    "reward_position",
    "reward_band",
    "reward_ctrl",
    "reward_success",
    "reward_failure",
)
#: Why an episode ended ("" while it runs).
TERMINATION_REASONS = (
    "",
    "success",
    "joint_limit",
    "force_limit",
    "impact",
    "lost_contact",
    "diverged",
)
_REASON = {name: code for code, name in enumerate(TERMINATION_REASONS)}
# the columns and codes info_of reads on every single-env step, as plain names
# (module attribute and dict lookups cost a tenth of the call there)
_O_REASON, _O_FORCE = step_kernel.O_REASON, step_kernel.O_FORCE
_O_REWARD = step_kernel.O_REWARD
_S_STEPS, _S_PHASE = step_kernel.S_STEPS, step_kernel.S_PHASE
_C_FINGERTIP_FORCE = kernel.C_FINGERTIP_FORCE
_DIVERGED, _SUCCESS = _REASON["diverged"], _REASON["success"]
_REASON_NAMES = np.array(TERMINATION_REASONS)  # fixed-width strings index fast
_PHASE_NAMES = np.array(PHASES)
_Q_COLUMNS, _QDOT_COLUMNS = np.array([0, 1]), np.array([2, 3])  # of the state
_RESET_OPTIONS = ("q", "qdot", "object", "force_reference", "target")
#: The reset options each task accepts.
_TASK_OPTIONS = {
    "free": ("q", "qdot"),
    "approach": ("q", "qdot", "object"),
    "stabilize": ("q", "qdot", "object", "force_reference"),
    "manipulate": ("q", "qdot", "object", "force_reference", "target"),
    "full": _RESET_OPTIONS,
}


def reset_options(options: object) -> dict[str, Any]:
    """``reset``'s ``options`` as a fresh ``dict`` (``None``: no options).

    Raises:
        TypeError: If ``options`` is neither ``None`` nor a mapping.
    """
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise TypeError(
            f"reset's options must be None or a mapping of option names, got {options!r}"
        )
    return dict(options)


def _joint_option(name: str, value: Any) -> Array:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        array = np.full(1, np.nan)
    if array.shape != (2,) or not np.all(np.isfinite(array)):
        unit = "rad" if name == "q" else "rad/s"
        raise ValueError(
            f"reset option {name!r} must be 2 finite values [{unit}], got {value!r}"
        )
    return array


def _pack_config(config: FingerEnvConfig, substep: float, n_substeps: int) -> Array:
    """The step kernel's configuration vector (the layout of :mod:`.step_kernel`)."""
    limits, weights = config.limits, config.reward_weights
    (qp_lo, qp_hi), (qd_lo, qd_hi) = limits.joint_limits
    task = config.task
    last_phase = task_spec(task).last_phase
    packed = np.concatenate(
        [
            compile_sensors(config.joint_noise, config.sensor),
            [
                limits.touch_force,
                limits.impact_bound,
                limits.force_tolerance,
                limits.position_tolerance,
                *limits.force_band,
                limits.dwell,
                limits.lost_contact_time,
                limits.safety_force,
                qp_lo,
                qp_hi,
                qd_lo,
                qd_hi,
                limits.approach_dwell,
            ],
            [getattr(weights, f.name) for f in dataclasses.fields(weights)],
            [
                config.control_dt,
                last_phase,
                float(config.observe_velocity),
                float(config.action_mode == "tendon"),
                substep,
                float(n_substeps),
                _energy_floor(config),
            ],
        ]
    )
    if packed.shape != (step_kernel.N_CONFIG,):
        raise RuntimeError(  # the layout and the step kernel disagree: a bug here
            f"the packed configuration has {packed.shape[0]} entries, the step kernel "
            f"reads {step_kernel.N_CONFIG}"
        )
    return packed


def _energy_floor(config: FingerEnvConfig) -> float:
    """The floor of the energy balance's scale [J]: the largest action's spring energy."""
    tendon = config.action_mode == "tendon"
    return action_energy(
        config.params,
        config.limits.tension_max if tendon else 0.0,
        0.0 if tendon else config.limits.joint_torque_max,
    )


def _observation_bounds(config: FingerEnvConfig) -> tuple[Array, Array]:
    """The observation Box's ``(low, high)``, in the order of the observation's names."""
    (qp_lo, qp_hi), (qd_lo, qd_hi) = config.limits.joint_limits
    slack, force_max = ANGLE_OBSERVATION_SLACK, config.sensor.max_force
    bounds = {
        "q_p": (qp_lo - slack, qp_hi + slack),
        "q_d": (qd_lo - slack, qd_hi + slack),
        "contact_force": (-force_max, force_max),
        "force_reference": (0.0, config.limits.safety_force),
        "target": (-TARGET_BOUND, TARGET_BOUND),
        "phase_approach": (0.0, 1.0),
        "phase_stabilize": (0.0, 1.0),
        "phase_manipulate": (0.0, 1.0),
        "qdot_p": (-VELOCITY_BOUND, VELOCITY_BOUND),
        "qdot_d": (-VELOCITY_BOUND, VELOCITY_BOUND),
    }
    names = OBSERVATION_NAMES + (VELOCITY_NAMES if config.observe_velocity else ())
    low, high = zip(*(bounds[name] for name in names), strict=True)
    return np.array(low, dtype=np.float32), np.array(high, dtype=np.float32)


def _action_bounds(config: FingerEnvConfig) -> tuple[Array, Array]:
    """The exact physical action bounds ``(low, high)`` [N or N·m]."""
    if config.action_mode == "tendon":
        return np.array([0.0]), np.array([config.limits.tension_max])
    bound = config.limits.joint_torque_max
    return np.full(2, -bound), np.full(2, bound)


class _Plants(Sequence[FingerPlant]):
    """A batch's plants, each built when asked for (:attr:`FingerBatch.plants`)."""

    def __init__(self, batch: FingerBatch) -> None:
        self._batch = batch

    def __len__(self) -> int:
        return self._batch.num_envs

    def __getitem__(self, i: int) -> FingerPlant:  # type: ignore[override]
        if not isinstance(i, int | np.integer):
            raise TypeError(f"plants are indexed by env, got {i!r}")
        return self._batch.plant_of(int(i))


class FingerBatch:
    """N independent fingers and their episodes, stepped together.

    Args:
        num_envs: Batch size N.
        config: The environment's configuration (shared by the batch).
        max_episode_steps: Truncate after this many steps (``None``: never; the
            single env leaves it to Gymnasium's ``TimeLimit``).
    """

    def __init__(
        self,
        num_envs: int,
        config: FingerEnvConfig,
        max_episode_steps: int | None = None,
    ) -> None:
        """Allocate the batch; call :meth:`reset` before :meth:`step`."""
        self.num_envs = n = int(num_envs)
        self.config = config
        self.task, self.action_mode, self.params = (
            config.task,
            config.action_mode,
            config.params,
        )
        #: what the task is (its phases, object and starts: ``tasks.Task``)
        self.spec = task_spec(config.task)
        self.control_dt, self.observe_velocity = (
            config.control_dt,
            config.observe_velocity,
        )
        self.object_ranges, self.limits, self.weights = (
            config.object_ranges,
            config.limits,
            config.reward_weights,
        )
        self.max_episode_steps = max_episode_steps
        self.n_substeps = max(
            1, math.ceil(config.control_dt / config.physics_dt - 1e-9)
        )
        self.substep = config.control_dt / self.n_substeps
        phase = self.spec.first_phase
        self._start_phase = -1.0 if phase is None else float(phase)
        self._plain = FingerPlant(self.params)
        # each env's plant, None where it is built from the drawn object's rows
        self._plants: list[FingerPlant | None] = [self._plain] * n
        self._sampler = EpisodeSampler(self.task, self.params, self.object_ranges)
        self._object_center = np.zeros((n, 2))
        self._object_material = np.zeros((n, len(MATERIAL_FIELDS)))
        self.p = np.tile(self._plain.pack(), (n, 1))
        self.x = np.zeros((n, kernel.N_STATES))
        self.status = kernel.empty_status(n)
        self.task_state = np.zeros((n, step_kernel.N_TASK_STATE))
        self.keys = np.zeros(n, dtype=np.uint64)
        self.out = np.zeros((n, step_kernel.N_OUTPUTS))
        self.terms = np.zeros((n, len(REWARD_TERMS)))
        self._u = np.zeros((n, kernel.N_INPUTS))
        self._threaded = n >= kernel.PARALLEL_THRESHOLD
        self.packed_config = _pack_config(config, self.substep, self.n_substeps)
        self._set_bounds(config)
        self._no_truncation = np.zeros(n, dtype=bool)
        self.rngs: list[np.random.Generator | None] = [None] * n
        # the step kernel's arrays after the action, in its order: built once
        # (the arrays are written in place, never rebound), so that a step
        # passes them without a dozen attribute lookups
        self._kernel_arrays = (
            self.applied_action,
            self._u,
            self.x,
            self.p,
            self.status,
            self.task_state,
            self.keys,
            self.packed_config,
            self._bounds,
            self.out,
            self.terms,
            self._obs,
        )

    def _set_bounds(self, config: FingerEnvConfig) -> None:
        """The observation's and the action's bounds, and the arrays they size."""
        n = self.num_envs
        self.observation_low, self.observation_high = _observation_bounds(config)
        self._obs = np.zeros((n, self.observation_low.size), dtype=np.float32)
        # clip with the exact physical bounds; the Box gets their float32 images
        self._action_low, self._action_high = _action_bounds(config)
        self.action_low = self._action_low.astype(np.float32)
        self.action_high = self._action_high.astype(np.float32)
        self.applied_action = np.zeros((n, self.action_low.shape[0]))
        #: the actions' unit, for messages
        self.action_unit = "N" if self.action_mode == "tendon" else "N·m"
        self._bounds = np.zeros((4, max(self.observation_low.size, 2)))
        for row, values in (
            (step_kernel.B_ACTION_LOW, self._action_low),
            (step_kernel.B_ACTION_HIGH, self._action_high),
            (step_kernel.B_OBS_LOW, self.observation_low),
            (step_kernel.B_OBS_HIGH, self.observation_high),
        ):
            self._bounds[row, : values.size] = values

    # ------------------------------------------------------------------ reset
    def _parse_options(self, options: Mapping[str, Any] | None) -> dict[str, Any]:
        options = reset_options(options)
        allowed = _TASK_OPTIONS[self.task]
        for key in options:
            if key not in _RESET_OPTIONS:
                raise ValueError(
                    f"unrecognized reset option {key!r}; expected some of {allowed}"
                )
            if key not in allowed:
                raise ValueError(
                    f"reset option {key!r} is not allowed with task={self.task!r}; "
                    f"expected some of {allowed}"
                )
        parsed: dict[str, Any] = {}
        if "q" in options:
            q = _joint_option("q", options["q"])
            for j, (lo, hi) in enumerate(self.limits.joint_limits):
                check_range(f"reset option 'q'[{j}]", float(q[j]), "rad", lo, hi)
            parsed["q"] = q
        if "qdot" in options:
            qdot = _joint_option("qdot", options["qdot"])
            for j in range(2):  # the observation's bound (observe_velocity)
                check_range(
                    f"reset option 'qdot'[{j}]",
                    float(qdot[j]),
                    "rad/s",
                    -VELOCITY_BOUND,
                    VELOCITY_BOUND,
                )
            parsed["qdot"] = qdot
        if "object" in options:
            parsed["object"] = self._object_option(options["object"])
        # the observation's bounds on the references: what is set is what is seen
        bounds = {
            "force_reference": ("N", 0.0, self.limits.safety_force),
            "target": ("m", -TARGET_BOUND, TARGET_BOUND),
        }
        for key, (unit, lo, hi) in bounds.items():
            if key in options:
                parsed[key] = check_range(
                    f"reset option {key!r}", options[key], unit, lo, hi
                )
        return parsed

    def _object_option(self, obj: Any) -> DiskObject:
        if isinstance(obj, Mapping):
            try:
                obj = DiskObject.from_dict(obj)
            except TypeError as err:
                raise ValueError(
                    f"reset option 'object' is not a DiskObject's dict: {err}"
                ) from None
            except ValueError as err:  # a field out of range: say whose
                raise ValueError(f"reset option 'object': {err}") from None
        if not isinstance(obj, DiskObject):
            raise TypeError(
                f"reset option 'object' must be a DiskObject or its dict, got {type(obj).__name__}"
            )
        if self.spec.object == "movable" and not obj.movable:
            raise ValueError(
                f"reset option 'object' must be movable (finite mass) for task={self.task!r}, "
                f"got mass={obj.mass!r}"
            )
        return obj

    def _start_poses(
        self,
        parsed: dict[str, Any],
        episodes: EpisodeBatch,
        obj: DiskObject | None,
    ) -> Array:
        """The episodes' start poses, placed against a given object where the task needs it."""
        if "q" in parsed:
            return np.tile(parsed["q"], (episodes.q.shape[0], 1))
        if obj is None or self.spec.start != "pressing":
            return episodes.q
        # a given object: each env presses on it with its own drawn initial force
        return np.array(
            [
                self._pose_pressing(obj, force)
                for force in episodes.initial_force.tolist()
            ]
        )

    def _pose_pressing(self, obj: DiskObject, initial_force: float) -> Array:
        """The rest pose that presses on a given object with ``initial_force`` [N]."""
        tension_max = self.limits.tension_max
        try:
            q = pose_pressing(self.params, obj, initial_force, tension_max)
        except ValueError as error:
            raise ValueError(f"reset option 'object': {error}; give 'q' too") from None
        for j, (lo, hi) in enumerate(self.limits.joint_limits):
            if not lo <= q[j] <= hi:  # the episode would fail at once
                raise ValueError(
                    f"reset option 'object': the finger presses on it only at "
                    f"q = ({q[0]:.4g}, {q[1]:.4g}) rad, outside limits.joint_limits"
                    f"[{j}] = ({lo:g}, {hi:g}) [rad]; move it or give 'q' too"
                )
        return q

    def reset(
        self,
        indices: Sequence[int],
        rngs: Sequence[np.random.Generator],
        options: Mapping[str, Any] | None = None,
    ) -> None:
        """Start new episodes for ``indices``, drawing from ``rngs`` (one each).

        The episodes are drawn together (:class:`~.episodes.EpisodeSampler`):
        env ``i`` draws from its generator what it would draw alone.
        """
        parsed = self._parse_options(options)
        envs = np.asarray(indices, dtype=np.int64).reshape(-1)
        if envs.size != len(rngs):
            raise ValueError(
                f"reset needs one generator per env, got {len(rngs)} for {envs.size} envs"
            )
        if envs.size == 0:
            return
        episodes = self._sampler.draw(rngs)
        given = parsed.get("object")
        if given is not None:
            plant = FingerPlant(self.params, given)
            self.p[envs] = plant.pack()
        else:
            self.p[envs] = episodes.plant_rows
            plant = None if episodes.has_object else self._plain
        self._object_center[envs] = episodes.center
        self._object_material[envs] = episodes.material
        for i in envs.tolist():  # None: built from the drawn rows when asked for
            self._plants[i] = plant
        count = envs.size
        q = self._start_poses(parsed, episodes, given)
        qdot = episodes.qdot
        if "qdot" in parsed:
            qdot = np.tile(parsed["qdot"], (count, 1))
        force_reference, target = (
            np.full(count, parsed[key]) if key in parsed else drawn
            for key, drawn in (
                ("force_reference", episodes.force_reference),
                ("target", episodes.target),
            )
        )
        step_kernel.begin_episodes(
            envs,
            q,
            qdot,
            force_reference,
            target,
            episodes.noise_key,
            episodes.noise_phase,
            self._start_phase,
            self.x,
            self.p,
            self.status,
            self.task_state,
            self.keys,
            self.packed_config,
            self._bounds,
            self.applied_action,
            self.out,
            self.terms,
            self._obs,
        )
        if self.spec.has_object:  # the starts are written: check them
            self._check_starts(envs, parsed)

    def _check_starts(
        self, envs: npt.NDArray[np.int64], parsed: Mapping[str, Any]
    ) -> None:
        """Refuse a start the episode could not survive or that breaks the task's premise.

        Checks the envs ``envs`` together; the first in their order that fails
        is named. The message says what to change: the reset options given, or
        the ranges the start and the object were drawn from.
        """
        out = np.empty((envs.size, kernel.N_CONTACT_OUTPUTS))
        kernel.contact_batch(self.x[envs], self.p[envs], out)
        per_link = out.reshape(-1, 2, kernel.CONTACT_PER_LINK)
        penetration = per_link[..., kernel.C_PENETRATION].max(axis=1)
        normal_force = per_link[..., kernel.C_NORMAL].max(axis=1)
        overlap = (
            penetration >= 0.0
            if self.spec.start == "before_object"
            else np.zeros(envs.size, dtype=bool)
        )
        pressing = normal_force > self.limits.safety_force
        failed = np.flatnonzero(overlap | pressing)
        if failed.size == 0:
            return
        first = failed[0]
        given = [f"{key!r}" for key in ("q", "object") if key in parsed]
        if given:
            drawn = " and the drawn " + ("object" if "q" in parsed else "start")
            change = f"change the reset option {' or '.join(given)}"
            if len(given) == 2:
                drawn, change = "", "move one of them"
            what = " and ".join(given) + drawn
        else:
            # neither given: the ranges placed the object where the start is
            what = "the drawn start and object"
            change = (
                "raise object_ranges.touch_tension (it places the object, "
                f"now {self.object_ranges.touch_tension!r} N) or give 'q' or 'object'"
            )
        if overlap[first]:
            raise ValueError(
                f"task={self.task!r} starts apart from the object, but {what} "
                f"overlap; {change}"
            )
        raise ValueError(
            f"the start presses the object with {normal_force[first]:.3g} N, "
            f"above limits.safety_force = {self.limits.safety_force:g} N ({what}); "
            f"{change}"
        )

    @property
    def plants(self) -> Sequence[FingerPlant]:
        """Each env's plant this episode: the finger and its object (as drawn or given).

        Built when asked for (resets store the drawn objects as rows); a push
        (:meth:`push`) is not part of it.
        """
        return _Plants(self)

    def plant_of(self, i: int) -> FingerPlant:
        """Env ``i``'s plant this episode (see :attr:`plants`)."""
        i = range(self.num_envs)[i]  # a negative index counts from the end
        plant = self._plants[i]
        if plant is None:
            obj = object_from_row(self._object_center[i], self._object_material[i])
            plant = self._plants[i] = FingerPlant(self.params, obj)
        return plant

    # ------------------------------------------------------------------- step
    def advance(
        self,
        action: npt.ArrayLike,
        name: str = "action",
        checked: bool = False,
        active: npt.NDArray[np.bool_] | None = None,
    ) -> None:
        """Advance every env one control period (results in :attr:`out` and friends).

        Args:
            action: One row per env, of shape ``(num_envs, action size)``
                exactly (an array of the right size but another shape is
                refused: reshaped, its numbers would go to the wrong envs).
            name: The argument's name in the caller, for the messages.
            checked: Whether ``action`` is already a float64 array of that
                shape (the single env's, checked against its own space: the
                check is not made twice on every step).
            active: ``None`` (every env), or a checked bool array of shape
                ``(num_envs,)``: only the envs where it is True advance (see
                :meth:`step`).

        Raises:
            TypeError: On an action that is not an array of real numbers.
            ValueError: On an action of the wrong shape, or a NaN or infinite
                value (the message names the envs whose rows hold one).
        """
        if not checked:
            action = check_array(
                name, action, self.applied_action.shape, self.action_unit
            )
        if active is None:
            step = (
                step_kernel.step_parallel if self._threaded else step_kernel.step_serial
            )
            ok = step(action, *self._kernel_arrays)
        else:
            step = (
                step_kernel.step_parallel_masked
                if self._threaded
                else step_kernel.step_serial_masked
            )
            ok = step(action, active, *self._kernel_arrays)
        if not ok:  # the kernel found a NaN or infinity and changed nothing
            if active is not None:  # the inactive rows' actions are not read
                action = np.where(active[:, None], action, 0.0)
            check_finite_rows(name, action, self.action_unit)

    def step(
        self,
        action: npt.ArrayLike,
        name: str = "action",
        active: npt.ArrayLike | None = None,
    ) -> tuple[npt.NDArray[np.float32], Array, np.ndarray, np.ndarray]:
        """Advance every env one control period (``name``: the action's, for messages).

        Args:
            action: One row per env, of shape ``(num_envs, action size)``.
            name: The argument's name in the caller, for the messages.
            active: ``None`` (every env steps), or a bool array of shape
                ``(num_envs,)``: the envs where it is False are not integrated
                or scored (their state, clocks, outputs, ``info`` and
                observation rows stay as they were, and their actions are not
                read); their returned reward is 0 and their ``terminated`` and
                ``truncated`` False. The envs that step do so bit for bit as
                without a mask. For runners whose finished rows wait for the
                others.

        Returns:
            ``(obs, reward, terminated, truncated)``, batched; :meth:`info`
            gives the matching ``info`` arrays.

        Raises:
            TypeError: On an action that is not an array of real numbers, or
                an ``active`` that is not a bool array.
            ValueError: On an action of the wrong shape or a NaN or infinite
                value (in an active row), or an ``active`` of the wrong shape.
        """
        mask = None if active is None else self._check_active(active)
        self.advance(action, name, active=mask)
        reward = self.out[:, step_kernel.O_REWARD].copy()
        terminated = self.out[:, step_kernel.O_REASON] != 0.0
        if self.max_episode_steps is None:
            truncated = self._no_truncation.copy()
        else:
            steps = self.task_state[:, step_kernel.S_STEPS]
            truncated = (
                steps >= self.max_episode_steps
            )  # as TimeLimit: even if terminated
        if mask is not None:  # the waiting envs report nothing new
            reward[~mask] = 0.0
            terminated &= mask
            truncated &= mask
        return self._obs.copy(), reward, terminated, truncated

    def _check_active(self, active: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """``active`` as a contiguous bool array of shape ``(num_envs,)``, or raise."""
        mask = np.asarray(active)
        if mask.dtype != np.bool_:
            raise TypeError(
                f"active must be a bool array of shape ({self.num_envs},), "
                f"got dtype {mask.dtype}"
            )
        if mask.shape != (self.num_envs,):
            raise ValueError(
                f"active must have shape ({self.num_envs},), got shape {mask.shape}"
            )
        return np.ascontiguousarray(mask)

    def push(self, i: int, force: npt.ArrayLike) -> None:
        """Push env ``i`` with constant link forces ``[F_p, F_d]`` [N] from its next step on.

        The forces act as :class:`~funnelgrasp.plant.Disturbance`'s do
        (perpendicular to the links at their tips, positive in flexion), on top
        of the episode's finger and object; ``(0, 0)`` stops the push and the
        next reset forgets it. The controllers are not told.

        Raises:
            ValueError: For a force that is not two finite numbers.
        """
        force = np.asarray(force, dtype=np.float64)
        if force.shape != (2,) or not np.all(np.isfinite(force)):
            raise ValueError(f"force must be two finite link forces [N], got {force!r}")
        # the episode's row holds the default disturbance: only its offset changes
        self.p[i, kernel.P_DIST_OFFSET_P] = force[0]
        self.p[i, kernel.P_DIST_OFFSET_D] = force[1]

    # ---------------------------------------------------------------- outputs
    @property
    def observation_names(self) -> tuple[str, ...]:
        """Names of the observation's entries, in order."""
        return OBSERVATION_NAMES + (VELOCITY_NAMES if self.observe_velocity else ())

    @property
    def time(self) -> Array:
        """Time since each episode's reset [s]."""
        return self.task_state[:, step_kernel.S_STEPS] * self.control_dt

    @property
    def contact_force(self) -> Array:
        """True fingertip (distal-link) normal contact force [N]."""
        return self.out[:, kernel.C_FINGERTIP_FORCE]

    @property
    def phase(self) -> npt.NDArray[np.int64]:
        """Phase index of every env (-1 for ``free``)."""
        return self.task_state[:, step_kernel.S_PHASE].astype(np.int64)

    @property
    def reason(self) -> npt.NDArray[np.int64]:
        """Termination code of the last step (index into ``TERMINATION_REASONS``)."""
        return self.out[:, step_kernel.O_REASON].astype(np.int64)

    def _assemble_observation(self) -> None:
        step_kernel.assemble_observation(
            self.x,
            self.task_state,
            self.out,
            self.packed_config,
            self._bounds,
            self._obs,
        )

    def observation(self) -> npt.NDArray[np.float32]:
        """The observation of every env, clipped into its Box (a fresh array)."""
        self._assemble_observation()
        return self._obs.copy()

    def last_observation(self) -> npt.NDArray[np.float32]:
        """:meth:`observation` as the last step or reset left it, not assembled again.

        Each step and each reset observes the envs it moves, so after either
        this is :meth:`observation`, for a copy's cost (the autoresets' path).
        """
        return self._obs.copy()

    def steps_of(self, i: int) -> int:
        """Steps taken in env ``i``'s episode."""
        return int(self.task_state[i, step_kernel.S_STEPS])

    def frame(self, i: int, size: int = 400) -> npt.NDArray[np.uint8]:
        """An RGB picture of env ``i``: links, tendon, object, contact forces, phase."""
        contact = self.out[i, : kernel.N_CONTACT_OUTPUTS].reshape(
            2, kernel.CONTACT_PER_LINK
        )
        phase = self.info_of(i).get("phase", "free")
        text = (
            f"{self.task} | phase: {phase} | t = {self.time[i]:.3f} s | "
            f"F = {self.contact_force[i]:.2f} N"
        )
        return render_frame(
            self.plant_of(i),
            self.x[i],
            contact[:, kernel.C_FORCE_X : kernel.C_FORCE_Y + 1],
            contact[:, kernel.C_DISTANCE],
            text,
            size,
        )

    def reset_seeded(
        self,
        indices: Sequence[int],
        seeds: Sequence[int | None],
        options: Mapping[str, Any] | None = None,
    ) -> None:
        """:meth:`reset` with Gymnasium's seeding of each env's generator.

        A seed makes a new generator; ``None`` continues env ``i``'s own, as
        ``Env.reset(seed=None)`` does.
        """
        rngs = []
        for i, seed in zip(indices, seeds, strict=True):
            if seed is not None or self.rngs[i] is None:
                self.rngs[i], _ = seeding.np_random(seed)
            rngs.append(self.rngs[i])
        self.reset(indices, rngs, options)

    def noise_stream(self, i: int) -> NoiseStream:
        """Env ``i``'s measurement-noise stream this episode (``simulate`` replays it)."""
        return NoiseStream(
            int(self.keys[i]), float(self.task_state[i, step_kernel.S_SINE_PHASE])
        )

    def observation_row(self, i: int) -> npt.NDArray[np.float32]:
        """The observation of env ``i`` as of the last step or :meth:`observation` call."""
        return self._obs[i].copy()

    def info(self) -> dict[str, np.ndarray]:
        """True state and task quantities after the last reset or step, batched.

        Keys: ``q``, ``qdot``, ``contact_force`` (true), ``measured_contact_force``,
        ``object_position``, ``time``, ``termination_reason``, ``diverged``, the
        reward terms, ``action`` (as applied, after clipping), and ``phase`` and
        ``is_success`` where the task has them.
        """
        reason = self.reason
        # take, not a slice's copy: numpy copies a narrow strided slice and
        # indexes strings by an array at half the speed (per vector-env step)
        info: dict[str, np.ndarray] = {
            "q": self.x.take(_Q_COLUMNS, axis=1),
            "qdot": self.x.take(_QDOT_COLUMNS, axis=1),
            "contact_force": self.contact_force.copy(),
            "measured_contact_force": self.out[:, step_kernel.O_FORCE].copy(),
            "object_position": self.x[:, 4].copy(),
            "time": self.time,
            "termination_reason": _REASON_NAMES.take(reason),
            "diverged": reason == _REASON["diverged"],
            "action": self.applied_action.copy(),
        }
        for k, name in enumerate(REWARD_TERMS):
            info[name] = self.terms[:, k].copy()
        if self.spec.has_object:
            info["phase"] = _PHASE_NAMES.take(self.phase)
            info["is_success"] = reason == _REASON["success"]
        return info

    def info_of(self, i: int) -> dict[str, Any]:
        """:meth:`info` of env ``i`` as plain Python values (the single env's ``info``)."""
        return self.outcome_of(i)[0]

    def outcome_of(self, i: int) -> tuple[dict[str, Any], float, int, int]:
        """Env ``i``'s last step: ``(info, reward, termination code, steps taken)``.

        ``info`` is :meth:`info_of`'s; the code indexes :data:`TERMINATION_REASONS`
        (0 while the episode runs). One read of the outputs for all four: this
        runs on every single-env step.
        """
        # a dict literal: this runs on every single-env step, and is the cheapest form
        x = self.x[i].copy()
        out = self.out[i].tolist()
        state = self.task_state[i].tolist()
        reason = int(out[_O_REASON])
        distance, impact, force, position, band, ctrl, success, failure = self.terms[
            i
        ].tolist()
        steps = state[_S_STEPS]
        info: dict[str, Any] = {
            "q": x[0:2],
            "qdot": x[2:4],
            "contact_force": out[_C_FINGERTIP_FORCE],
            "measured_contact_force": out[_O_FORCE],
            "object_position": float(x[4]),
            "time": steps * self.control_dt,
            "termination_reason": TERMINATION_REASONS[reason],
            "diverged": reason == _DIVERGED,
            "action": self.applied_action[i].copy(),
            "reward_distance": distance,
            "reward_impact": impact,
            "reward_force": force,
            "reward_position": position,
            "reward_band": band,
            "reward_ctrl": ctrl,
            "reward_success": success,
            "reward_failure": failure,
        }
        if self.spec.has_object:
            info["phase"] = PHASES[int(state[_S_PHASE])]
            info["is_success"] = reason == _SUCCESS
        return info, out[_O_REWARD], reason, int(steps)
