"""The native batched vector env (Gymnasium ``VectorEnv``) over the batched engine."""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt
from gymnasium import spaces
from gymnasium.error import ResetNeeded
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from funnelgrasp.checks import check_array, check_integer, check_seed
from funnelgrasp.envs.config import PlainDataSpec
from funnelgrasp.envs.core import reset_options
from funnelgrasp.envs.finger import UnderactuatedFingerEnv, make_batch
from funnelgrasp.tasks import MAX_EPISODE_STEPS

__all__ = ["UnderactuatedFingerVectorEnv", "seeds_for"]


def seeds_for(seed: int | Sequence[int | None] | None, n: int) -> list[int | None]:
    """Per-env seeds the way Gymnasium's ``SyncVectorEnv`` spreads them (``seed + i``).

    Raises:
        ValueError: Unless ``seed`` is ``None``, a whole number with ``seed + n - 1``
            in ``[0, 2**63)``, or ``n`` such numbers or ``None``.
        TypeError: If ``seed`` is neither a number nor a sequence.
    """
    if seed is None:
        return [None] * n
    if isinstance(seed, numbers.Integral) and not isinstance(seed, bool):
        check_seed("seed", seed)
        return [check_seed(f"seed + {i}", int(seed) + i) for i in range(n)]
    if not isinstance(seed, Sequence | np.ndarray) or isinstance(seed, str):
        raise TypeError(
            f"seed must be None, a whole number or a sequence of {n} seeds, got {seed!r}"
        )
    seeds = list(seed)
    if len(seeds) != n:
        raise ValueError(f"seed must be an int or {n} seeds, got {len(seeds)}")
    return [
        None if s is None else check_seed(f"seed[{i}]", s) for i, s in enumerate(seeds)
    ]


