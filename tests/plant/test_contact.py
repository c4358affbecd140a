"""The contact law, the movable object, disturbances and the force sensor."""

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from funnelgrasp.plant import (
    DiskObject,
    Disturbance,
    FingerModel,
    FingerParams,
    FingerPlant,
    contact_state,
    kernel,
)
from funnelgrasp.sim import PiecewiseConstantInput, integrate
from tests.plant import contact_reference

SETTINGS = settings(max_examples=100, deadline=None)

objects = st.builds(
    DiskObject,
    center=st.tuples(st.floats(-0.1, 0.15), st.floats(0.0, 0.25)),
    radius=st.floats(0.005, 0.05),
    pad_radius=st.floats(0.0, 0.01),
    contact_stiffness=st.floats(1e2, 1e5),
    contact_damping=st.floats(0.0, 20.0),
    contact_exponent=st.floats(1.0, 2.0),
    friction=st.floats(0.0, 1.5),
)
states = st.tuples(
    st.floats(-1.0, 2.5),
    st.floats(-0.5, 2.5),
    st.floats(-30, 30),
    st.floats(-30, 30),
    st.floats(-0.01, 0.01),
    st.floats(-1, 1),
).map(np.array)


def _derivative(plant, x, u=None):
    out = np.empty((1, kernel.N_STATES))
    u = np.zeros((1, kernel.N_INPUTS)) if u is None else u
    kernel.derivative_batch(0.0, x[None], u, plant.pack()[None], out)
    return out[0]


@SETTINGS
@given(obj=objects, x=states)
def test_no_force_without_penetration_and_never_pulls(obj, x):
    plant = FingerPlant(obj=replace(obj, mass=0.05))
    contact = contact_state(plant, x)
    assert np.all(contact.normal_force >= 0.0)
    apart = contact.penetration <= 0.0
    assert np.all(contact.normal_force[apart] == 0.0)
    np.testing.assert_array_equal(contact.force[apart], 0.0)
    if apart.all():
        x_free = x.copy()
        free = _derivative(FingerPlant(), x_free)
        np.testing.assert_array_equal(_derivative(plant, x)[:4], free[:4])


@SETTINGS
@given(obj=objects, x=states)
def test_force_bounded_by_friction_cone(obj, x):
    contact = contact_state(FingerPlant(obj=obj), x)
    magnitude = np.linalg.norm(contact.force, axis=-1)
    bound = contact.normal_force * math.sqrt(1 + obj.friction**2)
    assert np.all(magnitude <= bound * (1 + 1e-12) + 1e-300)


@SETTINGS
@given(
    obj=objects,
    q=st.tuples(st.floats(-0.5, 2.0), st.floats(0.0, 2.0)).map(np.array),
    qdot=st.tuples(st.floats(-5, 5), st.floats(-5, 5)).map(np.array),
)
def test_force_is_continuous_at_first_touch(obj, q, qdot):
    """Place the disk so the fingertip just touches it, then move it in by ε."""
    model = FingerModel()
    tip = model.fingertip_position(q)
    direction = np.array([np.cos(q.sum()), np.sin(q.sum())])  # along the distal link
    gap = obj.radius + obj.pad_radius
    forces = []
    for eps in (1e-3, 1e-5, 1e-7, 0.0, -1e-7):
        center = tip + (gap - eps) * direction
        plant = FingerPlant(obj=replace(obj, center=tuple(center)))
        forces.append(contact_state(plant, np.r_[q, qdot, 0, 0]).normal_force[0, 1])
    assert forces[-1] == 0.0  # a gap of 1e-7 m: no force
    assert forces[-2] <= obj.contact_stiffness * 1e-12  # touching: round-off only
    # F ≤ k εⁿ (1 + λ|δ̇|) → 0 with ε: the law has no jump at first touch
    speed = np.linalg.norm(model.fingertip_jacobian(q) @ qdot)
    for eps, force in zip((1e-3, 1e-5, 1e-7), forces[:3], strict=True):
        assert (
            force
            <= obj.contact_stiffness
            * eps**obj.contact_exponent
            * (1 + obj.contact_damping * speed)
            * (1 + 1e-9)
            + 1e-300
        )


def _touching_plant(obj, x, link, along, depth):
    """Move ``obj`` so that it presses ``depth`` [m] into ``link`` at fraction ``along``."""
    frames = contact_reference.link_frames(FingerPlant(), x)
    base, e, *_, length = frames[link]
    point = base + along * length * e
    side = np.array([-e[1], e[0]])
    center = point + (obj.radius + obj.pad_radius - depth) * side
    center = center - x[4] * np.asarray(obj.slide_direction)
    return FingerPlant(obj=replace(obj, center=tuple(center)))


