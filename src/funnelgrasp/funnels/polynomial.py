"""Theorem 1's approach loop as a polynomial vector field with bounded parameters.

The closed loop of :class:`~funnelgrasp.funnels.closed_loop.ClosedLoop`
(finger, GAC, observer; joint-torque mode, no torque bound, no disturbance)
in the scaled coordinates ``w = z / scale`` of
:class:`~funnelgrasp.funnels.lyapunov.Scaling`. With the elasticity
compensation exact, the GAC cancels the springs and ``q_p`` enters only
linearly; the distal angle ``q_d = π/2 + δ`` (``δ = x̃₁,d``, the distal
tracking error, at the target's distal angle π/2) enters through the mass
matrix ``M`` (``cos q_d = −sin δ``), the Coriolis coefficient
``h = b sin q_d = b cos δ`` and, linearly, through the PID. Because ``δ``
appears both as itself and inside sines and cosines, the usual substitution
``s = sin, c = cos`` alone cannot express the loop. This module writes it
exactly as a polynomial in ``w`` with three bounded parameters
``θ = (γ, γ², h)``:

- ``sin δ = γ δ`` with ``γ = sin δ / δ`` (1 at ``δ = 0``);
- ``det M = det₀ − b² cos² q_d = det₀ − b² γ₂ δ²`` with ``γ₂ = γ²``;
- ``h = b cos δ``.

Multiplied by the positive ``det M`` (``M⁻¹ det M = adj M``, affine in
``cos q_d``), the field ``det M · ẇ`` (:meth:`PolynomialApproachLoop.scaled_rates`)
is polynomial in ``w`` and *multi-affine* in ``θ`` (affine in each entry with
the others fixed), with ``γ`` and ``γ₂`` treated as independent. Where
``|δ| ≤ δ_max`` the true ``θ(w)`` lies in a box (:class:`ParameterBox`); for
each ``w``, ``det M · V̇(w; θ)`` is multi-affine in ``θ``, so its largest value
over the box is at one of the box's eight corners. ``det M · V̇ < 0`` at every
corner therefore implies ``V̇ < 0`` for the true ``θ(w)``. No series is
truncated; the box only makes the proof conservative, and only in the
cubic and quartic terms (the corners share the linearisation).

Everything here is plain arithmetic on its arguments, so the same function
builds numbers (numpy) and the symbolic polynomials of a sum-of-squares
program (pydrake's expressions).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.funnels.closed_loop import ClosedLoop
from funnelgrasp.funnels.lyapunov import Scaling
from funnelgrasp.plant import kernel

__all__ = [
    "THETA_NAMES",
    "ParameterBox",
    "PolynomialApproachLoop",
]

Array = npt.NDArray[np.float64]

#: the columns of θ: sin δ / δ, its square (independent in the box), h = b cos δ [kg·m²]
THETA_NAMES = ("sinc_delta", "sinc_delta_squared", "coriolis")
#: relative widening of the box's lower ends (floating-point rounding)
OUTWARD = 1e-12
#: the distal target the exact reformulation is written for [rad]
DISTAL_TARGET = math.pi / 2


@dataclass(frozen=True)
class ParameterBox:
    """Bounds on ``θ = (γ, γ₂, h)`` that hold wherever ``|δ| ≤ delta_max``.

    Attributes:
        delta_max: [rad] the bound on the distal tracking error it holds for.
        lower: ``θ``'s lower bounds ``(3,)``.
        upper: ``θ``'s upper bounds ``(3,)``.
    """

    delta_max: float
    lower: Array
    upper: Array

    @classmethod
    def of(cls, b: float, delta_max: float) -> ParameterBox:
        """The box for ``|δ| ≤ delta_max`` [rad] and Coriolis constant ``b`` [kg·m²].

        ``sin δ / δ`` and ``cos δ`` decrease in ``|δ|`` on ``[0, π/2]``.

        Raises:
            ValueError: If ``delta_max`` is outside ``(0, π/2]``.
        """
        if not (0.0 < delta_max <= math.pi / 2):
            raise ValueError(f"delta_max must be in (0, π/2] rad, got {delta_max!r}")
        if not (b > 0.0 and math.isfinite(b)):
            raise ValueError(f"b must be a positive inertia [kg·m²], got {b!r}")
        sinc = math.sin(delta_max) / delta_max
        # the lower ends rounded outwards by far more than the few ulps in
        # which libm's sin and cos may differ; the upper ends are the values at
        # δ = 0, exact
        return cls(
            delta_max,
            np.array([sinc, sinc * sinc, b * math.cos(delta_max)]) * (1.0 - OUTWARD),
            np.array([1.0, 1.0, b]),
        )

    def corners(self) -> Array:
        """The box's eight corners ``(8, 3)``."""
        return np.array(
            [
                np.where(np.array(bits) == 1, self.upper, self.lower)
                for bits in itertools.product((0, 1), repeat=3)
            ]
        )

    def contains(self, theta: Array) -> npt.NDArray[np.bool_]:
        """Which rows of ``theta`` ``(N, 3)`` lie in the box."""
        theta = np.atleast_2d(theta)
        return np.all((theta >= self.lower) & (theta <= self.upper), axis=1)

    def as_dict(self) -> dict[str, Any]:
        """For the JSON records."""
        return {
            "delta_max_rad": self.delta_max,
            "names": list(THETA_NAMES),
            "lower": self.lower.tolist(),
            "upper": self.upper.tolist(),
        }


