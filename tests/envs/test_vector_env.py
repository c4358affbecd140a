"""The native vector env against N single envs, and the SB3 VecEnv over the same engine."""

import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.vector import AutoresetMode

import funnelgrasp  # noqa: F401  (registers the ids)
from funnelgrasp.envs.sb3 import FingerSB3VecEnv
from funnelgrasp.envs.vector import UnderactuatedFingerVectorEnv


def _actions(rng, n, steps, high=10.0):
    # slow ramps with jitter: episodes touch, press, and some fail or time out
    base = np.linspace(0.5, high, steps)[:, None] * rng.uniform(0.3, 1.0, (1, n))
    return (base + rng.normal(0, 0.5, (steps, n)))[..., None].astype(np.float32)


INFO_KEYS = (
    "q",
    "qdot",
    "contact_force",
    "termination_reason",
    "reward_distance",
    "reward_failure",
    "action",
)


@pytest.mark.parametrize(
    ("task", "n", "steps"),
    [("free", 4, 400), ("approach", 4, 400), ("full", 4, 400), ("approach", 520, 150)],
)  # 520 ≥ the threaded kernel's threshold
def test_vector_env_matches_single_envs_step_for_step(task, n, steps, rng):
    limit = 120 if n < 100 else 60
    venv = gym.make_vec(
        "UnderactuatedFinger-v0",
        num_envs=n,
        vectorization_mode="vector_entry_point",
        task=task,
        max_episode_steps=limit,
    )
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    singles = [
        gym.make("UnderactuatedFinger-v0", task=task, max_episode_steps=limit)
        for _ in range(n)
    ]
    obs, _ = venv.reset(seed=10)
    single_obs = [env.reset(seed=10 + i)[0] for i, env in enumerate(singles)]
    np.testing.assert_array_equal(obs, np.stack(single_obs))
    done = np.zeros(n, dtype=bool)
    ends = 0
    for action in _actions(rng, n, steps):
        obs, reward, terminated, truncated, info = venv.step(action)
        for i, env in enumerate(singles):
            if done[i]:  # NEXT_STEP: this step resets the env
                o, single_info = env.reset()
                expected = (o, 0.0, False, False)
            else:
                o, r, te, tr, single_info = env.step(action[i])
                expected = (o, r, te, tr)
            np.testing.assert_array_equal(obs[i], expected[0])
            assert reward[i] == expected[1]
            assert (terminated[i], truncated[i]) == expected[2:]
            if not done[i]:
                for key in INFO_KEYS:
                    np.testing.assert_array_equal(info[key][i], single_info[key])
        done = terminated | truncated
        ends += int(done.sum())
        assert info["_q"].all()
    assert ends >= n, "the rollout must cross episode boundaries"


def test_vector_env_same_step_autoreset_matches_single_envs(rng):
    """SAME_STEP: an ended env restarts on the step it ends; its last step is in info."""
    n, limit = 3, 40
    venv = gym.make_vec(
        "UnderactuatedFinger-v0",
        num_envs=n,
        vectorization_mode="vector_entry_point",
        autoreset_mode="same_step",
        task="approach",
        max_episode_steps=limit,
    )
    assert venv.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    singles = [
        gym.make("UnderactuatedFinger-v0", task="approach", max_episode_steps=limit)
        for _ in range(n)
    ]
    venv.reset(seed=3)
    for i, env in enumerate(singles):
        env.reset(seed=3 + i)
    ends = 0
    for action in _actions(rng, n, 100):
        obs, reward, terminated, truncated, info = venv.step(action)
        ended = terminated | truncated
        for i, env in enumerate(singles):
            o, r, te, tr, single_info = env.step(action[i])
            assert (reward[i], terminated[i], truncated[i]) == (r, te, tr)
            if te or tr:
                np.testing.assert_array_equal(info["final_obs"][i], o)
                assert info["final_info"]["time"][i] == single_info["time"]
                o, _ = env.reset()
                ends += 1
            else:
                assert info["final_obs"][i] is None if "final_obs" in info else True
            np.testing.assert_array_equal(obs[i], o)
        if ended.any():
            np.testing.assert_array_equal(info["_final_obs"], ended)
            np.testing.assert_array_equal(info["_final_info"], ended)
    assert ends >= n


