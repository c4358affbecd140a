"""Lyapunov estimates: the linearisation's V and the paper's B(y)."""

from __future__ import annotations

import numpy as np
import pytest

from funnelgrasp.funnels import (
    ClosedLoop,
    paper_lyapunov,
    quadratic_lyapunov,
    sampled_level,
)


@pytest.fixture(scope="module")
def loop() -> ClosedLoop:
    return ClosedLoop(K_od=500.0)


def test_quadratic_lyapunov_solves_its_equation(loop: ClosedLoop) -> None:
    lyapunov = quadratic_lyapunov(loop)
    residual = lyapunov.A.T @ lyapunov.P + lyapunov.P @ lyapunov.A + np.eye(10)
    assert np.max(np.abs(residual)) < 1e-8
    assert np.linalg.eigvalsh(lyapunov.P)[0] > 0


def test_v_decreases_along_trajectories_inside_the_sampled_level(
    loop: ClosedLoop,
) -> None:
    lyapunov = quadratic_lyapunov(loop)
    level = sampled_level(lyapunov.value, lyapunov.rate, lyapunov.sample, 1e6, 1000, 3)
    assert level.rho > 0
    rng = np.random.default_rng(7)  # fresh points, not the sampled level's
    w = lyapunov.sample(0.95 * level.rho, 200, rng)
    x = lyapunov.x_of_w(w)
    values = [lyapunov.value(w)]
    for _ in range(20):  # 20 chunks of 5 ms
        x = loop.simulate(x, horizon=5e-3, dt=1e-5).x_end
        values.append(lyapunov.value(lyapunov.w_of_x(x)))
    values = np.array(values)
    assert np.all(np.diff(values, axis=0) < 0)
    assert np.all(values <= level.rho)


def test_sampled_level_is_reproducible_from_its_seed(loop: ClosedLoop) -> None:
    lyapunov = quadratic_lyapunov(loop)
    first = sampled_level(lyapunov.value, lyapunov.rate, lyapunov.sample, 1e6, 500, 11)
    again = sampled_level(lyapunov.value, lyapunov.rate, lyapunov.sample, 1e6, 500, 11)
    assert first == again


def test_sampled_points_all_decrease(loop: ClosedLoop) -> None:
    """The evidence: the sampled level's last round had V̇ < 0 everywhere (redrawn here)."""
    lyapunov = quadratic_lyapunov(loop)
    level = sampled_level(lyapunov.value, lyapunov.rate, lyapunov.sample, 1e6, 500, 5)
    rng = np.random.default_rng(5)
    for _ in range(level.rounds - 1):  # replay the rounds before the last
        lyapunov.sample(1.0, 500, rng)
    # the last round's points at the sampled level: all decrease
    # (the sampler's draws do not depend on rho, only their scale does)
    w = lyapunov.sample(level.rho, 500, rng)
    assert np.all(lyapunov.rate(w) < 0)


def test_paper_b_is_positive_definite_at_table_ii_gains(loop: ClosedLoop) -> None:
    paper = paper_lyapunov(loop)
    assert paper.smallest_eigenvalue(np.linspace(-np.pi, np.pi, 73)).min() > 0


def test_paper_v_rate_matches_a_finite_difference(loop: ClosedLoop) -> None:
    """V̇ = 2zᵀBż + zᵀḂz against V along a short RK4 step."""
    paper = paper_lyapunov(loop)
    rng = np.random.default_rng(0)
    w = rng.normal(size=(5, 10)) * 0.5
    x = paper.loop.from_z(w * paper.scale)
    h = 1e-7
    ahead = loop.simulate(x, horizon=h, dt=h).x_end
    w_ahead = loop.to_z(ahead) / paper.scale
    difference = (paper.value(w_ahead) - paper.value(w)) / h
    np.testing.assert_allclose(paper.rate(w), difference, rtol=1e-4, atol=1e-9)


def test_a_non_hurwitz_loop_is_refused() -> None:
    with pytest.raises(ValueError, match="Hurwitz"):
        quadratic_lyapunov(ClosedLoop(K_cp=0.0, K_ci=0.0, K_cd=0.0))
