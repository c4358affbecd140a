"""Sampled control with zero-order hold, measurements, records, save/load."""

import numpy as np
import pytest

from funnelgrasp.plant import (
    DiskObject,
    FingerPlant,
    ForceSensor,
    GaussianNoise,
    SinusoidalNoise,
)
from funnelgrasp.sim import (
    Measurement,
    OpenLoopController,
    PiecewiseConstantInput,
    SimulationResult,
    integrate,
    simulate,
)


class RecordingController:
    """Feeds back the measured angle and remembers what it saw (for the tests)."""

    action_mode = "joint_torque"

    def __init__(self, gain=0.05):
        self.gain = gain
        self.seen: list[Measurement] = []
        self.reset_calls = 0

    def reset(self, t, measurement):
        self.reset_calls += 1
        self.target = measurement.q.copy()

    def update(self, t, measurement):
        self.seen.append(measurement)
        return -self.gain * (measurement.q - self.target)

    def internals(self):
        return {"target": self.target}


def test_zero_order_hold_equals_piecewise_constant_integration():
    """A tendon step played by a 1 kHz controller equals the open-loop integration."""
    step = OpenLoopController(lambda t: 2.0 if t >= 0.05 else 0.5)
    plant = FingerPlant()
    result = simulate(plant, step, [0.4, 1.1, 0.0, 0.0], duration=0.2, control_dt=1e-3)
    inputs = PiecewiseConstantInput([0.0, 0.05], [[0.5, 0, 0, 0, 0], [2.0, 0, 0, 0, 0]])
    states, _ = integrate(plant, [0.4, 1.1, 0.0, 0.0], result.time, inputs)
    np.testing.assert_allclose(result.states, states, rtol=0, atol=1e-12)
    assert result.success
    assert result.time.shape == (201,)
    np.testing.assert_array_equal(result.inputs[:50, 0], 0.5)
    np.testing.assert_array_equal(result.inputs[50:-1, 0], 2.0)
    assert np.isnan(result.inputs[-1]).all(), "nothing is applied after the end"
    assert np.isnan(result.actions[-1]).all()


def test_substeps_do_not_change_the_answer_much():
    plant, x0 = FingerPlant(), [0.4, 1.1, 0.0, 0.0]
    coarse = simulate(plant, OpenLoopController(1.0), x0, 0.3, control_dt=1e-3, dt=1e-4)
    fine = simulate(plant, OpenLoopController(1.0), x0, 0.3, control_dt=1e-3, dt=2.5e-5)
    assert (coarse.config["dt"], fine.config["dt"]) == (1e-4, 2.5e-5)
    np.testing.assert_allclose(coarse.q, fine.q, atol=1e-9)


def test_tendon_never_pushes():
    result = simulate(FingerPlant(), OpenLoopController(-3.0), [0.4, 1.1, 0, 0], 0.01)
    np.testing.assert_array_equal(result.inputs[:-1, 0], 0.0)
    np.testing.assert_array_equal(result.actions[:-1, 0], -3.0)


def test_controller_sees_noisy_measurements_only(rng):
    controller = RecordingController()
    noise = GaussianNoise(std=1e-3)
    result = simulate(
        FingerPlant(), controller, [0.4, 1.1, 0, 0], 0.05, noise=noise, seed=3
    )
    seen = np.stack([m.q[0] for m in controller.seen])
    np.testing.assert_array_equal(seen, result.measured_q[:-1])
    error = result.measured_q - result.q
    assert 0.5e-3 < error.std() < 2e-3
    assert controller.reset_calls == 1
    assert len(controller.seen) == 50, "one update per period, none at the end"
    assert result.internals["target"].shape == (51, 2)


def test_measurement_noise_is_reproducible_from_the_seed():
    def run(seed):
        return simulate(
            FingerPlant(),
            RecordingController(),
            [0.4, 1.1, 0, 0],
            0.02,
            noise=GaussianNoise(1e-3),
            sensor=ForceSensor(noise_std=0.01),
            seed=seed,
        )

    a, b, c = run(7), run(7), run(8)
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.measured_contact_force, b.measured_contact_force)
    assert not np.array_equal(a.measured_q, c.measured_q)


def test_sinusoidal_noise_is_the_papers_signal():
    result = simulate(
        FingerPlant(),
        OpenLoopController(0.0),
        [0.4, 1.1, 0, 0],
        0.01,
        control_dt=1e-5,
        noise=SinusoidalNoise(0.01, 5000.0),
    )
    expected = 0.01 * np.sin(5000.0 * result.time)
    np.testing.assert_allclose(
        result.measured_q - result.q, np.c_[expected, expected], atol=1e-15
    )


def test_force_sensor_reads_the_fingertip_contact():
    plant = FingerPlant(obj=DiskObject())
    result = simulate(
        plant,
        OpenLoopController(2.5),
        [0.4, 1.1, 0, 0],
        1.0,
        sensor=ForceSensor(noise_std=0.01),
        seed=0,
    )
    touching = result.contact_force > 0.05
    assert touching[-1]
    assert not touching[0]
    np.testing.assert_allclose(
        result.measured_contact_force[touching],
        result.contact_force[touching],
        atol=0.05,
    )