def test_vector_env_disabled_autoreset_waits_for_a_masked_reset():
    venv = UnderactuatedFingerVectorEnv(
        num_envs=2, task="free", max_episode_steps=3, autoreset_mode="DISABLED"
    )
    venv.reset(seed=0)
    for _ in range(3):
        *_, truncated, _ = venv.step(np.ones((2, 1), dtype=np.float32))
    assert truncated.all()
    with pytest.raises(ResetNeeded, match=r"DISABLED and the envs \[0, 1\] ended"):
        venv.step(np.ones((2, 1), dtype=np.float32))
    venv.reset(options={"reset_mask": np.array([True, True])})
    venv.step(np.ones((2, 1), dtype=np.float32))
    with pytest.raises(ValueError, match=r"autoreset_mode must be .*got 'sometimes'"):
        UnderactuatedFingerVectorEnv(num_envs=1, autoreset_mode="sometimes")


def test_vector_env_ignores_the_actions_of_resetting_envs():
    venv = UnderactuatedFingerVectorEnv(num_envs=2, task="free", max_episode_steps=3)
    venv.reset(seed=0)
    for _ in range(3):
        *_, truncated, _ = venv.step(np.ones((2, 1), dtype=np.float32))
    assert truncated.all()
    _obs, reward, *_ = venv.step(np.full((2, 1), np.nan))  # the reset step: ignored
    np.testing.assert_array_equal(reward, 0.0)


def test_vector_env_reset_mask_and_seeds():
    venv = UnderactuatedFingerVectorEnv(num_envs=3, task="approach")
    first, _ = venv.reset(seed=[1, 2, 3])
    again, _ = venv.reset(seed=1)  # seeds 1, 2, 3
    np.testing.assert_array_equal(first, again)
    obs, _ = venv.reset(options={"reset_mask": np.array([False, True, False])})
    np.testing.assert_array_equal(obs[0], first[0])
    with pytest.raises(ValueError, match=r"num_envs must be an integer in \[1, inf\)"):
        UnderactuatedFingerVectorEnv(num_envs=0)
    with pytest.raises(
        ValueError, match=r"reset_mask must be a bool array of shape \(3,\)"
    ):
        venv.reset(options={"reset_mask": [1, 0, 1]})


def test_vector_env_renders_every_env():
    venv = UnderactuatedFingerVectorEnv(
        num_envs=2, task="approach", render_mode="rgb_array"
    )
    venv.reset(seed=0)
    frames = venv.render()
    assert len(frames) == 2
    assert frames[0].shape == (400, 400, 3)


