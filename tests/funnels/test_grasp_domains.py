"""Measuring the grasp funnels' domains: starts inside the domain, outcomes that can fail."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from funnelgrasp.controllers import GraspApproachController
from funnelgrasp.experiments.evaluate import make_env
from funnelgrasp.experiments.funnels import PRESS_FORCE, measure_domain
from funnelgrasp.funnels import Funnel, proposed_funnels
from funnelgrasp.plant import FingerModel
from funnelgrasp.tasks import ObjectRanges


def test_starts_press_in_the_domain_and_the_grasp_funnel_reaches_its_goal() -> None:
    """Replayed from their recorded seeds and options, the starts press the object with
    a force inside the stabilization's domain and move no faster than it allows."""
    measured = measure_domain("stabilize", samples=6, seed=3)
    stabilize = proposed_funnels()[3]
    # pressing (the domain has no lower force bound), under its upper one
    low = max(stabilize.domain.bounds["force"][0], 0.0)
    high = stabilize.domain.bounds["force"][1]
    fastest = stabilize.domain.bounds["speed"][1]
    env = make_env("stabilize", object_ranges=ObjectRanges(initial_force=PRESS_FORCE))
    for start in measured.starts:
        options = {k: np.asarray(v) for k, v in start["options"].items()}
        _, info = env.reset(seed=start["seed"], options=options)
        assert low < info["contact_force"] <= high
        assert np.linalg.norm(info["qdot"]) <= fastest
    assert measured.reached == sum(s["outcome"] == "reached" for s in measured.starts)
    assert measured.reached == 6
    assert measured.lower_bound == pytest.approx(stats.beta.ppf(0.05, 6, 1))
    assert measured.lower_bound == pytest.approx(0.05 ** (1 / 6))


def test_a_controller_that_cannot_reach_the_goal_is_measured_so() -> None:
    """The approach's domain with a controller that holds the rest pose: nothing touches."""
    approach = proposed_funnels()[1]
    rest = FingerModel().static_equilibrium(0.0)
    idle = Funnel(
        "approach",
        approach.domain,
        approach.goal,
        make=lambda obs, estimate: GraspApproachController(
            target=rest, duration=0.2, action_mode="tendon"
        ),
    )
    measured = measure_domain("approach", samples=3, seed=0, funnel=idle)
    assert measured.reached == 0
    assert measured.outcomes == {"timeout": 3}
    assert measured.lower_bound == 0.0


def test_bad_arguments_name_themselves() -> None:
    with pytest.raises(ValueError, match="name must be one of"):
        measure_domain("grasp", 3, 0)
    with pytest.raises(ValueError, match="samples"):
        measure_domain("stabilize", 0, 0)
