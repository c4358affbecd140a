"""A tension-rate action for the agents: they command how fast the tendon's tension changes.

With the env's own action (the tension itself) a feed-forward policy is a
static map from the observation to the tension. Force regulation on an object
of unknown stiffness then needs a high gain from a noisy force, and a slow close
needs the map to creep just ahead of the finger. Commanding the tension's *rate*
instead makes the policy an integrator: ``a = k (F_ref − F)`` is integral force
control, a constant ``a`` a ramp. This is the RL practitioner's "delta action".

The integrator is part of the agent, not of the environment: the env still
takes an absolute tension, the same one the funnel supervisor sends.
:class:`TensionRate` is the integrator; :class:`TensionRateVecEnv` puts it
between SB3 and the batched env for training, and
:class:`~funnelgrasp.rl.policy.SB3Policy` runs the same integrator in the
evaluation. The agent observes the tension it commands, scaled to ``[0, 1]``,
after the env's observation.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvWrapper

__all__ = ["ActionRepeatVecEnv", "TensionRate", "TensionRateVecEnv", "agent_step"]


class TensionRate:
    """Tensions of ``n`` agents, each moved at ``max_rate · a`` for ``a`` in ``[-1, 1]``.

    Args:
        max_rate: The fastest change of tension [N/s].
        dt: The agent's step [s].
        low: Lowest tension [N] (where an episode starts).
        high: Highest tension [N].
        n: Number of agents.
    """

    def __init__(self, max_rate: float, dt: float, low: float, high: float, n: int = 1):
        """Start every agent at ``low``."""
        if not (max_rate > 0 and math.isfinite(max_rate)):
            raise ValueError(f"max_rate must be in (0, inf) [N/s], got {max_rate!r}")
        self.step_size = float(max_rate) * float(dt)
        self.low, self.high = float(low), float(high)
        self.tension = np.full(n, self.low)

    def reset(self, indices: Any = slice(None)) -> None:
        """Episodes start without tension (at ``low``)."""
        self.tension[indices] = self.low

    def step(self, unit_action: np.ndarray, indices: Any = slice(None)) -> np.ndarray:
        """Move the tensions by ``a · max_rate · dt``; the new tensions ``(n, 1)`` [N].

        ``indices``: the agents that act (one action each; all by default).
        """
        rate = np.clip(np.asarray(unit_action, dtype=np.float64).reshape(-1), -1.0, 1.0)
        self.tension[indices] = np.clip(
            self.tension[indices] + rate * self.step_size, self.low, self.high
        )
        return self.tension[indices][:, None].copy()

    def observe(
        self, observation: np.ndarray, indices: Any = slice(None)
    ) -> np.ndarray:
        """The env's observation with the commanded tension (over ``high``) appended.

        ``indices``: whose observations they are (a row each; all by default).
        """
        obs = np.asarray(observation, dtype=np.float32)
        scaled = (self.tension[indices] / self.high).astype(np.float32)
        if obs.ndim == 1:
            return np.concatenate([obs, scaled[:1]])
        return np.concatenate([obs, scaled[:, None]], axis=1)


def agent_step(venv: VecEnv) -> float:
    """How long an action of ``venv`` lasts [s]: the env's step times the action repeats.

    The env's step is its ``dt`` (``UnderactuatedFingerEnv.dt``, 1 ms by
    default), read through SB3's ``get_attr``; each :class:`ActionRepeatVecEnv`
    in the wrapper chain multiplies it.
    """
    repeat, inner = 1, venv
    while isinstance(inner, VecEnvWrapper):
        if isinstance(inner, ActionRepeatVecEnv):
            repeat *= inner.repeat
        inner = inner.venv
    return repeat * float(venv.get_attr("dt", [0])[0])


class TensionRateVecEnv(VecEnvWrapper):
    """SB3 ``VecEnv`` whose actions in ``[-1, 1]`` are tension rates (see the module).

    RL Zoo builds it from a hyperparameter file's ``vec_env_wrapper`` list
    (``- funnelgrasp.rl.rate.TensionRateVecEnv: {max_rate: 20.0}``), after
    :class:`ActionRepeatVecEnv`.

    Args:
        venv: The finger taking physical tensions, tendon mode (the env
            itself in SB3's ``DummyVecEnv``, or
            ``FingerSB3VecEnv(normalize_actions=False)``), or that under
            :class:`ActionRepeatVecEnv`.
        max_rate: The fastest change of tension [N/s].
        dt: The agent's step [s]; ``None``: :func:`agent_step` (the env's
            1 ms times the action repeat below this wrapper).
    """

    def __init__(self, venv: VecEnv, max_rate: float, dt: float | None = None) -> None:
        """Wrap ``venv``; observations gain the commanded tension in ``[0, 1]``."""
        low, high = venv.action_space.low, venv.action_space.high
        if low.shape != (1,):
            raise ValueError(
                f"action_mode must be 'tendon' for a tension rate (one action, the "
                f"tension), got {low.shape[0]} actions"
            )
        if dt is None:
            dt = agent_step(venv)
        self.dt = float(dt)
        self.max_rate = float(max_rate)
        self.rate = TensionRate(max_rate, dt, low[0], high[0], venv.num_envs)
        inner = venv.observation_space
        observation_space = spaces.Box(
            np.append(inner.low, 0.0).astype(np.float32),
            np.append(inner.high, 1.0).astype(np.float32),
            dtype=np.float32,
        )
        action_space = spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
        super().__init__(venv, observation_space, action_space)

    def reset(self) -> np.ndarray:
        """Reset every env and every integrator."""
        self.rate.reset()
        return self.rate.observe(self.venv.reset())

    def step_async(self, actions: np.ndarray) -> None:
        """Integrate the rates into tensions and send them."""
        self.venv.step_async(self.rate.step(actions))

    def step_wait(
        self,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """Step; a finished episode's integrator restarts with the env (same-step autoreset)."""
        obs, reward, done, infos = self.venv.step_wait()
        for i in np.flatnonzero(done):
            terminal = infos[i]["terminal_observation"]
            infos[i]["terminal_observation"] = np.append(
                terminal, np.float32(self.rate.tension[i] / self.rate.high)
            ).astype(np.float32)
        self.rate.reset(done)
        return self.rate.observe(obs), reward, done, infos


