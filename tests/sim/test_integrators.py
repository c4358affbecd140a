"""RK4 on the compiled kernel: order, batching, energy, equilibria, divergence."""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from funnelgrasp.plant import (
    DiskObject,
    FingerModel,
    FingerParams,
    FingerPlant,
    contact_state,
    kernel,
)
from funnelgrasp.sim import (
    DEFAULT_PHYSICS_DT,
    PiecewiseConstantInput,
    integrate,
    reference_solution,
    rk4_step,
)
from tests.strategies import finger_params

UNDAMPED = FingerParams(d_p=0.0, d_d=0.0)


@pytest.mark.parametrize(
    "params", [UNDAMPED, FingerParams()], ids=["undamped", "damped"]
)
def test_rk4_is_fourth_order(params):
    """Halving the step divides the error by 2⁴ = 16 (accepted: 14 to 18)."""
    plant, x0, t = FingerPlant(params), [0.9, 0.3, 0.0, 0.0], np.array([0.0, 0.2])
    exact = reference_solution(plant, x0, t)[-1]
    errors = np.array(
        [
            np.abs(integrate(plant, x0, t, dt=h)[0][-1] - exact).max()
            for h in (1e-3, 5e-4, 2.5e-4)
        ]
    )
    ratios = errors[:-1] / errors[1:]
    assert np.all((ratios > 14) & (ratios < 18)), ratios


def test_energy_drift_without_damping_at_default_step():
    """D = 0, no input: relative energy drift < 1e-8 over 1 s at the default step."""
    model = FingerModel(UNDAMPED)
    t = np.linspace(0.0, 1.0, 1001)
    for x0 in ([0.9, 0.3, 0, 0], [0.0, 2.0, 5.0, -5.0], [1.5, -0.5, -3.0, 8.0]):
        states, _ = integrate(FingerPlant(UNDAMPED), x0, t)
        energy = model.energy(states[:, :2], states[:, 2:4])
        assert np.abs(energy - energy[0]).max() / energy[0] < 1e-8


@settings(max_examples=15, deadline=None)
@given(params=finger_params, seed=st.integers(0, 2**31))
def test_energy_never_rises_with_damping(params, seed):
    params = FingerParams(
        **{
            **params.to_dict(),
            "d_p": max(params.d_p, 1e-3),
            "d_d": max(params.d_d, 1e-3),
        }
    )
    rng = np.random.default_rng(seed)
    x0 = np.r_[rng.uniform(-1, 2, 2), rng.uniform(-10, 10, 2)]
    states, _ = integrate(FingerPlant(params), x0, np.linspace(0, 0.5, 2001), dt=5e-5)
    energy = FingerModel(params).energy(states[:, :2], states[:, 2:4])
    assert np.all(np.diff(energy) <= 1e-12 * energy[0])


def test_power_balance_along_a_trajectory():
    """E(T) − E(0) = ∫ (q̇ᵀτ − q̇ᵀDq̇) dt under a constant tendon tension."""
    plant = FingerPlant()
    model = plant.model
    t = np.linspace(0.0, 0.5, 5001)
    tension = 1.5
    states, _ = integrate(
        plant,
        [0.3, 0.8, 2.0, -1.0],
        t,
        PiecewiseConstantInput.constant([tension, 0, 0, 0, 0]),
    )
    qdot = states[:, 2:4]
    power = qdot @ model.tendon_torque(tension) - np.sum(
        plant.params.damping * qdot**2, -1
    )
    # Simpson's rule on the power
    h = t[1] - t[0]
    work = (
        h
        / 3
        * (power[0] + power[-1] + 4 * power[1:-1:2].sum() + 2 * power[2:-1:2].sum())
    )
    energy = model.energy(states[:, :2], qdot)
    assert energy[-1] - energy[0] == pytest.approx(work, rel=1e-7, abs=1e-12)


@pytest.mark.parametrize("tension", [0.0, 0.5, 2.0])
def test_settles_at_the_static_equilibrium(tension):
    """K (q* − q_rest) = J_aᵀ F_a once the motion has died out."""
    plant = FingerPlant()
    states, _ = integrate(
        plant,
        [0.9, 0.3, 1.0, -1.0],
        [0.0, 8.0],
        PiecewiseConstantInput.constant([tension, 0, 0, 0, 0]),
    )
    q_final = states[-1, :2]
    model = plant.model
    np.testing.assert_allclose(
        model.spring_torque(q_final), model.tendon_torque(tension), atol=1e-9
    )
    np.testing.assert_allclose(q_final, model.static_equilibrium(tension), atol=1e-8)


def _random_plants(rng, x0):
    """Random fingers; every other one presses on a (movable) disk at its fingertip."""
    plants = []
    for k, x in enumerate(x0):
        params = FingerParams(
            l_p=rng.uniform(0.05, 0.12),
            k_d=rng.uniform(0.1, 0.3),
            d_p=rng.uniform(0, 0.01),
        )
        obj = None
        if k % 2:
            model = FingerModel(params)
            tip = model.fingertip_position(x[:2])
            direction = model.fingertip_jacobian(x[:2])[:, 0]
            direction /= np.linalg.norm(direction)
            disk = DiskObject(mass=rng.uniform(0.01, 0.1))
            center = tip + (disk.radius + disk.pad_radius - 1e-3) * direction
            obj = replace(disk, center=tuple(center))
        plants.append(FingerPlant(params, obj=obj))
    return plants


