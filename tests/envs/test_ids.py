"""One id per task, and the prefixed ids in worker processes."""

import gymnasium as gym
import numpy as np
import pytest

import funnelgrasp
from funnelgrasp.tasks import TASKS


@pytest.mark.parametrize("task", TASKS)
def test_each_task_has_an_id_with_the_task_preset(task):
    env_id = funnelgrasp.TASK_IDS[task]
    env = gym.make(f"funnelgrasp:{env_id}")
    assert env.unwrapped.task == task
    assert env.spec.max_episode_steps == gym.spec(funnelgrasp.ENV_ID).max_episode_steps
    # otherwise the same env as the task keyword gives, step for step
    same = gym.make(funnelgrasp.ENV_ID, task=task)
    np.testing.assert_array_equal(env.reset(seed=4)[0], same.reset(seed=4)[0])
    action = np.array([2.0], dtype=np.float32)
    np.testing.assert_array_equal(env.step(action)[0], same.step(action)[0])


def test_a_task_id_takes_the_other_keywords_and_vectorises():
    venv = gym.make_vec(
        funnelgrasp.TASK_IDS["stabilize"],
        num_envs=2,
        vectorization_mode="vector_entry_point",
        max_episode_steps=10,
    )
    assert venv.unwrapped.batch.task == "stabilize"
    env = gym.make(funnelgrasp.TASK_IDS["approach"], action_mode="joint_torque")
    assert env.action_space.shape == (2,)


def test_sb3_subprocesses_under_forkserver_find_the_prefixed_id():
    """SB3's default start method for SubprocVecEnv; the workers import nothing first."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    venv = make_vec_env(
        f"funnelgrasp:{funnelgrasp.TASK_IDS['approach']}",
        n_envs=2,
        seed=0,
        vec_env_cls=SubprocVecEnv,
        vec_env_kwargs={"start_method": "forkserver"},
    )
    try:
        obs = venv.reset()
        assert obs.shape == (2, 8)
        obs, *_ = venv.step(np.full((2, 1), 2.0, dtype=np.float32))
        assert obs.shape == (2, 8)
        assert venv.get_attr("spec")[0].id == funnelgrasp.TASK_IDS["approach"]
    finally:
        venv.close()
