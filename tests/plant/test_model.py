"""Properties of the rigid-body model and agreement of the compiled kernel with it."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from funnelgrasp.plant import FingerModel, FingerParams, FingerPlant, kernel
from funnelgrasp.plant.objects import Disturbance
from tests.strategies import finger_params, joint_pairs, rate_pairs

SETTINGS = settings(max_examples=60, deadline=None)


@SETTINGS
@given(params=finger_params, q=joint_pairs)
def test_mass_matrix_symmetric_positive_definite(params, q):
    m = FingerModel(params).mass_matrix(q)
    np.testing.assert_array_equal(m, m.T)
    assert np.all(np.linalg.eigvalsh(m) > 0)


def _printed_mass_matrix(alpha, gamma, eta, q_d):
    """The paper's printed M(q): η + 2γ cos q_d off the diagonal."""
    off = eta + 2 * gamma * np.cos(q_d)
    return np.array([[alpha + 2 * gamma * np.cos(q_d), off], [off, eta]])


def test_printed_off_diagonal_is_not_positive_definite():
    """With the rods' constants, the printed 2γ off the diagonal makes
    M indefinite at Table II (smaller eigenvalue about −5e-5 kg·m² at q_d = 0)."""
    model = FingerModel()
    a, b, c = model.inertia_a, model.inertia_b, model.inertia_c
    smallest = np.linalg.eigvalsh(_printed_mass_matrix(a, b, c, 0.0))[0]
    assert smallest == pytest.approx(-5.4e-5, rel=0.05)
    assert np.linalg.eigvalsh(model.mass_matrix([0.0, 0.0]))[0] > 1e-5


def test_printed_constants_break_energy_conservation():
    """The literal printed constants (pulley radii for centre-of-mass distances)
    give a positive definite matrix, but the printed (M, C) pair violates
    property (11) and M does not hold the rods' kinetic energy."""
    p = FingerParams()
    inertia_p, inertia_d = p.m_p * p.l_p**2 / 12, p.m_d * p.l_d**2 / 12
    alpha = inertia_p + inertia_d + p.m_p * p.r_p**2 + p.m_d * (p.l_p**2 + p.l_d**2)
    gamma = p.m_d * p.l_p * p.r_d
    eta = inertia_d + p.m_d * p.r_d**2
    q_d, qdot = 0.7, np.array([1.3, -0.4])
    printed = _printed_mass_matrix(alpha, gamma, eta, q_d)
    assert np.linalg.eigvalsh(printed)[0] > 0
    s = gamma * np.sin(q_d)
    printed_c = np.array([[-s * qdot[1], -s * qdot.sum()], [s * qdot[0], 0.0]])
    printed_mdot = -2 * s * qdot[1] * np.array([[1.0, 1.0], [1.0, 0.0]])
    assert abs(qdot @ (printed_mdot - 2 * printed_c) @ qdot) > 1e-6
    rods = _rod_kinetic_energy(p, np.array([0.2, q_d]), qdot)
    assert abs(0.5 * qdot @ printed @ qdot - rods) > 0.1 * rods


def _rod_kinetic_energy(params, q, qdot, n=4000):
    """½∫ρ|v|² along both uniform rods (midpoint rule), independent of M(q)."""
    model = FingerModel(params)
    energy = 0.0
    for link, length, mass in (
        (0, params.l_p, params.m_p),
        (1, params.l_d, params.m_d),
    ):
        for s in (np.arange(n) + 0.5) / n * length:
            v = model.link_point_jacobian(q, link, s) @ qdot
            energy += 0.5 * mass / n * v @ v
    return energy


@settings(max_examples=10, deadline=None)
@given(params=finger_params, q=joint_pairs, qdot=rate_pairs)
def test_mass_matrix_holds_the_rods_kinetic_energy(params, q, qdot):
    """Assumption 3 checked from first principles: ½ q̇ᵀ M q̇ is the rods' energy."""
    model = FingerModel(params)
    expected = _rod_kinetic_energy(params, q, qdot, n=400)
    assert model.kinetic_energy(q, qdot) == pytest.approx(expected, rel=1e-5, abs=1e-12)


@SETTINGS
@given(params=finger_params, q=joint_pairs, qdot=rate_pairs, v=rate_pairs)
def test_mdot_minus_two_c_is_skew_symmetric(params, q, qdot, v):
    model = FingerModel(params)
    n = model.mass_matrix_derivative(q, qdot) - 2 * model.coriolis_matrix(q, qdot)
    np.testing.assert_allclose(n, -n.T, atol=1e-15)
    assert v @ n @ v == pytest.approx(0.0, abs=1e-15)


@SETTINGS
@given(params=finger_params, q=joint_pairs, qdot=rate_pairs)
def test_mass_matrix_derivative_matches_finite_difference(params, q, qdot):
    model = FingerModel(params)
    h = 1e-6
    numeric = (model.mass_matrix(q + h * qdot) - model.mass_matrix(q - h * qdot)) / (
        2 * h
    )
    np.testing.assert_allclose(
        model.mass_matrix_derivative(q, qdot), numeric, rtol=1e-6, atol=1e-11
    )


