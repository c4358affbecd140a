"""UnderactuatedFinger-v0: registration, API checkers, determinism, physics, errors."""

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import funnelgrasp
from funnelgrasp.envs import (
    OBSERVATION_NAMES,
    REWARD_TERMS,
    TASKS,
)
from funnelgrasp.plant import DiskObject, FingerPlant, GaussianNoise, SinusoidalNoise
from funnelgrasp.sim import PiecewiseConstantInput, reference_solution

ACTION_RANGE_WARNING = "symmetric and normalized"


def test_registered_ids():
    assert "UnderactuatedFinger-v0" in gym.registry
    spec = gym.spec("UnderactuatedFinger-v0")
    assert spec.vector_entry_point is not None
    assert spec.max_episode_steps == funnelgrasp.MAX_EPISODE_STEPS


def test_namespaced_make_works_in_a_fresh_interpreter():
    code = (
        "import gymnasium as gym; env = gym.make('funnelgrasp:UnderactuatedFinger-v0'); "
        "obs, info = env.reset(seed=0); print(obs.shape)"
    )
    done = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "(8,)"


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("action_mode", ["tendon", "joint_torque"])
def test_gymnasium_and_sb3_checkers_pass(task, action_mode):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        made = gym.make(
            "UnderactuatedFinger-v0",
            task=task,
            action_mode=action_mode,
            render_mode="rgb_array",
        )
        gym_check_env(made.unwrapped)
        sb3_check_env(
            gym.make("UnderactuatedFinger-v0", task=task, action_mode=action_mode)
        )
    unexpected = [
        str(w.message) for w in caught if ACTION_RANGE_WARNING not in str(w.message)
    ]
    assert unexpected == []


@pytest.mark.parametrize("task", TASKS)
def test_same_seed_same_rollout(task):
    def rollout(seed):
        env = gym.make("UnderactuatedFinger-v0", task=task)
        env.action_space.seed(seed)
        obs, _ = env.reset(seed=seed)
        record = [obs]
        for _ in range(300):
            obs, reward, terminated, truncated, info = env.step(
                env.action_space.sample()
            )
            record += [
                obs,
                [reward, terminated, truncated],
                info["q"],
                [info["contact_force"]],
            ]
            if terminated or truncated:
                obs, _ = env.reset()
                record.append(obs)
        return np.concatenate(
            [np.ravel(np.asarray(r, dtype=np.float64)) for r in record]
        )

    a, b, c = rollout(3), rollout(3), rollout(4)
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)


def test_free_task_reproduces_the_model():
    """With no noise the env's trajectory is the model's (rtol-1e-12 solve_ivp)."""
    env = gym.make("UnderactuatedFinger-v0", task="free", observation_noise=None)
    q0 = np.array([0.5, 0.9])
    obs, info = env.reset(seed=0, options={"q": q0, "qdot": [1.0, -2.0]})
    np.testing.assert_array_equal(obs[:2], q0.astype(np.float32))
    tensions = [0.5] * 100 + [2.0] * 150 + [1.0] * 150
    q = [info["q"]]
    for tension in tensions:
        obs, *_, info = env.step(np.array([tension], dtype=np.float32))
        q.append(info["q"])
        np.testing.assert_allclose(
            obs[:2], info["q"], atol=1e-6
        )  # float32 of the truth
    times = np.arange(len(q)) * 1e-3
    inputs = PiecewiseConstantInput(
        [0.0, 0.1, 0.25], [[0.5, 0, 0, 0, 0], [2.0, 0, 0, 0, 0], [1.0, 0, 0, 0, 0]]
    )
    reference = reference_solution(FingerPlant(), [*q0, 1.0, -2.0], times, inputs)
    np.testing.assert_allclose(np.array(q), reference[:, :2], atol=1e-8)


