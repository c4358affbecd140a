"""The LoopAnalysis: membership with margins, goal set, estimates and their evidence."""

from __future__ import annotations

import numpy as np
import pytest

from funnelgrasp.funnels import DomainEstimate, LoopAnalysis, approach_analysis


@pytest.fixture(scope="module")
def analysis():
    analysis = approach_analysis(K_od=500.0)
    analysis.estimate_lyapunov(samples=500, seed=0)
    analysis.estimate_montecarlo(16, seed=0, directions="full", dt=1e-4, bisections=2)
    return analysis


def test_it_names_its_loop_and_estimates(analysis) -> None:
    assert isinstance(analysis, LoopAnalysis)
    assert analysis.name == "approach"
    assert repr(analysis).startswith("LoopAnalysis('approach', [lyapunov/full r=")


def test_equilibrium_is_in_the_goal_and_the_domain(analysis) -> None:
    assert analysis.goal_contains(analysis.equilibrium)
    assert analysis.contains(analysis.equilibrium)


def test_margin_shrinks_membership(analysis) -> None:
    radius = max(d.radius for d in analysis.domains if d.kind == "montecarlo")
    w = np.zeros(10)
    w[0] = 0.8 * radius
    x = analysis.lyapunov.x_of_w(w[None, :])[0]
    assert analysis.contains(x)
    assert not analysis.contains(x, margin=0.3 * radius)
    with pytest.raises(ValueError, match="margin"):
        analysis.contains(x, margin=-1.0)


def test_states_in_the_goal_converge_at_once(analysis) -> None:
    rng = np.random.default_rng(3)
    w = analysis.lyapunov.sample(0.9 * analysis.goal.rho, 20, rng)
    x = analysis.lyapunov.x_of_w(w)
    assert np.all(analysis.goal_contains(x))
    runs = analysis.loop.simulate(
        x, 1.0, 1e-4, analysis.lyapunov.terminal_matrix(), analysis.goal.rho
    )
    assert np.all(runs.converged)
    assert np.all(runs.steps == 0)


def test_estimates_carry_their_evidence(analysis) -> None:
    kinds = {d.kind for d in analysis.domains}
    assert kinds == {"lyapunov", "montecarlo"}
    for domain in analysis.domains:
        record = domain.as_dict()
        assert record["samples"] > 0
        assert record["seed"] == 0
    montecarlo = next(d for d in analysis.domains if d.kind == "montecarlo")
    assert montecarlo.evidence["shells"]
    assert montecarlo.evidence["failing_fraction_below_95"] > 0
    lyapunov = next(d for d in analysis.domains if d.kind == "lyapunov")
    assert lyapunov.evidence["sampled_level"]["rho"] == lyapunov.level
    assert analysis.goal.as_dict()["sampled_level"]["samples"] > 0
    with pytest.raises(ValueError, match="kind"):
        DomainEstimate("guess", 1.0, 1, 0)
