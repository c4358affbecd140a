"""Monte-Carlo domain estimates: convergence inside, reproducibility, divergence reported."""

from __future__ import annotations

import numpy as np
import pytest

from funnelgrasp.funnels import (
    ClosedLoop,
    confidence_bound,
    montecarlo_radius,
    shell_points,
    terminal_set,
)

FAST = {"dt": 1e-4, "horizon": 60.0, "bisections": 3}


@pytest.fixture(scope="module")
def loop() -> ClosedLoop:
    return ClosedLoop(K_od=500.0)


@pytest.fixture(scope="module")
def terminal(loop: ClosedLoop):
    return terminal_set(loop, fraction=1.0)


def test_shell_points_lie_on_their_shell_in_their_directions() -> None:
    rng = np.random.default_rng(0)
    full = shell_points(rng, 50, 3.0, "full")
    observer = shell_points(rng, 50, 3.0, "observer")
    np.testing.assert_allclose(np.linalg.norm(full, axis=1), 3.0)
    np.testing.assert_allclose(np.linalg.norm(observer, axis=1), 3.0)
    assert np.all(observer[:, [0, 1, 2, 3, 8, 9]] == 0.0)
    with pytest.raises(ValueError, match="directions"):
        shell_points(rng, 1, 1.0, "velocity")


@pytest.mark.parametrize("directions", ["full", "observer"])
def test_fresh_samples_inside_the_estimate_converge(loop, terminal, directions) -> None:
    estimate = montecarlo_radius(
        loop, terminal, 24, seed=1, directions=directions, **FAST
    )
    assert estimate.radius > 1.0
    assert not estimate.capped
    rng = np.random.default_rng(99)  # fresh samples, strictly inside
    radii = estimate.radius * rng.uniform(0.1, 0.9, size=(48, 1))
    w = shell_points(rng, 48, 1.0, directions) * radii
    runs = loop.simulate(
        terminal.lyapunov.x_of_w(w),
        FAST["horizon"],
        FAST["dt"],
        terminal.lyapunov.terminal_matrix(),
        terminal.rho,
    )
    assert np.all(runs.converged)


def test_estimate_is_reproducible_from_its_seed(loop, terminal) -> None:
    first = montecarlo_radius(loop, terminal, 16, seed=4, directions="observer", **FAST)
    again = montecarlo_radius(loop, terminal, 16, seed=4, directions="observer", **FAST)
    assert first.as_dict() == again.as_dict()


def test_diverging_samples_give_a_smaller_domain_not_a_crash(loop, terminal) -> None:
    """Start far outside (observer errors of 1000 rad/s and more): shells diverge."""
    low_gain = ClosedLoop(K_od=20.0)
    estimate = montecarlo_radius(
        low_gain,
        terminal_set(low_gain, fraction=1.0),
        16,
        seed=2,
        directions="observer",
        r_start=1000.0,
        **FAST,
    )
    assert estimate.radius < 1000.0
    assert estimate.shells[0]["diverged"] > 0
    assert all(np.isfinite(shell["radius"]) for shell in estimate.shells)


def test_confidence_follows_the_rule_of_three() -> None:
    assert confidence_bound(100) == pytest.approx(0.0295, abs=1e-4)
    assert confidence_bound(1000) < confidence_bound(100)