def test_observation_layout_and_info():
    env = gym.make("UnderactuatedFinger-v0", task="full", observe_velocity=True)
    obs, info = env.reset(seed=1)
    assert obs.shape == (len(OBSERVATION_NAMES) + 2,)
    names = env.unwrapped.batch.observation_names
    assert names[:3] == ("q_p", "q_d", "contact_force")
    assert names[-2:] == ("qdot_p", "qdot_d")
    assert obs.dtype == np.float32
    np.testing.assert_array_equal(obs[5:8], [1, 0, 0])  # the approach phase
    assert 0.1 <= obs[3] <= 0.6  # F_ref
    assert 0.003 <= obs[4] <= 0.012  # s*
    for key in ("q", "qdot", "contact_force", "phase", "is_success"):
        assert key in info
    obs, reward, *_, info = env.step(np.array([1.0], dtype=np.float32))
    np.testing.assert_allclose(obs[8:], info["qdot"], rtol=1e-6)
    assert reward == pytest.approx(sum(info[name] for name in REWARD_TERMS))
    assert info["phase"] == "approach"
    assert info["is_success"] is False


def test_noise_is_what_was_asked_for():
    env = gym.make(
        "UnderactuatedFinger-v0", task="free", observation_noise=GaussianNoise(0.01)
    )
    env.reset(seed=0, options={"q": [0.5, 0.9]})
    errors = []
    for _ in range(2000):
        obs, *_, info = env.step(np.array([0.0], dtype=np.float32))
        errors.append(obs[:2] - info["q"])
    errors = np.array(errors)
    np.testing.assert_allclose(errors.std(axis=0), 0.01, rtol=0.08)
    assert abs(np.corrcoef(errors[:-1, 0], errors[1:, 0])[0, 1]) < 0.1  # white

    sine = gym.make(
        "UnderactuatedFinger-v0",
        task="free",
        observation_noise=SinusoidalNoise(0.01, 5000.0),
    )
    sine.reset(seed=0)
    seen = [sine.step(np.array([0.0], dtype=np.float32)) for _ in range(50)]
    diffs = np.array([obs[0] - info["q"][0] for obs, *_, info in seen])
    assert np.abs(diffs).max() <= 0.01 + 1e-6
    assert np.abs(diffs).max() > 0.005


@pytest.mark.parametrize(
    ("action", "match"),
    [
        ([np.nan], r"action must be finite \[N\]"),
        ([np.inf], "action must be finite"),
        ([1.0, 2.0], r"action must have shape \(1,\) \[N\], got shape \(2,\)"),
        ([[1.0]], r"action must have shape \(1,\) \[N\], got shape \(1, 1\)"),
    ],
)
def test_bad_actions_raise(action, match):
    env = gym.make("UnderactuatedFinger-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.unwrapped.step(np.array(action))


def test_out_of_range_actions_are_clipped():
    env = gym.make("UnderactuatedFinger-v0", task="free")
    env.reset(seed=0)
    *_, info = env.step(np.array([-3.0], dtype=np.float32))
    np.testing.assert_array_equal(info["action"], [0.0])  # a tendon cannot push
    *_, info = env.step(np.array([50.0], dtype=np.float32))
    np.testing.assert_array_equal(info["action"], [10.0])
    torque = gym.make("UnderactuatedFinger-v0", task="free", action_mode="joint_torque")
    torque.reset(seed=0)
    *_, info = torque.step(np.array([1.0, -1.0], dtype=np.float32))
    np.testing.assert_array_equal(info["action"], [0.2, -0.2])


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"colour": "red"}, TypeError, "unexpected keyword argument 'colour'"),
        ({"task": "juggle"}, ValueError, "task must be one of"),
        ({"action_mode": "motor"}, ValueError, "action_mode must be one of"),
        (
            {"control_dt": 0.0},
            ValueError,
            r"control_dt must be positive and finite, in \(0, inf\) \[s\], got 0.0",
        ),
        ({"observation_noise": "loud"}, ValueError, "observation_noise must be one of"),
        ({"params": {"l_q": 0.1}}, TypeError, "params: unrecognized field 'l_q'"),
        ({"params": 3}, TypeError, "params must be a FingerParams or a mapping"),
        ({"params": {"l_p": -0.1}}, ValueError, r"l_p must be positive .* \[m\]"),
        ({"observe_velocity": "no"}, TypeError, "observe_velocity must be a bool"),
        ({"render_mode": "ascii"}, ValueError, "render_mode must be one of"),
    ],
)
def test_bad_keywords_raise(kwargs, error, match):
    with pytest.raises(error, match=match):
        gym.make("UnderactuatedFinger-v0", **kwargs)


