"""What each task rewards, how its episodes end, and fixed objects."""

import math
import re

import gymnasium as gym
import numpy as np
import pytest

import funnelgrasp
from funnelgrasp.envs import ObjectRanges, TaskLimits
from funnelgrasp.plant import DiskObject, FingerParams


def _episode(task, policy, seed, **kwargs):
    env = gym.make("UnderactuatedFinger-v0", task=task, **kwargs)
    obs, info = env.reset(seed=seed)
    total = 0.0
    for k in range(5000):
        obs, reward, terminated, truncated, info = env.step(
            np.array([policy(k, obs, info)], dtype=np.float32)
        )
        total += reward
        assert np.all(np.isfinite(obs))
        if terminated or truncated:
            break
    return total, info["termination_reason"] or "truncated", info


@pytest.mark.parametrize("seed", [0, 2])
def test_success_pays_more_than_waiting_and_waiting_more_than_failing(seed):
    ramp, _, _ = _episode("approach", lambda k, o, i: 0.5 + k * 1e-3, seed)
    idle, idle_end, _ = _episode("approach", lambda k, o, i: 0.0, seed)
    slam, slam_end, _ = _episode("approach", lambda k, o, i: 10.0, seed)
    assert idle_end == "truncated"
    assert slam_end == "impact"
    assert ramp > idle > slam


def test_manipulate_succeeds_with_a_slow_ramp():
    ends = [
        _episode("manipulate", lambda k, o, i: 2.0 + k * 1e-3, seed)[1]
        for seed in (0, 2, 3)
    ]
    assert ends == ["success"] * 3


def _scripted_full(k, obs, info, state):
    """Ramp to touch, PI on force, then PI on the (privileged) object position."""
    if obs[5]:
        state["hold"] = 0.5 + k * 1e-3
        return state["hold"]
    if obs[6]:
        error = obs[3] - obs[2]
        state["hold"] = float(np.clip(state["hold"] + 0.02 * error, 0.0, 10.0))
        return state["hold"] + 2.0 * error
    error = obs[4] - info["object_position"]
    state["hold"] = float(np.clip(state["hold"] + 2.0 * error, 0.0, 10.0))
    return state["hold"] + 100.0 * error


@pytest.mark.parametrize("seed", [0, 3])
def test_full_task_can_be_completed(seed):
    state = {}
    total, end, info = _episode(
        "full",
        lambda k, o, i: _scripted_full(k, o, i, state),
        seed,
        observation_noise=None,
    )
    assert end == "success"
    assert info["phase"] == "manipulate"
    assert total > 20.0  # three phase bonuses minus the shaping


def test_episode_ends_on_the_force_limit():
    limits = TaskLimits(safety_force=0.2)
    # references and starts the low limit allows (the observation shows F_ref
    # in [0, safety_force]; the start must not end the episode at once)
    ranges = ObjectRanges(initial_force=(0.05, 0.1), force_reference=(0.1, 0.15))
    _, end, info = _episode(
        "stabilize", lambda k, o, i: 10.0, 0, limits=limits, object_ranges=ranges
    )
    assert end == "force_limit"
    assert info["reward_failure"] == -100.0


def test_episode_ends_when_contact_is_lost():
    _, end, info = _episode("manipulate", lambda k, o, i: 0.0, 0)
    assert end == "lost_contact"
    assert info["time"] == pytest.approx(0.1, abs=0.02)


def test_a_step_too_long_for_the_finger_is_refused_with_the_largest_that_would_do():
    """Feather-light links stepped at 1 ms: RK4 would be unstable, so the env refuses."""
    params = FingerParams(m_p=1e-6, m_d=1e-6)
    with pytest.raises(ValueError, match=r"physics_dt = 0.001 s is too long") as error:
        gym.make("UnderactuatedFinger-v0", task="free", params=params, physics_dt=1e-3)
    limit = float(re.search(r"needs physics_dt <= ([0-9.e+-]+) s", str(error.value))[1])
    assert limit < 1e-3
    # the step it names is accepted
    gym.make(
        "UnderactuatedFinger-v0", task="free", params=params, physics_dt=limit * 0.99
    ).close()


@pytest.mark.parametrize("task", ["stabilize", "manipulate"])
def test_a_fixed_object_gets_a_start_pose_pressing_on_it(task):
    obj = DiskObject(
        center=(-0.02, 0.175),
        radius=0.025,
        mass=0.05 if task == "manipulate" else math.inf,
    )
    env = gym.make("UnderactuatedFinger-v0", task=task)
    for seed in range(3):
        _, info = env.reset(seed=seed, options={"object": obj})
        assert env.unwrapped.batch.plants[0].obj == obj
        assert (
            0.04 < info["contact_force"] < 0.35
        )  # the drawn initial force, 0.05-0.3 N


