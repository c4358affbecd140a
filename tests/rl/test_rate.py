"""The tension-rate action: an integrator, the same in training and in evaluation."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from funnelgrasp.envs.sb3 import FingerSB3VecEnv
from funnelgrasp.rl.rate import TensionRate, TensionRateVecEnv


def test_the_integrator_ramps_saturates_and_restarts() -> None:
    rate = TensionRate(max_rate=20.0, dt=0.01, low=0.0, high=10.0, n=2)
    for _ in range(10):
        tension = rate.step(np.array([1.0, 0.5]))
    np.testing.assert_allclose(tension[:, 0], [2.0, 1.0])  # 20 N/s and 10 N/s for 0.1 s
    for _ in range(100):
        tension = rate.step(np.array([3.0, -1.0]))  # the rate is clipped to [-1, 1]
    np.testing.assert_allclose(
        tension[:, 0], [10.0, 0.0]
    )  # and the tension to its bounds
    np.testing.assert_allclose(rate.observe(np.zeros((2, 8)))[:, -1], [1.0, 0.0])
    rate.reset(np.array([True, False]))
    assert rate.tension.tolist() == [0.0, 0.0]
    with pytest.raises(ValueError, match=r"max_rate must be in \(0, inf\) \[N/s\]"):
        TensionRate(0.0, 0.01, 0.0, 10.0)


def test_the_vec_env_sends_the_integrated_tension_and_restarts_finished_episodes() -> (
    None
):
    inner = FingerSB3VecEnv(
        3, max_episode_steps=5, seed=0, task="approach", control_dt=0.01
    )
    env = TensionRateVecEnv(inner, max_rate=20.0, dt=0.01)
    obs = env.reset()
    assert obs.shape == (3, 9)
    assert np.all(obs[:, -1] == 0.0)
    for step in range(1, 5):
        obs, _, done, _ = env.step(np.ones((3, 1), np.float32))
        assert not done.any()
        np.testing.assert_allclose(inner.batch.applied_action[:, 0], 0.2 * step)
        np.testing.assert_allclose(obs[:, -1], 0.02 * step, rtol=1e-6)
    obs, _, done, infos = env.step(np.ones((3, 1), np.float32))
    assert done.all()  # truncated at 5 steps
    # the finished episode's last observation carries its tension, the new one none
    np.testing.assert_allclose(infos[0]["terminal_observation"][-1], 0.1, rtol=1e-6)
    assert np.all(obs[:, -1] == 0.0)
    env.close()


def test_the_agent_step_is_the_env_step_times_the_repeat() -> None:
    from funnelgrasp.rl.rate import ActionRepeatVecEnv, agent_step

    inner = FingerSB3VecEnv(2, seed=0, task="approach", normalize_actions=False)
    assert agent_step(inner) == pytest.approx(1e-3)
    held = ActionRepeatVecEnv(inner, repeat=10)
    assert held.rest_action.tolist() == [0.0]  # no tension
    rate = TensionRateVecEnv(held, max_rate=20.0)
    assert rate.dt == pytest.approx(0.01)
    assert rate.rate.step_size == pytest.approx(0.2)  # N per agent step
