"""An SB3 ``VecEnv`` over the batched engine (needs the ``rl`` extra).

SB3 does not take a Gymnasium ``VectorEnv``; this class gives it the batched
fingers directly, with SB3's conventions: same-step autoreset, the last
observation of a finished episode in ``info["terminal_observation"]``, and
``info["TimeLimit.truncated"]``. To keep a step of 1024 fingers cheap, the
``info`` of an env whose episode goes on is empty; a finished episode's carries
``is_success`` and ``termination_reason`` too.

SB3's per-env calls (``get_attr``, ``set_attr``, ``env_method``,
``env_is_wrapped``) reach, for index ``i``, a view of finger ``i`` that acts
as its single env would: ``spec``, the single spaces, ``render_mode``,
``reset(seed=..., options=...)`` and ``render()``; what the view does not have
is looked up on the shared engine (``FingerSB3VecEnv.batch``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from funnelgrasp.checks import (
    check_array,
    check_bool,
    check_finite_rows,
    check_integer,
)
from funnelgrasp.envs.config import plain_kwargs
from funnelgrasp.envs.finger import make_batch
from funnelgrasp.envs.vector import seeds_for
from funnelgrasp.tasks import MAX_EPISODE_STEPS

__all__ = ["FingerSB3VecEnv", "rescale_action"]


def rescale_action(action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Map an action in ``[-1, 1]`` (clipped) linearly onto ``[low, high]``."""
    unit = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    return low + 0.5 * (unit + 1.0) * (high - low)


