"""The env's configuration as data: mappings everywhere, a JSON-ready spec, named errors."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import yaml
from gymnasium.envs.registration import EnvSpec

import funnelgrasp  # noqa: F401  (registers the env)
from funnelgrasp.envs import FingerEnvConfig, ObjectRanges, RewardWeights, TaskLimits
from funnelgrasp.envs.sb3 import FingerSB3VecEnv
from funnelgrasp.plant import CompositeNoise, FingerParams, ForceSensor, GaussianNoise
from funnelgrasp.plant.sensors import SinusoidalNoise

OBJECTS = {
    "params": FingerParams(d_p=1e-3),
    "object_ranges": ObjectRanges(radius=(0.02, 0.025), movable_probability=0.5),
    "limits": TaskLimits(dwell=0.1, joint_limits=((-0.5, 2.5), (-0.4, 2.4))),
    "reward_weights": RewardWeights(success=100.0, force=20.0),
    "observation_noise": CompositeNoise(
        (GaussianNoise(1e-3), SinusoidalNoise(0.01, 300.0, None))
    ),
    "force_sensor": ForceSensor(noise_std=0.02, max_force=15.0),
}


def _rollout(env: gym.Env, steps: int = 50) -> np.ndarray:
    obs, _ = env.reset(seed=3)
    rows = [obs]
    for k in range(steps):
        obs, *_ = env.step([2.0 + np.sin(k / 10)])
        rows.append(obs)
    return np.array(rows)


def test_a_spec_of_objects_round_trips_through_json():
    env = gym.make("UnderactuatedFinger-v0", task="full", **OBJECTS)
    text = env.spec.to_json()
    assert json.loads(text)["kwargs"]["reward_weights"]["success"] == 100.0
    again = gym.make(EnvSpec.from_json(text))
    assert again.unwrapped.config == env.unwrapped.config
    np.testing.assert_array_equal(_rollout(again), _rollout(env))


def test_mappings_build_the_same_env_as_objects():
    config = FingerEnvConfig(task="full", **OBJECTS)
    plain = config.to_kwargs()
    json.dumps(plain)  # plain data all the way down
    assert FingerEnvConfig.from_kwargs(**plain) == config
    from_yaml = yaml.safe_load(yaml.safe_dump(plain))  # lists for tuples
    env = gym.make("UnderactuatedFinger-v0", **from_yaml)
    assert env.unwrapped.config == config


def test_the_vector_envs_spec_round_trips_too():
    venv = gym.make_vec(
        "UnderactuatedFinger-v0",
        num_envs=2,
        vectorization_mode="vector_entry_point",
        **OBJECTS,
    )
    again = gym.make_vec(EnvSpec.from_json(venv.spec.to_json()))
    assert again.unwrapped.batch.config == venv.unwrapped.batch.config
    assert again.num_envs == 2


def test_the_vector_envs_take_mappings_too():
    venv = gym.make_vec(
        "UnderactuatedFinger-v0",
        num_envs=2,
        vectorization_mode="vector_entry_point",
        reward_weights={"success": 50.0},
    )
    assert venv.unwrapped.batch.config.reward_weights.success == 50.0
    sb3 = FingerSB3VecEnv(num_envs=2, limits={"dwell": 0.3}, seed=0)
    assert sb3.batch.config.limits.dwell == 0.3


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"limits": {"dwel": 0.1}}, TypeError, "limits: unrecognized field 'dwel'"),
        (
            {"limits": {"dwell": -1}},
            ValueError,
            r"dwell must be positive .* \[s\], got -1",
        ),
        (
            {"object_ranges": {"radius": [0.03, 0.02]}},
            ValueError,
            r"radius must be a finite \(low, high\) with low <= high .* \[m\]",
        ),
        (
            {"observation_noise": {"kind": "laplace"}},
            TypeError,
            "observation_noise must name its 'kind'",
        ),
        (
            {"force_sensor": {"max_force": 0}},
            ValueError,
            r"max_force must be positive .* \[N\], got 0",
        ),
        ({"control_dt": np.float32(1e-3)}, None, None),
        ({"control_dt": "0.001"}, ValueError, r"control_dt must be positive .* \[s\]"),
    ],
)
def test_a_wrong_field_is_named_with_its_unit(kwargs, error, match):
    if error is None:
        assert FingerEnvConfig(**kwargs).control_dt == pytest.approx(1e-3)
        return
    with pytest.raises(error, match=match):
        FingerEnvConfig(**kwargs)
