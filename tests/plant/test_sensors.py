"""The sensors: one implementation of the readings, the same through ``simulate`` and the env."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import funnelgrasp  # noqa: F401  (registers the env)
from funnelgrasp.plant import (
    CompositeNoise,
    FingerPlant,
    ForceSensor,
    GaussianNoise,
    QuantisationNoise,
    SinusoidalNoise,
)
from funnelgrasp.plant.sensors import (
    ENCODER_RESOLUTION,
    NoiseStream,
    compile_sensors,
    default_sensors,
    noise_from_data,
    noise_to_data,
    read_sensors,
)
from funnelgrasp.sim import OpenLoopController, simulate

STREAM = NoiseStream(key=12345, phase=0.7)


def _readings(noise, sensor, q, force, samples=2000, dt=1e-3):
    """``samples`` successive readings of one run (the stream's positions 0, 1, ...)."""
    config = compile_sensors(noise, sensor)
    rows = [
        read_sensors(config, [STREAM], k, k * dt, [q], [force]) for k in range(samples)
    ]
    return np.stack([r[0][0] for r in rows]), np.array([r[1][0] for r in rows])


def test_exact_sensors_read_the_truth():
    q, force = _readings(None, None, [0.4, 1.1], 73.0, samples=5)
    np.testing.assert_array_equal(q, [[0.4, 1.1]] * 5)
    np.testing.assert_array_equal(force, 73.0)  # no sensor: no saturation either


def test_force_sensor_has_its_bias_noise_resolution_and_range():
    sensor = ForceSensor(noise_std=0.05, bias=0.1, resolution=0.01)
    _, readings = _readings(None, sensor, [0.4, 1.1], 0.5)
    assert readings.mean() == pytest.approx(0.6, abs=0.005)  # 5 σ/√N
    assert readings.std() == pytest.approx(0.05, rel=0.1)
    np.testing.assert_allclose(readings / 0.01, np.round(readings / 0.01), atol=1e-9)
    _, clipped = _readings(None, ForceSensor(max_force=1.0), [0.4, 1.1], 2.0, 3)
    np.testing.assert_array_equal(clipped, 1.0)


def test_gaussian_parts_are_independent_normals():
    q, _ = _readings(GaussianNoise(1e-3), None, [0.4, 1.1], 0.0)
    error = q - [0.4, 1.1]
    np.testing.assert_allclose(error.mean(axis=0), 0.0, atol=2e-4)
    np.testing.assert_allclose(error.std(axis=0), 1e-3, rtol=0.1)
    assert abs(np.corrcoef(error.T)[0, 1]) < 0.1
    two, _ = _readings(
        CompositeNoise((GaussianNoise(1e-3), GaussianNoise(1e-3))), None, [0, 0], 0.0
    )
    assert two.std() == pytest.approx(math.sqrt(2) * 1e-3, rel=0.1)


def test_sinusoid_uses_its_phase_or_the_streams():
    t = np.arange(50) * 1e-4
    q, _ = _readings(SinusoidalNoise(0.01, 5000.0, 0.3), None, [0, 0], 0, 50, 1e-4)
    np.testing.assert_allclose(q[:, 0], 0.01 * np.sin(5000.0 * t + 0.3), atol=1e-15)
    drawn, _ = _readings(SinusoidalNoise(0.01, 5000.0, None), None, [0, 0], 0, 50, 1e-4)
    np.testing.assert_allclose(
        drawn[:, 1], 0.01 * np.sin(5000.0 * t + STREAM.phase), atol=1e-15
    )


def test_a_composite_applies_its_parts_in_order():
    step = ENCODER_RESOLUTION
    noisy_then_quantised = CompositeNoise(
        (GaussianNoise(1e-3), QuantisationNoise(step))
    )
    quantised_then_noisy = CompositeNoise(
        (QuantisationNoise(step), GaussianNoise(1e-3))
    )
    q1, _ = _readings(noisy_then_quantised, None, [0.4, 1.1], 0.0, 200)
    q2, _ = _readings(quantised_then_noisy, None, [0.4, 1.1], 0.0, 200)
    np.testing.assert_allclose(q1 / step, np.round(q1 / step), atol=1e-9)
    off_grid = np.abs(q2 / step - np.round(q2 / step))
    assert np.mean(off_grid > 1e-3) > 0.9
    # the second applies the same normals to the quantised truth
    exact = np.round(np.array([0.4, 1.1]) / step) * step
    np.testing.assert_allclose(
        q2 - exact,
        _readings(GaussianNoise(1e-3), None, [0, 0], 0.0, 200)[0],
        atol=1e-15,
    )


def test_noise_models_round_trip_through_plain_data():
    joints, sensor = default_sensors(3.0)
    model = CompositeNoise((joints, SinusoidalNoise(0.02, 100.0, None)))
    data = noise_to_data(model)
    assert data["kind"] == "composite"
    assert noise_from_data(data) == model
    with pytest.raises(TypeError, match="must name its 'kind'"):
        noise_from_data({"std": 1e-3})
    with pytest.raises(TypeError, match="unrecognized field 'sigma'"):
        noise_from_data({"kind": "gaussian", "sigma": 1e-3})
    with pytest.raises(ValueError, match=r"std must be non-negative .* \[rad\]"):
        noise_from_data({"kind": "gaussian", "std": -1.0})
    with pytest.raises(TypeError, match=r"parts\[1\] must be GaussianNoise"):
        CompositeNoise((GaussianNoise(), sensor))


@pytest.mark.parametrize("task", ["free", "stabilize"])
@pytest.mark.parametrize(
    "noise",
    [
        "default",
        CompositeNoise((QuantisationNoise(), GaussianNoise(2e-3))),
        CompositeNoise(
            (
                SinusoidalNoise(0.01, 300.0, None),
                GaussianNoise(1e-3),
                QuantisationNoise(),
            )
        ),
        SinusoidalNoise(0.01, 5000.0, 0.25),
    ],
)
def test_simulate_and_the_env_read_the_same(noise, task):
    """The same noise objects and stream give the same readings in ``simulate`` and the env.

    ``stabilize`` starts pressing on the object, so the force sensor reads a
    true contact force through both paths.
    """
    joints = default_sensors()[0] if noise == "default" else noise
    sensor = ForceSensor(noise_std=0.02, bias=0.01, resolution=1e-3, max_force=20.0)
    env = gym.make(
        "UnderactuatedFinger-v0",
        task=task,
        observation_noise=joints,
        force_sensor=sensor,
        physics_dt=1e-4,
    )
    obs, _ = env.reset(seed=4)
    batch = env.unwrapped.batch
    plant, x0 = batch.plants[0], batch.x[0].copy()
    tension = lambda t: 2.5 + 0.5 * math.sin(20.0 * t)  # noqa: E731
    readings = [obs[:3]]
    for k in range(200):
        obs, _, terminated, _, _ = env.step([tension(k * 1e-3)])
        assert not terminated
        readings.append(obs[:3])
    env_readings = np.array(readings, dtype=np.float64)
    resp = simulate(
        plant,
        OpenLoopController(tension),
        x0=x0,
        duration=0.2,
        control_dt=1e-3,
        dt=1e-4,
        noise=joints,
        sensor=sensor,
        noise_streams=[batch.noise_stream(0)],
    )
    simulated = np.column_stack([resp.measured_q, resp.measured_contact_force])
    if task == "stabilize":
        assert np.all(resp.contact_force > 0.01)  # pressing all along
    # the env observes in float32
    np.testing.assert_array_equal(env_readings, simulated.astype(np.float32))


def test_simulate_draws_one_stream_per_run_from_its_seed():
    plant = FingerPlant()
    x0 = np.tile([*plant.params.q_rest, 0.0, 0.0], (3, 1))
    kwargs = {"duration": 0.01, "noise": GaussianNoise(1e-3), "seed": 9}
    batch = simulate(plant, OpenLoopController(1.0), x0, **kwargs)
    rng = np.random.default_rng(9)
    streams = [NoiseStream.draw(rng) for _ in range(3)]
    for i, stream in enumerate(streams):
        alone = simulate(
            plant, OpenLoopController(1.0), x0[i], noise_streams=[stream], **kwargs
        )
        np.testing.assert_array_equal(alone.measured_q, batch.measured_q[:, i])
    assert not np.array_equal(batch.measured_q[:, 0], batch.measured_q[:, 1])