touching = st.tuples(
    st.sampled_from([0, 1]), st.floats(0.05, 1.0), st.floats(1e-5, 3e-3)
)


@SETTINGS
@given(obj=objects, x=states, where=touching, movable=st.booleans())
def test_kernel_contact_matches_independent_statement(obj, x, where, movable):
    """The compiled derivative equals the numpy statement of the law, in contact."""
    obj = replace(obj, mass=0.05 if movable else math.inf, slide_direction=(-0.8, 0.6))
    plant = _touching_plant(obj, x, *where)
    expected = contact_reference.derivative(plant, x)
    got = _derivative(plant, x)
    scale = np.abs(expected).max() + 1.0
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9 * scale)
    kernel_contact = contact_state(plant, x)
    for link, (fn, force, _, moment) in enumerate(
        contact_reference.contact_forces(plant, x)
    ):
        assert kernel_contact.normal_force[0, link] == pytest.approx(
            fn, rel=1e-9, abs=1e-12
        )
        np.testing.assert_allclose(
            kernel_contact.force[0, link], force, rtol=1e-9, atol=1e-12
        )
        assert kernel_contact.moment[0, link] == pytest.approx(
            moment, rel=1e-9, abs=1e-15
        )


@SETTINGS
@given(obj=objects, x=states, where=touching, movable=st.booleans())
def test_friction_opposes_sliding(obj, x, where, movable):
    """The friction force does negative work on the pad surface's slip."""
    obj = replace(
        obj, mass=0.05 if movable else math.inf, friction=max(obj.friction, 0.1)
    )
    plant = _touching_plant(obj, x, *where)
    obj = plant.obj
    contact = contact_state(plant, x)
    frames = contact_reference.link_frames(plant, x)
    slide = np.asarray(obj.slide_direction)
    for link in (0, 1):
        fn = contact.normal_force[0, link]
        if fn == 0.0:
            continue
        base, e, v_base, e_rate, omega, _ = frames[link]
        a = contact.distance[0, link]
        center = np.asarray(obj.center) + x[4] * slide
        offset = base + a * e - center
        normal = offset / np.linalg.norm(offset)
        tangent = np.array([-normal[1], normal[0]])
        v_rel = v_base + a * e_rate - (x[5] * slide if obj.movable else 0.0)
        slip = v_rel @ tangent - obj.pad_radius * omega
        friction = contact.force[0, link] @ tangent
        assert friction * slip <= 1e-12 * fn * (abs(slip) + 1e-9)
        assert abs(friction) <= obj.friction * fn * (1 + 1e-12)


def test_knuckle_touch_counts_once():
    """A disk against the back of the distal joint pushes once, not on both links."""
    params_x = np.array([0.6, 1.2, 0.0, 0.0, 0.0, 0.0])
    model = FingerModel()
    knuckle = model.joint_positions(params_x[:2])[1]
    e_p = np.array([np.cos(0.6), np.sin(0.6)])
    e_d = np.array([np.cos(1.8), np.sin(1.8)])
    outward = (e_p - e_d) / np.linalg.norm(e_p - e_d)  # behind both links
    obj = DiskObject(radius=0.02)
    center = knuckle + (obj.radius + obj.pad_radius - 1e-3) * outward
    contact = contact_state(
        FingerPlant(obj=replace(obj, center=tuple(center))), params_x
    )
    single = obj.contact_stiffness * 1e-3**1.5
    assert contact.normal_force[0, 0] == pytest.approx(single, rel=1e-6)
    assert contact.normal_force[0, 1] == 0.0


def test_contact_stops_the_finger_and_sensor_reads_it():
    """Under a steady pull the fingertip comes to rest pressing on the disk."""
    obj = DiskObject(friction=0.0)  # regularised friction lets the tip creep slowly
    plant = FingerPlant(obj=obj)
    t = np.linspace(0.0, 3.0, 301)
    states, status = integrate(
        plant, [0.4, 1.1, 0, 0], t, PiecewiseConstantInput.constant([2.5, 0, 0, 0, 0])
    )
    assert status[0] == kernel.STATUS_OK
    contact = contact_state(plant, states[-1])
    assert contact.normal_force[0, 1] > 0.05  # the fingertip presses
    assert np.all(np.abs(states[-1, 2:4]) < 1e-3)  # and is at rest
    # without the object the same pull flexes the finger much further
    free, _ = integrate(
        FingerPlant(),
        [0.4, 1.1, 0, 0],
        t,
        PiecewiseConstantInput.constant([2.5, 0, 0, 0, 0]),
    )
    assert free[-1, 0] > states[-1, 0] + 0.1
    # static balance in contact: K(q − q_rest) = J_aᵀ F_a + τ_contact
    model = plant.model
    q = states[-1, :2]
    tau_contact = sum(
        model.link_point_jacobian(q, link, contact.distance[0, link]).T
        @ contact.force[0, link]
        for link in (0, 1)
    )
    np.testing.assert_allclose(
        model.spring_torque(q), model.tendon_torque(2.5) + tau_contact, atol=1e-5
    )