@dataclass
class PolynomialApproachLoop:
    """Theorem 1's loop as ``det M · ẇ = g(w; θ)``, polynomial in ``w``, multi-affine in ``θ``.

    Args:
        loop: The closed loop: no disturbance, no torque bound (the
            theorem's), distal target π/2.
        scaling: The units of ``w``.

    Raises:
        ValueError: If the loop has a disturbance, a torque bound or another
            distal target.
    """

    loop: ClosedLoop
    scaling: Scaling

    def __post_init__(self) -> None:
        """Read the gains and the finger's constants from ``loop``."""
        if np.any(np.asarray(self.loop.disturbance) != 0.0):
            raise ValueError(
                "the polynomial loop has no disturbance (Theorem 1's), got "
                f"disturbance={self.loop.disturbance!r} N·m"
            )
        if math.isfinite(self.loop.torque_bound):
            raise ValueError(
                "the polynomial loop has no torque bound (Theorem 1's), got "
                f"torque_bound={self.loop.torque_bound!r} N·m"
            )
        if abs(self.loop.target[1] - DISTAL_TARGET) > 1e-12:
            raise ValueError(
                "the exact reformulation is written for the distal target π/2 rad "
                f"(cos q_ref,d = 0), got target={self.loop.target!r} rad"
            )
        p = self.loop.packed_params
        self.inertias = tuple(float(v) for v in kernel.link_inertias(p, 0))
        a, _b, c = self.inertias
        #: [(kg·m²)²] det M at the target (cos q_d = 0)
        self.det_target = a * c - c * c
        self.damping = (float(p[0, kernel.P_D_P]), float(p[0, kernel.P_D_D]))
        self.scale = self.scaling.of(self.loop)

    @property
    def n_states(self) -> int:
        """Length of ``w``."""
        return self.loop.n_states

    def box(self, delta_max: float) -> ParameterBox:
        """:meth:`ParameterBox.of` this finger for ``|δ| ≤ delta_max`` [rad]."""
        return ParameterBox.of(self.inertias[1], delta_max)

    def delta(self, w: Array) -> Array:
        """[rad] the distal tracking error ``δ`` of scaled states ``w`` ``(N, n)``."""
        return np.atleast_2d(w)[:, 1] * self.scale[1]

    def theta(self, w: Array) -> Array:
        """The true ``θ(w)`` of scaled states ``w`` ``(N, n)`` → ``(N, 3)``."""
        delta = self.delta(np.asarray(w, dtype=np.float64))
        sinc = np.sinc(delta / math.pi)  # numpy's sinc is sin(πx)/(πx)
        return np.stack([sinc, sinc * sinc, self.inertias[1] * np.cos(delta)], axis=1)

    def det_mass(self, w: Any, theta: Any) -> Any:
        """``det M / det₀`` at ``w`` for parameters ``θ`` (1 at the target)."""
        b = self.inertias[1]
        delta = w[1] * self.scale[1]
        return 1.0 - b * b * theta[1] * delta * delta / self.det_target

    def scaled_rates(self, w: Any, theta: Any) -> list[Any]:
        """``(det M / det₀) · ẇ`` at ``w`` (length ``n``) for ``θ = (γ, γ₂, h)``.

        Plain arithmetic: ``w`` may hold floats, numpy arrays (then ``θ``'s
        entries may be arrays too) or symbolic expressions. At the true
        ``θ(w)`` it is the closed loop's ``ẇ`` times ``det M / det₀``.
        """
        loop = self.loop
        s = self.scale
        gamma, _, h = theta
        a, b, c = self.inertias
        z = [w[k] * s[k] for k in range(10)]
        err = z[0:2]  # x̃₁ [rad]
        rate = z[2:4]  # q̇ [rad/s]
        z1 = z[4:6]  # x̂₁ − q [rad]
        z2 = z[6:8]  # x̂₂ − q̇ [rad/s]
        integ = z[8:10]  # ε − ε* [N·m]
        est = [rate[0] + z2[0], rate[1] + z2[1]]  # x̂₂
        cos_d = -gamma * err[1]  # cos(π/2 + δ) = −sin δ = −γ δ

        def coriolis(v: list[Any]) -> list[Any]:
            # C(q, v) v = h [−v_d (2 v_p + v_d), v_p²]
            return [-h * v[1] * (2.0 * v[0] + v[1]), h * v[0] * v[0]]

        kcp, kcd, kci = loop.K_cp, loop.K_cd, loop.K_ci
        kod, kop = loop.K_od, loop.K_op
        d = self.damping
        cor_rate, cor_est = coriolis(rate), coriolis(est)
        plant_force = [
            -kcp[j] * err[j] - kcd[j] * est[j] + integ[j] - d[j] * rate[j] - cor_rate[j]
            for j in range(2)
        ]
        error_force = [
            cor_rate[j] - cor_est[j] - d[j] * z2[j] - kop[j] * z1[j] for j in range(2)
        ]
        # det M · M⁻¹ = adj M = [[c, −(c + b cos q_d)], [−(c + b cos q_d), a + 2 b cos q_d]]
        off = -(c + b * cos_d)
        corner = a + 2.0 * b * cos_d
        det0 = self.det_target

        def adjugate(force: list[Any]) -> list[Any]:
            return [
                (c * force[0] + off * force[1]) / det0,
                (off * force[0] + corner * force[1]) / det0,
            ]

        accel = adjugate(plant_force)
        z2_rate = adjugate(error_force)
        det = self.det_mass(w, theta)
        zdot = [
            det * rate[0],
            det * rate[1],
            accel[0],
            accel[1],
            det * (z2[0] - kod[0] * z1[0]),
            det * (z2[1] - kod[1] * z1[1]),
            z2_rate[0],
            z2_rate[1],
            det * (-kci[0] * err[0]),
            det * (-kci[1] * err[1]),
        ]
        return [zdot[k] / s[k] for k in range(10)]

    def rates(self, w: Array) -> Array:
        """``ẇ`` at scaled states ``w`` ``(N, n)`` from the polynomial form at the true ``θ(w)``."""
        w = np.atleast_2d(np.asarray(w, dtype=np.float64))
        theta = self.theta(w).T
        columns = w.T
        scaled = np.array(self.scaled_rates(columns, theta))
        return (scaled / self.det_mass(columns, theta)).T

    def linear_part(self) -> Array:
        """``∂ẇ/∂w`` at ``w = 0`` (every corner's: θ enters only the higher terms)."""
        n = self.n_states
        theta = self.box(math.pi / 2).upper
        jac = np.empty((n, n))
        step = 1e-6
        for k in range(n):
            up = np.zeros(n)
            up[k] = step
            # central differences drop the even terms; the cubic ones are ~step²
            jac[:, k] = (
                np.array(self.scaled_rates(up, theta))
                - np.array(self.scaled_rates(-up, theta))
            ) / (2.0 * step)
        return jac

    def delta_bound(self, shape: Array, level: float) -> float:
        """[rad] the largest ``|δ|`` on ``{wᵀ shape w ≤ level}`` (its projection on ``w₁``)."""
        inverse = np.linalg.inv(shape)
        return float(math.sqrt(level * inverse[1, 1]) * self.scale[1])
