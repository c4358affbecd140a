"""The impact of the contact law, and the close speed designed from it."""

from __future__ import annotations

import numpy as np
import pytest

from funnelgrasp.controllers import GraspControllers, RampReference
from funnelgrasp.controllers.impact import (
    close_speed,
    closing_speed_limit,
    effective_mass,
    impact_peak_force,
)
from funnelgrasp.plant import FingerModel
from funnelgrasp.tasks import OUTSIDE_RANGES, ObjectRanges, closing_direction


def test_the_undamped_impact_peaks_where_the_energy_says() -> None:
    """½ m v² = k δⁿ⁺¹ / (n + 1) at the deepest point, and F = k δⁿ there."""
    mass, speed, stiffness, n = 8.8e-3, 0.18, 5e4, 1.5
    depth = ((n + 1) * mass * speed**2 / (2 * stiffness)) ** (1 / (n + 1))
    peak = impact_peak_force(speed, stiffness, 0.0, mass, n)
    assert peak == pytest.approx(stiffness * depth**n, rel=1e-4)


def test_the_peak_grows_with_speed_and_stiffness_as_the_law_scales() -> None:
    """Undamped Hertz: F ∝ v^1.2 k^0.4 m^0.6."""
    base = impact_peak_force(0.1, 2e4, 0.0, 1e-2)
    assert impact_peak_force(0.2, 2e4, 0.0, 1e-2) / base == pytest.approx(2**1.2, 1e-3)
    assert impact_peak_force(0.1, 4e4, 0.0, 1e-2) / base == pytest.approx(2**0.4, 1e-3)
    assert impact_peak_force(0.1, 2e4, 0.0, 2e-2) / base == pytest.approx(2**0.6, 1e-3)
    assert impact_peak_force(0.0, 2e4, 0.0, 1e-2) == 0.0


def test_the_speed_limit_meets_its_budget() -> None:
    for damping in (0.0, 2.0, 4.0):
        limit = closing_speed_limit(0.3, 1e5, damping, 9e-3)
        assert impact_peak_force(limit, 1e5, damping, 9e-3) == pytest.approx(
            0.3, rel=5e-3
        )
        assert impact_peak_force(1.01 * limit, 1e5, damping, 9e-3) > 0.3


def test_the_designed_close_keeps_every_modelled_impact_under_the_budget() -> None:
    """At the designed speed, every touch pose and corner of the stiffest objects'
    ranges stays under the budget; a faster close breaks it somewhere."""
    model = FingerModel()
    speed = close_speed(model, 0.3, OUTSIDE_RANGES)
    assert GraspControllers().close_speed == pytest.approx(speed)
    path = model.tendon_jacobian() / model.params.stiffness
    peaks = []
    for tension in np.linspace(*OUTSIDE_RANGES.touch_tension, 11):
        q = model.static_equilibrium(tension)
        tip = np.linalg.norm(model.fingertip_jacobian(q) @ path) / np.linalg.norm(path)
        mass = effective_mass(model, q, closing_direction(model, tension))
        for damping in OUTSIDE_RANGES.contact_damping:
            k = OUTSIDE_RANGES.contact_stiffness[1]
            peaks.append(impact_peak_force(speed * tip, k, damping, mass))
            assert impact_peak_force(1.05 * speed * tip, k, damping, mass) > peaks[-1]
    assert max(peaks) <= 0.3 * (1 + 5e-3)
    assert max(peaks) >= 0.3 * (1 - 5e-3)  # the worst case sets it
    # the training objects are softer: they allow a faster close
    assert close_speed(model, 0.3, ObjectRanges()) > speed


def test_a_ramp_moves_at_its_speed_and_stops_at_the_goal() -> None:
    start, goal = np.array([[0.2, 0.3]]), np.array([[0.8, 1.1]])
    ramp = RampReference(start, goal, speed=0.5, t0=1.0)
    assert ramp.duration == pytest.approx(1.0 / 0.5)
    q0, v0, _ = ramp(0.5)
    np.testing.assert_allclose(q0, start)
    np.testing.assert_allclose(v0, 0.0)
    q, v, _ = ramp(1.0 + 0.5 * ramp.duration)
    np.testing.assert_allclose(q, 0.5 * (start + goal))
    assert np.linalg.norm(v) == pytest.approx(0.5)
    q, v, _ = ramp(1.0 + 2 * ramp.duration)
    np.testing.assert_allclose(q, goal)
    np.testing.assert_allclose(v, 0.0)
    with pytest.raises(ValueError, match=r"speed.*\[rad/s\]"):
        RampReference(start, goal, speed=0.0)


def test_bad_arguments_name_themselves() -> None:
    with pytest.raises(ValueError, match=r"speed.*\[m/s\]"):
        impact_peak_force(-0.1, 1e4, 0.0, 1e-2)
    with pytest.raises(ValueError, match=r"damping.*\[s/m\]"):
        impact_peak_force(0.1, 1e4, -1.0, 1e-2)
    with pytest.raises(ValueError, match=r"budget.*\[N\]"):
        closing_speed_limit(0.0, 1e4, 0.0, 1e-2)
    with pytest.raises(ValueError, match=r"close_speed.*\[rad/s\]"):
        GraspControllers(close_speed=-1.0)


def test_the_force_reference_ramps_from_where_it_starts() -> None:
    """``reference_rate``: from the first sample's force to ``F_ref`` at that rate."""
    from funnelgrasp.controllers import ContactForceController
    from funnelgrasp.sim.closed_loop import Measurement

    model = FingerModel()
    q = model.static_equilibrium(1.5)[None]
    controller = ContactForceController(force_reference=0.6, reference_rate=1.0)
    controller.reset(0.0, Measurement(q, np.array([0.2])))
    controller.update(0.0, Measurement(q, np.array([0.2])))
    assert controller.reference(0.1) == pytest.approx(0.3)
    assert controller.reference(1.0) == pytest.approx(0.6)  # reached, then held
    down = ContactForceController(force_reference=0.1, reference_rate=2.0)
    down.reset(0.0, Measurement(q, np.array([0.5])))
    down.update(0.0, Measurement(q, np.array([0.5])))
    assert down.reference(0.1) == pytest.approx(0.3)
    assert ContactForceController(force_reference=0.4).reference(5.0) == 0.4
    with pytest.raises(ValueError, match=r"reference_rate.*\[N/s\]"):
        ContactForceController(reference_rate=0.0)


def test_the_force_reference_can_step_up_and_ramp_down() -> None:
    """``reference_rate=(None, rate)``: a raised force is a step, a lowered one a ramp."""
    from funnelgrasp.controllers import ContactForceController
    from funnelgrasp.sim.closed_loop import Measurement

    q = FingerModel().static_equilibrium(1.5)[None]
    for start, reference, at_0_1 in ((0.2, 0.6, 0.6), (0.5, 0.1, 0.4)):
        controller = ContactForceController(
            force_reference=reference, reference_rate=(None, 1.0)
        )
        controller.reset(0.0, Measurement(q, np.array([start])))
        controller.update(0.0, Measurement(q, np.array([start])))
        assert controller.reference(0.1) == pytest.approx(at_0_1)
    with pytest.raises(ValueError, match=r"reference_rate.*\(raising, lowering\)"):
        ContactForceController(reference_rate=(1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match=r"reference_rate.*\[N/s\]"):
        ContactForceController(reference_rate=(None, -1.0))
