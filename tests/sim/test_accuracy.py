"""RK4 at the default step against an independent rtol-1e-12 solve_ivp solution."""

import numpy as np
import pytest

from funnelgrasp.plant import Disturbance, FingerParams, FingerPlant
from funnelgrasp.sim import PiecewiseConstantInput, integrate, reference_solution

#: [rad] required agreement over 0.5 s
TOLERANCE = 1e-8

PARAMS = {
    "table2": FingerParams(),
    "table2-undamped": FingerParams(d_p=0.0, d_d=0.0),
    # a shorter, heavier, stiffer finger with other pulleys and rest angles
    "other": FingerParams(
        l_p=0.07,
        l_d=0.05,
        r_p=0.015,
        r_d=0.01,
        m_p=0.03,
        m_d=0.015,
        k_p=0.08,
        k_d=0.12,
        q_p0=0.2,
        q_d0=0.5,
        d_p=2e-3,
        d_d=1e-3,
    ),
}

SCENARIOS = {
    "free-release": ([0.9, 0.3, 0.0, 0.0], None, None),
    "moving-release": ([0.2, 1.4, 3.0, -4.0], None, None),
    "constant-tension": (
        [0.3, 1.0, 0.0, 0.0],
        PiecewiseConstantInput.constant([2.0, 0, 0, 0, 0]),
        None,
    ),
    "tendon-steps": (
        [0.3, 1.0, 0.0, 0.0],
        PiecewiseConstantInput(
            [0.0, 0.1, 0.25, 0.4],
            [[1, 0, 0, 0, 0], [3, 0, 0, 0, 0], [0.5, 0, 0, 0, 0], [0, 0, 0, 0, 0]],
        ),
        None,
    ),
    "joint-torques": (
        [0.3, 0.1, 2.0, -3.0],
        PiecewiseConstantInput(
            [0.0, 0.2], [[0, 0.02, -0.01, 0, 0], [0, -0.01, 0.03, 0, 0]]
        ),
        None,
    ),
    "fingertip-force": (
        [0.3, 1.0, 0.0, 0.0],
        PiecewiseConstantInput.constant([0, 0, 0, -0.3, 0.2]),
        None,
    ),
    "disturbance": (
        [0.5, 1.0, 0.0, 0.0],
        None,
        Disturbance(
            offset=(0.1, -0.05), amplitude=(0.05, 0.1), frequency=30.0, start=0.15
        ),
    ),
}


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
@pytest.mark.parametrize("params_name", sorted(PARAMS))
def test_default_step_matches_reference(params_name, scenario):
    x0, inputs, disturbance = SCENARIOS[scenario]
    plant = FingerPlant(PARAMS[params_name], disturbance=disturbance)
    timepts = np.linspace(0.0, 0.5, 101)
    states, _ = integrate(plant, x0, timepts, inputs)
    reference = reference_solution(plant, x0, timepts, inputs)
    error = np.abs(states[:, :2] - reference[:, :2]).max()
    assert error < TOLERANCE, f"max angle error {error:.3g} rad"
    # and the scenario is not trivial: the finger really moves
    assert np.abs(reference[:, :2] - reference[0, :2]).max() > 1e-2


def test_impact_and_press_matches_reference():
    """Through an impact on a movable disk and the press after it.

    The contact law is not smooth at first touch, so RK4 loses its order there:
    at the default step the angles stay within 5e-5 rad of an rtol-1e-10
    solution (1.8e-5 measured), and a skipped contact (the integrator's broad
    phase wrongly ruling the object out) would be off by far more.
    """
    from funnelgrasp.plant import DiskObject, contact_state

    plant = FingerPlant(obj=DiskObject(mass=0.05))
    timepts = np.linspace(0.0, 1.0, 201)
    inputs = PiecewiseConstantInput.constant([2.5, 0, 0, 0, 0])
    states, _ = integrate(plant, [0.4, 1.1, 0.0, 0.0], timepts, inputs)
    reference = reference_solution(
        plant, [0.4, 1.1, 0.0, 0.0], timepts, inputs, rtol=1e-10, atol=1e-12
    )
    assert contact_state(plant, reference).normal_force.max() > 1.0  # a real impact
    assert np.abs(states[:, :2] - reference[:, :2]).max() < 5e-5
