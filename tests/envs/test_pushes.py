"""Pushes: drawn per phase from their own stream, applied to the plant, not to the objects."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import funnelgrasp  # noqa: F401  (registers the env)
from funnelgrasp.envs.pushes import PushConfig, Pushes


def _rollout(env: gym.Env, seed: int, tension: float = 3.0, steps: int = 600):
    obs, info = env.reset(seed=seed)
    observations, pushes = [obs], []
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(np.array([tension], np.float32))
        observations.append(obs)
        pushes.append(info.get("push", 0.0))
        if terminated or truncated:
            break
    return np.array(observations), np.array(pushes), info


def test_a_push_acts_in_its_window_and_moves_the_finger() -> None:
    config = PushConfig(phases=("stabilize",), magnitude=(0.5, 0.5), delay=(0.1, 0.1))
    plain = gym.make("UnderactuatedFinger-v0", task="stabilize")
    pushed = Pushes(gym.make("UnderactuatedFinger-v0", task="stabilize"), config)
    before, _, _ = _rollout(plain, seed=4)
    after, forces, _ = _rollout(pushed, seed=4)
    # same object and noise until the push starts (0.1 s), different after it
    onset = 100
    np.testing.assert_array_equal(before[:onset], after[:onset])
    assert not np.allclose(before[onset + 20], after[onset + 20])
    window = np.flatnonzero(forces)
    assert window[0] == onset
    assert window.size == 50  # 0.05 s at 1 ms
    assert np.all(np.abs(forces[window]) == 0.5)
    assert pushed.pushes == [
        {"phase": "stabilize", "start": 0.1, "force": forces[onset]}
    ]


def test_pushes_repeat_with_the_seed_and_reset_clears_them() -> None:
    env = Pushes(gym.make("UnderactuatedFinger-v0", task="stabilize"))
    first = _rollout(env, seed=9)[1]
    second = _rollout(env, seed=9)[1]
    np.testing.assert_array_equal(first, second)
    env.reset(seed=9)
    assert np.all(env.unwrapped.batch.p[0] == env.unwrapped.batch.plants[0].pack())


def test_bad_push_settings_name_themselves() -> None:
    with pytest.raises(ValueError, match="phases"):
        PushConfig(phases=("grasp",))
    with pytest.raises(ValueError, match=r"magnitude.*\[N\]"):
        PushConfig(magnitude=(0.5, 0.2))
    with pytest.raises(ValueError, match="duration"):
        PushConfig(duration=0.0)
    env = gym.make("UnderactuatedFinger-v0", task="stabilize")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="force"):
        env.unwrapped.batch.push(0, (np.nan, 0.0))
