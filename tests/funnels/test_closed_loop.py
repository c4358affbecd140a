"""Theorem 1's closed loop: kernel against numpy, equilibrium, linearisation, state map."""

from __future__ import annotations

import numpy as np
import pytest

from funnelgrasp.controllers import GraspApproachController, NonlinearObserver
from funnelgrasp.funnels import ClosedLoop
from funnelgrasp.funnels.closed_loop import Outcome, reference_rates
from funnelgrasp.sim import Measurement

SPREAD = np.array([0.3, 0.3, 3.0, 3.0, 0.3, 0.3, 3.0, 3.0, 0.05, 0.05])


@pytest.mark.parametrize(
    "loop",
    [
        ClosedLoop(),
        ClosedLoop(K_od=(50.0, 2000.0), K_cp=(3.0, 7.0), disturbance=(0.01, -0.02)),
        ClosedLoop(torque_bound=0.05, target=(0.3, 0.9)),
    ],
)
def test_kernel_matches_the_numpy_statement(loop: ClosedLoop) -> None:
    rng = np.random.default_rng(1)
    x = loop.equilibrium() + rng.normal(size=(20, 10)) * SPREAD
    compiled = loop.rates(x)
    reference = np.array([reference_rates(loop, row) for row in x])
    scale = np.abs(reference).max(axis=0) + 1.0
    assert np.max(np.abs(compiled - reference) / scale) < 1e-10


@pytest.mark.parametrize(
    ("loop_kwargs", "bound"),
    [
        ({}, 1e6),
        ({"K_od": (50.0, 2000.0), "K_cp": (3.0, 7.0), "K_ci": (0.5, 2.0)}, 1e6),
        ({"torque_bound": 0.05, "target": (0.3, 0.9)}, 0.05),
    ],
)
def test_the_kernel_is_the_sampled_controllers_law(loop_kwargs, bound) -> None:
    """Point by point, Theorem 1's loop is ``GraspApproachController`` and ``NonlinearObserver``.

    The classes ``evaluate`` runs (there in tendon mode, through
    ``TendonActuation``), here in Theorem 1's setting: joint-torque mode,
    holding the target. At each state, with the controller's observer and
    integrator set to the state's, the torque it applies gives the loop's
    accelerations, its observer the loop's estimate rates, and its integrator
    moves at the loop's rate over a short sample. Where the torque bound is
    reached and the increment pushes further, the controller's anti-windup
    holds the integrator while the loop's has none (Theorem 1's has none):
    there they differ, as documented, and only there.
    """
    loop = ClosedLoop(**loop_kwargs)
    rng = np.random.default_rng(7)
    x = loop.equilibrium() + rng.normal(size=(40, 10)) * SPREAD
    rates = loop.rates(x)
    h = 1e-6  # [s] one short sample: the integrator's increment over it
    held = 0
    for row, rate in zip(x, rates, strict=True):
        q, qdot, q_hat, qdot_hat, integrator = np.split(row, 5)
        controller = GraspApproachController(
            target=loop.target,
            start=loop.target,  # the reference holds the target
            K_cp=loop.K_cp,
            K_cd=loop.K_cd,
            K_ci=loop.K_ci,
            estimator=NonlinearObserver(K_od=loop.K_od, K_op=loop.K_op),
            action_mode="joint_torque",
            action_bound=bound,
        )
        measurement = Measurement(q[None, :], np.zeros(1))
        controller.reset(0.0, measurement)
        controller.estimator.reset(0.0, q_hat[None, :], qdot_hat[None, :])
        controller.integrator = integrator[None, :]
        # a sample at the same instant: no time passes, the torque is the law's
        torque = controller.update(0.0, measurement)[0]
        np.testing.assert_allclose(
            loop.model.forward_dynamics(q, qdot, torque),
            rate[2:4],
            rtol=1e-10,
            atol=1e-9,
        )
        observer = controller.estimator.rates(q[None, :], torque[None, :])[0]
        np.testing.assert_allclose(observer, rate[4:8], rtol=1e-10, atol=1e-9)
        design = (
            controller.model.spring_torque(q)
            + controller.feedback(0.0, measurement, qdot_hat[None, :]).torque[0]
            + integrator
        )
        controller.update(h, measurement)
        moved = (controller.integrator[0] - integrator) / h
        windup = ((design >= bound) & (rate[8:10] > 0)) | (
            (design <= -bound) & (rate[8:10] < 0)
        )
        np.testing.assert_allclose(moved[~windup], rate[8:10][~windup], rtol=1e-7)
        np.testing.assert_array_equal(moved[windup], 0.0)
        held += int(windup.sum())
    if bound < 1e6:  # the bound is reached: clipping and anti-windup are exercised
        assert held > 0
    else:
        assert held == 0


