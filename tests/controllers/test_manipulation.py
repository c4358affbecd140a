"""The Manipulation controller: pushes an unknown movable object to a target, force in its band."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from funnelgrasp.controllers import ManipulationController
from funnelgrasp.plant import FingerModel, FingerPlant, ForceSensor
from funnelgrasp.plant.sensors import GaussianNoise
from funnelgrasp.sim import simulate
from funnelgrasp.tasks import TaskLimits, nominal_object

LIMITS = TaskLimits()


def _push(target, **material):
    """From the touching pose (object at rest, s = 0) for 3 s, with sensor and joint noise."""
    q0 = FingerModel().static_equilibrium(1.5)  # the nominal object touches here
    plant = FingerPlant(obj=replace(nominal_object(movable=True), **material))
    controller = ManipulationController(target=target)
    result = simulate(
        plant,
        controller,
        [*q0, 0.0, 0.0, 0.0, 0.0],
        3.0,
        sensor=ForceSensor(noise_std=0.01),
        noise=GaussianNoise(5e-4),
        seed=0,
    )
    return result, controller


@pytest.mark.parametrize("target", [0.003, 0.008, 0.012])
@pytest.mark.parametrize(
    "material",
    [
        {"contact_stiffness": 1e4},
        {"contact_stiffness": 5e4, "slide_stiffness": 50.0},
        {"slide_stiffness": 20.0, "mass": 0.1, "friction": 0.3},
    ],
)
def test_reaches_the_target_with_the_force_in_the_band(target, material) -> None:
    """The env's manipulation success: |s − s*| ≤ 2 mm, force in [0.05, 3] N, held."""
    result, _ = _push(target, **material)
    s = result.states[:, 4]
    settled = slice(-1000, None)  # the last second
    assert np.all(np.abs(s[settled] - target) <= LIMITS.position_tolerance)
    force = result.contact_force[100:]  # after the first 0.1 s
    low, high = LIMITS.force_band
    assert np.all((force >= low) & (force <= high))
    assert np.all(result.inputs[:-1, 0] >= 0.0)  # the tendon only pulls


def test_its_displacement_estimate_misses_by_the_penetration() -> None:
    """ŝ is the fingertip's travel: once settled it misses s by the penetration (F/k)^(2/3).

    Plus 0.3 mm for the joint noise (0.5 mrad on a 0.2 m finger) and slip.
    """
    stiffness = 1e4  # the softest object: the largest penetration
    result, controller = _push(0.01, contact_stiffness=stiffness)
    settled = slice(200, -1)  # after 0.2 s
    estimate = result.internals["displacement"][settled].ravel()
    error = np.abs(estimate - result.states[settled, 4])
    penetration = (result.contact_force[settled] / stiffness) ** (2.0 / 3.0)
    assert np.all(error <= penetration + 3e-4)
    assert (
        error.max() > 0.5 * penetration.max()
    )  # the bias is there: not a vacuous bound
    assert controller.displacement.shape == (1,)


def test_bad_arguments_name_themselves() -> None:
    with pytest.raises(ValueError, match="target"):
        ManipulationController(target=float("nan"))
    with pytest.raises(ValueError, match="slide_direction"):
        ManipulationController(slide_direction=(0.0, 0.0))
    with pytest.raises(ValueError, match="force_band"):
        ManipulationController(force_band=(1.0, 1.01), band_margin=0.02)
    with pytest.raises(ValueError, match="touch_point"):
        ManipulationController(touch_point=(0.0,))


def test_a_timed_move_follows_a_far_pushed_object_back_in_contact() -> None:
    """Started 12 mm past s* (a grasp that pushed the object far): with a step the
    tension drops to zero and the finger leaves the object; with a 0.5 s move it
    follows the object back with the force in the band."""
    obj = replace(nominal_object(movable=True), slide_stiffness=25.0)
    model = FingerModel()
    # press the object 15 mm down its slide, at rest, with a tendon that holds it
    plant = FingerPlant(obj=obj)
    q0 = model.static_equilibrium(1.5)
    results = {}
    for move_time in (0.0, 0.5):
        start = ManipulationController(target=0.015, move_time=0.0)
        pressed = simulate(plant, start, [*q0, 0.0, 0.0, 0.0, 0.0], 2.0, seed=0)
        x_pressed = pressed.states[-1]
        assert x_pressed[4] > 0.012  # the object sits far down its slide
        controller = ManipulationController(
            target=0.003,
            move_time=move_time,
            touch_point=model.fingertip_position(q0),
        )
        results[move_time] = simulate(plant, controller, x_pressed, 1.5, seed=0)
    below = {
        k: int(np.sum(r.contact_force < LIMITS.force_band[0]))
        for k, r in results.items()
    }
    # the step: tens of milliseconds below the band (measured 81); the move: only
    # the start-up transient of a fresh integrator (measured 6; the supervisor's
    # bumpless take_over removes it)
    assert below[0.0] > 50
    assert below[0.5] <= 10
    assert abs(results[0.5].states[-1, 4] - 0.003) < LIMITS.position_tolerance


def test_move_time_must_be_non_negative() -> None:
    with pytest.raises(ValueError, match=r"move_time.*\[s\]"):
        ManipulationController(move_time=-1.0)
