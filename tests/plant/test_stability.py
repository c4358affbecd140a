"""The RK4 step limit of the finger's fastest mode, and the compiled energy balance."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from funnelgrasp.plant import DiskObject, FingerModel, FingerParams, FingerPlant, kernel
from funnelgrasp.plant.energy import input_work, stored_energy
from funnelgrasp.plant.stability import (
    SAFETY_FACTOR,
    ContactBounds,
    check_physics_dt,
    fastest_mode,
    rk4_stability_radius,
)
from funnelgrasp.sim.integrators import rk4_step


def _rk4_gain(z):
    return abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)


def test_the_stability_radius_is_rk4s_on_the_axes():
    assert rk4_stability_radius(np.pi / 2) == pytest.approx(2 * math.sqrt(2), rel=1e-9)
    assert rk4_stability_radius(np.pi) == pytest.approx(2.785293563, rel=1e-8)


@pytest.mark.parametrize("angle", np.linspace(np.pi / 2 + 0.01, np.pi, 9))
def test_the_stability_radius_is_where_rk4_starts_to_grow(angle):
    radius = float(rk4_stability_radius(angle))
    inside = np.linspace(0.01, 0.999, 50) * radius * np.exp(1j * angle)
    assert max(_rk4_gain(z) for z in inside) <= 1.0
    assert _rk4_gain(1.001 * radius * np.exp(1j * angle)) > 1.0


def test_the_finger_alone_is_limited_by_its_fastest_spring_mode():
    """Undamped: the mode is the largest ω of K v = ω² M v, the limit 2√2 / ω."""
    params = FingerParams(d_p=0.0, d_d=0.0)
    q_d = np.linspace(-0.6, 2.6, 400)
    model = FingerModel(params)
    omega = max(
        math.sqrt(
            scipy.linalg.eigh(np.diag(params.stiffness), m, eigvals_only=True)[-1]
        )
        for m in model.mass_matrix(np.stack([0 * q_d, q_d], -1))
    )
    mode = fastest_mode(params, None, (-0.6, 2.6))
    assert mode.rate == pytest.approx(omega, rel=1e-3)
    assert mode.max_dt == pytest.approx(
        SAFETY_FACTOR * 2 * math.sqrt(2) / omega, rel=1e-3
    )


@pytest.mark.parametrize(("factor", "grows"), [(0.95, False), (1.05, True)])
def test_the_kernel_goes_unstable_just_past_the_linear_limit(factor, grows):
    """A small oscillation about the worst pose (q_d = 0): RK4 keeps it below the
    limit derived from the mode and lets it grow just past it."""
    params = FingerParams(q_d0=0.0, d_p=0.0, d_d=0.0, m_p=1e-3, m_d=1e-3)
    mode = fastest_mode(params, None, (0.0, 0.0))
    dt = factor * mode.max_dt / SAFETY_FACTOR
    plant = FingerPlant(params)
    x = np.array([[params.q_p0 + 1e-6, 1e-6, 0.0, 0.0, 0.0, 0.0]])
    out, _ = rk4_step(x, np.zeros((1, 5)), plant.pack()[None], dt=dt, n_steps=3000)
    ratio = plant.energy(out[0]) / plant.energy(x[0])
    assert (ratio > 10.0) if grows else (ratio <= 1.0 + 1e-9)


def test_a_stiffer_object_needs_a_shorter_step_and_the_message_names_it():
    params = FingerParams()
    soft = ContactBounds(5e4, 2.0, 1.5, 5.0, 0.02, 50.0, 5.0)
    stiff = ContactBounds(1e8, 2.0, 1.5, 5.0, 0.02, 50.0, 5.0)
    assert fastest_mode(params, stiff).max_dt < fastest_mode(params, soft).max_dt
    assert fastest_mode(params, soft).max_dt < fastest_mode(params, None).max_dt
    # Hertz at 5 N: dF/dδ = 1.5 k^(2/3) F^(1/3)
    assert stiff.linear_stiffness == pytest.approx(1.5 * 1e8 ** (2 / 3) * 5 ** (1 / 3))
    limit = fastest_mode(params, stiff).max_dt
    with pytest.raises(
        ValueError, match=r"physics_dt = 0.001 s is too long.*needs physics_dt <= "
    ):
        check_physics_dt(1e-3, params, stiff)
    check_physics_dt(limit, params, stiff)


def _contact_rows(plant, x):
    out = np.empty((x.shape[0], kernel.N_CONTACT_OUTPUTS))
    kernel.contact_batch(x, plant.pack()[None], out)
    return out


def test_the_compiled_energy_is_the_plants():
    """Finger, pressed contact and a movable object on its slide."""
    obj = DiskObject(center=(-0.02, 0.17), mass=0.05, slide_stiffness=30.0)
    plant = FingerPlant(FingerParams(), obj)
    rng = np.random.default_rng(3)
    x = np.zeros((200, 6))
    x[:, 0:2] = FingerParams().q_rest + rng.uniform(-0.3, 0.6, (200, 2))
    x[:, 2:6] = rng.normal(0, 1, (200, 4)) * [3, 3, 0.01, 0.1]
    rows = _contact_rows(plant, x)
    assert np.any(rows[:, kernel.CONTACT_PER_LINK + kernel.C_PENETRATION] > 0)
    p = plant.pack()[None]
    compiled = [stored_energy(x, p, rows, i) for i in range(200)]
    np.testing.assert_allclose(compiled, plant.energy(x), rtol=1e-12, atol=1e-15)


def test_a_conservative_run_keeps_the_balance_with_the_inputs_work():
    """No damping, no object: the energy gained is the tendon's and motors' work."""
    params = FingerParams(d_p=0.0, d_d=0.0)
    plant = FingerPlant(params)
    x = np.array([[0.4, 1.1, 0.5, -0.5, 0.0, 0.0]])
    u = np.array([[2.5, 0.01, -0.02, 0.0, 0.0]])
    out, _ = rk4_step(x, u, plant.pack()[None], dt=1e-4, n_steps=2000)
    rows = np.zeros((1, kernel.N_CONTACT_OUTPUTS))
    p = plant.pack()[None]
    gained = stored_energy(out, p, rows, 0) - stored_energy(x, p, rows, 0)
    work = input_work(x[0, 0], x[0, 1], out, 2.5, 0.01, -0.02, p, 0)
    assert work > 1e-3
    assert gained == pytest.approx(work, rel=1e-8)
