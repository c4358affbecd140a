"""Lyapunov estimates of a closed loop's domain: the linearisation's and the paper's.

Both work in Theorem 1's coordinates ``z`` (:meth:`ClosedLoop.to_z`), scaled
by a documented :class:`Scaling` ``w = z / scale`` so that angles, rates and
torques are comparable.

- :func:`quadratic_lyapunov`: ``V(w) = wᵀ P w`` with ``A_wᵀ P + P A_w = −I``
  for the linearisation ``A_w`` at the equilibrium
  (:func:`scipy.linalg.solve_continuous_lyapunov`).
- :func:`paper_lyapunov`: the paper's ``V(z) = zᵀ B(y) z`` of the sketch of
  proof of Theorem 1, its ``V̇`` along the closed loop, and where ``B`` is
  positive definite.

:func:`sampled_level` finds, for either, the largest level ``ρ`` at which
``V̇ < 0`` held at all ``N`` sampled points of ``{V ≤ ρ}`` (seeded): the
*sampled level*. It is evidence, not a certificate: between the points ``V̇``
could be positive, and only a proof (e.g. sum-of-squares) would certify it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt
from scipy.linalg import solve_continuous_lyapunov

from funnelgrasp.funnels.closed_loop import N_CLOSED_LOOP, BatchedLoop, ClosedLoop

__all__ = [
    "LevelEstimate",
    "QuadraticLyapunov",
    "Scaling",
    "paper_lyapunov",
    "quadratic_lyapunov",
    "sampled_level",
]

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Scaling:
    """Units of the scaled closed-loop coordinates ``w = z / scale``.

    A unit of ``w`` is ``angle`` [rad] of tracking or estimation error,
    ``rate`` [rad/s] of velocity or velocity-estimation error, and ``torque``
    [N·m] of integrator error: magnitudes of the same weight in a grasp (a
    tenth of a radian, the speed that covers it in a tenth of a second, and the
    torque the proportional gain gives for it at Table II gains, ≈ 0.6 N·m, cut
    to a sixth so the integrator is not the cheap direction). The
    stabilization loop adds ``tension`` [N] of integrator error (a third of
    the middle touch tension), and a movable object's ``displacement`` [m]
    and ``speed`` [m/s] (a centimetre, covered in a tenth of a second).
    """

    angle: float = 0.1
    rate: float = 1.0
    torque: float = 0.1
    tension: float = 0.5
    displacement: float = 0.01
    speed: float = 0.1

    def of(self, loop: BatchedLoop) -> Array:
        """``scale`` for each column of ``loop``'s ``z``, by the column's unit."""
        return np.array([getattr(self, unit) for unit in loop.units])

    def as_dict(self) -> dict[str, float | str]:
        """For the JSON records."""
        return {
            "angle_rad": self.angle,
            "rate_rad_per_s": self.rate,
            "torque_Nm": self.torque,
            "tension_N": self.tension,
            "displacement_m": self.displacement,
            "speed_m_per_s": self.speed,
        }


def _sample_ball(rng: np.random.Generator, n: int, dim: int) -> Array:
    """``n`` points uniform in the unit ball of ``R^dim``."""
    directions = rng.normal(size=(n, dim))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return directions * rng.random((n, 1)) ** (1.0 / dim)


@dataclass
class LevelEstimate:
    """A sampled level: ``V̇ < 0`` at all ``samples`` points of ``{V ≤ rho}`` (not a proof)."""

    rho: float
    samples: int
    seed: int
    rounds: int
    note: str = ""

    def as_dict(self) -> dict[str, object]:
        """For the JSON records."""
        return asdict(self)


def sampled_level(
    value: Callable[[Array], Array],
    rate: Callable[[Array], Array],
    sample: Callable[[float, int, np.random.Generator], Array],
    rho_max: float,
    samples: int,
    seed: int,
    max_rounds: int = 60,
) -> LevelEstimate:
    """The largest ``ρ ≤ rho_max`` with ``V̇ < 0`` at ``samples`` fresh points of ``{V ≤ ρ}``.

    Each round draws ``samples`` points of ``{V ≤ ρ}``; if ``V̇ ≥ 0`` at any,
    ``ρ`` drops to the smallest ``V`` among them (times ``1 − 1e-9``) and a new
    round draws fresh points. The last round is the evidence: every one of its
    points had ``V̇ < 0``.

    Args:
        value: ``V`` of points ``(N, d)``.
        rate: ``V̇`` of points ``(N, d)``.
        sample: ``sample(rho, n, rng)`` gives ``n`` points of ``{V ≤ rho}``.
        rho_max: The level to start from.
        samples: Points per round.
        seed: Seed of the generator.
        max_rounds: Rounds before giving up (then ``rho`` is 0).
    """
    rng = np.random.default_rng(seed)
    rho = float(rho_max)
    for rounds in range(1, max_rounds + 1):
        points = sample(rho, samples, rng)
        values = value(points)
        inside = values <= rho
        points, values = points[inside], values[inside]
        failing = rate(points) >= 0.0
        if points.shape[0] > 0 and not failing.any():
            return LevelEstimate(rho, int(points.shape[0]), seed, rounds)
        if failing.any():
            rho = float(values[failing].min()) * (1.0 - 1e-9)
        if rho <= 0.0:
            break
    return LevelEstimate(0.0, samples, seed, max_rounds, "no sampled level")


@dataclass
class QuadraticLyapunov:
    """``V(w) = wᵀ P w`` of the linearisation, in the scaled coordinates ``w``.

    Attributes:
        loop: The closed loop.
        scaling: The scaling of ``z``.
        P: The Lyapunov matrix ``(10, 10)``.
        A: The linearisation in ``w``.
    """

    loop: BatchedLoop
    scaling: Scaling
    P: Array
    A: Array

    @property
    def scale(self) -> Array:
        """The scale of each column of ``z``."""
        return self.scaling.of(self.loop)

    def w_of_x(self, x: Array) -> Array:
        """Scaled coordinates of closed-loop states."""
        return self.loop.to_z(x) / self.scale

    def x_of_w(self, w: Array) -> Array:
        """Closed-loop states of scaled coordinates."""
        return self.loop.from_z(np.asarray(w) * self.scale)

    def value(self, w: Array) -> Array:
        """``V`` of points ``(N, n_states)``."""
        return np.einsum("ni,ij,nj->n", w, self.P, w)

    def rate(self, w: Array) -> Array:
        """``V̇ = 2 wᵀ P ẇ`` along the nonlinear closed loop."""
        wdot = self.loop.z_rates(self.x_of_w(w)) / self.scale
        return 2.0 * np.einsum("ni,ij,nj->n", w, self.P, wdot)

    def sample(self, rho: float, n: int, rng: np.random.Generator) -> Array:
        """``n`` points uniform in the ellipsoid ``{wᵀ P w ≤ rho}``."""
        chol = np.linalg.cholesky(self.P)  # P = L Lᵀ, so w = √ρ L⁻ᵀ b
        ball = _sample_ball(rng, n, self.loop.n_states)
        return math.sqrt(rho) * np.linalg.solve(chol.T, ball.T).T

    def sampled_level(
        self, samples: int, seed: int, rho_max: float = 1e6
    ) -> LevelEstimate:
        """:func:`sampled_level` of this ``V`` from ``rho_max``."""
        return sampled_level(self.value, self.rate, self.sample, rho_max, samples, seed)

    def terminal_matrix(self) -> Array:
        """``T`` with ``V = (X − X*)ᵀ T (X − X*)`` in closed-loop states."""
        scaled = self.loop.z_of_x / self.scale[:, None]
        return scaled.T @ self.P @ scaled


def quadratic_lyapunov(
    loop: BatchedLoop, scaling: Scaling | None = None
) -> QuadraticLyapunov:
    """The linearisation's quadratic Lyapunov function (``A_wᵀ P + P A_w = −I``).

    Raises:
        ValueError: If the linearisation is not Hurwitz (no such ``P``).
    """
    scaling = scaling or Scaling()
    change = loop.z_of_x / scaling.of(loop)[:, None]  # w = change · (X − X*)
    a_w = change @ loop.jacobian() @ np.linalg.inv(change)
    eigenvalues = np.linalg.eigvals(a_w)
    if np.max(eigenvalues.real) >= 0.0:
        raise ValueError(
            "the closed loop's linearisation is not Hurwitz (largest real part "
            f"{np.max(eigenvalues.real):.3g} 1/s): no quadratic Lyapunov function"
        )
    p = solve_continuous_lyapunov(a_w.T, -np.eye(loop.n_states))
    return QuadraticLyapunov(loop, scaling, 0.5 * (p + p.T), a_w)


@dataclass
class PaperLyapunov:
    """The paper's ``V(z) = zᵀ B(y) z`` (sketch of proof of Theorem 1), in SI ``z``.

    ``B`` as printed, with ``−1`` and ``1/K_ci`` read as ``−I`` and ``K_ci⁻¹``
    (2 × 2 blocks) and ``y = x̃₁ + q_ref``. Its blocks mix units (N·m/rad next
    to kg·m²), as the paper's conditions do.
    """

    loop: ClosedLoop
    scaling: Scaling

    def matrix(self, q_d: Array) -> Array:
        """``B(y)`` for distal angles ``q_d`` ``(N,)`` → ``(N, 10, 10)``."""
        loop = self.loop
        q = np.stack([np.zeros_like(q_d), q_d], axis=-1)
        mass = loop.model.mass_matrix(q)
        n = np.shape(q_d)[0]
        b = np.zeros((n, 10, 10))
        eye = np.eye(2)
        b[:, 0:2, 0:2] = np.diag(loop.K_cp + loop.params.damping + loop.K_cd)
        b[:, 0:2, 2:4] = b[:, 2:4, 0:2] = mass
        b[:, 2:4, 2:4] = mass
        b[:, 4:6, 4:6] = np.diag(loop.K_op)
        b[:, 6:8, 6:8] = mass
        b[:, 0:2, 8:10] = b[:, 8:10, 0:2] = -eye
        with np.errstate(divide="ignore"):
            b[:, 8:10, 8:10] = np.diag(1.0 / loop.K_ci)
        return b

    def smallest_eigenvalue(self, q_d: Array) -> Array:
        """``λ_min(B(y))`` at distal angles ``q_d``."""
        return np.linalg.eigvalsh(self.matrix(np.asarray(q_d, dtype=np.float64)))[:, 0]

    @property
    def scale(self) -> Array:
        """The scale of each column of ``z``."""
        return self.scaling.of(self.loop)

    def _z_of_w(self, w: Array) -> Array:
        return np.asarray(w) * self.scale

    def value(self, w: Array) -> Array:
        """``V`` of scaled points ``(N, N_CLOSED_LOOP)``."""
        z = self._z_of_w(w)
        q_d = z[:, 1] + self.loop.equilibrium()[1]
        return np.einsum("ni,nij,nj->n", z, self.matrix(q_d), z)

    def rate(self, w: Array) -> Array:
        """``V̇ = 2 zᵀ B ż + zᵀ (∂B/∂q_d · q̇_d) z`` along the closed loop."""
        z = self._z_of_w(w)
        x = self.loop.from_z(z)
        zdot = self.loop.z_rates(x)
        b = self.matrix(x[:, 1])
        dm = self.loop.model.mass_matrix_derivative(x[:, 0:2], x[:, 2:4])  # Ṁ
        db = np.zeros_like(b)
        db[:, 0:2, 2:4] = db[:, 2:4, 0:2] = db[:, 2:4, 2:4] = db[:, 6:8, 6:8] = dm
        return 2.0 * np.einsum("ni,nij,nj->n", z, b, zdot) + np.einsum(
            "ni,nij,nj->n", z, db, z
        )

    def sample(self, rho: float, n: int, rng: np.random.Generator) -> Array:
        """Points of ``{V ≤ rho}``: the ellipsoid of ``B`` at the target, kept where ``V ≤ rho``."""
        b = self.matrix(np.array([self.loop.equilibrium()[1]]))[0]
        scaled_b = b * np.outer(self.scale, self.scale)
        chol = np.linalg.cholesky(scaled_b)
        ball = _sample_ball(rng, n, N_CLOSED_LOOP)
        return math.sqrt(rho) * np.linalg.solve(chol.T, ball.T).T


def paper_lyapunov(loop: ClosedLoop, scaling: Scaling | None = None) -> PaperLyapunov:
    """The paper's ``V = zᵀ B(y) z`` for ``loop``."""
    return PaperLyapunov(loop, scaling or Scaling())
