"""The Grasp Stabilization loop and its analysis: kernel, pressing equilibrium, convergence."""

from __future__ import annotations

import numpy as np
import pytest

from funnelgrasp.controllers import ContactForceController
from funnelgrasp.funnels import StabilizationLoop, stabilization_analysis
from funnelgrasp.funnels.closed_loop import Outcome
from funnelgrasp.funnels.montecarlo import shell_points
from funnelgrasp.funnels.stabilization import stabilization_reference_rates
from funnelgrasp.sim.closed_loop import Measurement
from funnelgrasp.tasks import nominal_object

# [rad, rad/s, rad, rad/s, N]: spreads that leave and re-enter contact
SPREAD = np.array([0.02, 0.02, 0.5, 0.5, 0.02, 0.02, 0.5, 0.5, 0.5])


@pytest.fixture(scope="module")
def loop() -> StabilizationLoop:
    return StabilizationLoop()


@pytest.fixture(scope="module")
def movable_loop() -> StabilizationLoop:
    return StabilizationLoop(obj=nominal_object(movable=True), force_reference=0.5)


@pytest.fixture(scope="module")
def analysis(loop):
    return stabilization_analysis(loop)


def _spread(loop: StabilizationLoop) -> np.ndarray:
    return np.r_[SPREAD, [2e-3, 0.05]] if loop.movable else SPREAD


@pytest.mark.parametrize("which", ["loop", "movable_loop"])
def test_kernel_matches_the_numpy_statement(which, request) -> None:
    loop = request.getfixturevalue(which)
    rng = np.random.default_rng(3)
    x = loop.equilibrium() + rng.normal(size=(30, loop.n_states)) * _spread(loop)
    force = loop.contact_force(x)
    assert (force == 0).any()
    assert (force > 0).any()
    compiled = loop.rates(x)
    reference = np.array([stabilization_reference_rates(loop, row) for row in x])
    scale = np.abs(reference).max(axis=0) + 1.0
    assert np.max(np.abs(compiled - reference) / scale) < 1e-10


@pytest.mark.parametrize("which", ["loop", "movable_loop"])
def test_equilibrium_presses_with_the_reference_at_rest(which, request) -> None:
    loop = request.getfixturevalue(which)
    x_star = loop.equilibrium()
    assert np.max(np.abs(loop.rates(x_star))) < 1e-8
    assert loop.contact_force(x_star) == pytest.approx(loop.force_reference, abs=1e-9)
    np.testing.assert_allclose(x_star[2:4], 0.0, atol=1e-12)
    if loop.movable:  # the finger pushes the disk against its slide spring
        assert x_star[10] == pytest.approx(0.0, abs=1e-12)
        assert abs(x_star[9]) > 1e-3


@pytest.mark.parametrize("which", ["loop", "movable_loop"])
def test_equilibrium_is_isolated_and_stable(which, request) -> None:
    """Tendon mode: three equations (two joints, F = F_ref) for q and w, no zero pole."""
    loop = request.getfixturevalue(which)
    eigenvalues = np.linalg.eigvals(loop.jacobian())
    assert np.max(eigenvalues.real) < -0.05


def test_the_kernel_is_the_sampled_controllers_law() -> None:
    """Tension and integrator rate are ContactForceController's (tendon) at the same state.

    Diagonal gains, and integrators large enough to clip the tension at both
    bounds, so that the projection and the anti-windup are both exercised.
    """
    gains = {"K_fp": (0.3, 0.2), "K_fd": (0.01, 0.02), "K_fi": (3.0, 1.0)}
    loop = StabilizationLoop(**gains)
    controller = ContactForceController(
        force_reference=loop.force_reference, action_mode="tendon", **gains
    )
    tendon = loop.model.tendon_jacobian()
    rng = np.random.default_rng(5)
    x = loop.equilibrium() + rng.normal(size=(40, loop.n_states)) * SPREAD
    x[:10, 8] += 10.0  # above the 10 N bound
    x[10:20, 8] -= 10.0  # below 0
    rates = loop.rates(x)
    tensions = loop.tension(x)
    for row, rate, tension in zip(x, rates, tensions, strict=True):
        controller.integrator = row[8] * tendon[None, :]
        measurement = Measurement(row[None, 0:2], np.array([loop.contact_force(row)]))
        feedback, integrator_rate = controller.feedback(
            0.0, measurement, row[None, 6:8]
        )
        design = loop.model.spring_torque(row[0:2]) + feedback + controller.integrator
        unclipped = controller.tendon.unclipped_tension(design)
        assert float(controller.tendon.tension(design)[0]) == pytest.approx(
            tension, abs=1e-12
        )
        along = controller.tendon.guard_increment(integrator_rate, unclipped)
        assert float(along[0] @ tendon / (tendon @ tendon)) == pytest.approx(
            rate[8], rel=1e-12, abs=1e-12
        )
    assert np.any(tensions == 0.0)
    assert np.any(tensions == loop.tension_max)


def test_a_stronger_push_needs_more_tension(loop) -> None:
    harder = StabilizationLoop(force_reference=2 * loop.force_reference)
    assert harder.tension(harder.equilibrium()) > loop.tension(loop.equilibrium())


def test_goal_is_a_sampled_level_and_its_states_converge_at_once(analysis) -> None:
    assert analysis.goal.rho > 0
    assert analysis.goal_contains(analysis.equilibrium)
    rng = np.random.default_rng(0)
    w = analysis.lyapunov.sample(analysis.goal.rho, 200, rng)
    assert np.all(analysis.lyapunov.rate(w) < 0)


def test_fresh_samples_on_a_small_shell_converge(analysis) -> None:
    """The sweep measured every shell up to radius 8 (observer) converging; 1 is well inside."""
    rng = np.random.default_rng(11)
    for directions in ("full", "observer"):
        w = shell_points(rng, 6, 1.0, directions, analysis.loop.n_states)
        runs = analysis.loop.simulate(
            analysis.lyapunov.x_of_w(w),
            horizon=60.0,
            dt=5e-5,
            terminal=analysis.lyapunov.terminal_matrix(),
            rho=analysis.goal.rho,
        )
        assert np.all(runs.converged), directions


def test_a_finger_lifted_off_the_object_closes_on_it_again(loop, analysis) -> None:
    """Off the object the force error is −F_ref: the integrator pulls until contact returns."""
    x0 = loop.equilibrium()
    x0[0:2] -= 0.05  # open both joints: the fingertip leaves the disk
    x0[4:6] = x0[0:2]
    assert loop.contact_force(x0) == 0.0
    runs = loop.simulate(
        x0, 60.0, 5e-5, analysis.lyapunov.terminal_matrix(), analysis.goal.rho
    )
    assert runs.outcome[0] == Outcome.CONVERGED


def test_bad_arguments_name_themselves() -> None:
    with pytest.raises(ValueError, match="force_reference"):
        StabilizationLoop(force_reference=-0.1)
    with pytest.raises(ValueError, match="tension_max"):
        StabilizationLoop(tension_max=0.0)
    with pytest.raises(ValueError, match="K_od"):
        StabilizationLoop(K_od=0.0)
    with pytest.raises(ValueError, match=r"tension_max = 3\.0 N"):
        StabilizationLoop(tension_max=3.0).equilibrium()  # it needs about 4.4 N
    with pytest.raises(ValueError, match="x0 must have 9 columns"):
        StabilizationLoop().simulate(np.zeros((1, 10)), 1.0)
