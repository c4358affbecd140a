"""Rigid-body model of the two-link finger, vectorised over leading batch axes.

The equations are the standard two-link form of Murray, Li and Sastry for
uniform rods (docs/design.md, section 3), not the paper's printed inertia
matrix, which with the rods' constants is indefinite at Table II values
(``docs/paper-deviations.md`` §1). Every method
takes arrays whose last axis is the joint axis (length 2) and broadcasts over
any leading axes. This module is the readable, independent reference; the
compiled simulation kernel in :mod:`funnelgrasp.plant.kernel` is checked
against it by the tests.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from funnelgrasp.plant.params import FingerParams

__all__ = ["FingerModel"]

Array = npt.NDArray[np.float64]


def _as_joint_array(name: str, value: npt.ArrayLike) -> Array:
    array = np.asarray(value, dtype=np.float64)
    if array.ndim == 0 or array.shape[-1] != 2:
        raise ValueError(
            f"{name} must have shape (..., 2) (one entry per joint), got shape "
            f"{array.shape!r}"
        )
    return array


class FingerModel:
    """Dynamics and kinematics of the finger ``M q̈ + C q̇ + D q̇ + K (q − q_rest) = τ``.

    Args:
        params: Physical parameters; defaults to the paper's Table II.

    Example:
        >>> model = FingerModel()
        >>> model.mass_matrix([[0.4, 1.1], [0.0, 0.0]]).shape
        (2, 2, 2)
    """

    def __init__(self, params: FingerParams | None = None) -> None:
        """Store the parameters and the inertia constants ``a, b, c`` (docs/design.md, section 3)."""
        self.params = params if params is not None else FingerParams()
        p = self.params
        inertia_p = p.m_p * p.l_p**2 / 12.0
        inertia_d = p.m_d * p.l_d**2 / 12.0
        #: [kg·m²] constant part of M11
        self.inertia_a = (
            inertia_p
            + inertia_d
            + p.m_p * p.l_p**2 / 4.0
            + p.m_d * (p.l_p**2 + p.l_d**2 / 4.0)
        )
        #: [kg·m²] coupling coefficient of cos q_d
        self.inertia_b = p.m_d * p.l_p * p.l_d / 2.0
        #: [kg·m²] M22
        self.inertia_c = inertia_d + p.m_d * p.l_d**2 / 4.0

    def __repr__(self) -> str:
        """Show the parameters."""
        return f"FingerModel({self.params!r})"

    # ------------------------------------------------------------------ dynamics
    def mass_matrix(self, q: npt.ArrayLike) -> Array:
        """Inertia matrix ``M(q)`` [kg·m²], shape ``(..., 2, 2)``."""
        q = _as_joint_array("q", q)
        cos_d = np.cos(q[..., 1])
        a, b, c = self.inertia_a, self.inertia_b, self.inertia_c
        m11 = a + 2.0 * b * cos_d
        m12 = c + b * cos_d
        m22 = np.full_like(cos_d, c)
        return np.stack(
            [np.stack([m11, m12], axis=-1), np.stack([m12, m22], axis=-1)], axis=-2
        )

    def mass_matrix_derivative(self, q: npt.ArrayLike, qdot: npt.ArrayLike) -> Array:
        """Time derivative ``Ṁ(q, q̇)`` [kg·m²/s] along the motion, ``(..., 2, 2)``."""
        q = _as_joint_array("q", q)
        qdot = _as_joint_array("qdot", qdot)
        rate = -self.inertia_b * np.sin(q[..., 1]) * qdot[..., 1]
        zero = np.zeros_like(rate)
        return np.stack(
            [np.stack([2.0 * rate, rate], axis=-1), np.stack([rate, zero], axis=-1)],
            axis=-2,
        )

    def coriolis_matrix(self, q: npt.ArrayLike, qdot: npt.ArrayLike) -> Array:
        """Coriolis and centrifugal matrix ``C(q, q̇)`` [kg·m²/s], ``(..., 2, 2)``.

        This is the Christoffel-symbol form, for which ``Ṁ − 2C`` is
        skew-symmetric (the paper's property (11)).
        """
        q = _as_joint_array("q", q)
        qdot = _as_joint_array("qdot", qdot)
        h = self.inertia_b * np.sin(q[..., 1])
        zero = np.zeros_like(h)
        row_p = np.stack([-h * qdot[..., 1], -h * (qdot[..., 0] + qdot[..., 1])], -1)
        row_d = np.stack([h * qdot[..., 0], zero], axis=-1)
        return np.stack([row_p, row_d], axis=-2)

    def stiffness_matrix(self) -> Array:
        """Joint stiffness ``K = diag(k_p, k_d)`` [N·m/rad]."""
        return np.diag(self.params.stiffness)

    def damping_matrix(self) -> Array:
        """Joint damping ``D = diag(d_p, d_d)`` [N·m·s/rad]."""
        return np.diag(self.params.damping)

    def spring_torque(self, q: npt.ArrayLike) -> Array:
        """Spring torque ``K (q − q_rest)`` [N·m] (it acts with a minus sign)."""
        q = _as_joint_array("q", q)
        return self.params.stiffness * (q - self.params.q_rest)

    def forward_dynamics(
        self, q: npt.ArrayLike, qdot: npt.ArrayLike, tau: npt.ArrayLike
    ) -> Array:
        """Joint accelerations ``q̈`` [rad/s²] for a total applied joint torque.

        Args:
            q: Joint angles [rad], ``(..., 2)``.
            qdot: Joint velocities [rad/s], ``(..., 2)``.
            tau: Every applied joint torque summed (tendon, contact, disturbance,
                motors) [N·m], ``(..., 2)``; springs and damping are added here.

        Returns:
            ``M⁻¹ (τ − C q̇ − D q̇ − K (q − q_rest))``, shape ``(..., 2)``.
        """
        q = _as_joint_array("q", q)
        qdot = _as_joint_array("qdot", qdot)
        tau = _as_joint_array("tau", tau)
        coriolis = np.einsum("...ij,...j->...i", self.coriolis_matrix(q, qdot), qdot)
        rhs = tau - coriolis - self.params.damping * qdot - self.spring_torque(q)
        return np.linalg.solve(self.mass_matrix(q), rhs[..., None])[..., 0]

    def rhs(self, t: float, x: npt.ArrayLike, u: npt.ArrayLike) -> Array:
        """State derivative in python-control's order ``(t, x, u)``.

        Args:
            t: Time [s] (unused: the finger alone is time-invariant).
            x: State ``[q_p, q_d, q̇_p, q̇_d]``, ``(..., 4)``.
            u: Applied joint torque [N·m], ``(..., 2)``.
        """
        x = np.asarray(x, dtype=np.float64)
        q, qdot = x[..., :2], x[..., 2:]
        return np.concatenate([qdot, self.forward_dynamics(q, qdot, u)], axis=-1)

    # ------------------------------------------------------------------- energy
    def kinetic_energy(self, q: npt.ArrayLike, qdot: npt.ArrayLike) -> Array:
        """``½ q̇ᵀ M(q) q̇`` [J]."""
        qdot = _as_joint_array("qdot", qdot)
        return 0.5 * np.einsum("...i,...ij,...j->...", qdot, self.mass_matrix(q), qdot)

    def potential_energy(self, q: npt.ArrayLike) -> Array:
        """Spring energy ``½ (q − q_rest)ᵀ K (q − q_rest)`` [J]."""
        q = _as_joint_array("q", q)
        deflection = q - self.params.q_rest
        return 0.5 * np.sum(self.params.stiffness * deflection**2, axis=-1)

    def energy(self, q: npt.ArrayLike, qdot: npt.ArrayLike) -> Array:
        """Total mechanical energy, kinetic plus spring [J] (the storage function (13))."""
        return self.kinetic_energy(q, qdot) + self.potential_energy(q)

    # ------------------------------------------------------------------- tendon
    def tendon_jacobian(self) -> Array:
        """Tendon Jacobian ``J_a = [r_p, r_d]`` [m/rad], shape ``(2,)``."""
        return self.params.tendon_jacobian

    def tendon_excursion(self, q: npt.ArrayLike) -> Array:
        """Tendon excursion ``q_a = r_p q_p + r_d q_d`` [m] (eq. 1 integrated)."""
        q = _as_joint_array("q", q)
        return q @ self.params.tendon_jacobian

    def tendon_torque(self, tension: npt.ArrayLike) -> Array:
        """Joint torque ``J_aᵀ F_a`` [N·m] of a tendon tension [N], ``(..., 2)``."""
        tension = np.asarray(tension, dtype=np.float64)
        return tension[..., None] * self.params.tendon_jacobian

    def static_equilibrium(
        self, tension: npt.ArrayLike, torque: npt.ArrayLike = 0.0
    ) -> Array:
        """Rest pose ``q* = q_rest + K⁻¹ (J_aᵀ F_a + τ)`` [rad] with no contact.

        Args:
            tension: Tendon tension [N], any shape.
            torque: Extra constant joint torque [N·m], broadcast to ``(..., 2)``.
        """
        total = self.tendon_torque(tension) + np.asarray(torque, dtype=np.float64)
        return self.params.q_rest + total / self.params.stiffness

    # --------------------------------------------------------------- kinematics
    def joint_positions(self, q: npt.ArrayLike) -> Array:
        """Palm joint, distal joint and fingertip positions [m], ``(..., 3, 2)``."""
        q = _as_joint_array("q", q)
        p = self.params
        angle_d = q[..., 0] + q[..., 1]
        knuckle = np.stack([p.l_p * np.cos(q[..., 0]), p.l_p * np.sin(q[..., 0])], -1)
        tip = knuckle + np.stack([p.l_d * np.cos(angle_d), p.l_d * np.sin(angle_d)], -1)
        return np.stack([np.zeros_like(tip), knuckle, tip], axis=-2)

    def fingertip_position(self, q: npt.ArrayLike) -> Array:
        """Fingertip ``p(q)`` [m] in the palm frame, shape ``(..., 2)``."""
        return self.joint_positions(q)[..., 2, :]

    def fingertip_jacobian(self, q: npt.ArrayLike) -> Array:
        """``J(q) = ∂p/∂q`` [m/rad], shape ``(..., 2, 2)``; ``Jᵀ F`` maps forces."""
        return self.link_point_jacobian(q, link=1, distance=self.params.l_d)

    def link_point_jacobian(
        self, q: npt.ArrayLike, link: int, distance: float
    ) -> Array:
        """Jacobian of the point ``distance`` [m] along ``link`` (0 proximal, 1 distal).

        Returns:
            ``(..., 2, 2)``: rows are x, y; columns are ``q_p``, ``q_d``.
        """
        q = _as_joint_array("q", q)
        p = self.params
        angle_d = q[..., 0] + q[..., 1]
        if link == 0:
            col_p = distance * np.stack([-np.sin(q[..., 0]), np.cos(q[..., 0])], -1)
            col_d = np.zeros_like(col_p)
        elif link == 1:
            col_d = distance * np.stack([-np.sin(angle_d), np.cos(angle_d)], -1)
            col_p = (
                p.l_p * np.stack([-np.sin(q[..., 0]), np.cos(q[..., 0])], -1) + col_d
            )
        else:
            raise ValueError(f"link must be 0 (proximal) or 1 (distal), got {link!r}")
        return np.stack([col_p, col_d], axis=-1)

    def contact_jacobian(
        self, q: npt.ArrayLike, a_p: float | None = None, a_d: float | None = None
    ) -> Array:
        """The paper's ``J_c`` (eq. 2), shape ``(..., 2, 2)``.

        ``τ_c = J_cᵀ F_c`` for ``F_c = [F_cp, F_cd]``, forces perpendicular to the
        proximal and distal links at distances ``a_p`` and ``a_d`` [m] from their
        joints, positive in the direction of flexion (the link direction turned by
        +90°). A push *against* flexion, as an object gives, is negative.

        Args:
            q: Joint angles [rad].
            a_p: Proximal application distance [m]; the paper's ``l_p / 2``.
            a_d: Distal application distance [m]; the paper's ``l_d`` (fingertip).
        """
        a_p = self.params.l_p / 2.0 if a_p is None else a_p
        a_d = self.params.l_d if a_d is None else a_d
        return self._perpendicular_force_jacobian(q, a_p, a_d)

    def disturbance_jacobian(
        self, q: npt.ArrayLike, b_p: float | None = None, b_d: float | None = None
    ) -> Array:
        """The paper's ``J_e`` (eq. 2): as :meth:`contact_jacobian` at ``b_p, b_d``.

        The paper's choice ``b_p = l_p``, ``b_d = l_d`` is the default.
        """
        b_p = self.params.l_p if b_p is None else b_p
        b_d = self.params.l_d if b_d is None else b_d
        return self._perpendicular_force_jacobian(q, b_p, b_d)

    def _perpendicular_force_jacobian(
        self, q: npt.ArrayLike, near: float, far: float
    ) -> Array:
        q = _as_joint_array("q", q)
        cos_d = np.cos(q[..., 1])
        row_p = np.stack([np.full_like(cos_d, near), np.zeros_like(cos_d)], -1)
        row_d = np.stack([far + self.params.l_p * cos_d, np.full_like(cos_d, far)], -1)
        return np.stack([row_p, row_d], axis=-2)