def test_sb3_vec_env_matches_sb3s_own_vec_env(rng):
    """The batched VecEnv against DummyVecEnv over gym.make envs, value for value."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    n, limit = 3, 60
    ours = FingerSB3VecEnv(num_envs=n, task="approach", max_episode_steps=limit, seed=7)
    theirs = DummyVecEnv(
        [
            lambda: gym.make(
                "UnderactuatedFinger-v0", task="approach", max_episode_steps=limit
            )
            for _ in range(n)
        ]
    )
    theirs.seed(7)
    np.testing.assert_array_equal(ours.reset(), theirs.reset())
    ends = 0
    for action in _actions(rng, n, 200):
        obs, reward, done, infos = ours.step(action)
        obs2, reward2, done2, infos2 = theirs.step(action)
        np.testing.assert_array_equal(obs, obs2)
        np.testing.assert_allclose(reward, reward2, rtol=1e-6)
        np.testing.assert_array_equal(done, done2)
        for i in np.flatnonzero(done):
            np.testing.assert_array_equal(
                infos[i]["terminal_observation"], infos2[i]["terminal_observation"]
            )
            assert infos[i]["TimeLimit.truncated"] == infos2[i]["TimeLimit.truncated"]
            assert infos[i]["is_success"] == infos2[i]["is_success"]
            ends += 1
    assert ends >= n


def test_sb3_vec_env_normalised_actions():
    venv = FingerSB3VecEnv(num_envs=2, task="free", normalize_actions=True, seed=0)
    assert (venv.action_space.low == -1).all()
    assert (venv.action_space.high == 1).all()
    venv.reset()
    venv.step(np.array([[-1.0], [1.0]]))
    np.testing.assert_array_equal(venv.batch.applied_action[:, 0], [0.0, 10.0])


def test_sb3_vec_env_autoresets_with_terminal_observation(rng):
    venv = FingerSB3VecEnv(num_envs=3, task="approach", max_episode_steps=50, seed=5)
    obs = venv.reset()
    assert obs.shape == (3, 8)
    finished = 0
    for action in _actions(rng, 3, 120):
        obs, reward, done, infos = venv.step(action)
        assert reward.dtype == np.float32
        assert done.dtype == bool
        for i in np.flatnonzero(done):
            assert infos[i]["terminal_observation"].shape == (8,)
            assert "TimeLimit.truncated" in infos[i]
            assert "is_success" in infos[i]
            finished += 1
    assert finished >= 3
    # the same seeds give the same first observation as the Gymnasium vector env
    gym_venv = UnderactuatedFingerVectorEnv(num_envs=3, task="approach")
    venv.seed(5)
    np.testing.assert_array_equal(venv.reset(), gym_venv.reset(seed=5)[0])


def test_sb3_vec_env_answers_per_env_calls_like_sb3s_own():
    """get_attr, set_attr, env_method and env_is_wrapped, as DummyVecEnv answers them."""
    from stable_baselines3.common.monitor import Monitor

    venv = FingerSB3VecEnv(num_envs=3, task="approach", max_episode_steps=50, seed=2)
    single = gym.make("UnderactuatedFinger-v0", task="approach", max_episode_steps=50)
    specs = venv.get_attr("spec")
    assert len(specs) == 3
    assert specs[0].id == "UnderactuatedFinger-v0"
    assert specs[0].kwargs["task"] == "approach"
    assert specs[0].max_episode_steps == 50
    assert gym.make(specs[0]).unwrapped.task == "approach"
    assert venv.get_attr("render_mode", indices=[1]) == [None]
    assert venv.get_attr("observation_space")[0] == single.observation_space
    venv.reset()
    ((obs, info),) = venv.env_method("reset", seed=11, indices=[1])
    expected, expected_info = single.reset(seed=11)
    np.testing.assert_array_equal(obs, expected)
    np.testing.assert_array_equal(venv.batch.observation()[1], expected)
    assert info["time"] == expected_info["time"]
    assert venv.env_is_wrapped(Monitor) == [False, False, False]
    venv.set_attr("note", 1.0)
    assert venv.get_attr("note") == [1.0, 1.0, 1.0]  # the shared engine's
    with pytest.raises(ValueError, match=r"indices must name all of them"):
        venv.set_attr("note", 2.0, indices=[0])
    with pytest.raises(AttributeError):
        venv.get_attr("no_such_attribute")


def test_ppo_trains_on_the_batched_env():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    venv = VecNormalize(FingerSB3VecEnv(num_envs=4, task="approach", seed=0))
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=1, seed=0)
    model.learn(64)
    assert model.num_timesteps >= 64


def _vector_env_in(mode: str, waiting: bool) -> UnderactuatedFingerVectorEnv:
    """3 joint-torque fingers; with ``waiting``, env 1 has ended and awaits its reset."""
    venv = UnderactuatedFingerVectorEnv(
        num_envs=3,
        task="free",
        action_mode="joint_torque",
        max_episode_steps=2,
        autoreset_mode=mode,
    )
    venv.reset(seed=0)
    if waiting:
        venv.step(np.zeros((3, 2)))
        venv.reset(options={"reset_mask": np.array([True, False, True])})
        venv.step(np.zeros((3, 2)))  # env 1's second step: it is truncated
        if mode == "DISABLED":  # the others must not wait too
            venv.reset(options={"reset_mask": np.array([True, False, True])})
    return venv


@pytest.mark.parametrize(
    ("mode", "waiting"),
    [
        ("NEXT_STEP", False),
        ("NEXT_STEP", True),
        ("SAME_STEP", False),
        ("DISABLED", False),
        ("DISABLED", True),  # the shape is checked before the missing reset
    ],
)
@pytest.mark.parametrize("shape", [(2, 3), (6,), (1, 6), (3, 2, 1), (8, 1), (1, 1), ()])
def test_vector_env_refuses_actions_of_another_shape(mode, waiting, shape):
    venv = _vector_env_in(mode, waiting)
    before = venv.batch.x.copy()
    with pytest.raises(
        ValueError,
        match=rf"^actions must have shape \(3, 2\) \[N·m\], got shape {re.escape(str(shape))}$",
    ):
        venv.step(np.zeros(shape))
    np.testing.assert_array_equal(venv.batch.x, before)  # nothing stepped


def test_a_transposed_batch_is_not_given_to_the_wrong_envs():
    venv = _vector_env_in("NEXT_STEP", False)
    torques = np.array([[0.1, -0.1], [0.0, 0.2], [-0.2, 0.05]])
    with pytest.raises(ValueError, match=r"got shape \(2, 3\)"):
        venv.step(torques.T)
    *_, info = venv.step(torques)
    np.testing.assert_array_equal(info["action"], torques)


@pytest.mark.parametrize("mode", ["NEXT_STEP", "SAME_STEP", "DISABLED"])
def test_a_non_finite_action_names_its_envs(mode):
    venv = _vector_env_in(mode, False)
    actions = np.zeros((3, 2))
    actions[1, 0], actions[2, 1] = np.nan, -np.inf
    with pytest.raises(
        ValueError, match=r"^actions must be finite \[N·m\]; the rows of envs \[1, 2\] "
    ) as error:
        venv.step(actions)
    assert "0.0, 0.0" not in str(error.value)  # env 0's row is not printed


@pytest.mark.parametrize("bad", [object(), "1.0", [[True, False]] * 3, None])
def test_vector_env_refuses_actions_that_are_not_numbers(bad):
    venv = _vector_env_in("NEXT_STEP", False)
    with pytest.raises(TypeError, match=r"^actions must be an array of real numbers"):
        venv.step(bad)


@pytest.mark.parametrize("normalize", [False, True])
def test_sb3_vec_env_refuses_actions_of_another_shape(normalize):
    venv = FingerSB3VecEnv(
        num_envs=3, task="free", action_mode="joint_torque", normalize_actions=normalize
    )
    venv.reset()
    unit = "-" if normalize else "N·m"
    for shape in [(2, 3), (6,), (3, 2, 1)]:
        with pytest.raises(
            ValueError,
            match=rf"^actions must have shape \(3, 2\) \[{unit}\], got shape "
            + re.escape(str(shape)),
        ):
            venv.step_async(np.zeros(shape))
    actions = np.zeros((3, 2))
    actions[0, 1] = np.inf if normalize else np.nan
    with pytest.raises(ValueError, match=r"^actions must be finite .*envs \[0\]"):
        venv.step_async(actions)  # normalised too: the clip would hide an inf
    with pytest.raises(TypeError, match="normalize_actions must be a bool"):
        FingerSB3VecEnv(num_envs=1, normalize_actions="no")