def test_batched_run_matches_single_runs():
    plants = [
        FingerPlant(),
        FingerPlant(obj=DiskObject()),
        FingerPlant(obj=DiskObject(mass=0.05)),
    ]
    x0 = np.array([[0.4, 1.1, 0, 0], [0.5, 1.0, 1.0, 0], [0.6, 1.2, 0, 2.0]])
    tension = OpenLoopController(lambda t: np.array([1.0, 2.0, 2.5]) * (t >= 0.01))
    batch = simulate(plants, tension, x0, 0.3)
    assert batch.states.shape == (301, 3, 6)
    for i in range(3):
        single = simulate(
            plants[i],
            OpenLoopController(lambda t, i=i: [1.0, 2.0, 2.5][i] * (t >= 0.01)),
            x0[i],
            0.3,
        )
        np.testing.assert_array_equal(batch.states[:, i], single.states)
        np.testing.assert_array_equal(batch.contact_force[:, i], single.contact_force)


def test_divergence_stops_with_flag_and_message():
    blow_up = OpenLoopController(np.array([[0.0, 0.0], [1e9, 0.0]]), "joint_torque")
    result = simulate(
        [FingerPlant(), FingerPlant()],
        blow_up,
        [[0.4, 1.1, 0, 0], [0.4, 1.1, 0, 0]],
        0.05,
    )
    assert not result.success
    assert list(result.diverged) == [False, True]
    assert "1 of 2 runs diverged" in result.message
    assert np.isnan(result.states[-1, 1]).all()
    assert np.isfinite(result.states[:, 0]).all()
    assert result.divergence_time[1] > 0
    assert np.isnan(result.divergence_time[0])


def test_all_diverged_stops_early():
    blow_up = OpenLoopController([1e9, 0.0], "joint_torque")
    result = simulate(FingerPlant(), blow_up, [0.4, 1.1, 0, 0], 1.0)
    assert not result.success
    assert result.time[-1] < 0.1
    assert "stopped at" in result.message


def test_nan_action_raises():
    with pytest.raises(ValueError, match="action must be finite"):
        simulate(FingerPlant(), OpenLoopController(np.nan), [0.4, 1.1, 0, 0], 0.01)


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match=r"duration must be positive .*\[s\], got -1"):
        simulate(FingerPlant(), OpenLoopController(0.0), [0.4, 1.1, 0, 0], -1)
    with pytest.raises(ValueError, match=r"a joint_torque action must have shape"):
        simulate(
            FingerPlant(),
            OpenLoopController([1.0, 2.0, 3.0], "joint_torque"),
            [0.4, 1.1, 0, 0],
            0.01,
        )
    with pytest.raises(ValueError, match="action_mode must be one of"):
        OpenLoopController(0.0, "motor")


def test_save_and_load_round_trip(tmp_path):
    result = simulate(
        FingerPlant(obj=DiskObject()),
        RecordingController(),
        [0.4, 1.1, 0, 0],
        0.05,
        noise=GaussianNoise(1e-4),
        seed=11,
    )
    path = result.save(tmp_path / "run.npz")
    loaded = SimulationResult.load(path)
    for name in (
        "time",
        "states",
        "inputs",
        "actions",
        "measured_q",
        "contact_force",
        "measured_contact_force",
        "diverged",
        "divergence_time",
    ):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(result, name))
    np.testing.assert_array_equal(
        loaded.internals["target"], result.internals["target"]
    )
    assert loaded.config == result.config
    assert loaded.config["seed"] == 11
    assert loaded.config["noise"]["type"] == "GaussianNoise"
    assert (loaded.success, loaded.message) == (result.success, result.message)
    assert FingerPlant.from_dict(loaded.config["plants"][0]) == FingerPlant(
        obj=DiskObject()
    )


def test_duration_must_be_whole_periods():
    with pytest.raises(
        ValueError, match=r"duration must be a positive whole multiple of control_dt"
    ):
        simulate(FingerPlant(), OpenLoopController(0.0), [0.4, 1.1, 0, 0], 0.0015)
    with pytest.raises(ValueError, match=r"duration must be a positive whole multiple"):
        simulate(FingerPlant(), OpenLoopController(0.0), [0.4, 1.1, 0, 0], 0.0004)


def test_disturbance_onset_inside_a_period_is_stepped_onto():
    """An onset between substeps is integrated exactly (the period is split there)."""
    from funnelgrasp.plant import Disturbance
    from funnelgrasp.sim import reference_solution

    plant = FingerPlant(disturbance=Disturbance(offset=(0.3, 0.3), start=0.10003))
    result = simulate(plant, OpenLoopController(1.0), [0.4, 1.1, 0, 0], 0.2)
    inputs = PiecewiseConstantInput.constant([1.0, 0, 0, 0, 0])
    reference = reference_solution(plant, [0.4, 1.1, 0, 0], result.time, inputs)
    np.testing.assert_allclose(result.q, reference[:, :2], atol=1e-8)


def test_internals_must_be_batched():
    class Bad(RecordingController):
        def internals(self):
            return {"gain": np.array([1.0, 2.0, 3.0])}

    with pytest.raises(
        ValueError, match=r"controller internal 'gain' must have a leading axis of 1"
    ):
        simulate(FingerPlant(), Bad(), [0.4, 1.1, 0, 0], 0.01)


def test_internals_are_nan_after_divergence():
    class Blow(RecordingController):
        def update(self, t, measurement):
            return np.array([[0.0, 0.0], [1e9, 0.0]])

    result = simulate([FingerPlant()] * 2, Blow(), [[0.4, 1.1, 0, 0]] * 2, 0.05)
    target = result.internals["target"]
    assert np.isnan(target[-2, 1]).all()
    assert np.isfinite(target[:-1, 0]).all()
