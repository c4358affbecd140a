"""The stabilization loop's lifted form: the loop's own law where it claims to be, pinned by its equations."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from funnelgrasp.funnels.lifted import LIFTED_NAMES, LiftedStabilizationLoop, Y
from funnelgrasp.funnels.lyapunov import Scaling
from funnelgrasp.funnels.stabilization import StabilizationLoop
from funnelgrasp.tasks import nominal_object


@pytest.fixture(scope="module")
def lifted() -> LiftedStabilizationLoop:
    return LiftedStabilizationLoop(StabilizationLoop(), Scaling())


def _states_in_region(lifted, radius, n, seed):
    """Scaled states at ``radius`` (Gaussian directions) where the form claims to hold."""
    w = np.random.default_rng(seed).normal(size=(n, lifted.n_states)) * radius
    y = lifted.lifted_values(w)
    conditions = lifted.region(w.T, y.T) + lifted.inequalities(w.T, y.T)
    inside = np.all(np.array(conditions) > 0.0, axis=0)
    return w[inside], y[inside]


@pytest.mark.parametrize("radius", [1e-3, 1e-2, 1e-1])
def test_the_lifted_rates_are_the_compiled_loops_inside_the_region(lifted, radius):
    w, y = _states_in_region(lifted, radius, 600, seed=1)
    assert len(w) > 50  # the region is not empty near the equilibrium
    loop = lifted.loop
    reference = loop.z_rates(loop.from_z(w * lifted.scale)) / lifted.scale
    rates = np.array(lifted.rates(w.T, y.T)).T
    size = np.max(np.abs(reference), axis=1, keepdims=True)
    # the kernel's contact, clip and observer against plain arithmetic: the
    # same law, so rounding only (|ẇ| reaches 1e4 from the friction's pole)
    assert np.max(np.abs(rates - reference) / size) < 1e-8
    residuals = np.array(lifted.equalities(w.T, y.T))
    assert residuals.shape == (20, len(w))
    assert np.max(np.abs(residuals)) < 1e-9


def test_no_lifted_quantity_moves_alone_without_breaking_an_equation(lifted):
    """Each quantity, moved by itself, breaks an equation; the angles' (C, S) may
    still move together along C² + S² = 1 within their sector (the relaxation)."""
    w, y = _states_in_region(lifted, 1e-2, 50, seed=2)
    w, y = w[:5], y[:5]
    for k, name in enumerate(LIFTED_NAMES):
        wrong = y.copy()
        wrong[:, k] += 1e-3 * (1.0 + np.abs(y[:, k]))
        residuals = np.abs(np.array(lifted.equalities(w.T, wrong.T)))
        assert np.all(residuals.max(axis=0) > 1e-7), name


def test_the_angle_inequalities_hold_on_the_sine_and_refuse_what_strays(lifted):
    e = np.linspace(-lifted.angle_max, lifted.angle_max, 201)
    w = np.zeros((e.size, lifted.n_states))
    w[:, 0] = e / lifted.scale[0]
    y = lifted.lifted_values(w)
    held = np.array(lifted.inequalities(w.T, y.T))
    assert np.all(held[:6] >= -1e-15)  # the angle box, the sector, the cosine
    away = e != 0.0
    for stray in (1.0 + 1e-3, lifted.sinc_max - 1e-3):  # S outside [κ e, e]
        bent = y.copy()
        bent[:, Y["sin_error_p"]] = stray * e
        sector = np.array(lifted.inequalities(w.T, bent.T))[1]
        assert np.all(sector[away] < 0.0)
    # past the angle box the box inequality itself fails
    w[:, 0] = 1.01 * lifted.angle_max / lifted.scale[0]
    assert np.all(np.array(lifted.inequalities(w.T, y.T))[0] < 0.0)


def test_the_region_is_left_where_the_law_switches(lifted):
    # a large tension error clips the tendon, a large opening loses the contact
    w = np.zeros((2, lifted.n_states))
    tension = lifted.loop.tension(lifted.x_star)
    w[0, 8] = -(tension + 0.5) / lifted.scale[8]  # the integrator asks for −0.5 N
    w[1, 0] = -0.2 / lifted.scale[0]  # proximal opened by 0.2 rad: the disk apart
    y = lifted.lifted_values(w)
    region = np.array(lifted.region(w.T, y.T))
    assert region[3, 0] < 0.0  # the tension
    assert region[1, 1] <= 0.0  # the root of the penetration: no contact
    zero = np.zeros((1, lifted.n_states))
    assert np.all(np.array(lifted.region(zero.T, lifted.lifted_values(zero).T)) > 0)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"angle_max": 0.0}, r"angle_max must be in \(0, π/2\] rad, got 0.0"),
        ({"angle_max": 2.0}, r"angle_max must be in \(0, π/2\] rad, got 2.0"),
        ({"angle_max": 1.5}, r"angle_max = 1.5 rad reaches a joint limit"),
    ],
)
def test_bad_settings_are_refused_naming_the_argument(lifted, change, message):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(lifted, **change)


def test_loops_the_form_does_not_cover_are_refused():
    stiffer = dataclasses.replace(nominal_object(), contact_exponent=2.0)
    with pytest.raises(ValueError, match=r"Hertz contact.*contact_exponent = 2\.0"):
        LiftedStabilizationLoop(StabilizationLoop(obj=stiffer), Scaling())
    with pytest.raises(ValueError, match="fixed object, got movable"):
        LiftedStabilizationLoop(
            StabilizationLoop(obj=nominal_object(movable=True)), Scaling()
        )
    with pytest.raises(
        ValueError, match=r"no disturbance, got disturbance=\(0.01, 0.0\)"
    ):
        LiftedStabilizationLoop(StabilizationLoop(disturbance=(0.01, 0.0)), Scaling())