def test_fixed_object_errors_name_the_problem():
    stabilize = gym.make("UnderactuatedFinger-v0", task="stabilize")
    with pytest.raises(ValueError, match="off the finger's closing path"):
        stabilize.reset(seed=0, options={"object": DiskObject(center=(0.3, -0.2))})
    manipulate = gym.make("UnderactuatedFinger-v0", task="manipulate")
    with pytest.raises(
        ValueError, match=r"must be movable \(finite mass\) for task='manipulate'"
    ):
        manipulate.reset(seed=0, options={"object": DiskObject()})
    approach = gym.make("UnderactuatedFinger-v0", task="approach")
    with pytest.raises(ValueError, match="starts apart from the object"):
        approach.reset(
            seed=0,
            options={"object": DiskObject(center=(0.11, 0.13)), "q": [0.314, 1.047]},
        )
    with pytest.raises(
        ValueError, match="'target' is not allowed with task='approach'"
    ):
        approach.reset(seed=0, options={"target": 0.01})


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        (
            {"limits": TaskLimits(dwell=0.1), "reward_weights": {"ctrl": -1}},
            ValueError,
            r"reward_weights: RewardWeights.ctrl must be non-negative and finite, in "
            r"\[0, inf\) \[-\], got -1",
        ),
        (
            {"reward_weights": {"speed": 1.0}},
            TypeError,
            "reward_weights: unrecognized field 'speed'",
        ),
        (
            {"reward_weights": [1.0]},
            TypeError,
            "reward_weights must be a RewardWeights or a mapping of its fields, got list",
        ),
        (
            {"physics_dt": 1e-9},
            ValueError,
            r"physics_dt must be at least control_dt / 10000",
        ),
        ({"control_dt": True}, ValueError, r"control_dt must be positive and finite"),
        (
            {"render_size": 0},
            ValueError,
            r"render_size must be an integer in \[16, 4096\] \[px\], got 0",
        ),
        (
            {"render_fps": 2000.0},
            ValueError,
            r"render_fps must be in \(0, 1 / control_dt = 1000\] \[frames/s\] "
            r"\(a frame per env "
            r"step at most\), got 2000.0",
        ),
        ({"render_fps": 0.0}, ValueError, r"render_fps must be positive"),
    ],
)
def test_configuration_is_validated(kwargs, error, match):
    with pytest.raises(error, match=match):
        gym.make("UnderactuatedFinger-v0", **kwargs)


def test_limits_and_weights_validate_themselves():
    from funnelgrasp.envs import RewardWeights

    with pytest.raises(ValueError, match=r"dwell must be positive"):
        TaskLimits(dwell=-1.0)
    with pytest.raises(ValueError, match=r"force_band must be a finite \(low, high\)"):
        TaskLimits(force_band=(1.0, 0.5))
    with pytest.raises(ValueError, match=r"ctrl must be non-negative and finite"):
        RewardWeights(ctrl=math.nan)


def test_render_fps_is_the_control_rate():
    env = gym.make("UnderactuatedFinger-v0", control_dt=2e-3, render_mode="rgb_array")
    assert env.metadata["render_fps"] == 500
    # the frame-taking modes run at a viewing rate, a whole number of steps
    listed = gym.make(
        "UnderactuatedFinger-v0", control_dt=2e-3, render_mode="rgb_array_list"
    )
    assert listed.metadata["render_fps"] == 50


def test_what_differs_between_tasks_is_read_from_their_description():
    """No module tests a task by its name: its phases, object and starts are data
    (``tasks.TASK_SPECS``), and a new task is one entry there."""
    import ast
    from pathlib import Path

    from funnelgrasp.tasks import TASK_SPECS

    names = set(TASK_SPECS)
    found = []
    for path in Path(funnelgrasp.__file__).parent.rglob("*.py"):
        if path.name == "tasks.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.Compare):
                continue
            values = [node.left, *node.comparators]
            literals = [
                v.value
                for value in values
                for v in (
                    [value]
                    if isinstance(value, ast.Constant)
                    else getattr(value, "elts", [])
                )
                if isinstance(v, ast.Constant)
            ]
            named = [
                v
                for v in values
                if isinstance(v, ast.Name | ast.Attribute)
                and (
                    getattr(v, "id", None) == "task"
                    or getattr(v, "attr", None) == "task"
                )
            ]
            if named and names & set(literals):
                found.append(f"{path.name}:{node.lineno}")
    assert found == []


def test_each_task_is_described_consistently():
    from funnelgrasp.tasks import PHASES, TASK_PHASE, TASK_SPECS, Task

    for name, task in TASK_SPECS.items():
        assert task.name == name
        assert TASK_PHASE[name] == task.first_phase
        assert task.has_object == (task.object != "none")
        assert task.manipulates == ("manipulate" in task.phases)
    assert TASK_SPECS["full"].phases == PHASES
    with pytest.raises(ValueError, match="phases must be some of"):
        Task("juggle", ("juggle",), "drawn", "pressing")
    with pytest.raises(
        ValueError, match="starts at rest exactly when it has no object"
    ):
        Task("odd", ("approach",), "none", "before_object")