class ActionRepeatVecEnv(VecEnvWrapper):
    """Each action held for ``repeat`` steps of the env: an agent that acts less often.

    The env underneath runs at its own 1 ms step, so every step's checks (the
    impact peak, the limits, the touch and contact timers) are the ones the
    evaluation makes. A transition ends early for an env whose episode ends
    inside it; that env restarts at once (SB3's convention) and is held at
    ``rest_action`` until the others' transition is over, its reward there
    not counted. Rewards of a transition are summed.

    RL Zoo builds it from a hyperparameter file's ``vec_env_wrapper`` list
    (``- funnelgrasp.rl.rate.ActionRepeatVecEnv: {repeat: 10}``).

    Args:
        venv: The finger at its 1 ms step (SB3's ``DummyVecEnv`` of the env, or
            the batched ``FingerSB3VecEnv``).
        repeat: Env steps per action.
        rest_action: The action a restarted env is held at for the rest of a
            transition; ``None``: the action space's lowest (no tension).
    """

    def __init__(
        self, venv: VecEnv, repeat: int, rest_action: npt.ArrayLike | None = None
    ) -> None:
        """Wrap ``venv``."""
        if isinstance(repeat, bool) or not isinstance(repeat, int | np.integer):
            raise ValueError(
                f"repeat must be a whole number of env steps, at least 1, got {repeat!r}"
            )
        if repeat < 1:
            raise ValueError(f"repeat must be at least 1 env step, got {repeat!r}")
        super().__init__(venv)
        self.repeat = int(repeat)
        if rest_action is None:
            rest_action = venv.action_space.low
        self.rest_action = np.asarray(rest_action, dtype=np.float32)
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        """Reset every env."""
        return self.venv.reset()

    def step_async(self, actions: np.ndarray) -> None:
        """Keep the actions for :meth:`step_wait`."""
        self._actions = np.array(actions, dtype=np.float32)

    def step_wait(
        self,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """Step ``repeat`` times, or until every env's episode has ended."""
        if self._actions is None:
            raise RuntimeError(
                "step_wait() needs actions: call step_async(actions) first"
            )
        actions = self._actions
        total = np.zeros(self.num_envs, dtype=np.float32)
        done = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for _ in range(self.repeat):
            obs, reward, finished, step_infos = self.venv.step(actions)
            total[~done] += reward[~done]
            for i in np.flatnonzero(finished & ~done):
                infos[i] = step_infos[i]
            done |= finished
            if done.all():
                break
            actions[done] = self.rest_action
        return obs, total, done, infos
