"""The environment's configuration as data: one frozen dataclass, every field checked.

``gym.make("UnderactuatedFinger-v0", **kwargs)``, ``gym.make_vec`` and the SB3
``VecEnv`` all turn their keyword arguments into one :class:`FingerEnvConfig`.
Each structured argument (``params``, ``observation_noise``, ``force_sensor``,
``object_ranges``, ``limits``, ``reward_weights``) takes its class or a plain
mapping of its fields, so a configuration can be written in JSON or YAML (RL
Zoo's and Hydra's ``env_kwargs``) and ``env.spec.to_json()`` round-trips:
:meth:`FingerEnvConfig.to_kwargs` gives the same configuration as plain data.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from gymnasium.envs.registration import EnvSpec
from gymnasium.vector import AutoresetMode

from funnelgrasp.checks import (
    check_bool,
    check_integer,
    check_nonnegative,
    check_positive,
    dataclass_from_data,
    dataclass_to_data,
)
from funnelgrasp.plant import FingerModel, FingerParams
from funnelgrasp.plant.sensors import (
    NOISE_MODELS,
    CompositeNoise,
    ForceSensor,
    GaussianNoise,
    MeasurementNoise,
    QuantisationNoise,
    SinusoidalNoise,
    default_sensors,
    noise_from_data,
    noise_to_data,
)
from funnelgrasp.sim import ACTION_MODES, DEFAULT_PHYSICS_DT
from funnelgrasp.tasks import (
    CONTROL_DT,
    TASKS,
    ObjectRanges,
    TaskLimits,
    check_task_physics_dt,
    task_spec,
)

__all__ = [
    "MAX_SUBSTEPS",
    "NOISE_PRESETS",
    "RENDER_FPS",
    "RENDER_MODES",
    "FingerEnvConfig",
    "PlainDataSpec",
    "RewardWeights",
    "plain_kwargs",
]

#: most RK4 substeps one env step may take (``control_dt / physics_dt``)
MAX_SUBSTEPS = 10_000
#: named noise presets accepted by ``observation_noise``
NOISE_PRESETS = ("default", "gaussian", "sinusoid", "quantised", "all")
RENDER_MODES = ("human", "rgb_array", "rgb_array_list")
#: [frames/s] the default frame rate of ``human`` and ``rgb_array_list``: a
#: viewing rate (a video of a 5 s episode is 250 frames, not 5000)
RENDER_FPS = 50.0
#: [px] the range of ``render_size``
RENDER_SIZES = (16, 4096)


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the shaped reward's terms [-], each finite and non-negative.

    The shaping terms are rates per second (each step adds rate × control
    period), each capped, so that a whole episode's shaping costs at most about
    5 per second; the failure penalty is larger than that over the default
    episode, so failing never pays.

    Attributes:
        distance: ``approach``: per 5 cm of gap between finger and object, per
            second (gap capped at 0.2 m).
        impact: ``approach``: per newton above the impact bound, per second.
        force: ``stabilize``: per newton of ``|F − F_ref|``, per second.
        position: ``manipulate``: per centimetre of ``|s − s*|``, per second.
        band: ``manipulate``: per newton outside the force band, per second.
        ctrl: Per squared action (normalised to its bound), per second.
        success: Bonus when a phase is completed.
        failure: Penalty when the episode fails.
    """

    distance: float = 1.0
    impact: float = 1.0
    force: float = 1.0
    position: float = 1.0
    band: float = 1.0
    ctrl: float = 0.1
    success: float = 10.0
    failure: float = 100.0

    def __post_init__(self) -> None:
        """Every weight is finite and non-negative."""
        for f in dataclasses.fields(self):
            value = check_nonnegative(
                f"RewardWeights.{f.name}", getattr(self, f.name), "-"
            )
            object.__setattr__(self, f.name, value)


#: the arguments that are dataclasses (each also taken as a mapping of its fields)
_DATACLASS_FIELDS: dict[str, type] = {
    "params": FingerParams,
    "object_ranges": ObjectRanges,
    "limits": TaskLimits,
    "reward_weights": RewardWeights,
    "force_sensor": ForceSensor,
}