@SETTINGS
@given(params=finger_params, q=joint_pairs, qdot=rate_pairs, tau=rate_pairs)
def test_power_balance_pointwise(params, q, qdot, tau):
    """dE/dt = q̇ᵀτ − q̇ᵀDq̇ along the dynamics (uses the skew symmetry)."""
    model = FingerModel(params)
    qdd = model.forward_dynamics(q, qdot, tau)
    m = model.mass_matrix(q)
    e_dot = (
        qdot @ m @ qdd
        + 0.5 * qdot @ model.mass_matrix_derivative(q, qdot) @ qdot
        + qdot @ model.spring_torque(q)
    )
    expected = qdot @ tau - qdot @ model.damping_matrix() @ qdot
    assert e_dot == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_broadcasting_over_leading_axes(rng):
    model = FingerModel()
    q = rng.uniform(-1, 2, (3, 5, 2))
    qdot = rng.normal(size=(3, 5, 2))
    tau = rng.normal(size=(3, 5, 2))
    assert model.mass_matrix(q).shape == (3, 5, 2, 2)
    assert model.coriolis_matrix(q, qdot).shape == (3, 5, 2, 2)
    acc = model.forward_dynamics(q, qdot, tau)
    assert acc.shape == (3, 5, 2)
    np.testing.assert_allclose(
        acc[1, 2], model.forward_dynamics(q[1, 2], qdot[1, 2], tau[1, 2])
    )
    assert model.energy(q, qdot).shape == (3, 5)
    assert model.fingertip_jacobian(q).shape == (3, 5, 2, 2)
    assert model.tendon_torque(np.ones((3, 5))).shape == (3, 5, 2)


def test_bad_shape_names_argument():
    with pytest.raises(ValueError, match=r"q must have shape \(\.\.\., 2\)"):
        FingerModel().mass_matrix([1.0, 2.0, 3.0])


@SETTINGS
@given(params=finger_params, q=joint_pairs)
def test_fingertip_jacobian_is_derivative_of_position(params, q):
    model = FingerModel(params)
    h = 1e-7
    numeric = np.stack(
        [
            (model.fingertip_position(q + h * e) - model.fingertip_position(q - h * e))
            / (2 * h)
            for e in np.eye(2)
        ],
        axis=-1,
    )
    np.testing.assert_allclose(model.fingertip_jacobian(q), numeric, atol=1e-8)


@SETTINGS
@given(
    params=finger_params,
    q=joint_pairs,
    near=st.floats(0, 1),
    far=st.floats(0, 1),
    forces=rate_pairs,
)
def test_paper_jacobians_map_perpendicular_forces(params, q, near, far, forces):
    """J_cᵀ F_c equals Jᵀ of world forces perpendicular to each link (eq. 2)."""
    model = FingerModel(params)
    a_p, a_d = near * params.l_p, far * params.l_d
    jc = model.contact_jacobian(q, a_p, a_d)
    angle_p, angle_d = q[0], q[0] + q[1]
    normal_p = np.array([-np.sin(angle_p), np.cos(angle_p)])
    normal_d = np.array([-np.sin(angle_d), np.cos(angle_d)])
    expected = model.link_point_jacobian(q, 0, a_p).T @ (
        forces[0] * normal_p
    ) + model.link_point_jacobian(q, 1, a_d).T @ (forces[1] * normal_d)
    np.testing.assert_allclose(jc.T @ forces, expected, atol=1e-12)
    # the paper's defaults: a_p = l_p/2, a_d = l_d; b_p = l_p, b_d = l_d
    np.testing.assert_allclose(
        model.contact_jacobian(q), model.contact_jacobian(q, params.l_p / 2, params.l_d)
    )
    np.testing.assert_allclose(
        model.disturbance_jacobian(q), model.contact_jacobian(q, params.l_p, params.l_d)
    )


@SETTINGS
@given(params=finger_params, q=joint_pairs, qdot=rate_pairs, tension=st.floats(0, 20))
def test_tendon_virtual_work(params, q, qdot, tension):
    """τ_a = J_aᵀ F_a, and its power is F_a q̇_a."""
    model = FingerModel(params)
    tau = model.tendon_torque(tension)
    np.testing.assert_allclose(tau, tension * np.array([params.r_p, params.r_d]))
    # the excursion is linear in q (eq. 1), so a unit difference is its exact rate
    excursion_rate = model.tendon_excursion(q + qdot) - model.tendon_excursion(q)
    assert qdot @ tau == pytest.approx(tension * excursion_rate, rel=1e-6, abs=1e-9)


@SETTINGS
@given(params=finger_params, tension=st.floats(0, 20))
def test_static_equilibrium_is_a_rest_point(params, tension):
    model = FingerModel(params)
    q_star = model.static_equilibrium(tension)
    np.testing.assert_allclose(
        model.stiffness_matrix() @ (q_star - params.q_rest),
        model.tendon_torque(tension),
        rtol=1e-12,
        atol=1e-15,
    )
    acc = model.forward_dynamics(q_star, np.zeros(2), model.tendon_torque(tension))
    np.testing.assert_allclose(acc, 0.0, atol=1e-9)


@SETTINGS
@given(
    params=finger_params,
    q=joint_pairs,
    qdot=rate_pairs,
    u=st.lists(st.floats(-5, 5), min_size=5, max_size=5),
    t=st.floats(0, 2),
)
def test_kernel_matches_numpy_model(params, q, qdot, u, t):
    """The compiled derivative agrees with the independent numpy model."""
    disturbance = Disturbance(
        offset=(0.3, -0.2), amplitude=(0.1, 0.2), frequency=9.0, phase=0.4, start=0.5
    )
    plant = FingerPlant(params, disturbance=disturbance)
    x = np.concatenate([q, qdot, [0.0, 0.0]])[None]
    out = np.empty((1, kernel.N_STATES))
    kernel.derivative_batch(t, x, np.array([u]), plant.pack()[None], out)
    model = plant.model
    tau = (
        model.tendon_torque(u[0])
        + np.array(u[1:3])
        + model.fingertip_jacobian(q).T @ np.array(u[3:5])
        + model.disturbance_jacobian(q).T @ disturbance.force(t)
    )
    expected = model.forward_dynamics(q, qdot, tau)
    np.testing.assert_allclose(
        out[0, 2:4], expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max() + 1e-9
    )
    np.testing.assert_array_equal(out[0, :2], qdot)
