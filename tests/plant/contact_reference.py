"""An independent numpy statement of the documented contact law, for the tests.

Written from the DiskObject docstring, not from the kernel: each link is a
capsule; the normal force is Hunt–Crossley through the closest point of the
centre line; friction is regularised Coulomb on the pad surface's slip against
the (possibly moving) disk; a knuckle touch counts once, on the proximal link.
"""

import numpy as np

from funnelgrasp.plant import FingerPlant


def link_frames(plant: FingerPlant, x):
    """For each link: base point, unit direction, base velocity, direction rate, angular rate."""
    p = plant.params
    qp, qd, wp, wd = x[:4]
    e_p = np.array([np.cos(qp), np.sin(qp)])
    e_d = np.array([np.cos(qp + qd), np.sin(qp + qd)])
    perp_p = np.array([-e_p[1], e_p[0]])
    perp_d = np.array([-e_d[1], e_d[0]])
    knuckle = p.l_p * e_p
    return [
        (np.zeros(2), e_p, np.zeros(2), wp * perp_p, wp, p.l_p),
        (knuckle, e_d, p.l_p * wp * perp_p, (wp + wd) * perp_d, wp + wd, p.l_d),
    ]


def contact_forces(plant: FingerPlant, x):
    """Per link: (normal force, world force on finger (2,), point distance a, friction moment)."""
    obj = plant.obj
    slide = np.asarray(obj.slide_direction)
    center = np.asarray(obj.center) + x[4] * slide
    disk_velocity = x[5] * slide if obj.movable else np.zeros(2)
    results = []
    for base, e, v_base, e_rate, omega, length in link_frames(plant, x):
        a = float(np.clip((center - base) @ e, 0.0, length))
        point = base + a * e
        offset = point - center
        dist = np.linalg.norm(offset)
        penetration = obj.radius + obj.pad_radius - dist
        if penetration <= 0:
            results.append((0.0, np.zeros(2), a, 0.0))
            continue
        n = offset / dist
        t = np.array([-n[1], n[0]])
        v_rel = v_base + a * e_rate - disk_velocity
        rate = -(v_rel @ n)
        fn = max(
            0.0,
            obj.contact_stiffness
            * penetration**obj.contact_exponent
            * (1 + obj.contact_damping * rate),
        )
        slip = v_rel @ t - obj.pad_radius * omega
        z = slip / obj.friction_velocity
        ft = -obj.friction * fn * z / np.sqrt(1.0 + z * z)
        results.append((fn, fn * n + ft * t, a, -obj.pad_radius * ft))
    (fn_p, _, a_p, _), (_, _, a_d, _) = results
    if a_d == 0.0 and a_p == plant.params.l_p and fn_p > 0.0:
        results[1] = (0.0, np.zeros(2), a_d, 0.0)
    return results


def derivative(plant: FingerPlant, x, u=None):
    """ẋ from FingerModel plus the contact above."""
    u = np.zeros(5) if u is None else u
    model = plant.model
    q, qdot = x[:2], x[2:4]
    tau = model.tendon_torque(u[0]) + u[1:3] + model.fingertip_jacobian(q).T @ u[3:5]
    total = np.zeros(2)
    for link, (_, force, a, moment) in enumerate(contact_forces(plant, x)):
        tau = tau + model.link_point_jacobian(q, link, a).T @ force
        tau = tau + moment * np.array([1.0, float(link)])
        total += force
    obj = plant.obj
    accel = 0.0
    if obj.movable:
        push = -total @ np.asarray(obj.slide_direction)
        accel = (
            push - obj.slide_stiffness * x[4] - obj.slide_damping * x[5]
        ) / obj.mass
    qdd = model.forward_dynamics(q, qdot, tau)
    return np.array([*qdot, *qdd, x[5] if obj.movable else 0.0, accel])
