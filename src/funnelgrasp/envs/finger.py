"""The ``UnderactuatedFinger-v0`` Gymnasium environment."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt
from gymnasium import spaces
from gymnasium.error import ResetNeeded

from funnelgrasp.checks import check_array, check_integer, check_seed
from funnelgrasp.envs.config import RENDER_MODES, FingerEnvConfig, PlainDataSpec
from funnelgrasp.envs.core import FingerBatch

__all__ = ["UnderactuatedFingerEnv", "make_batch"]


def make_batch(
    num_envs: int, max_episode_steps: int | None = None, **kwargs: Any
) -> FingerBatch:
    """Check the env keyword arguments (:class:`FingerEnvConfig`) and build the batched engine.

    Args:
        num_envs: Batch size, a positive integer.
        max_episode_steps: Truncate after this many steps, a positive integer,
            or ``None`` (never).
        **kwargs: The env's keyword arguments.

    Raises:
        TypeError: On an unknown keyword or an argument of the wrong type.
        ValueError: On an argument out of range.
    """
    num_envs = check_integer("num_envs", num_envs, "envs")
    if max_episode_steps is not None:
        max_episode_steps = check_integer(
            "max_episode_steps", max_episode_steps, "steps"
        )
    return FingerBatch(
        num_envs, FingerEnvConfig.from_kwargs(**kwargs), max_episode_steps
    )


class UnderactuatedFingerEnv(PlainDataSpec, gym.Env[np.ndarray, np.ndarray]):
    """A tendon-driven, compliant two-link finger grasping an object it does not know.

    ## Description

    The finger of the SDM / iHY hands as modelled by Garcia-Rosas et al.: two
    rigid links with torsion springs at both joints, viscous damping and one
    tendon that can only pull. Each episode draws an unknown disk (position,
    radius, stiffness, damping, friction, mobility) that the finger must
    approach, grasp with a reference force, and push along its slide to a
    target. The physics is RK4 at ``physics_dt`` (default 1e-4 s) under a
    zero-order hold of the action, so accuracy does not depend on ``control_dt``.

    ## Action Space

    ``action_mode="tendon"`` (default), ``Box(0, F_max, (1,), float32)``:

    | Num | Action          | Min | Max         | Unit |
    |-----|-----------------|-----|-------------|------|
    | 0   | tendon tension  | 0   | F_max = 10  | N    |

    ``action_mode="joint_torque"`` (the paper's idealised two motors),
    ``Box(-0.2, 0.2, (2,), float32)``:

    | Num | Action          | Min  | Max | Unit |
    |-----|-----------------|------|-----|------|
    | 0   | proximal torque | -0.2 | 0.2 | N·m  |
    | 1   | distal torque   | -0.2 | 0.2 | N·m  |

    Out-of-range actions are clipped to the bounds (a negative tension becomes
    0: a tendon cannot push); the clipped action is ``info["action"]``. An
    action must have the space's shape exactly (``(1,)`` or ``(2,)``; a bare
    number or a ``(1, 1)`` array raises ``ValueError``, as does a NaN or
    infinite action; text or other objects raise ``TypeError``). SB3 users
    wrap the env with ``gymnasium.wrappers.RescaleAction`` to [-1, 1].

    ## Observation Space

    ``Box(low, high, (8,), float32)``, or ``(10,)`` with ``observe_velocity``;
    values are clipped into the box (only measurements can reach its bounds:
    reference ranges, limits and reset options it could not show are refused
    when given, so ``F_ref`` and ``s*`` are always observed as they are):

    | Num | Observation                   | Min   | Max  | Unit |
    |-----|-------------------------------|-------|------|------|
    | 0   | measured q_p                  | -1.1  | 3.1  | rad  |
    | 1   | measured q_d                  | -1.1  | 3.1  | rad  |
    | 2   | measured fingertip force      | -20   | 20   | N    |
    | 3   | reference contact force F_ref | 0     | 5    | N    |
    | 4   | manipulation target s*        | -0.05 | 0.05 | m    |
    | 5   | phase is approach             | 0     | 1    | -    |
    | 6   | phase is stabilize            | 0     | 1    | -    |
    | 7   | phase is manipulate           | 0     | 1    | -    |
    | 8-9 | true q̇ (``observe_velocity``) | -50   | 50   | rad/s|

    Noise (``observation_noise="default"``): joints get 0.5 mrad Gaussian
    jitter and a 12-bit encoder's quantisation (2π/4096 rad); the force sensor
    10 mN Gaussian noise and 1 mN resolution; the sensor saturates at ±20 N
    (also without noise, unless ``force_sensor`` says otherwise). ``"gaussian"``, ``"sinusoid"``
    (the paper's 0.01 sin(5000 t + φ) rad, φ drawn per episode),
    ``"quantised"``, ``"all"`` (sinusoid, Gaussian, then the encoder), any ``GaussianNoise`` /
    ``SinusoidalNoise`` / ``QuantisationNoise`` / ``CompositeNoise`` (applied
    in its order; a sinusoid's ``phase`` as given, ``None`` drawn per episode),
    its mapping (``{"kind": "gaussian", "std": 5e-4}``), or ``None`` (exact).
    The readings are those ``funnelgrasp.sim.simulate`` gives for the same
    models and noise stream (``batch.noise_stream(0)``). All noise is drawn from
    the env's ``np_random``. Nothing
    in the observation tells where the object is or what it is made of.
    ``F_ref`` is 0 and ``s*`` 0 in tasks that have none; the phase entries are
    all 0 in ``free``. ``s`` is the object's displacement along its slide,
    which runs along −x (the fingertip pushes it away from the palm's centre).

    ## Rewards

    The reward is the sum of the terms below, each in ``info`` under its name
    every step (zero where inactive); weights in ``RewardWeights``. The shaping
    terms are rates per second (a step adds rate × ``control_dt``), each capped,
    so a whole episode's shaping costs at most about 5 per second; failing
    (−100) therefore always costs more than waiting out the episode, and
    completing a phase (+10) more than either.

    - ``reward_distance``: approach: ``−gap / 5 cm`` per second, the gap
      between finger and object capped at 0.2 m.
    - ``reward_impact``: approach: ``−(F − 1 N)⁺`` per second (capped at 5 N).
    - ``reward_force``: stabilize: ``−|F − F_ref|`` per second [N] (capped at 5 N).
    - ``reward_position``: manipulate: ``−|s − s*| / 1 cm`` per second (capped at 5 cm).
    - ``reward_band``: manipulate: newtons outside the force band [0.05, 3] N,
      per second.
    - ``reward_ctrl``: ``−0.1 ‖a / a_max‖²`` per second.
    - ``reward_success``: +10 when a phase is completed.
    - ``reward_failure``: −100 when the episode fails.

    ## Starting State

    ``free``: at rest at ``q_rest ± 0.2`` rad, no object. ``approach``,
    ``full``: at rest at ``q_rest ± 0.1`` rad, the object on the fingertip's
    closing path where a tension in [1, 2] N would first touch it, its contact
    normal turned by up to ±0.3 rad. ``stabilize``, ``manipulate``: at rest in
    the pose a tension in [1, 2] N holds, touching the object with a force in
    [0.05, 0.3] N. The object: radius 15–30 mm, Hunt–Crossley stiffness
    1e4–5e4 N/m^1.5 and damping 0.2–2 s/m, friction 0.3–1.0; fixed in
    ``approach`` and ``stabilize``, on a slide along −x in ``manipulate`` and
    ``full`` (mass 20–100 g, spring 20–50 N/m, damper 1–5 N·s/m). References:
    ``F_ref`` in [0.1, 0.6] N, ``s*`` in [3, 12] mm (reachable with
    ``F_max``: the springs take most of the tendon's torque, so the fingertip
    presses about 1 N at most at 10 N of tension). Ranges in ``ObjectRanges``; ``reset(options=...)`` takes
    ``"q"`` [rad], ``"qdot"`` [rad/s], a fixed ``"object"`` (``DiskObject`` or
    its dict), ``"force_reference"`` [N] and ``"target"`` [m], each only where
    the task uses it. With a fixed object and no ``"q"``, ``stabilize`` and
    ``manipulate`` start at the rest pose on the tendon's path that presses on
    it with the drawn initial force (``ValueError`` if the finger cannot reach
    it); ``manipulate`` and ``full`` need a movable object.

    ## Episode End

    Termination: success (approach: touching for ``approach_dwell`` = 50 ms
    with the peak force under 1 N; stabilize: ``|F − F_ref| ≤ max(0.05 N, 10 %)`` for 0.2 s;
    manipulate: ``|s − s*| ≤ 2 mm`` with the force in the band for 0.2 s;
    full: all three in turn), or failure: a joint leaves [-0.6, 2.6] rad, a
    contact force exceeds 5 N, the approach impact exceeds 1 N, contact is lost
    for 0.1 s while manipulating, or the simulation diverged.
    ``info["termination_reason"]`` says which; when a failure and a completed
    phase coincide, the failure wins. Bounds, thresholds and timings are the
    fields of ``TaskLimits``. Truncation: Gymnasium's
    ``max_episode_steps`` (registered: 5000 steps, 5 s at the default rate).
    Once an episode has terminated, ``step()`` raises Gymnasium's
    ``ResetNeeded`` until ``reset()`` (Gymnasium leaves such a step undefined;
    ``step()`` before the first ``reset()`` raises it too, also without
    ``gym.make``'s ``OrderEnforcing``).

    ## Arguments

    | Parameter | Type | Default | Description |
    |---|---|---|---|
    | `task` | str | `"full"` | `"free"`, `"approach"`, `"stabilize"`, `"manipulate"`, `"full"` |
    | `action_mode` | str | `"tendon"` | `"tendon"` or `"joint_torque"` |
    | `params` | FingerParams or mapping | Table II | the finger |
    | `control_dt` | float | `1e-3` | seconds per env step, > 0 [s] |
    | `physics_dt` | float | `1e-4` | largest RK4 substep, ≥ control_dt / 10⁴ [s] |
    | `observation_noise` | str, noise, mapping or None | `"default"` | see above |
    | `force_sensor` | ForceSensor, mapping or None | default sensor | fingertip force sensor |
    | `observe_velocity` | bool | `False` | append true q̇ (ablations) |
    | `object_ranges` | ObjectRanges or mapping | defaults | the unknown object's ranges |
    | `limits` | TaskLimits or mapping | defaults | bounds and thresholds |
    | `reward_weights` | RewardWeights or mapping | defaults | weights of the reward terms |
    | `render_mode` | str or None | `None` | `"rgb_array"`, `"rgb_array_list"` or `"human"` |
    | `render_size` | int | `400` | frame width and height, in [16, 4096] [px] |
    | `render_fps` | float or None | `None` | frame rate of `human` and `rgb_array_list`, in (0, 1/control_dt] [frames/s]; `None`: 50, or a frame per step where steps exceed 20 ms |

    The arguments form one ``FingerEnvConfig`` (``env.unwrapped.config``),
    which checks each with its unit and range, and that they agree (reference
    ranges within the observation's bounds, starts within the joint limits;
    docs/environment.md lists the rules); a mapping takes the fields of
    its class (JSON and YAML give lists for the pairs). ``env.spec`` keeps them
    as plain data, so ``EnvSpec.from_json(env.spec.to_json())`` makes the same
    env.

    >>> import gymnasium as gym
    >>> import funnelgrasp
    >>> env = gym.make("UnderactuatedFinger-v0", task="approach")
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape
    (8,)

    Rendering: ``rgb_array`` gives a frame whenever ``render()`` is called
    (``metadata["render_fps"]`` is ``1 / control_dt``: a frame per step plays in
    real time); ``rgb_array_list`` takes a frame every ``render_fps`` of
    simulated time (50 frames/s by default, and the episode's last) and
    ``render()`` returns those since its last call: Gymnasium's
    ``RecordVideo`` on it records a 5 s episode as 250 frames, not 5000
    (docs/environment.md); ``human`` draws a matplotlib window at
    ``render_fps``, in real time.

    ## Version History

    - v0: initial release. Corrected within v0, before any release of the
      package: a ``SinusoidalNoise`` given explicitly is applied with its own
      ``phase`` (it was redrawn per episode; ``phase=None`` still is), a
      ``CompositeNoise`` in its own order (quantisation was always last) and
      several ``GaussianNoise`` parts draw independent normals (their
      variances were summed). The default noise and every preset read bit for
      bit as before, so every published figure and the shipped agents stand;
      docs/design.md gives the reasons for not bumping the version.

    ## References

    R. Garcia-Rosas, J. M. Portella-Delgado, Y. Tan, D. Nešić, "Nonlinear
    Observer Based Control Design for an Under-actuated Compliant Robotic Hand".
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 1000}

    def __init__(self, **kwargs: Any) -> None:
        """Build the env; see the class docstring for the keyword arguments."""
        super().__init__()
        self._batch = batch = make_batch(1, None, **kwargs)
        config = batch.config
        self.task, self.action_mode = config.task, config.action_mode
        self.render_mode, self.render_size = config.render_mode, config.render_size
        self.observation_space = spaces.Box(
            batch.observation_low, batch.observation_high, dtype=np.float32
        )
        self.action_space = spaces.Box(
            batch.action_low, batch.action_high, dtype=np.float32
        )
        # human and rgb_array_list take a frame every few steps (a viewing
        # rate); rgb_array a frame whenever asked, so a recorder that asks
        # every step plays in real time at the control rate
        self._frame_every = config.steps_per_frame
        every = 1 if self.render_mode == "rgb_array" else self._frame_every
        self.metadata = {
            **self.metadata,
            "render_fps": 1.0 / (every * batch.control_dt),
        }
        # the kernel's action row, reused by every step (float64, one env)
        self._action_row = np.zeros((1, batch.action_low.size))
        self._action_shape = self.action_space.shape
        self._frames: list[npt.NDArray[np.uint8]] = []
        self._window = None
        # None while an episode runs; "" before the first reset, else why the
        # last episode terminated
        self._ended: str | None = ""

    @property
    def config(self) -> FingerEnvConfig:
        """The env's configuration (every keyword argument, checked)."""
        return self._batch.config

    @property
    def batch(self) -> FingerBatch:
        """The batched engine underneath (a batch of one)."""
        return self._batch

    @property
    def dt(self) -> float:
        """Seconds per env step, ``control_dt`` [s] (the name Gymnasium's MuJoCo envs use)."""
        return self._batch.control_dt

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[npt.NDArray[np.float32], dict[str, Any]]:
        """Start an episode: draw the object and start state from ``np_random``.

        Raises:
            ValueError: On a seed that is not a whole number in ``[0, 2**63)``
                or a bad option (named, with its range and unit).
            TypeError: On ``options`` that are not a mapping, or an option of
                the wrong type.
        """
        if seed is not None:
            check_seed("seed", seed)
        super().reset(seed=seed)
        self._ended = ""  # until the new episode is set up: a failed reset ends the old
        self._batch.reset([0], [self.np_random], options)
        self._ended = None
        if self.render_mode == "human":
            self.render()
        elif self.render_mode == "rgb_array_list":
            self._frames = [self._batch.frame(0, self.render_size)]
        return self._batch.observation_row(0), self._batch.info_of(0)

    def step(
        self, action: npt.ArrayLike
    ) -> tuple[npt.NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """Hold ``action`` for ``control_dt`` seconds.

        Args:
            action: An array of the action space's shape exactly, ``(1,)`` or
                ``(2,)`` (as ``action_space.contains`` asks; a bare number is
                not one).

        Raises:
            gymnasium.error.ResetNeeded: Before the first :meth:`reset`, or
                after a step that terminated the episode (Gymnasium leaves
                such a step undefined; here it is refused, rather than repeat
                the last step's reward forever).
            TypeError: On an action that is not an array of real numbers.
            ValueError: On an action of another shape, or a NaN or infinite one.
        """
        if self._ended is not None:
            raise ResetNeeded(
                f"Cannot call step() after the episode terminated ({self._ended}): "
                "call reset() first"
                if self._ended
                else "Cannot call step() before calling reset()"
            )
        batch = self._batch
        row = self._action_row
        if (
            type(action) is np.ndarray
            and action.shape == self._action_shape
            and action.dtype.kind == "f"
        ):  # the agents' actions: written into the kernel's row, exactly in float64
            row[0] = action
        else:  # anything else is checked (and refused) as the space asks
            row[0] = check_array(
                "action", action, self.action_space.shape, batch.action_unit
            )
        batch.advance(row, checked=True)
        info, reward, code, steps = batch.outcome_of(0)
        if self.render_mode is not None:
            on_frame = steps % self._frame_every == 0
            if self.render_mode == "human" and on_frame:
                self.render()
            elif self.render_mode == "rgb_array_list" and (on_frame or code):
                self._frames.append(batch.frame(0, self.render_size))  # and the last
        terminated = code != 0
        if terminated:
            self._ended = info["termination_reason"]
        # truncation is Gymnasium's TimeLimit's job for the single env
        return batch.observation_row(0), reward, terminated, False, info

    def render(
        self,
    ) -> npt.NDArray[np.uint8] | list[npt.NDArray[np.uint8]] | None:
        """An RGB frame (``rgb_array``), the frames since the last call (``rgb_array_list``), or a window (``human``, needs matplotlib)."""
        if self.render_mode is None:
            gym.logger.warn(
                "render() called without a render_mode; pass render_mode to gym.make"
            )
            return None
        if self.render_mode == "rgb_array_list":
            frames, self._frames = self._frames, []
            return frames
        frame = self._batch.frame(0, self.render_size)
        if self.render_mode == "rgb_array":
            return frame
        try:
            import matplotlib.pyplot as plt
        except ImportError as err:  # pragma: no cover - depends on the extra
            raise gym.error.DependencyNotInstalled(
                "render_mode='human' needs matplotlib: pip install 'funnelgrasp[plot]'"
            ) from err
        if self._window is None:
            plt.ion()
            _, axis = plt.subplots()
            axis.set_axis_off()
            self._window = axis.imshow(frame)
        else:
            self._window.set_data(frame)
        # the window is redrawn every few steps, in real time
        plt.pause(self._frame_every * self._batch.control_dt)
        return None

    def close(self) -> None:
        """Close the ``human`` window if one is open."""
        if self._window is not None:
            import matplotlib.pyplot as plt

            plt.close(self._window.figure)
            self._window = None
