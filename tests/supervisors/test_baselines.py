"""The switching baselines: SB3's predict, the timetable, the switch log."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import funnelgrasp  # noqa: F401  (registers the env)
from funnelgrasp.controllers import GraspControllers
from funnelgrasp.supervisors import ApproachOnly, EventSwitching, TimedSwitching


def _episode(policy, seed: int, task: str = "full"):
    env = gym.make("UnderactuatedFinger-v0", task=task)
    obs, _ = env.reset(seed=seed)
    actions, start = [], True
    while True:
        action, state = policy.predict(obs, None, start, True)
        assert state is None
        assert env.action_space.contains(action)
        actions.append(action)
        start = False
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return np.array(actions), info


def test_timed_switching_keeps_its_timetable_and_logs_it() -> None:
    policy = TimedSwitching(stabilize_at=1.2, manipulate_at=2.2)
    _, info = _episode(policy, seed=3)
    log = policy.switch_log()
    names = [entry["destination"] for entry in log]
    expected = ["preshape", "close", "stabilize", "manipulate"][: len(names)]
    assert names == expected
    times = [0.0, 0.4, 1.2, 2.2][: len(names)]
    np.testing.assert_allclose([e["time"] for e in log], times, atol=1e-3 + 1e-12)
    assert all(e["reason"] in ("start", "timetable") for e in log)
    assert info["time"] >= log[-1]["time"]


def test_approach_only_never_leaves_the_approach() -> None:
    policy = ApproachOnly()
    _, info = _episode(policy, seed=1)
    assert [e["destination"] for e in policy.switch_log()] == ["preshape", "close"]
    assert (
        info["termination_reason"] != "success"
    )  # it never stabilizes nor manipulates


def test_event_switching_follows_the_touch_and_the_task() -> None:
    """Preshape, close, the hold at the measured touch, then the task's phases, in order."""
    policy = EventSwitching()
    env = gym.make("UnderactuatedFinger-v0", task="full")
    obs, _ = env.reset(seed=2)
    start, touched_at, phases = True, None, []
    while True:
        action, _ = policy.predict(obs, episode_start=start)
        start = False
        obs, _, terminated, truncated, info = env.step(action)
        phases.append((info["time"], info["phase"]))
        if touched_at is None and info["contact_force"] > 0.05:
            touched_at = info["time"]
        if terminated or truncated:
            break
    log = policy.switch_log()
    names = [e["destination"] for e in log]
    assert names == ["preshape", "close", "hold", "stabilize", "manipulate"], names
    # the hold starts after the true touch (the measured force is filtered), soon
    assert 0.0 < log[2]["time"] - touched_at < 0.03
    # each later switch follows the task's phase by one sample
    stabilize_at = next(t for t, p in phases if p == "stabilize")
    assert log[3]["time"] == pytest.approx(stabilize_at, abs=1e-9)
    assert info["termination_reason"] == "success"


def test_episode_start_resets_the_episode_and_runs_repeat() -> None:
    """Same seed, same actions: the policy holds no state across episode starts."""
    policy = TimedSwitching()
    first, _ = _episode(policy, seed=7)
    second, _ = _episode(policy, seed=7)
    np.testing.assert_array_equal(first, second)


def test_bad_arguments_name_themselves() -> None:
    with pytest.raises(ValueError, match="manipulate_at"):
        TimedSwitching(stabilize_at=2.0, manipulate_at=1.0)
    with pytest.raises(ValueError, match="preshape_tension"):
        GraspControllers(preshape_tension=1.5)
    with pytest.raises(ValueError, match="control_dt"):
        ApproachOnly(control_dt=0.0)
    with pytest.raises(ValueError, match="observation"):
        ApproachOnly().predict(np.zeros((2, 2, 8)))
    with pytest.raises(ValueError, match=r"touch_threshold.*\[N\]"):
        EventSwitching(touch_threshold=-1.0)