def test_equilibrium_is_the_target_at_rest_without_disturbance() -> None:
    loop = ClosedLoop(target=(0.5, 1.2))
    x_star = loop.equilibrium()
    np.testing.assert_allclose(x_star[[0, 1, 4, 5]], [0.5, 1.2, 0.5, 1.2], atol=1e-12)
    np.testing.assert_allclose(x_star[[2, 3, 6, 7, 8, 9]], 0.0, atol=1e-12)


def test_disturbed_equilibrium_matches_the_controllers_prediction() -> None:
    """ε* = −τ_e + K_cd x̂₂* with x̂₂* = −(D + K_op/K_od)⁻¹ τ_e (linearised), as the controller predicts."""
    tau = np.array([2e-3, -1e-3])
    loop = ClosedLoop(K_od=500.0, disturbance=tuple(tau))
    x_star = loop.equilibrium()
    assert np.max(np.abs(loop.rates(x_star))) < 1e-8
    np.testing.assert_allclose(x_star[0:2], loop.target, atol=1e-9)
    controller = GraspApproachController(
        estimator=NonlinearObserver(K_od=500.0), action_mode="joint_torque"
    )
    predicted = controller.integrator_equilibrium(tau)
    np.testing.assert_allclose(x_star[8:10], predicted, rtol=2e-2)


def test_linearisation_is_hurwitz_with_the_integrator_as_its_slow_pole() -> None:
    """The slow pole is about −K_ci/K_cp (time constant ≈ 6 s at Table II gains)."""
    loop = ClosedLoop()
    eigenvalues = np.linalg.eigvals(loop.jacobian())
    assert np.max(eigenvalues.real) < 0
    slowest = np.max(eigenvalues.real)
    assert slowest == pytest.approx(-1.0 / 5.8, rel=0.02)


def test_state_map_round_trips_and_zeroes_the_equilibrium() -> None:
    loop = ClosedLoop(disturbance=(1e-3, 0.0))
    rng = np.random.default_rng(2)
    x = loop.equilibrium() + rng.normal(size=(5, 10)) * SPREAD
    np.testing.assert_allclose(loop.from_z(loop.to_z(x)), x, atol=1e-12)
    np.testing.assert_allclose(loop.to_z(loop.equilibrium()), 0.0, atol=1e-12)
    z = loop.to_z(x)
    # z₁ = x̂₁ − x₁ less its value at the equilibrium
    x_star = loop.equilibrium()
    np.testing.assert_allclose(
        z[:, 4:6], (x[:, 4:6] - x[:, 0:2]) - (x_star[4:6] - x_star[0:2])
    )


def test_divergence_stops_a_sample_with_a_flag() -> None:
    loop = ClosedLoop(K_od=20.0)
    x0 = loop.equilibrium()[None, :].repeat(2, axis=0)
    x0[1, 6] = 5e4  # a wildly wrong velocity estimate
    runs = loop.simulate(x0, horizon=0.5, dt=1e-4)
    assert runs.outcome.tolist() == [Outcome.UNDECIDED, Outcome.DIVERGED]
    assert runs.steps[1] < runs.steps[0]
    assert np.all(np.isfinite(runs.x_end[0]))


def test_bad_arguments_name_themselves() -> None:
    with pytest.raises(ValueError, match="K_od"):
        ClosedLoop(K_od=0.0)
    with pytest.raises(ValueError, match="target"):
        ClosedLoop(target=(np.nan, 1.0))
    with pytest.raises(ValueError, match="torque_bound"):
        ClosedLoop(torque_bound=-1.0)
    with pytest.raises(ValueError, match="columns"):
        ClosedLoop().rates(np.zeros((3, 4)))


def test_the_analysed_loops_read_the_laws_gains_at_the_laws_columns() -> None:
    """Theorem 1's loop and the force loop call the running laws' feedback with
    their own gain vectors: the columns must be the laws'."""
    from funnelgrasp.controllers.approach import APPROACH_LAW
    from funnelgrasp.controllers.force import FORCE_LAW
    from funnelgrasp.funnels import loop_kernel

    approach = APPROACH_LAW.gains
    assert approach[loop_kernel.G_KCP : loop_kernel.G_KCP + 2] == ("K_cp_p", "K_cp_d")
    assert approach[loop_kernel.G_KCD : loop_kernel.G_KCD + 2] == ("K_cd_p", "K_cd_d")
    assert approach[loop_kernel.G_KCI : loop_kernel.G_KCI + 2] == ("K_ci_p", "K_ci_d")
    force = FORCE_LAW.gains
    assert force[loop_kernel.G_KFP : loop_kernel.G_KFP + 2] == ("K_fp_p", "K_fp_d")
    assert force[loop_kernel.G_KFD : loop_kernel.G_KFD + 2] == ("K_fd_p", "K_fd_d")
    assert force[loop_kernel.G_KFI : loop_kernel.G_KFI + 2] == ("K_fi_p", "K_fi_d")
