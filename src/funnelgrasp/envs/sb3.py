"""An SB3 ``VecEnv`` over the batched engine (needs the ``rl`` extra).

SB3 does not take a Gymnasium ``VectorEnv``; this class gives it the batched
fingers directly, with SB3's conventions: same-step autoreset, the last
observation of a finished episode in ``info["terminal_observation"]``, and
``info["TimeLimit.truncated"]``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from funnelgrasp import MAX_EPISODE_STEPS
from funnelgrasp.envs.finger import make_batch
from funnelgrasp.envs.vector import seeds_for

__all__ = ["FingerSB3VecEnv"]


class FingerSB3VecEnv(VecEnv):
    """``num_envs`` fingers for SB3, stepped in one batched kernel.

    Args:
        num_envs: Number of fingers.
        max_episode_steps: Truncate each episode after this many steps.
        seed: Seed of env ``i`` is ``seed + i`` (as in the vector env).
        **kwargs: The single env's keyword arguments.
    """

    def __init__(
        self,
        num_envs: int,
        max_episode_steps: int | None = MAX_EPISODE_STEPS,
        seed: int | None = None,
        **kwargs: Any,
    ) -> None:
        """Build the batch."""
        self.batch, _ = make_batch(int(num_envs), max_episode_steps, **kwargs)
        super().__init__(
            num_envs=int(num_envs),
            observation_space=spaces.Box(
                self.batch.observation_low,
                self.batch.observation_high,
                dtype=np.float32,
            ),
            action_space=spaces.Box(
                self.batch.action_low, self.batch.action_high, dtype=np.float32
            ),
        )
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._actions: np.ndarray | None = None
        if seed is not None:
            self.seed(seed)

    def _reset_envs(self, indices: Sequence[int], seeds: Sequence[int | None]) -> None:
        rngs = []
        for i, seed in zip(indices, seeds, strict=True):
            if seed is not None or self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random(seed)
            rngs.append(self._rngs[i])
        self.batch.reset(list(indices), rngs, None)

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seeds for the next :meth:`reset` (``seed + i``)."""
        self._seeds = seeds_for(seed, self.num_envs)
        return self._seeds

    def reset(self) -> np.ndarray:
        """Reset every env with the pending seeds."""
        self._reset_envs(range(self.num_envs), self._seeds)
        self._reset_seeds()
        return self.batch.observation()

    def step_async(self, actions: np.ndarray) -> None:
        """Store the actions for :meth:`step_wait`."""
        self._actions = np.asarray(actions)

    def step_wait(
        self,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """Step all fingers; finished episodes restart at once (SB3's convention)."""
        obs, reward, terminated, truncated = self.batch.step(self._actions)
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
            self._reset_envs(finished, [None] * len(finished))
            obs = self.batch.observation()
        return obs, reward.astype(np.float32), done, infos

    def close(self) -> None:
        """Nothing to release."""

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """An attribute of the engine, once per index (the fingers share it)."""
        return [getattr(self.batch, attr_name) for _ in self._indices(indices)]

    def set_attr(
        self, attr_name: str, value: Any, indices: VecEnvIndices = None
    ) -> None:
        """Set an attribute of the engine (shared by all fingers)."""
        setattr(self.batch, attr_name, value)

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        """Call a method of the engine, once per index."""
        method = getattr(self.batch, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        """No finger is wrapped."""
        return [False for _ in self._indices(indices)]