def test_conservative_contact_conserves_energy():
    """No damping anywhere: the finger bounces off a movable disk, energy kept."""
    obj = DiskObject(
        contact_damping=0.0,
        friction=0.0,
        mass=0.02,
        slide_damping=0.0,
        slide_direction=(-1.0, 0.2),
    )
    plant = FingerPlant(FingerParams(d_p=0.0, d_d=0.0), obj=obj)
    t = np.linspace(0.0, 0.5, 501)
    q0 = plant.model.static_equilibrium(1.25)  # 9 mm short of the disk
    states, status = integrate(plant, [*q0, 5.0, 0.0], t, dt=2e-5)
    assert status[0] == kernel.STATUS_OK
    penetration = contact_state(plant, states).penetration
    assert penetration.max() > 1e-4, "the scenario must actually hit the disk"
    assert np.abs(states[:, 4]).max() > 1e-4, "and push it along its slide"
    energy = plant.energy(states)
    assert np.max(np.abs(energy - energy[0])) / energy[0] < 1e-7


def test_dissipative_contact_never_adds_energy():
    obj = DiskObject(mass=0.02, slide_direction=(-1.0, 0.2))
    plant = FingerPlant(FingerParams(d_p=0.0, d_d=0.0), obj=obj)
    t = np.linspace(0.0, 0.5, 2001)
    q0 = plant.model.static_equilibrium(1.25)
    states, _ = integrate(plant, [*q0, 5.0, 0.0], t, dt=2e-5)
    energy = plant.energy(states)
    assert np.all(np.diff(energy) <= 1e-9 * energy[0])
    assert energy[-1] < 0.99 * energy[0]


def test_constant_disturbance_shifts_the_equilibrium():
    """K (q* − q_rest) = J_eᵀ F_e at rest under a constant push (eq. 3)."""
    disturbance = Disturbance(offset=(0.2, -0.3))
    plant = FingerPlant(disturbance=disturbance)
    states, _ = integrate(plant, [0.4, 1.1, 0, 0], np.linspace(0, 4.0, 5))
    q = states[-1, :2]
    model = plant.model
    np.testing.assert_allclose(
        model.spring_torque(q),
        model.disturbance_jacobian(q).T @ np.array([0.2, -0.3]),
        atol=1e-8,
    )


def test_disturbance_waits_for_its_start():
    disturbance = Disturbance(offset=(0.5, 0.5), start=0.2)
    np.testing.assert_array_equal(disturbance.force([0.1, 0.3]), [[0, 0], [0.5, 0.5]])
    plant = FingerPlant(disturbance=disturbance)
    q_rest = plant.params.q_rest
    states, _ = integrate(plant, [*q_rest, 0, 0], [0.0, 0.2, 0.4])
    np.testing.assert_allclose(states[1, :4], [*q_rest, 0, 0], atol=1e-15)
    assert np.abs(states[2, :2] - q_rest).max() > 1e-3


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("radius", 0.0, r"radius must be positive"),
        ("contact_stiffness", -1.0, r"contact_stiffness must be positive .*\[N/m\^n\]"),
        ("contact_exponent", 0.5, r"contact_exponent must be in \[1, inf\)"),
        ("friction", -0.1, r"friction must be non-negative"),
        ("mass", 0.0, r"mass must be in \(0, inf\] \[kg\]"),
        ("center", (0.0, math.nan), r"center\[1\] must be a finite real number \[m\]"),
        ("slide_direction", (0.0, 0.0), r"slide_direction must be a non-zero vector"),
    ],
)
def test_object_rejects_bad_values(field, value, match):
    with pytest.raises(ValueError, match=match):
        DiskObject(**{field: value})


def test_object_and_plant_round_trip():
    plant = FingerPlant(
        obj=DiskObject(mass=0.1), disturbance=Disturbance(offset=(0.1, 0))
    )
    assert FingerPlant.from_dict(plant.to_dict()) == plant
    fixed = FingerPlant(obj=DiskObject())
    assert FingerPlant.from_dict(fixed.to_dict()) == fixed
    assert not fixed.obj.movable


def test_disturbance_must_act_on_the_link():
    plant = FingerPlant(disturbance=Disturbance(b_d=0.5))
    with pytest.raises(ValueError, match=r"disturbance b_d must be in \[0, 0.1\] m"):
        plant.pack()