def _noise_preset(name: str) -> MeasurementNoise:
    gaussian = GaussianNoise(5e-4)
    sine = SinusoidalNoise(0.01, 5000.0, phase=None)  # the phase drawn per episode
    quantised = QuantisationNoise()
    return {
        "default": default_sensors()[0],
        "gaussian": gaussian,
        "sinusoid": sine,
        "quantised": quantised,
        # the sinusoid first: the sum reads as it always has, bit for bit
        "all": CompositeNoise((sine, gaussian, quantised)),
    }[name]


def _choice(name: str, value: Any, choices: tuple[Any, ...]) -> Any:
    """``value`` if it is one of ``choices`` (strings, or ``None``), as a plain ``str``."""
    if value is not None and not isinstance(value, str):
        # not a name at all (an array would not even compare)
        raise TypeError(f"{name} must be one of {choices}, got {value!r}")
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")
    return None if value is None else str(value)


@dataclass(frozen=True)
class FingerEnvConfig:
    """Every keyword argument of ``UnderactuatedFinger-v0``, checked once.

    Attributes:
        task: ``"free"``, ``"approach"``, ``"stabilize"``, ``"manipulate"`` or ``"full"``.
        action_mode: ``"tendon"`` (tension [N]) or ``"joint_torque"`` (two torques [N·m]).
        params: The finger; Table II by default. A mapping of
            :class:`~funnelgrasp.plant.FingerParams` fields is accepted.
        control_dt: Seconds per env step, in (0, inf) [s].
        physics_dt: Largest RK4 substep, in [control_dt / 10 000, max_dt] [s],
            where ``max_dt`` is what the fastest mode of the finger and the
            stiffest object of ``object_ranges`` allows
            (:func:`~funnelgrasp.tasks.check_task_physics_dt`).
        observation_noise: Joint-angle noise: a preset name
            (:data:`NOISE_PRESETS`), a noise model, its mapping
            (``{"kind": "gaussian", "std": 5e-4}``, see
            :func:`~funnelgrasp.plant.sensors.noise_from_data`) or ``None`` (exact).
        force_sensor: The fingertip force sensor (or a mapping of its fields);
            ``None``: the default sensor, or an exact one with the same ±20 N
            range when ``observation_noise`` is ``None``.
        observe_velocity: Append the true joint velocities to the observation
            (ablations); a bool.
        object_ranges: Where the unknown object is drawn from (or a mapping).
        limits: Bounds and thresholds of the tasks (or a mapping).
        reward_weights: Weights of the reward terms (or a mapping).
        render_mode: ``None``, ``"human"``, ``"rgb_array"`` (a frame whenever
            ``render()`` is called) or ``"rgb_array_list"`` (frames taken at
            ``render_fps`` of simulated time; ``render()`` returns those since
            its last call, what Gymnasium's ``RecordVideo`` records).
        render_size: Frame width and height, an integer in [16, 4096] [px].
        render_fps: Frames per second of simulated time of ``human`` and
            ``rgb_array_list``, in (0, 1 / control_dt] [frames/s]; rounded to
            a whole number of env steps per frame. ``None``: :data:`RENDER_FPS`
            (50), or a frame per env step where steps are longer than 20 ms.

    Raises:
        TypeError: On an unknown keyword (:meth:`from_kwargs`), an unknown
            field in a mapping, or a value of the wrong type.
        ValueError: On a value out of its range (the message names the field,
            the range with its unit, and the value).

    Example:
        >>> config = FingerEnvConfig(task="approach", reward_weights={"success": 100.0})
        >>> FingerEnvConfig.from_kwargs(**config.to_kwargs()) == config
        True
    """

    task: str = "full"
    action_mode: str = "tendon"
    params: FingerParams = field(default_factory=FingerParams)
    control_dt: float = CONTROL_DT
    physics_dt: float = DEFAULT_PHYSICS_DT
    observation_noise: str | MeasurementNoise | None = "default"
    force_sensor: ForceSensor | None = None
    observe_velocity: bool = False
    object_ranges: ObjectRanges = field(default_factory=ObjectRanges)
    limits: TaskLimits = field(default_factory=TaskLimits)
    reward_weights: RewardWeights = field(default_factory=RewardWeights)
    render_mode: str | None = None
    render_size: int = 400
    render_fps: float | None = None

    def __post_init__(self) -> None:
        """Check every field; turn mappings into their classes."""
        set_field = object.__setattr__
        set_field(self, "task", _choice("task", self.task, TASKS))
        set_field(
            self, "action_mode", _choice("action_mode", self.action_mode, ACTION_MODES)
        )
        set_field(
            self,
            "render_mode",
            _choice("render_mode", self.render_mode, (None, *RENDER_MODES)),
        )
        for name, cls in _DATACLASS_FIELDS.items():
            value = getattr(self, name)
            if value is None and name != "force_sensor":  # None: the defaults
                value = cls()
            if value is not None:
                set_field(self, name, dataclass_from_data(cls, value, name))
        set_field(self, "observation_noise", self._checked_noise())
        control_dt = check_positive("control_dt", self.control_dt, "s")
        physics_dt = check_positive("physics_dt", self.physics_dt, "s")
        if control_dt / physics_dt > MAX_SUBSTEPS:
            raise ValueError(
                f"physics_dt must be at least control_dt / {MAX_SUBSTEPS} = "
                f"{control_dt / MAX_SUBSTEPS:.3g} s, got {self.physics_dt!r}"
            )
        set_field(self, "control_dt", control_dt)
        set_field(self, "physics_dt", physics_dt)
        check_task_physics_dt(
            physics_dt, self.task, self.params, self.object_ranges, self.limits
        )
        set_field(
            self,
            "observe_velocity",
            check_bool("observe_velocity", self.observe_velocity),
        )
        size = check_integer("render_size", self.render_size, "px", *RENDER_SIZES)
        set_field(self, "render_size", size)
        if self.render_fps is None:  # the default never refuses a long control_dt
            fps = min(RENDER_FPS, 1.0 / control_dt)
        else:
            fps = check_positive("render_fps", self.render_fps, "frames/s")
        if fps * control_dt > 1.0:
            raise ValueError(
                f"render_fps must be in (0, 1 / control_dt = {1.0 / control_dt:g}] "
                f"[frames/s] (a frame per env step at most), got {self.render_fps!r}"
            )
        set_field(self, "render_fps", fps)
        self._check_consistency()

    def _check_consistency(self) -> None:
        """Refuse ranges and limits that disagree, or that the observation cannot show.

        The observation's bounds are fixed by the limits (``F_ref`` in
        ``[0, safety_force]``) and by :data:`~funnelgrasp.tasks.TARGET_BOUND`
        (which :class:`ObjectRanges` checks itself): a reference drawn outside
        them would be clipped in what the agent sees, so such ranges are
        refused rather than the bounds widened (the observation space stays
        that of every trained agent).
        """
        ranges, limits, params = self.object_ranges, self.limits, self.params
        high = ranges.force_reference[1]
        if high > limits.safety_force:
            raise ValueError(
                "object_ranges.force_reference must lie in [0, limits.safety_force] = "
                f"[0, {limits.safety_force:g}] [N] (the observation's bounds on F_ref), "
                f"got {ranges.force_reference!r}"
            )
        if ranges.initial_force[1] > limits.safety_force:
            raise ValueError(
                "object_ranges.initial_force must lie in [0, limits.safety_force] = "
                f"[0, {limits.safety_force:g}] [N] (a start above it would end at "
                f"once), got {ranges.initial_force!r}"
            )
        spec = task_spec(self.task)
        if spec.has_object and ranges.touch_tension[1] > limits.tension_max:
            raise ValueError(
                "object_ranges.touch_tension must lie in [0, limits.tension_max] = "
                f"[0, {limits.tension_max:g}] [N] (the tendon must reach the object), "
                f"got {ranges.touch_tension!r}"
            )
        # every start the task draws, and the pose that touches its object, must
        # lie within the joint limits, or the episode fails whatever the agent does
        poses: list[tuple[str, npt.NDArray[np.float64], float]] = []
        if spec.starts_near_rest:  # starts drawn around the rest pose
            spread = spec.start_spread
            poses.append(("params' rest pose q_rest", params.q_rest, spread))
        if spec.has_object:
            model = FingerModel(params)
            for tension in ranges.touch_tension:
                what = f"the pose touching the object at {tension:g} N of tension"
                poses.append((what, model.static_equilibrium(tension), 0.0))
        for what, q, spread in poses:
            for j, (lo, hi) in enumerate(limits.joint_limits):
                if not (lo <= q[j] - spread and q[j] + spread <= hi):
                    plus = f" ± {spread:g} rad (the start's spread)" if spread else ""
                    raise ValueError(
                        f"{what}{plus} must lie within limits.joint_limits[{j}] = "
                        f"({lo:g}, {hi:g}) [rad], got {('q_p', 'q_d')[j]} = "
                        f"{q[j]:.4g} rad (task={self.task!r}; change params, "
                        "object_ranges.touch_tension or limits.joint_limits)"
                    )

    @property
    def steps_per_frame(self) -> int:
        """Env steps between frames of ``human`` and ``rgb_array_list``."""
        return max(1, round(1.0 / (self.render_fps * self.control_dt)))

    def _checked_noise(self) -> str | MeasurementNoise | None:
        noise = self.observation_noise
        if isinstance(noise, str):
            return _choice("observation_noise", noise, NOISE_PRESETS)
        if isinstance(noise, Mapping):
            return noise_from_data(noise, "observation_noise")
        if noise is not None and not isinstance(noise, NOISE_MODELS):
            raise TypeError(
                f"observation_noise must be None, one of {NOISE_PRESETS}, a noise "
                f"model or its mapping, got {type(noise).__name__}"
            )
        return noise

    @classmethod
    def from_kwargs(cls, **kwargs: Any) -> FingerEnvConfig:
        """The configuration of ``gym.make``'s keyword arguments.

        Raises:
            TypeError: On a keyword that is not a field (named in the message).
        """
        names = [f.name for f in dataclasses.fields(cls)]
        for key in kwargs:
            if key not in names:
                # Python's own wording, which tools match on (TorchRL's GymEnv
                # retries without an argument the env does not take)
                raise TypeError(
                    f"UnderactuatedFingerEnv.__init__() got an unexpected keyword "
                    f"argument {key!r}; expected some of {names}"
                )
        return cls(**kwargs)

    @property
    def joint_noise(self) -> MeasurementNoise | None:
        """The joint-angle noise model (a preset resolved)."""
        noise = self.observation_noise
        return _noise_preset(noise) if isinstance(noise, str) else noise

    @property
    def sensor(self) -> ForceSensor:
        """The force sensor: the given one, the default, or an exact one of ±20 N."""
        if self.force_sensor is not None:
            return self.force_sensor
        default = default_sensors()[1]
        if self.observation_noise is None:
            return ForceSensor(max_force=default.max_force)
        return default

    def to_kwargs(self) -> dict[str, Any]:
        """The configuration as plain data: ``gym.make``'s keyword arguments, JSON-ready."""
        return plain_kwargs(
            {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        )


class PlainDataSpec:
    """An env whose ``spec`` keeps its kwargs as plain data (a JSON-ready ``EnvSpec``).

    ``gym.make`` and ``gym.make_vec`` set ``spec``; a structured argument given
    as an object (``RewardWeights(...)``) is kept as the mapping of its fields,
    which builds the same env, so ``EnvSpec.from_json(env.spec.to_json())``
    round-trips.
    """

    _spec: EnvSpec | None = None

    @property
    def spec(self) -> EnvSpec | None:
        """The ``EnvSpec`` that made this env, its kwargs as plain data."""
        return self._spec

    @spec.setter
    def spec(self, spec: EnvSpec | None) -> None:
        self._spec = (
            None
            if spec is None
            else dataclasses.replace(spec, kwargs=plain_kwargs(spec.kwargs))
        )


def plain_kwargs(kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """``kwargs`` with every structured value as plain data (for a JSON-ready ``EnvSpec``).

    Keys the configuration does not know are left as they are.
    """
    plain = dict(kwargs)
    for name, value in kwargs.items():
        if name == "observation_noise" and isinstance(value, NOISE_MODELS):
            plain[name] = noise_to_data(value)
        elif name in _DATACLASS_FIELDS and dataclasses.is_dataclass(value):
            plain[name] = dataclass_to_data(value)
        elif name == "autoreset_mode" and isinstance(value, AutoresetMode):
            plain[name] = value.name  # the vector env takes the name back
    return plain