@pytest.mark.parametrize(
    ("options", "error", "match"),
    [
        ({"qq": [0, 0]}, ValueError, "unrecognized reset option 'qq'"),
        ({"q": [0.1]}, ValueError, r"reset option 'q' must be 2 finite values \[rad\]"),
        (
            {"q": [3.0, 0.0]},
            ValueError,
            r"reset option 'q'\[0\] must be in \[-0.6, 2.6\] \[rad\], got 3.0",
        ),
        (
            {"qdot": [np.nan, 0]},
            ValueError,
            r"reset option 'qdot' must be 2 finite values",
        ),
        ({"qdot": "fast"}, ValueError, r"reset option 'qdot' must be 2 finite values"),
        ({"object": "disk"}, TypeError, "reset option 'object' must be a DiskObject"),
        (
            {"force_reference": -1},
            ValueError,
            r"reset option 'force_reference' must be in \[0, 5\] \[N\], got -1",
        ),
    ],
)
def test_bad_reset_options_raise(options, error, match):
    env = gym.make("UnderactuatedFinger-v0", task="stabilize")
    with pytest.raises(error, match=match):
        env.reset(seed=0, options=options)


def test_fixed_object_option():
    obj = DiskObject(center=(-0.02, 0.175), radius=0.025)
    env = gym.make("UnderactuatedFinger-v0", task="approach")
    env.reset(seed=0, options={"object": obj})
    assert env.unwrapped.batch.plants[0].obj == obj
    env.reset(seed=0, options={"object": obj.to_dict()})
    assert env.unwrapped.batch.plants[0].obj == obj
    with pytest.raises(ValueError, match="not allowed with task='free'"):
        gym.make("UnderactuatedFinger-v0", task="free").reset(options={"object": obj})


def test_unknown_object_is_drawn_per_episode():
    env = gym.make("UnderactuatedFinger-v0", task="approach")
    objects = []
    for seed in range(5):
        env.reset(seed=seed)
        objects.append(env.unwrapped.batch.plants[0].obj)
    assert len({o.center for o in objects}) == 5
    assert len({o.contact_stiffness for o in objects}) == 5


def test_episode_ends_on_the_joint_limit():
    env = gym.make("UnderactuatedFinger-v0", task="free")
    env.reset(seed=0)
    for _ in range(3000):
        *_, terminated, _truncated, info = env.step(np.array([10.0], dtype=np.float32))
        if terminated:
            break
    assert terminated
    assert info["termination_reason"] == "joint_limit"
    assert info["reward_failure"] == -100.0


def test_approach_succeeds_with_a_slow_ramp_and_fails_with_a_slam():
    ramp = gym.make("UnderactuatedFinger-v0", task="approach")
    ramp.reset(seed=2)
    for k in range(4000):
        *_, terminated, truncated, info = ramp.step(
            np.array([0.5 + k * 1e-3], dtype=np.float32)
        )
        if terminated or truncated:
            break
    assert info["termination_reason"] == "success"
    assert info["is_success"]
    slam = gym.make("UnderactuatedFinger-v0", task="approach")
    slam.reset(seed=2)
    for _ in range(4000):
        *_, terminated, truncated, info = slam.step(np.array([10.0], dtype=np.float32))
        if terminated or truncated:
            break
    assert info["termination_reason"] in ("impact", "force_limit")
    assert not info["is_success"]


