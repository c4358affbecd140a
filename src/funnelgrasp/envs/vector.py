"""The native batched vector env and an SB3 ``VecEnv`` over the same engine."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from funnelgrasp.envs.finger import UnderactuatedFingerEnv, make_batch
from funnelgrasp.envs.rendering import render_frame
from funnelgrasp.plant import kernel

__all__ = ["UnderactuatedFingerVectorEnv", "seeds_for"]


def seeds_for(seed: int | Sequence[int | None] | None, n: int) -> list[int | None]:
    """Per-env seeds the way Gymnasium's ``SyncVectorEnv`` spreads them (``seed + i``)."""
    if seed is None:
        return [None] * n
    if isinstance(seed, int | np.integer):
        return [int(seed) + i for i in range(n)]
    seeds = list(seed)
    if len(seeds) != n:
        raise ValueError(f"seed must be an int or {n} seeds, got {len(seeds)}")
    return seeds


class UnderactuatedFingerVectorEnv(VectorEnv):
    """``N`` fingers stepped in one batched kernel, with Gymnasium's NEXT_STEP autoreset.

    Built by ``gym.make_vec("UnderactuatedFinger-v0", num_envs=N,
    vectorization_mode="vector_entry_point", **env_kwargs)``; takes the single
    env's keyword arguments (see :class:`UnderactuatedFingerEnv`). Env ``i``
    seeded with ``seed + i`` behaves exactly like a single env seeded so.
    ``info`` holds the single env's keys as arrays, each with its ``_key`` mask.
    """

    metadata = {
        **UnderactuatedFingerEnv.metadata,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self, num_envs: int = 1, max_episode_steps: int | None = None, **kwargs: Any
    ) -> None:
        """Build ``num_envs`` fingers; ``max_episode_steps`` truncates each episode."""
        if not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.batch, cfg = make_batch(int(num_envs), max_episode_steps, **kwargs)
        self.num_envs = int(num_envs)
        self.render_mode, self.render_size = cfg["render_mode"], int(cfg["render_size"])
        self.single_observation_space = spaces.Box(
            self.batch.observation_low, self.batch.observation_high, dtype=np.float32
        )
        self.single_action_space = spaces.Box(
            self.batch.action_low, self.batch.action_high, dtype=np.float32
        )
        self.observation_space = batch_space(
            self.single_observation_space, self.num_envs
        )
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._autoreset = np.zeros(self.num_envs, dtype=bool)

    def _reset_envs(
        self,
        indices: npt.NDArray[np.int64],
        seeds: Sequence[int | None],
        options: dict[str, Any] | None,
    ) -> None:
        rngs = []
        for i, seed in zip(indices, seeds, strict=True):
            if seed is not None or self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random(seed)
            rngs.append(self._rngs[i])
        self.batch.reset(indices, rngs, options)

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every env (or those in ``options["reset_mask"]``)."""
        options = dict(options or {})
        mask = np.asarray(options.pop("reset_mask", np.ones(self.num_envs, dtype=bool)))
        if mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
            raise ValueError(
                f"reset_mask must be a bool array of shape ({self.num_envs},), got {mask!r}"
            )
        indices = np.flatnonzero(mask)
        seeds = [
            s for s, m in zip(seeds_for(seed, self.num_envs), mask, strict=True) if m
        ]
        self._reset_envs(indices, seeds, options)
        self._autoreset[indices] = False
        return self.batch.observation(), self._vector_info(self.batch.info())

    def step(
        self, actions: npt.ArrayLike
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every env; those that ended on the previous step are reset instead."""
        obs, reward, terminated, truncated = self.batch.step(actions)
        if self._autoreset.any():
            indices = np.flatnonzero(self._autoreset)
            self._reset_envs(indices, [None] * len(indices), None)  # zeroes their terms
            obs = self.batch.observation()
            reward[indices] = 0.0
            terminated[indices] = False
            truncated[indices] = False
        self._autoreset = terminated | truncated
        return obs, reward, terminated, truncated, self._vector_info(self.batch.info())

    def _vector_info(self, info: dict[str, np.ndarray]) -> dict[str, Any]:
        mask = np.ones(self.num_envs, dtype=bool)
        out: dict[str, Any] = {}
        for key, value in info.items():
            out[key] = value
            out[f"_{key}"] = mask
        return out

    def render(self) -> tuple[np.ndarray, ...] | None:
        """Frames of every env (``rgb_array``)."""
        if self.render_mode != "rgb_array":
            gym.logger.warn("the vector env renders only with render_mode='rgb_array'")
            return None
        b = self.batch
        frames = []
        for i in range(self.num_envs):
            contact = b.out[i, : kernel.N_CONTACT_OUTPUTS].reshape(
                2, kernel.CONTACT_PER_LINK
            )
            frames.append(
                render_frame(
                    b.plants[i],
                    b.x[i],
                    contact[:, kernel.C_FORCE_X : kernel.C_FORCE_Y + 1],
                    contact[:, kernel.C_DISTANCE],
                    f"env {i} | t = {b.time[i]:.3f} s",
                    self.render_size,
                )
            )
        return tuple(frames)