@pytest.mark.parametrize("n", [5, kernel.PARALLEL_THRESHOLD + 3])
def test_batch_equals_runs_one_by_one(rng, n):
    """Serial and threaded batches give bit-for-bit the single-run answers."""
    x0 = np.c_[rng.uniform(0, 1.2, (n, 2)), rng.normal(size=(n, 2)), np.zeros((n, 2))]
    plants = _random_plants(rng, x0)
    touching = contact_state(plants, x0).normal_force.max(axis=1) > 0
    assert touching.sum() >= 0.4 * n  # the rest separate fast enough to lift off
    u = np.c_[rng.uniform(0, 3, n), np.zeros((n, 4))]
    p = np.stack([plant.pack() for plant in plants])
    batch, status = rk4_step(x0.copy(), u, p, 0.0, DEFAULT_PHYSICS_DT, 200)
    picks = range(n) if n < 10 else rng.choice(n, 40, replace=False)
    for i in picks:
        single, _ = rk4_step(
            x0[i : i + 1].copy(),
            u[i : i + 1],
            p[i : i + 1],
            0.0,
            DEFAULT_PHYSICS_DT,
            200,
        )
        np.testing.assert_array_equal(batch[i], single[0])
    assert np.all(status == kernel.STATUS_OK)


def test_shared_parameters_broadcast(rng):
    x0 = np.c_[rng.uniform(0, 1, (4, 2)), np.zeros((4, 4))]
    p = FingerPlant().pack()
    shared, _ = rk4_step(
        x0.copy(), np.zeros((1, 5)), p[None], 0.0, DEFAULT_PHYSICS_DT, 50
    )
    tiled, _ = rk4_step(
        x0.copy(), np.zeros((4, 5)), np.tile(p, (4, 1)), 0.0, DEFAULT_PHYSICS_DT, 50
    )
    np.testing.assert_array_equal(shared, tiled)


def test_divergence_is_flagged_not_nan():
    """A run blown up by an absurd torque stops with a flag and finite state."""
    plants = [FingerPlant(), FingerPlant()]
    u = PiecewiseConstantInput.constant(np.array([[0, 0, 0, 0, 0], [0, 1e9, 0, 0, 0]]))
    states, status = integrate(
        plants, [[0.5, 1.0, 0, 0], [0.5, 1.0, 0, 0]], np.linspace(0, 0.1, 11), u
    )
    assert list(status) == [kernel.STATUS_OK, kernel.STATUS_DIVERGED]
    assert np.all(np.isfinite(states))
    assert np.abs(states[-1, 1]).max() < kernel.MAX_ANGLE


def test_bad_initial_state_names_argument():
    with pytest.raises(ValueError, match=r"x0 must have shape"):
        integrate(FingerPlant(), [0.1, 0.2, 0.3], [0.0, 0.1])
    with pytest.raises(ValueError, match=r"x0 must be finite"):
        integrate(FingerPlant(), [0.1, np.nan, 0.0, 0.0], [0.0, 0.1])


@pytest.mark.parametrize(
    ("timepts", "match"),
    [
        ([0.0, 0.1, 0.1, 0.2], "strictly increasing"),
        ([0.0, 0.2, 0.1], "strictly increasing"),
        ([0.0], "at least 2 times"),
        ([0.0, np.nan], "finite"),
    ],
)
def test_integrate_rejects_bad_time_grids(timepts, match):
    with pytest.raises(ValueError, match=rf"timepts must .*{match}"):
        integrate(FingerPlant(), [0.4, 1.1, 0, 0], timepts)
    with pytest.raises(ValueError, match=rf"timepts must .*{match}"):
        reference_solution(FingerPlant(), [0.4, 1.1, 0, 0], timepts)


@pytest.mark.parametrize("dt", [0.0, -1e-4, np.nan, np.inf])
def test_integrate_rejects_bad_steps(dt):
    with pytest.raises(
        ValueError, match=r"dt must be positive and finite, in \(0, inf\) \[s\]"
    ):
        integrate(FingerPlant(), [0.4, 1.1, 0, 0], [0.0, 0.1], dt=dt)


def test_rk4_step_checks_rows():
    x = np.zeros((3, 6))
    p = FingerPlant().pack()[None]
    with pytest.raises(ValueError, match=r"u must have shape \(1, 5\) or \(N, 5\)"):
        rk4_step(x, np.zeros((2, 5)), p)
    with pytest.raises(ValueError, match=r"p must have shape \(1, P\) or \(N, P\)"):
        rk4_step(x, np.zeros((1, 5)), np.tile(p, (2, 1)))
    with pytest.raises(ValueError, match=r"x and out must have shape \(N, 6\)"):
        rk4_step(np.zeros((3, 4)), np.zeros((1, 5)), p)
    with pytest.raises(ValueError, match=r"plants must be one plant or 3 plants"):
        integrate([FingerPlant()] * 2, np.zeros((3, 4)), [0.0, 0.1])


def test_disturbance_onset_on_a_step_boundary_is_exact():
    """A strong push starting on the grid: no stage of the step before sees it."""
    from funnelgrasp.plant import Disturbance

    plant = FingerPlant(disturbance=Disturbance(offset=(1.0, 1.0), start=0.1))
    t = np.linspace(0.0, 0.2, 21)
    states, _ = integrate(plant, [0.4, 1.1, 0, 0], t)
    reference = reference_solution(plant, [0.4, 1.1, 0, 0], t)
    np.testing.assert_allclose(states[:, :2], reference[:, :2], atol=1e-8)
