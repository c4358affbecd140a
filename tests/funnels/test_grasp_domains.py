"""Measuring the grasp funnels' domains: starts inside the domain, outcomes that can fail."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from funnelgrasp.experiments.evaluate import make_env
from funnelgrasp.experiments.funnels import PRESS_FORCE, measure_domain
from funnelgrasp.funnels import proposed_funnels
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


def test_bad_arguments_name_themselves() -> None:
    with pytest.raises(ValueError, match="name must be one of"):
        measure_domain("grasp", 3, 0)
    with pytest.raises(ValueError, match="samples"):
        measure_domain("stabilize", 0, 0)
