"""Theorem 1 in code: bounds over a region, conditions (21)-(23), tuning K_od."""

from __future__ import annotations

import numpy as np
import pytest

from funnelgrasp.funnels import (
    ClosedLoop,
    gain_conditions,
    region_bounds,
    tune_for_domain,
)
from funnelgrasp.plant import FingerModel

FAST = {"dt": 1e-4, "horizon": 60.0, "bisections": 2}


def test_region_bounds_bound_the_model_inside_the_region() -> None:
    delta = 1.8
    bounds = region_bounds(None, delta)
    model = FingerModel()
    rng = np.random.default_rng(0)
    q = rng.uniform(-delta, delta, size=(500, 2))
    q *= np.minimum(1.0, delta / np.linalg.norm(q, axis=1, keepdims=True))
    qdot = rng.normal(size=(500, 2))
    eigenvalues = np.linalg.eigvalsh(model.mass_matrix(q))
    assert np.all(eigenvalues[:, 1] <= bounds.mass_max * (1 + 1e-9))
    assert np.all(eigenvalues[:, 0] >= bounds.mass_min * (1 - 1e-9))
    coriolis = np.linalg.norm(model.coriolis_matrix(q, qdot), ord=2, axis=(-2, -1))
    assert np.all(
        coriolis <= bounds.alpha_c * np.linalg.norm(qdot, axis=1) * (1 + 1e-3)
    )
    assert 0 < bounds.mass_min < bounds.mass_max


def test_table_ii_gains_meet_the_conditions_and_a_weak_k_cp_does_not() -> None:
    assert gain_conditions(ClosedLoop(), 1.7).holds
    weak = gain_conditions(ClosedLoop(K_cp=0.5), 1.7)
    assert not weak.holds
    assert not weak.eq22.holds
    assert weak.eq21.holds
    assert weak.eq22.gain == pytest.approx(0.5)
    with pytest.raises(ValueError, match="delta_x1"):
        region_bounds(None, -1.0)


def test_tuning_raises_the_failing_gain_and_k_od_until_the_radius_is_reached() -> None:
    result = tune_for_domain(
        150.0,
        ClosedLoop(K_cp=0.5),
        directions="observer",
        samples=12,
        kod_ladder=(20.0, 200.0, 2000.0),
        **FAST,
    )
    assert result.conditions.holds
    assert result.achieved
    assert result.radius >= 150.0
    assert next(h["kod"] for h in result.history) == 20.0


def test_tuning_reports_an_unreachable_radius() -> None:
    result = tune_for_domain(
        5000.0, directions="observer", samples=8, kod_ladder=(20.0,), **FAST
    )
    assert not result.achieved
    assert "5000" in result.message
    assert result.radius < 5000.0
