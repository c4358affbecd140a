import numpy as np
import pytest

from funnelgrasp.controllers import (
    FIG2_TARGET,
    GraspApproachController,
    NonlinearObserver,
    NumericalDifferentiator,
    measured_contact_torque,
)
from funnelgrasp.plant import FingerModel, FingerPlant
from funnelgrasp.sim import simulate


class ObserverRider:
    """Plays a torque signal and runs an observer from a wrong initial estimate."""

    action_mode = "joint_torque"

    def __init__(self, offset):
        self.observer = NonlinearObserver()
        self.offset = np.asarray(offset)

    def reset(self, t, measurement):
        self.observer.reset(t, measurement.q + self.offset[:2], self.offset[2:])
        self.torque = np.zeros((1, 2))

    def update(self, t, measurement):
        self.observer.update(t, measurement.q, self.torque)
        self.torque = np.array([[0.02 * np.sin(3 * t), 0.01 * np.cos(5 * t)]])
        return self.torque

    def internals(self):
        return self.observer.internals()


@pytest.mark.parametrize("offset", [(0.05, -0.05, 0.0, 0.0), (0.0, 0.0, 2.0, -3.0)])
def test_observer_error_vanishes_without_noise(offset):
    """Table II gains, a wrong initial estimate: the error decays to round-off level."""
    result = simulate(
        FingerPlant(), ObserverRider(offset), [0.5, 1.0, 0.0, 0.0], 1.0, control_dt=1e-4
    )
    position_error = np.abs(result.internals["q_hat"][:-1] - result.q[:-1]).max(axis=1)
    velocity_error = np.abs(result.internals["qdot_hat"][:-1] - result.qdot[:-1]).max(
        axis=1
    )
    assert position_error[0] > 1e-2 or velocity_error[0] > 1.0
    # it converges: small after 0.2 s, and at the first-order-hold error level at the end
    assert position_error[2000] < 1e-4
    assert velocity_error[2000] < 1e-2
    assert position_error[-1] < 1e-8
    assert velocity_error[-1] < 1e-6


def test_observer_rejects_bad_gains():
    with pytest.raises(
        ValueError, match=r"K_od must be positive and finite \[1/s\], got -1"
    ):
        NonlinearObserver(K_od=-1)
    with pytest.raises(ValueError, match=r"K_op must be a scalar, 2 values or a 2x2"):
        NonlinearObserver(K_op=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match=r"K_op must be diagonal"):
        NonlinearObserver(K_op=[[1.0, 0.1], [0.0, 1.0]])


def test_numerical_differentiator_is_exact_on_ramps_and_filters():
    raw = NumericalDifferentiator()
    raw.reset(0.0, [[0.0, 1.0]])
    for k in range(1, 5):
        velocity = raw.update(k * 1e-3, [[0.002 * k, 1.0 - 0.001 * k]])
    np.testing.assert_allclose(velocity, [[2.0, -1.0]])
    filtered = NumericalDifferentiator(cutoff=100.0)
    filtered.reset(0.0, [[0.0, 0.0]])
    for k in range(1, 2001):
        velocity = filtered.update(k * 1e-3, [[0.002 * k, 0.0]])
    np.testing.assert_allclose(velocity, [[2.0, 0.0]], rtol=1e-6)
    with pytest.raises(ValueError, match=r"cutoff must be positive"):
        NumericalDifferentiator(cutoff=0.0)


def test_measured_contact_torque_pushes_against_flexion():
    model = FingerModel()
    q = np.array([[0.8, 1.1]])
    torque = measured_contact_torque(model, q, np.array([0.5]))
    jacobian = model.contact_jacobian(q)[0]
    np.testing.assert_allclose(torque[0], jacobian.T @ [0.0, -0.5])
    assert np.all(torque < 0)


def _fig2(estimator, amplitude, rate=10_000.0):
    from funnelgrasp.plant import SinusoidalNoise

    plant = FingerPlant()
    controller = GraspApproachController(
        target=FIG2_TARGET, estimator=estimator, action_bound=100.0
    )
    return simulate(
        plant,
        controller,
        [*plant.params.q_rest, 0.0, 0.0],
        2.0,
        control_dt=1.0 / rate,
        noise=SinusoidalNoise(amplitude, 5000.0),
    )


def _rms(a):
    return np.sqrt(np.mean(a**2, axis=0))


def test_fig2_targets_at_10_khz():
    """a = 0.01 rad at 10 kHz: the observer's velocity error ≥ 100×, its torque ≥ 3× smaller."""
    observer, numdiff = _fig2("observer", 0.01), _fig2("numdiff", 0.01)
    velocity_error = {
        name: _rms(r.internals["qdot_hat"][:-1] - r.qdot[:-1])
        for name, r in (("observer", observer), ("numdiff", numdiff))
    }
    torque = {
        name: _rms(r.inputs[:-1, 1:3])
        for name, r in (("observer", observer), ("numdiff", numdiff))
    }
    assert np.all(velocity_error["numdiff"] >= 100 * velocity_error["observer"])
    assert np.all(torque["numdiff"] >= 3 * torque["observer"])


def test_without_noise_both_methods_track_alike():
    observer, numdiff = _fig2("observer", 0.0), _fig2("numdiff", 0.0)
    reference = observer.internals["q_ref"][:-1]
    error_observer = _rms(observer.q[:-1] - reference)
    error_numdiff = _rms(numdiff.q[:-1] - reference)
    assert np.all(error_observer < 5e-3)
    np.testing.assert_allclose(error_observer, error_numdiff, rtol=0.02)


def test_fig2_report_meets_the_targets():
    """The study's own JSON figures (not recomputed here), on a shortened run."""
    from funnelgrasp.experiments.fig2 import Fig2Config, run_fig2

    report, _ = run_fig2(
        Fig2Config(amplitude=0.01, rate=10_000.0, duration=0.6, move=0.5)
    )
    observer, numdiff = report["methods"]["observer"], report["methods"]["numdiff"]
    for joint in (0, 1):
        assert (
            numdiff["rms_velocity_error"][joint]
            >= 100 * observer["rms_velocity_error"][joint]
        )
        assert numdiff["rms_torque"][joint] >= 3 * observer["rms_torque"][joint]
    assert report["config"]["gains"]["K_od"] == [500.0, 500.0]
