"""Measuring the grasp funnels' domains: starts inside the domain, outcomes that can fail."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from funnelgrasp.controllers import GraspApproachController
from funnelgrasp.experiments.funnels import measure_domain
from funnelgrasp.plant import FingerModel
from funnelgrasp.supervisors import GraspFunnel, grasp_funnels
from funnelgrasp.supervisors.estimate import FEATURES


def test_starts_lie_in_the_domain_and_the_grasp_funnel_reaches_its_goal() -> None:
    measured = measure_domain("stabilize", samples=6, seed=3)
    domain = grasp_funnels()[2].domain
    features = np.array([[s["features"][f] for f in FEATURES] for s in measured.starts])
    assert domain.contains(features).all()
    assert measured.reached == sum(s["outcome"] == "reached" for s in measured.starts)
    assert measured.reached == 6
    assert measured.lower_bound == pytest.approx(stats.beta.ppf(0.05, 6, 1))
    assert measured.lower_bound == pytest.approx(0.05 ** (1 / 6))


def test_a_controller_that_cannot_reach_the_goal_is_measured_so() -> None:
    """The approach's domain with a controller that holds the rest pose: nothing touches."""
    approach = grasp_funnels()[1]
    rest = FingerModel().static_equilibrium(0.0)
    idle = GraspFunnel(
        "approach", approach.domain, approach.goal,
        make=lambda obs, estimate: GraspApproachController(
            target=rest, duration=0.2, action_mode="tendon"
        ),
    )  # fmt: skip
    measured = measure_domain("approach", samples=3, seed=0, funnel=idle)
    assert measured.reached == 0
    assert measured.outcomes == {"timeout": 3}
    assert measured.lower_bound == 0.0


def test_bad_arguments_name_themselves() -> None:
    with pytest.raises(ValueError, match="name must be one of"):
        measure_domain("grasp", 3, 0)
    with pytest.raises(ValueError, match="samples"):
        measure_domain("stabilize", 0, 0)