class FingerSB3VecEnv(VecEnv):
    """``num_envs`` fingers for SB3, stepped in one batched kernel.

    Args:
        num_envs: Number of fingers.
        max_episode_steps: Truncate each episode after this many steps.
        seed: Seed of env ``i`` is ``seed + i`` (as in the vector env).
        normalize_actions: Take actions in ``[-1, 1]`` and map them linearly to
            the physical bounds (what SB3 recommends; for a single env use
            ``gymnasium.wrappers.RescaleAction`` instead).
        **kwargs: The single env's keyword arguments.
    """

    def __init__(
        self,
        num_envs: int,
        max_episode_steps: int | None = MAX_EPISODE_STEPS,
        seed: int | None = None,
        normalize_actions: bool = False,
        **kwargs: Any,
    ) -> None:
        """Build the batch.

        Raises:
            TypeError: On an unknown keyword or an argument of the wrong type
                (``normalize_actions`` must be a bool).
            ValueError: On an argument out of range (named, with its range).
        """
        num_envs = check_integer("num_envs", num_envs, "envs")
        self.normalize_actions = check_bool("normalize_actions", normalize_actions)
        self.batch = make_batch(num_envs, max_episode_steps, **kwargs)
        self.render_mode = self.batch.config.render_mode
        self.render_size = self.batch.config.render_size
        low, high = self.batch.action_low, self.batch.action_high
        if self.normalize_actions:
            action_space = spaces.Box(-1.0, 1.0, low.shape, dtype=np.float32)
        else:
            action_space = spaces.Box(low, high, dtype=np.float32)
        # SB3's VecEnv reads render_mode through get_attr while it initialises
        self.num_envs = num_envs
        self._views = [_FingerView(self, i) for i in range(self.num_envs)]
        super().__init__(
            num_envs=num_envs,
            observation_space=spaces.Box(
                self.batch.observation_low,
                self.batch.observation_high,
                dtype=np.float32,
            ),
            action_space=action_space,
        )
        self._actions: np.ndarray | None = None
        if seed is not None:
            self.seed(seed)
        self.spec = dataclasses.replace(
            gym.spec("UnderactuatedFinger-v0"),
            kwargs=plain_kwargs(kwargs),
            max_episode_steps=max_episode_steps,
        )
        self.single_action_space = action_space

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seeds for the next :meth:`reset` (``seed + i``)."""
        self._seeds = seeds_for(seed, self.num_envs)
        return self._seeds

    def reset(self) -> np.ndarray:
        """Reset every env with the pending seeds."""
        self.batch.reset_seeded(range(self.num_envs), self._seeds)
        self._reset_seeds()
        return self.batch.observation()

    def step_async(self, actions: np.ndarray) -> None:
        """Store the actions for :meth:`step_wait`.

        Raises:
            TypeError: On actions that are not an array of real numbers.
            ValueError: On actions whose shape is not ``(num_envs, action size)``
                exactly, or a NaN or infinity (the message names the envs
                whose rows hold one).
        """
        unit = "-" if self.normalize_actions else self.batch.action_unit
        shape = (self.num_envs, *self.action_space.shape)
        actions = check_array("actions", actions, shape, unit)
        # here, before the rescaling, whose clip would turn an infinity into a
        # bound (and so that step_async, which SB3 calls, is the one to raise)
        if not np.isfinite(actions).all():
            check_finite_rows("actions", actions, unit)
        if self.normalize_actions:
            actions = rescale_action(
                actions, self.batch.action_low, self.batch.action_high
            )
        self._actions = actions

    def step_wait(
        self,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """Step all fingers; finished episodes restart at once (SB3's convention)."""
        obs, reward, terminated, truncated = self.batch.step(self._actions, "actions")
        done = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if done.any():
            info = self.batch.info()
            finished = np.flatnonzero(done)
            for i in finished:
                infos[i]["terminal_observation"] = obs[i]
                infos[i]["TimeLimit.truncated"] = bool(
                    truncated[i] and not terminated[i]
                )
                if "is_success" in info:
                    infos[i]["is_success"] = bool(info["is_success"][i])
                infos[i]["termination_reason"] = info["termination_reason"][i]
            self.batch.reset_seeded(finished, [None] * len(finished))
            obs = self.batch.last_observation()
        return obs, reward.astype(np.float32), done, infos

    def close(self) -> None:
        """Nothing to release."""

    def get_images(self) -> Sequence[np.ndarray | None]:
        """One frame per finger."""
        return [self.batch.frame(i, self.render_size) for i in range(self.num_envs)]

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """``attr_name`` of each finger's view (or of the shared engine), per index."""
        return [getattr(self._views[i], attr_name) for i in self._indices(indices)]

    def set_attr(
        self, attr_name: str, value: Any, indices: VecEnvIndices = None
    ) -> None:
        """Set an attribute of the engine, which all fingers share.

        Raises:
            ValueError: If ``indices`` names some fingers only (one engine
                cannot hold a value for some of its fingers).
        """
        if attr_name in vars(_FingerView):
            raise ValueError(
                f"set_attr({attr_name!r}): each finger reads it from this VecEnv, "
                "which fixes it at construction"
            )
        if sorted(set(self._indices(indices))) != list(range(self.num_envs)):
            raise ValueError(
                f"set_attr({attr_name!r}) sets the engine all {self.num_envs} "
                f"fingers share; indices must name all of them, got {indices!r}"
            )
        setattr(self.batch, attr_name, value)

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        """Call ``method_name`` on each finger's view (or the shared engine), per index.

        ``env_method("reset", seed=..., options=...)`` resets those fingers
        alone and returns each one's ``(obs, info)``, as a single env does.
        """
        return [
            getattr(self._views[i], method_name)(*method_args, **method_kwargs)
            for i in self._indices(indices)
        ]

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        """No finger is wrapped."""
        return [False for _ in self._indices(indices)]


class _FingerView:
    """Finger ``index`` of a :class:`FingerSB3VecEnv`, as its single env looks to SB3.

    What it does not have itself it reads from the shared engine.
    """

    def __init__(self, vec_env: FingerSB3VecEnv, index: int) -> None:
        self._vec_env = vec_env
        self._index = index

    @property
    def spec(self) -> EnvSpec:
        """The single env's ``EnvSpec`` (the registered id, these kwargs)."""
        return self._vec_env.spec

    @property
    def observation_space(self) -> spaces.Space:
        """The single env's observation space."""
        return self._vec_env.observation_space

    @property
    def action_space(self) -> spaces.Space:
        """The single env's action space (``[-1, 1]`` with normalised actions)."""
        return self._vec_env.action_space

    @property
    def render_mode(self) -> str | None:
        """The render mode all fingers share."""
        return self._vec_env.render_mode

    @property
    def normalize_actions(self) -> bool:
        """Whether actions in ``[-1, 1]`` are mapped onto the bounds."""
        return self._vec_env.normalize_actions

    @property
    def dt(self) -> float:
        """Seconds per env step [s], as the single env's ``dt``."""
        return self._vec_env.batch.control_dt

    @property
    def unwrapped(self) -> _FingerView:
        """Itself: a finger of the batch is wrapped in nothing."""
        return self

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset this finger alone: its first observation and ``info``."""
        batch = self._vec_env.batch
        batch.reset_seeded([self._index], [seed], options)
        return batch.observation()[self._index].copy(), batch.info_of(self._index)

    def render(self) -> np.ndarray | None:
        """This finger's frame (``rgb_array``)."""
        return self._vec_env.batch.frame(self._index, self._vec_env.render_size)

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):  # not the engine's: copies and pickles ask for these
            raise AttributeError(name)
        return getattr(self._vec_env.batch, name)