class UnderactuatedFingerVectorEnv(PlainDataSpec, VectorEnv):
    """``N`` fingers stepped in one batched kernel, with Gymnasium's autoreset modes.

    Built by ``gym.make_vec("UnderactuatedFinger-v0", num_envs=N,
    vectorization_mode="vector_entry_point", **env_kwargs)``; takes the single
    env's keyword arguments (see :class:`UnderactuatedFingerEnv`),
    ``max_episode_steps`` (the registered 5000 by default) and
    ``autoreset_mode`` (``gym.make_vec(..., autoreset_mode=...)``: a vector
    entry point takes its arguments as keywords), as Gymnasium's own vector
    envs do:

    - ``NEXT_STEP`` (the default): on the step after an episode ends the env
      is reset (its action ignored, reward 0, flags False);
    - ``SAME_STEP``: the env is reset on the step its episode ends; the step
      returns the new episode's first observation, and ``info["final_obs"]``
      (an object array, ``None`` where no episode ended) and
      ``info["final_info"]`` hold the ended episode's last ones;
    - ``DISABLED``: never reset by ``step``; reset ended envs with
      ``reset(options={"reset_mask": ...})`` (stepping one raises ``gymnasium.error.ResetNeeded``).

    Env ``i`` seeded with ``seed + i`` behaves exactly like a single env
    seeded so. ``info`` holds the single env's keys as arrays, each with its
    ``_key`` mask (after a masked reset, only the envs reset are marked).
    """

    metadata = {
        **UnderactuatedFingerEnv.metadata,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = MAX_EPISODE_STEPS,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **kwargs: Any,
    ) -> None:
        """Build ``num_envs`` fingers; ``max_episode_steps`` truncates each episode."""
        mode = _autoreset_mode(autoreset_mode)
        num_envs = check_integer("num_envs", num_envs, "envs")
        self.batch = make_batch(num_envs, max_episode_steps, **kwargs)
        self.num_envs = num_envs
        self.render_mode = self.batch.config.render_mode
        self.render_size = self.batch.config.render_size
        self.autoreset_mode = mode
        self.metadata = {
            **self.metadata,
            "autoreset_mode": mode,
            "render_fps": round(1.0 / self.batch.control_dt),
        }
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
        self._autoreset = np.zeros(self.num_envs, dtype=bool)

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every env (or those in ``options["reset_mask"]``)."""
        options = reset_options(options)
        mask = np.asarray(options.pop("reset_mask", np.ones(self.num_envs, dtype=bool)))
        if mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
            raise ValueError(
                f"reset_mask must be a bool array of shape ({self.num_envs},), got {mask!r}"
            )
        indices = np.flatnonzero(mask)
        seeds = [
            s for s, m in zip(seeds_for(seed, self.num_envs), mask, strict=True) if m
        ]
        self.batch.reset_seeded(indices, seeds, options)
        self._autoreset[indices] = False
        return self.batch.observation(), self._vector_info(self.batch.info(), mask)

    def step(
        self, actions: npt.ArrayLike
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every env; ended ones are reset as ``autoreset_mode`` says.

        Args:
            actions: An array of ``action_space``'s shape exactly,
                ``(num_envs, action size)``, in every autoreset mode and
                whether or not some envs are about to be reset (an array of
                the right size but another shape, a transposed one say, is
                refused, not reshaped).

        Raises:
            TypeError: On actions that are not an array of real numbers.
            ValueError: On actions of another shape, or a NaN or infinite
                value in the row of an env that steps (the message names
                those envs; the rows of envs being reset are ignored).
            gymnasium.error.ResetNeeded: With ``DISABLED``, when an env whose
                episode ended has not been reset.
        """
        actions = check_array(
            "actions", actions, self.action_space.shape, self.batch.action_unit
        )
        if self.autoreset_mode == AutoresetMode.SAME_STEP:
            return self._step_same_step(actions)
        resetting = self._autoreset
        if not resetting.any():
            obs, reward, terminated, truncated = self.batch.step(actions, "actions")
        else:
            if self.autoreset_mode == AutoresetMode.DISABLED:
                raise ResetNeeded(
                    "autoreset_mode is DISABLED and the envs "
                    f"{np.flatnonzero(resetting).tolist()} ended: reset them with "
                    "reset(options={'reset_mask': ...}) before the next step"
                )
            # the ended envs wait out the step (not integrated: their actions
            # are ignored, whatever they hold; reward 0, flags False), then
            # restart; the step first, so that a refused action changes nothing
            obs, reward, terminated, truncated = self.batch.step(
                actions, "actions", active=~resetting
            )
            indices = np.flatnonzero(resetting)
            self.batch.reset_seeded(indices, [None] * len(indices))
            obs = self.batch.last_observation()
        self._autoreset = terminated | truncated
        return obs, reward, terminated, truncated, self._vector_info(self.batch.info())

    def _step_same_step(
        self, actions: npt.NDArray[np.float64]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """SAME_STEP: the ended envs restart at once; their last step goes in ``info``."""
        obs, reward, terminated, truncated = self.batch.step(actions, "actions")
        info = self.batch.info()
        ended = terminated | truncated
        if not ended.any():
            return obs, reward, terminated, truncated, self._vector_info(info)
        final_obs = np.full(self.num_envs, None, dtype=object)
        for i in np.flatnonzero(ended):
            final_obs[i] = obs[i].copy()
        final_info = self._vector_info(info, ended)
        indices = np.flatnonzero(ended)
        self.batch.reset_seeded(indices, [None] * len(indices))
        vector_info = self._vector_info(self.batch.info())
        vector_info.update(
            final_obs=final_obs,
            _final_obs=ended,
            final_info=final_info,
            _final_info=ended,
        )
        return self.batch.last_observation(), reward, terminated, truncated, vector_info

    def _vector_info(
        self, info: dict[str, np.ndarray], mask: np.ndarray | None = None
    ) -> dict[str, Any]:
        """Gymnasium's vector ``info``: each key's array and its ``_key`` mask."""
        mask = np.ones(self.num_envs, dtype=bool) if mask is None else mask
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
        return tuple(
            self.batch.frame(i, self.render_size) for i in range(self.num_envs)
        )


def _autoreset_mode(mode: AutoresetMode | str) -> AutoresetMode:
    """``mode`` as an ``AutoresetMode``: the member, its value or its name, any case."""
    if isinstance(mode, AutoresetMode):
        return mode
    key = str(mode).replace("_", "").lower()
    for member in AutoresetMode:
        if key in (member.value.lower(), member.name.replace("_", "").lower()):
            return member
    names = tuple(member.name for member in AutoresetMode)
    raise ValueError(
        f"autoreset_mode must be an AutoresetMode or one of {names} (any case), "
        f"got {mode!r}"
    )
