"""The stabilization loop as polynomial equations in its state and twenty-two lifted quantities.

The force loop of :class:`~funnelgrasp.funnels.stabilization.StabilizationLoop`
(fixed object, tendon mode) is not polynomial. Its contact is a Hunt–Crossley
force ``k pen^1.5 (1 + λ pen_rate)``, its friction the sigmoid
``z/√(1 + z²)``, its controller normalises ``J_cᵀ[0, 1]``, and the joint
angles appear both as themselves (springs, observer) and inside sines and
cosines. This module writes the loop exactly, in a form a sum-of-squares
program can take. Each non-polynomial quantity becomes a new variable ``y``,
tied to the state by a polynomial equation (:meth:`LiftedStabilizationLoop.equalities`)
or, for the angles, bounded by inequalities that hold wherever
``|e| ≤ angle_max`` (:meth:`LiftedStabilizationLoop.inequalities`). The
scaled rates ``ẇ`` are then *affine* in ``(w, y)``
(:meth:`LiftedStabilizationLoop.rates`).

The form is the loop's only where the loop is smooth
(:meth:`LiftedStabilizationLoop.region`): the disk touches the distal pad
between the knuckle and the tip, not the proximal link; the normal force is
positive; and the tension lies strictly between its bounds (no clip, no
anti-windup). The disk touches the pad's rounded end at the fingertip, as it
does on the environment's closing path: the contact's normal is
``(tip − C)/|tip − C|``, so the distance and the normal are lifted too
(``distance² = |tip − C|²``, ``normal · distance = tip − C``).

The angles: with ``q = q* + e``, ``cos q = cos q*·C − sin q*·S`` for
``(C, S) = (cos e, sin e)``. ``C² + S² = 1`` is an equation. ``S`` lies between
``κ e`` and ``e`` (``κ = sin e_max / e_max``), and ``C ≥ cos e_max``, where
``|e| ≤ e_max``; these are inequalities. A proof on this set is sound for the
true loop, since the true ``(C, S)`` satisfy them; it is a relaxation only in
how far ``S`` may stray from ``sin e``.

Like :mod:`.polynomial`, everything is plain arithmetic, so the same methods
take floats, numpy arrays and pydrake's symbolic expressions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.funnels.lyapunov import Scaling
from funnelgrasp.funnels.stabilization import StabilizationLoop
from funnelgrasp.plant import kernel

__all__ = ["LIFTED_NAMES", "LiftedStabilizationLoop"]

Array = npt.NDArray[np.float64]

#: the lifted quantities ``y``, in order
LIFTED_NAMES = (
    "cos_error_p",  # cos(q_p − q_p*)
    "sin_error_p",
    "cos_error_d",  # cos(q_d − q_d*)
    "sin_error_d",
    "cos_distal",  # cos(q_p + q_d), the distal link's direction
    "sin_distal",
    "distance",  # |tip − C| [m], the fingertip's distance from the disk's centre
    "normal_x",  # the contact normal (tip − C)/|tip − C|
    "normal_y",
    "root_penetration",  # √pen [√m]
    "penetration_rate",  # [m/s]
    "normal_force",  # [N]
    "slip_ratio",  # the pad's sliding speed over v_ε [-]
    "friction_sigmoid",  # z/√(1 + z²) [-]
    "inverse_lever",  # 1/|J_cᵀ[0, 1]| [1/m]
    "direction_p",  # n = J_cᵀ[0, 1]/|J_cᵀ[0, 1]|
    "direction_d",
    "acceleration_p",  # q̈ [rad/s²]
    "acceleration_d",
    "estimate_rate_p",  # dx̂₂/dt [rad/s²]
    "estimate_rate_d",
    "integrator_rate",  # ẇ_tension [N/s]
)
#: the index of each lifted quantity in ``y``
Y = dict(zip(LIFTED_NAMES, range(len(LIFTED_NAMES)), strict=True))


@dataclass
class LiftedStabilizationLoop:
    """The stabilization loop as ``ẇ = f(w, y)`` affine, with ``y`` tied to ``w`` by polynomials.

    Args:
        loop: The loop: a fixed object, no disturbance.
        scaling: The units of ``w``.
        angle_max: [rad] the bound on each joint's error ``|q − q*|`` the
            angles' inequalities hold for.

    Raises:
        ValueError: If the object is movable or its contact is not Hertz's
            (exponent 1.5), the loop has a disturbance,
            ``angle_max`` is outside ``(0, π/2]`` or reaches a joint limit
            from the equilibrium, or at the equilibrium the disk does not
            touch the fingertip's rounded end.
    """

    loop: StabilizationLoop
    scaling: Scaling
    angle_max: float = 0.05

    def __post_init__(self) -> None:
        """Read the equilibrium, the finger and the object."""
        if self.loop.movable:
            raise ValueError(
                "the lifted form is written for a fixed object, got movable"
            )
        if np.any(np.asarray(self.loop.disturbance) != 0.0):
            raise ValueError(
                "the lifted form has no disturbance, got "
                f"disturbance={self.loop.disturbance!r} N·m"
            )
        if not (0.0 < self.angle_max <= math.pi / 2):
            raise ValueError(
                f"angle_max must be in (0, π/2] rad, got {self.angle_max!r}"
            )
        p = self.loop.packed_params[0]
        self.p = p
        if p[kernel.P_CONTACT_EXPONENT] != 1.5:
            raise ValueError(
                "the lifted form is written for a Hertz contact (pen^1.5 through "
                "√pen), got the object's contact_exponent = "
                f"{float(p[kernel.P_CONTACT_EXPONENT])!r}"
            )
        self.x_star = self.loop.equilibrium()
        if self.loop.joint_limits is not None:
            # the loop stops at its joint limits; the angle box must keep clear
            stops = np.asarray(self.loop.joint_limits)
            q_star = self.x_star[0:2]
            if np.any(q_star - self.angle_max <= stops[:, 0]) or np.any(
                q_star + self.angle_max >= stops[:, 1]
            ):
                raise ValueError(
                    f"angle_max = {self.angle_max!r} rad reaches a joint limit "
                    f"{self.loop.joint_limits!r} rad from the equilibrium angles "
                    f"{q_star.tolist()!r} rad"
                )
        self.inertias = tuple(float(v) for v in kernel.link_inertias(p[None, :], 0))
        self.scale = self.scaling.of(self.loop)
        q_star = self.x_star[0:2]
        self.trig_star = np.array(
            [
                math.cos(q_star[0]),
                math.sin(q_star[0]),
                math.cos(q_star[1]),
                math.sin(q_star[1]),
            ]
        )
        #: the estimate's offsets at rest: x̂₁* − q* [rad], x̂₂* [rad/s]
        self.angle_offset = self.x_star[4:6] - q_star
        self.rate_offset = self.x_star[6:8]
        self.tension_star = float(self.x_star[8])
        y_star = self.lifted_values(np.zeros((1, self.n_states)))
        along = self._parts(np.zeros(self.n_states), y_star[0])["along"]
        if not (along > p[kernel.P_L_D]):
            raise ValueError(
                "the lifted form is written for a disk touching the fingertip's rounded "
                f"end, got the closest point {along:.4g} m along a "
                f"{p[kernel.P_L_D]:.4g} m distal link"
            )
        self.sinc_max = math.sin(self.angle_max) / self.angle_max
        self.cos_max = math.cos(self.angle_max)

    @property
    def n_states(self) -> int:
        """Length of ``w``."""
        return self.loop.n_states

    @property
    def n_lifted(self) -> int:
        """Length of ``y``."""
        return len(LIFTED_NAMES)

    def _contact_parts(self, w: Any, y: Any) -> dict[str, Any]:
        """The finger's pose, its fingertip's contact and the contact's load.

        Polynomials in ``(w, y)``: what the plant's contact model gives, before
        the controller and the dynamics (:meth:`_parts`).
        """
        p, s = self.p, self.scale
        c_p, s_p, c_d, s_d = self.trig_star
        z = [w[k] * s[k] for k in range(9)]
        e = z[0:2]
        q = [self.x_star[0] + e[0], self.x_star[1] + e[1]]
        v = z[2:4]
        innovation = [-(self.angle_offset[j] + z[4 + j]) for j in range(2)]  # q − x̂₁
        estimate = [v[j] + self.rate_offset[j] + z[6 + j] for j in range(2)]  # x̂₂
        cos_p = c_p * y[Y["cos_error_p"]] - s_p * y[Y["sin_error_p"]]
        sin_p = s_p * y[Y["cos_error_p"]] + c_p * y[Y["sin_error_p"]]
        cos_d = c_d * y[Y["cos_error_d"]] - s_d * y[Y["sin_error_d"]]
        sin_d = s_d * y[Y["cos_error_d"]] + c_d * y[Y["sin_error_d"]]
        cos_a, sin_a = y[Y["cos_distal"]], y[Y["sin_distal"]]
        l_p, l_d, pad = p[kernel.P_L_P], p[kernel.P_L_D], p[kernel.P_PAD_RADIUS]
        centre = (p[kernel.P_CENTER_X], p[kernel.P_CENTER_Y])
        # the fingertip, its offset from the disk's centre and its velocity
        offset = [
            l_p * cos_p + l_d * cos_a - centre[0],
            l_p * sin_p + l_d * sin_a - centre[1],
        ]
        omega = v[0] + v[1]
        tip_velocity = [
            -l_p * v[0] * sin_p - l_d * omega * sin_a,
            l_p * v[0] * cos_p + l_d * omega * cos_a,
        ]
        normal = [y[Y["normal_x"]], y[Y["normal_y"]]]
        tangent = [-normal[1], normal[0]]
        penetration = p[kernel.P_RADIUS] + pad - y[Y["distance"]]
        slip = tip_velocity[0] * tangent[0] + tip_velocity[1] * tangent[1] - pad * omega
        normal_force = y[Y["normal_force"]]
        friction = -p[kernel.P_FRICTION] * normal_force * y[Y["friction_sigmoid"]]
        force = [normal_force * normal[j] + friction * tangent[j] for j in range(2)]
        # τ = Jᵀ F at the fingertip plus the friction's moment (kernel.contact_load)
        contact_d = l_d * (-sin_a * force[0] + cos_a * force[1]) - pad * friction
        contact_p = l_p * (-sin_p * force[0] + cos_p * force[1]) + contact_d
        # the closest point's distance along the distal link, for the region
        along = (centre[0] - l_p * cos_p) * cos_a + (centre[1] - l_p * sin_p) * sin_a
        return {
            "z": z,
            "q": q,
            "v": v,
            "innovation": innovation,
            "estimate": estimate,
            "cos_p": cos_p,
            "sin_p": sin_p,
            "cos_d": cos_d,
            "sin_d": sin_d,
            "offset": offset,
            "tip_velocity": tip_velocity,
            "penetration": penetration,
            "slip": slip,
            "along": along,
            "normal_force": normal_force,
            "contact_torque": [contact_p, contact_d],
        }

    def _parts(self, w: Any, y: Any) -> dict[str, Any]:
        """The loop's quantities as polynomials in ``(w, y)``."""
        t = self._contact_parts(w, y)
        p, z, q, v = self.p, t["z"], t["q"], t["v"]
        estimate, innovation = t["estimate"], t["innovation"]
        cos_d, sin_d, normal_force = t["cos_d"], t["sin_d"], t["normal_force"]
        l_p, l_d = p[kernel.P_L_P], p[kernel.P_L_D]
        # the controller: n ∝ J_cᵀ[0, 1], the design torque's least-squares tension
        error = normal_force - self.loop.force_reference
        lever = [l_d + l_p * cos_d, l_d]
        direction = [y[Y["direction_p"]], y[Y["direction_d"]]]
        springs = [
            p[kernel.P_K_P] * (q[0] - p[kernel.P_Q_P0]),
            p[kernel.P_K_D] * (q[1] - p[kernel.P_Q_D0]),
        ]
        k_fp, k_fd = self.loop.K_fp, self.loop.K_fd
        design = [
            springs[j] - k_fp[j] * error * direction[j] - k_fd[j] * estimate[j]
            for j in range(2)
        ]
        r = [p[kernel.P_R_P], p[kernel.P_R_D]]
        jj = r[0] * r[0] + r[1] * r[1]
        tension = (r[0] * design[0] + r[1] * design[1]) / jj + (
            self.tension_star + z[8]
        )
        a, b, c = self.inertias
        h = b * sin_d
        mass = [[a + 2.0 * b * cos_d, c + b * cos_d], [c + b * cos_d, c]]
        damping = [p[kernel.P_D_P], p[kernel.P_D_D]]

        def coriolis(rate: list[Any]) -> list[Any]:
            return [-h * rate[1] * (2.0 * rate[0] + rate[1]), h * rate[0] * rate[0]]

        cor_plant, cor_estimate = coriolis(v), coriolis(estimate)
        plant_torque = [
            r[j] * tension - cor_plant[j] - damping[j] * v[j] - springs[j] + contact
            for j, contact in enumerate(t["contact_torque"])
        ]
        kop = self.loop.K_op
        observer_torque = [
            r[j] * tension
            - normal_force * lever[j]
            - cor_estimate[j]
            - damping[j] * estimate[j]
            - springs[j]
            + kop[j] * innovation[j]
            for j in range(2)
        ]
        t.update(
            error=error,
            lever=lever,
            r=r,
            jj=jj,
            tension=tension,
            mass=mass,
            plant_torque=plant_torque,
            observer_torque=observer_torque,
        )
        return t

    def _integrator_rate(self, t: dict[str, Any], y: Any) -> Any:
        """The controller's integrator rate: ``−F̃ (nᵀK_fi n)(n·J_a)/|J_a|²`` [N/s]."""
        k_fi, r = self.loop.K_fi, t["r"]
        n = [y[Y["direction_p"]], y[Y["direction_d"]]]
        return (
            -t["error"]
            * (k_fi[0] * n[0] * n[0] + k_fi[1] * n[1] * n[1])
            * (n[0] * r[0] + n[1] * r[1])
            / t["jj"]
        )

    def equalities(self, w: Any, y: Any) -> list[Any]:
        """Twenty polynomials, zero exactly where ``y`` holds the true lifted quantities."""
        p = self.p
        t = self._parts(w, y)
        mass, offset, lever = t["mass"], t["offset"], t["lever"]
        velocity = t["tip_velocity"]
        distance, ratio = y[Y["distance"]], y[Y["slip_ratio"]]
        sigmoid, inverse = y[Y["friction_sigmoid"]], y[Y["inverse_lever"]]
        root = y[Y["root_penetration"]]

        def mass_times(first: str, second: str) -> list[Any]:
            return [
                mass[j][0] * y[Y[first]] + mass[j][1] * y[Y[second]] for j in range(2)
            ]

        plant = mass_times("acceleration_p", "acceleration_d")
        observer = mass_times("estimate_rate_p", "estimate_rate_d")
        return [
            y[Y["cos_error_p"]] ** 2 + y[Y["sin_error_p"]] ** 2 - 1.0,
            y[Y["cos_error_d"]] ** 2 + y[Y["sin_error_d"]] ** 2 - 1.0,
            y[Y["cos_distal"]] - (t["cos_p"] * t["cos_d"] - t["sin_p"] * t["sin_d"]),
            y[Y["sin_distal"]] - (t["sin_p"] * t["cos_d"] + t["cos_p"] * t["sin_d"]),
            distance * distance - offset[0] * offset[0] - offset[1] * offset[1],
            y[Y["normal_x"]] * distance - offset[0],
            y[Y["normal_y"]] * distance - offset[1],
            root * root - t["penetration"],
            y[Y["penetration_rate"]]
            + velocity[0] * y[Y["normal_x"]]
            + velocity[1] * y[Y["normal_y"]],
            y[Y["normal_force"]]
            - p[kernel.P_CONTACT_STIFFNESS]
            * t["penetration"]
            * root
            * (1.0 + p[kernel.P_CONTACT_DAMPING] * y[Y["penetration_rate"]]),
            ratio - t["slip"] / p[kernel.P_FRICTION_VELOCITY],
            sigmoid * sigmoid * (1.0 + ratio * ratio) - ratio * ratio,
            inverse * inverse * (lever[0] * lever[0] + lever[1] * lever[1]) - 1.0,
            y[Y["direction_p"]] - lever[0] * inverse,
            y[Y["direction_d"]] - lever[1] * inverse,
            *[plant[j] - t["plant_torque"][j] for j in range(2)],
            *[observer[j] - t["observer_torque"][j] for j in range(2)],
            y[Y["integrator_rate"]] - self._integrator_rate(t, y),
        ]

    def inequalities(self, w: Any, y: Any) -> list[Any]:
        """Polynomials nonnegative at the true ``y`` wherever every ``|e| ≤ angle_max``.

        The angles' bounds, ``S`` between ``κ e`` and ``e``, ``C ≥ cos e_max``,
        and the signs of the square roots and of the friction's sigmoid.
        """
        e = [w[0] * self.scale[0], w[1] * self.scale[1]]
        out = []
        for j, joint in enumerate("pd"):
            cosine, sine = y[Y[f"cos_error_{joint}"]], y[Y[f"sin_error_{joint}"]]
            out += [
                self.angle_max * self.angle_max - e[j] * e[j],
                (sine - self.sinc_max * e[j]) * (e[j] - sine),
                cosine - self.cos_max,
            ]
        return [
            *out,
            y[Y["distance"]],
            y[Y["root_penetration"]],
            y[Y["slip_ratio"]] * y[Y["friction_sigmoid"]],
            y[Y["inverse_lever"]],
        ]

    def region(self, w: Any, y: Any) -> list[Any]:
        """Polynomials positive where the lifted form is the loop's own law.

        The disk's closest point on the distal centre line is the fingertip
        (past the link's end), the normal force is positive, the tension lies
        strictly inside ``(0, tension_max)``, and the disk is clear of the
        proximal link (its centre's distance from the proximal line exceeds
        the reach).
        """
        p = self.p
        t = self._parts(w, y)
        reach = p[kernel.P_RADIUS] + p[kernel.P_PAD_RADIUS]
        proximal = (
            -p[kernel.P_CENTER_X] * t["sin_p"] + p[kernel.P_CENTER_Y] * t["cos_p"]
        )
        out = [
            t["along"] - p[kernel.P_L_D],
            y[Y["root_penetration"]],
            1.0 + p[kernel.P_CONTACT_DAMPING] * y[Y["penetration_rate"]],
            t["tension"],
            proximal * proximal - reach * reach,
        ]
        if math.isfinite(self.loop.tension_max):
            out.append(self.loop.tension_max - t["tension"])
        return out

    def rates(self, w: Any, y: Any) -> list[Any]:
        """``ẇ``, affine in ``(w, y)``; the loop's own at the true ``y`` inside :meth:`region`."""
        t = self._parts(w, y)
        kod, s, v = self.loop.K_od, self.scale, t["v"]
        acceleration = [y[Y["acceleration_p"]], y[Y["acceleration_d"]]]
        zdot = [
            v[0],
            v[1],
            acceleration[0],
            acceleration[1],
            t["estimate"][0] + kod[0] * t["innovation"][0] - v[0],
            t["estimate"][1] + kod[1] * t["innovation"][1] - v[1],
            y[Y["estimate_rate_p"]] - acceleration[0],
            y[Y["estimate_rate_d"]] - acceleration[1],
            y[Y["integrator_rate"]],
        ]
        return [zdot[k] / s[k] for k in range(9)]

    def lifted_values(self, w: npt.ArrayLike) -> Array:
        """The true ``y`` ``(N, 22)`` at scaled states ``w`` ``(N, 9)``, in numpy.

        Each quantity is computed from those before it; a penetration below
        zero (the disk apart) gives a root of 0.
        """
        w = np.atleast_2d(np.asarray(w, dtype=np.float64))
        p = self.p
        columns = w.T
        y = np.zeros((self.n_lifted, w.shape[0]))
        e = columns[0:2] * self.scale[0:2, None]
        q = self.x_star[0:2, None] + e
        y[0:6] = [
            np.cos(e[0]),
            np.sin(e[0]),
            np.cos(e[1]),
            np.sin(e[1]),
            np.cos(q[0] + q[1]),
            np.sin(q[0] + q[1]),
        ]
        t = self._parts(columns, y)
        offset = np.array(t["offset"])
        y[Y["distance"]] = np.hypot(offset[0], offset[1])
        y[Y["normal_x"] : Y["normal_y"] + 1] = offset / y[Y["distance"]]
        t = self._parts(columns, y)
        y[Y["root_penetration"]] = np.sqrt(np.maximum(t["penetration"], 0.0))
        velocity = t["tip_velocity"]
        y[Y["penetration_rate"]] = -(
            velocity[0] * y[Y["normal_x"]] + velocity[1] * y[Y["normal_y"]]
        )
        y[Y["normal_force"]] = (
            p[kernel.P_CONTACT_STIFFNESS]
            * t["penetration"]
            * y[Y["root_penetration"]]
            * (1.0 + p[kernel.P_CONTACT_DAMPING] * y[Y["penetration_rate"]])
        )
        ratio = t["slip"] / p[kernel.P_FRICTION_VELOCITY]
        y[Y["slip_ratio"]] = ratio
        y[Y["friction_sigmoid"]] = ratio / np.sqrt(1.0 + ratio * ratio)
        lever = np.array(t["lever"], dtype=object)
        inverse = 1.0 / np.sqrt(lever[0] ** 2 + lever[1] ** 2)
        y[Y["inverse_lever"]] = inverse
        y[Y["direction_p"]] = lever[0] * inverse
        y[Y["direction_d"]] = lever[1] * inverse
        # the accelerations and the rates solve linear equations once the rest is known
        t = self._parts(columns, y)
        (m11, m12), (_, m22) = t["mass"]
        det = m11 * m22 - m12 * m12
        for first, torque in (
            ("acceleration_p", t["plant_torque"]),
            ("estimate_rate_p", t["observer_torque"]),
        ):
            y[Y[first]] = (m22 * torque[0] - m12 * torque[1]) / det
            y[Y[first] + 1] = (m11 * torque[1] - m12 * torque[0]) / det
        y[Y["integrator_rate"]] = self._integrator_rate(t, y)
        return y.T
