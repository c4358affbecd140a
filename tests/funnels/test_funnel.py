"""The Funnel: membership with margins, goal set, estimates and their evidence."""

from __future__ import annotations

import numpy as np
import pytest

from funnelgrasp.funnels import DomainEstimate, approach_funnel


@pytest.fixture(scope="module")
def funnel():
    funnel = approach_funnel(K_od=500.0)
    funnel.estimate_lyapunov(samples=500, seed=0)
    funnel.estimate_montecarlo(16, seed=0, directions="full", dt=1e-4, bisections=2)
    return funnel


def test_equilibrium_is_in_the_goal_and_the_domain(funnel) -> None:
    assert funnel.goal_contains(funnel.equilibrium)
    assert funnel.contains(funnel.equilibrium)


def test_margin_shrinks_membership(funnel) -> None:
    radius = max(d.radius for d in funnel.domains if d.kind == "montecarlo")
    w = np.zeros(10)
    w[0] = 0.8 * radius
    x = funnel.lyapunov.x_of_w(w[None, :])[0]
    assert funnel.contains(x)
    assert not funnel.contains(x, margin=0.3 * radius)
    with pytest.raises(ValueError, match="margin"):
        funnel.contains(x, margin=-1.0)


def test_states_in_the_goal_converge_at_once(funnel) -> None:
    rng = np.random.default_rng(3)
    w = funnel.lyapunov.sample(0.9 * funnel.goal.rho, 20, rng)
    x = funnel.lyapunov.x_of_w(w)
    assert np.all(funnel.goal_contains(x))
    runs = funnel.loop.simulate(
        x, 1.0, 1e-4, funnel.lyapunov.terminal_matrix(), funnel.goal.rho
    )
    assert np.all(runs.converged)
    assert np.all(runs.steps == 0)


def test_estimates_carry_their_evidence(funnel) -> None:
    kinds = {d.kind for d in funnel.domains}
    assert kinds == {"lyapunov", "montecarlo"}
    for domain in funnel.domains:
        record = domain.as_dict()
        assert record["samples"] > 0
        assert record["seed"] == 0
    montecarlo = next(d for d in funnel.domains if d.kind == "montecarlo")
    assert montecarlo.evidence["shells"]
    assert montecarlo.evidence["failing_fraction_below_95"] > 0
    lyapunov = next(d for d in funnel.domains if d.kind == "lyapunov")
    assert lyapunov.evidence["sampled_level"]["rho"] == lyapunov.level
    assert funnel.goal.as_dict()["sampled_level"]["samples"] > 0
    with pytest.raises(ValueError, match="kind"):
        DomainEstimate("guess", 1.0, 1, 0)