def test_stabilize_is_reachable_with_a_force_pi():
    env = gym.make("UnderactuatedFinger-v0", task="stabilize")
    successes = 0
    for seed in range(4):
        obs, info = env.reset(seed=seed)
        integral = 1.5
        for _ in range(4000):
            error = obs[3] - obs[2]
            integral = float(np.clip(integral + 0.02 * error, 0.0, 10.0))
            obs, _, terminated, truncated, info = env.step(
                np.array([integral + 2.0 * error], dtype=np.float32)
            )
            if terminated or truncated:
                break
        successes += info["is_success"]
    assert successes == 4


def test_full_task_moves_through_the_phases():
    env = gym.make("UnderactuatedFinger-v0", task="full", observation_noise=None)
    obs, info = env.reset(seed=0)
    phases = {info["phase"]}
    for k in range(4000):
        if obs[5]:  # approach: a slow ramp
            action = 0.5 + k * 1e-3
            hold = action
        else:  # then press towards the reference
            hold = float(np.clip(hold + 0.02 * (obs[3] - obs[2]), 0, 10))
            action = hold + 2.0 * (obs[3] - obs[2])
        obs, _, terminated, truncated, info = env.step(
            np.array([action], dtype=np.float32)
        )
        phases.add(info["phase"])
        if terminated or truncated:
            break
    assert {"approach", "stabilize", "manipulate"} <= phases


