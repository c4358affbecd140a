"""The env's configuration as data: mappings everywhere, a JSON-ready spec, named errors."""

from __future__ import annotations

import dataclasses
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


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        # the pairs: type, sign and order, each named with its class and unit
        (
            {"object_ranges": {"touch_tension": (-1.0, 2.0)}},
            ValueError,
            r"ObjectRanges.touch_tension must be .* low >= 0 \[N\], got \(-1.0, 2.0\)",
        ),
        (
            {"object_ranges": {"radius": ("a", "b")}},
            ValueError,
            r"ObjectRanges.radius must be .* \[m\], got \('a', 'b'\)",
        ),
        (
            {"object_ranges": {"radius": (0.02,)}},
            ValueError,
            r"ObjectRanges.radius must be .* \[m\], got \(0.02,\)",
        ),
        (
            {"object_ranges": {"contact_stiffness": (-1e4, 5e4)}},
            ValueError,
            r"ObjectRanges.contact_stiffness must be .* \[N/m\^1.5\]",
        ),
        (
            {"object_ranges": {"friction": (-0.1, 0.5)}},
            ValueError,
            r"ObjectRanges.friction must be .* low >= 0 \[-\]",
        ),
        (
            {"object_ranges": {"approach_angle": (-0.3, 2.0)}},
            ValueError,
            r"ObjectRanges.approach_angle must be .* high <= 1.5708 \[rad\]",
        ),
        (
            {"object_ranges": {"movable_probability": True}},
            ValueError,
            r"ObjectRanges.movable_probability must be in \[0, 1\] \[-\], got True",
        ),
        # references the observation could not show are refused, not clipped
        (
            {"object_ranges": {"target": (1.0, 1.27)}},
            ValueError,
            r"ObjectRanges.target must be .* low >= -0.05 and high <= 0.05 \[m\], "
            r"got \(1.0, 1.27\)",
        ),
        (
            {"object_ranges": {"force_reference": (0.1, 6.0)}},
            ValueError,
            r"object_ranges.force_reference must lie in \[0, limits.safety_force\] = "
            r"\[0, 5\] \[N\]",
        ),
        (
            {"limits": {"safety_force": 0.5}},
            ValueError,
            r"object_ranges.force_reference must lie in .* \[0, 0.5\] \[N\]",
        ),
        (
            {"task": "stabilize", "object_ranges": {"initial_force": (0.1, 6.0)}},
            ValueError,
            r"object_ranges.initial_force must lie in \[0, limits.safety_force\]",
        ),
        (
            {"object_ranges": {"touch_tension": (1.0, 12.0)}},
            ValueError,
            r"object_ranges.touch_tension must lie in \[0, limits.tension_max\] = "
            r"\[0, 10\] \[N\]",
        ),
        (
            {"task": "stabilize", "object_ranges": {"touch_tension": (1.0, 5.0)}},
            ValueError,
            r"the pose touching the object at 5 N of tension must lie within "
            r"limits.joint_limits\[0\] = \(-0.6, 2.6\) \[rad\], got q_p = 2.64",
        ),
        (
            {"task": "free", "params": {"q_p0": 2.5}},
            ValueError,
            r"params' rest pose q_rest ± 0.2 rad \(the start's spread\) must lie "
            r"within limits.joint_limits\[0\]",
        ),
        (
            {"limits": {"touch_force": 2.0}},
            ValueError,
            r"TaskLimits.touch_force must be below TaskLimits.impact_bound = 1 N",
        ),
        (
            {"limits": {"joint_limits": (0.0, 1.0)}},
            ValueError,
            r"TaskLimits.joint_limits\[0\] must be a finite \(low, high\)",
        ),
        (
            {"limits": {"joint_limits": 3}},
            ValueError,
            r"TaskLimits.joint_limits must be \(\(q_p_min, q_p_max\)",
        ),
        # booleans are booleans, names are names, counts are whole numbers
        (
            {"observe_velocity": "no"},
            TypeError,
            r"^observe_velocity must be a bool \(True or False\), got 'no'$",
        ),
        ({"observe_velocity": 1}, TypeError, r"^observe_velocity must be a bool"),
        ({"task": np.array(["free", "full"])}, TypeError, r"^task must be one of"),
        ({"action_mode": 0}, TypeError, r"^action_mode must be one of"),
        (
            {"render_size": 64.0},
            ValueError,
            r"^render_size must be an integer in \[16, 4096\] \[px\], got 64.0$",
        ),
    ],
)
def test_each_field_is_checked_when_built(kwargs, error, match):
    with pytest.raises(error, match=match):
        FingerEnvConfig(**kwargs)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"control_dt": np.float32(1e-3), "physics_dt": np.float64(1e-4)},
        {"render_size": np.int64(64), "render_fps": np.float32(25.0)},
        {"observe_velocity": np.bool_(True)},
        {"task": np.str_("approach"), "action_mode": np.str_("joint_torque")},
        {"object_ranges": {"radius": np.array([0.02, 0.025])}},
        {"object_ranges": {"radius": (np.float32(0.02), np.float32(0.025))}},
        {
            "limits": {
                "dwell": np.float32(0.1),
                "joint_limits": [[-0.5, 2.5], [-0.5, 2.5]],
            }
        },
        {"reward_weights": {"success": np.int64(20)}},
    ],
)
def test_numpy_scalars_are_taken_as_python_numbers(kwargs):
    config = FingerEnvConfig(**kwargs)
    for name in kwargs:
        value = getattr(config, name)
        assert type(value) in (float, int, bool, str) or dataclasses.is_dataclass(value)
    json.dumps(config.to_kwargs())  # stored as plain Python values


def test_the_default_frame_rate_follows_a_long_control_step():
    # 50 frames/s by default, but never more than a frame per env step: a
    # 1 s control step is not refused for a frame rate the user never set
    assert FingerEnvConfig().render_fps == 50.0
    assert (
        FingerEnvConfig(task="free", control_dt=1.0, physics_dt=1e-3).render_fps == 1.0
    )