def test_render_returns_frames():
    env = gym.make("UnderactuatedFinger-v0", task="approach", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    assert first.dtype == np.uint8
    assert first.shape == (400, 400, 3)
    for _ in range(300):
        *_, terminated, _, _ = env.step(np.array([3.0], dtype=np.float32))
        if terminated:  # stepping on would need a reset first
            break
    later = env.render()
    assert (
        np.abs(later.astype(int) - first.astype(int)).sum() > 1000
    )  # the finger moved
    assert "render_fps" in env.metadata
    with pytest.warns(UserWarning, match="render_mode"):
        gym.make("UnderactuatedFinger-v0").unwrapped.render()


def test_rgb_array_list_takes_frames_at_the_viewing_rate():
    env = gym.make(
        "UnderactuatedFingerApproach-v0",
        render_mode="rgb_array_list",
        render_size=64,
        render_fps=100.0,
    )
    env.reset(seed=0)
    first = env.render()
    assert len(first) == 1  # the reset's frame
    assert first[0].shape == (64, 64, 3)
    assert env.render() == []  # returned frames are not returned again
    for _ in range(95):
        env.step(np.array([3.0], dtype=np.float32))
    assert len(env.render()) == 9  # a frame every 10 ms of simulated time
    assert env.metadata["render_fps"] == 100


def test_record_video_of_a_whole_episode_fits_in_memory(tmp_path):
    """RecordVideo on rgb_array_list: 251 frames for 5 s, well under 300 MB."""
    pytest.importorskip("moviepy", reason="RecordVideo needs moviepy")
    import tracemalloc
    import warnings

    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(
        gym.make("UnderactuatedFingerApproach-v0", render_mode="rgb_array_list"),
        str(tmp_path),
        episode_trigger=lambda episode: True,
    )
    tracemalloc.start()
    env.reset(seed=0)
    truncated = terminated = False
    with warnings.catch_warnings():  # RecordVideo's note on the steps without a frame
        warnings.simplefilter("ignore")
        while not (terminated or truncated):
            *_, terminated, truncated, _ = env.step(np.array([1.5], np.float32))
    frames = len(env.recorded_frames)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    env.close()
    assert truncated  # the whole 5 s: a light pull never touches
    assert frames == 251  # the reset's and one per 20 ms, at 50 frames/s
    assert peak < 300e6  # 400 x 400 x 3 bytes a frame
    assert (tmp_path / "rl-video-episode-0.mp4").stat().st_size > 0


def test_single_and_batched_info_agree():
    env = gym.make("UnderactuatedFinger-v0", task="full")
    env.reset(seed=0)
    env.step(np.array([2.0], dtype=np.float32))
    batch = env.unwrapped.batch
    single, batched = batch.info_of(0), batch.info()
    assert set(single) == set(batched)
    assert tuple(k for k in single if k.startswith("reward_")) == REWARD_TERMS
    for key, value in single.items():
        np.testing.assert_array_equal(np.asarray(value), np.asarray(batched[key][0]))


def test_stepping_a_terminated_episode_needs_a_reset():
    from gymnasium.error import ResetNeeded

    from funnelgrasp.envs import UnderactuatedFingerEnv

    env = UnderactuatedFingerEnv(task="approach")  # no OrderEnforcing wrapper
    with pytest.raises(ResetNeeded, match=r"before calling reset\(\)"):
        env.step(np.array([1.0]))
    env.reset(seed=0)
    for _ in range(2000):  # full tension slams the fingertip into the object
        *_, terminated, _, info = env.step(np.array([10.0]))
        if terminated:
            break
    assert terminated
    reason = info["termination_reason"]
    with pytest.raises(
        ResetNeeded, match=rf"after the episode terminated \({reason}\)"
    ):
        env.step(np.array([0.0]))
    env.reset()
    env.step(np.array([0.0]))  # a new episode steps again


@pytest.mark.parametrize(
    ("call", "error", "match"),
    [
        (
            lambda env: env.step(object()),
            TypeError,
            r"^action must be an array of real",
        ),
        (lambda env: env.step("2.0"), TypeError, r"^action must be an array of real"),
        (lambda env: env.step(2.0), ValueError, r"^action must have shape \(1,\)"),
        (lambda env: env.reset(seed=-1), ValueError, r"^seed must be a whole number"),
        (lambda env: env.reset(seed=1.5), ValueError, r"^seed must be a whole number"),
        (lambda env: env.reset(options=5), TypeError, r"^reset's options must be None"),
        (
            lambda env: env.reset(options={"qdot": [60.0, 0.0]}),
            ValueError,
            r"^reset option 'qdot'\[0\] must be in \[-50, 50\] \[rad/s\]",
        ),
    ],
)
def test_bad_calls_raise_named_errors(call, error, match):
    from funnelgrasp.envs import UnderactuatedFingerEnv

    env = UnderactuatedFingerEnv(task="approach")
    env.reset(seed=0)
    with pytest.raises(error, match=match):
        call(env)


@pytest.mark.parametrize(
    "convert",
    [
        lambda a: a.astype(np.float64),
        lambda a: a.astype(np.float16),
        lambda a: a.astype(np.int64),
        lambda a: a.tolist(),
    ],
    ids=["float64", "float16", "int64", "list"],
)
def test_an_action_steps_alike_whatever_holds_it(convert):
    """The float arrays' fast path and the checked path give the same steps."""
    envs = [gym.make("UnderactuatedFinger-v0", task="full") for _ in range(2)]
    for env in envs:
        env.reset(seed=3)
    for tension in (3.0, 2.0, 0.0, 7.0, 12.0):  # exact in every dtype; 12 is clipped
        action = np.array([tension], dtype=np.float32)
        want = envs[0].step(action)
        got = envs[1].step(convert(action))
        np.testing.assert_array_equal(got[0], want[0])
        assert got[1:4] == want[1:4]
        np.testing.assert_array_equal(got[4]["q"], want[4]["q"])
        np.testing.assert_array_equal(got[4]["action"], want[4]["action"])


def test_an_unknown_keyword_is_refused_in_pythons_own_words():
    """TorchRL's ``GymEnv`` passes ``frameskip`` and retries without it only when
    the error says ``unexpected keyword argument 'frameskip'`` (Python's words)."""
    from funnelgrasp.plant import FingerParams

    with pytest.raises(TypeError) as refused:
        gym.make("UnderactuatedFinger-v0", frameskip=4)
    assert "__init__() got an unexpected keyword argument 'frameskip'" in str(
        refused.value
    )
    with pytest.raises(TypeError, match="unexpected keyword argument 'frameskip'"):
        FingerParams.from_dict({"frameskip": 4})
