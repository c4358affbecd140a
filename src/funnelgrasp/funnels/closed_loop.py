"""The closed loop of Theorem 1 as one compiled, batched kernel: plant + GAC + observer.

The paper's eq. (20) in the continuous time its Theorem 1 is about: the finger
(the plant kernel's own derivative), the Grasp Approach Controller (16)–(17)
holding a fixed target, and the Nicosia–Tomei observer in the one form this
package implements (:func:`~funnelgrasp.controllers.estimators.observer_rates`).
No sampling, no noise: the object of a domain-of-attraction estimate.

Closed-loop state ``X`` (length :data:`N_CLOSED_LOOP`)::

    [q_p, q_d, q̇_p, q̇_d, x̂₁_p, x̂₁_d, x̂₂_p, x̂₂_d, ε_p, ε_d]

(angles [rad], rates [rad/s], integrator [N·m]). Theorem 1's coordinates
``z = [x̃₁, x₂, z₁, z₂, ε̃]`` are ``X`` less the equilibrium ``X*`` (with
``x̃₁ = q − q_ref``, ``z₁ = x̂₁ − q``, ``z₂ = x̂₂ − q̇``, ``ε̃ = ε − ε*``):
:meth:`ClosedLoop.to_z` and :meth:`ClosedLoop.from_z` map between them.

Gains travel in one float array (columns ``G_*``) so that a batch of closed
loops is one call. The joint torque may be bounded (``torque_bound``; Theorem 1
has none) and a constant unknown torque ``τ_e`` may act on the plant (the
observer does not know it; the equilibrium then moves, see
:meth:`ClosedLoop.equilibrium`). The integrator has no anti-windup here: the
theorem's loop has none.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np
import numpy.typing as npt
from scipy.optimize import fsolve

from funnelgrasp.controllers.estimators import observer_rates
from funnelgrasp.controllers.gains import diagonal_gain
from funnelgrasp.plant import FingerModel, FingerParams, kernel, pack_plant_params

__all__ = [
    "N_CLOSED_LOOP",
    "OUTCOME_CONVERGED",
    "OUTCOME_DIVERGED",
    "OUTCOME_UNDECIDED",
    "STATE_NAMES",
    "ClosedLoop",
    "reference_rates",
]

Array = npt.NDArray[np.float64]

N_CLOSED_LOOP = 10
STATE_NAMES = (
    "q_p", "q_d", "qdot_p", "qdot_d", "q_hat_p", "q_hat_d", "qdot_hat_p",
    "qdot_hat_d", "integrator_p", "integrator_d",
)  # fmt: skip
# gain columns (each pair: proximal, distal)
G_KCP, G_KCD, G_KCI, G_KOD, G_KOP, G_TARGET, G_TAU_E = 0, 2, 4, 6, 8, 10, 12
G_TORQUE_BOUND = 14
N_GAINS = 15

#: the linear part of X ↦ z: z₁ = x̂₁ − q and z₂ = x̂₂ − q̇ (the rest as they are)
Z_OF_X = np.eye(N_CLOSED_LOOP)
Z_OF_X[4:8, 0:4] = -np.eye(4)

OUTCOME_UNDECIDED, OUTCOME_CONVERGED, OUTCOME_DIVERGED = 0, 1, 2
#: [rad/s] a rate or velocity estimate beyond this is divergence
MAX_RATE = kernel.MAX_RATE
#: [N·m] an integrator beyond this is divergence
MAX_INTEGRATOR = 1e3


@numba.njit(cache=True, inline="always")
def _rates(x, g, p, row, u, i):
    """``Ẋ`` of sample ``i`` as a 10-tuple; ``u[i]`` (zeroed) is scratch for the plant's input."""
    q_p, q_d, v_p, v_d = x[0], x[1], x[2], x[3]
    cos_p, sin_p = math.cos(q_p), math.sin(q_p)
    cos_d, sin_d = math.cos(q_d), math.sin(q_d)
    # GAC (16)-(17): elasticity compensation + PID on the measured angles and x̂₂
    error_p = q_p - g[G_TARGET]
    error_d = q_d - g[G_TARGET + 1]
    tau_p = (p[row, kernel.P_K_P] * (q_p - p[row, kernel.P_Q_P0])
             - g[G_KCP] * error_p - g[G_KCD] * x[6] + x[8])  # fmt: skip
    tau_d = (p[row, kernel.P_K_D] * (q_d - p[row, kernel.P_Q_D0])
             - g[G_KCP + 1] * error_d - g[G_KCD + 1] * x[7] + x[9])  # fmt: skip
    bound = g[G_TORQUE_BOUND]
    tau_p = min(max(tau_p, -bound), bound)
    tau_d = min(max(tau_d, -bound), bound)
    # the plant, through the plant kernel's own derivative (free motion; the
    # callers zero u, so only the joint torques are written)
    u[i, 1] = tau_p + g[G_TAU_E]
    u[i, 2] = tau_d + g[G_TAU_E + 1]
    _, _, a_p, a_d, _, _ = kernel._derivative(
        0.0, q_p, q_d, v_p, v_d, 0.0, 0.0, cos_p, sin_p, cos_d, sin_d, u, i, p, row,
        False, False, False)  # fmt: skip
    # the observer measures y = q and knows the applied torque (no contact here)
    m11, m12, m22, hh = kernel.mass_terms(p, row, cos_d, sin_d)
    o0, o1, o2, o3 = observer_rates(
        p, row, m11, m12, m22, hh, q_p, q_d, tau_p, tau_d, g[G_KOD], g[G_KOD + 1],
        g[G_KOP], g[G_KOP + 1], x[4], x[5], x[6], x[7])  # fmt: skip
    return (v_p, v_d, a_p, a_d, o0, o1, o2, o3, -g[G_KCI] * error_p,
            -g[G_KCI + 1] * error_d)  # fmt: skip


@numba.njit(cache=True)
def rates_batch(x, g, p, out):
    """``Ẋ`` of every row of ``x`` ``(N, 10)`` into ``out`` (gains ``g`` ``(N_GAINS,)``)."""
    u = np.zeros((x.shape[0], kernel.N_INPUTS))
    for i in range(x.shape[0]):
        row = i if p.shape[0] > 1 else 0
        r = _rates(x[i], g, p, row, u, i)
        for k in range(N_CLOSED_LOOP):
            out[i, k] = r[k]


@numba.njit(cache=True, inline="always")
def _finite(s):
    """Whether a state is within the divergence bounds (NaN is not)."""
    return (
        abs(s[0]) < kernel.MAX_ANGLE and abs(s[1]) < kernel.MAX_ANGLE
        and abs(s[2]) < MAX_RATE and abs(s[3]) < MAX_RATE
        and abs(s[4]) < kernel.MAX_ANGLE and abs(s[5]) < kernel.MAX_ANGLE
        and abs(s[6]) < MAX_RATE and abs(s[7]) < MAX_RATE
        and abs(s[8]) < MAX_INTEGRATOR and abs(s[9]) < MAX_INTEGRATOR
    )  # fmt: skip


@numba.njit(cache=True, inline="always")
def _in_terminal_set(s, x_star, terminal, rho):
    value = 0.0
    for a in range(N_CLOSED_LOOP):
        da = s[a] - x_star[a]
        row = 0.0
        for b in range(N_CLOSED_LOOP):
            row += terminal[a, b] * (s[b] - x_star[b])
        value += da * row
    return value <= rho


@numba.njit(cache=True, parallel=True, nogil=True)
def simulate_batch(x0, g, p, dt, max_steps, check_every, x_star, terminal, rho,
                   x_end, outcome, steps):  # fmt: skip
    """RK4 from every row of ``x0`` until it enters the terminal set, diverges, or times out.

    The terminal set is ``{X : (X − X*)ᵀ T (X − X*) ≤ rho}``, checked every
    ``check_every`` steps. Writes the final state, the outcome
    (``OUTCOME_*``) and the number of steps taken.
    """
    n = x0.shape[0]
    u = np.zeros((n, kernel.N_INPUTS))
    for j in numba.prange(n):
        i = np.int64(j)
        row = i if p.shape[0] > 1 else 0
        s = np.empty(N_CLOSED_LOOP)
        stage = np.empty(N_CLOSED_LOOP)
        total = np.zeros(N_CLOSED_LOOP)
        for k in range(N_CLOSED_LOOP):
            s[k] = x0[i, k]
        result = OUTCOME_UNDECIDED
        taken = 0
        if _in_terminal_set(s, x_star, terminal, rho):
            result = OUTCOME_CONVERGED
        while result == OUTCOME_UNDECIDED and taken < max_steps:
            k1 = _rates(s, g, p, row, u, i)
            for k in range(N_CLOSED_LOOP):
                total[k] = k1[k]
                stage[k] = s[k] + 0.5 * dt * k1[k]
            k2 = _rates(stage, g, p, row, u, i)
            for k in range(N_CLOSED_LOOP):
                total[k] += 2.0 * k2[k]
                stage[k] = s[k] + 0.5 * dt * k2[k]
            k3 = _rates(stage, g, p, row, u, i)
            for k in range(N_CLOSED_LOOP):
                total[k] += 2.0 * k3[k]
                stage[k] = s[k] + dt * k3[k]
            k4 = _rates(stage, g, p, row, u, i)
            for k in range(N_CLOSED_LOOP):
                s[k] += dt / 6.0 * (total[k] + k4[k])
            taken += 1
            if not _finite(s):  # NaN fails every comparison too
                result = OUTCOME_DIVERGED
            elif taken % check_every == 0 and _in_terminal_set(
                s, x_star, terminal, rho
            ):
                result = OUTCOME_CONVERGED
        for k in range(N_CLOSED_LOOP):
            x_end[i, k] = s[k]
        outcome[i] = result
        steps[i] = taken


@dataclass
class ClosedLoop:
    """The GAC + observer closed loop of Theorem 1 holding a fixed target.

    Args:
        params: The finger.
        target: ``q_ref`` [rad], ``(2,)``.
        K_cp: Proportional gain [N·m/rad] (Table II: 5.8).
        K_cd: Damping gain [N·m·s/rad] (Table II: 0.03).
        K_ci: Integral gain [N·m/(rad·s)] (Table II: 1).
        K_od: Observer position-injection gain [1/s] (Table II: 500).
        K_op: Observer velocity-injection gain [N·m/rad] (Table II: 5.8).
        disturbance: Constant unknown joint torque ``τ_e`` [N·m], ``(2,)``.
        torque_bound: Joint-torque bound [N·m]; ``inf`` (Theorem 1) by default.
    """

    params: FingerParams = field(default_factory=FingerParams)
    target: tuple[float, float] = (math.pi / 4, math.pi / 2)
    K_cp: npt.ArrayLike = 5.8
    K_cd: npt.ArrayLike = 0.03
    K_ci: npt.ArrayLike = 1.0
    K_od: npt.ArrayLike = 500.0
    K_op: npt.ArrayLike = 5.8
    disturbance: tuple[float, float] = (0.0, 0.0)
    torque_bound: float = math.inf

    def __post_init__(self) -> None:
        """Validate and pack the gains."""
        self.gains = np.zeros(N_GAINS)
        for column, name, unit, positive in (
            (G_KCP, "K_cp", "N·m/rad", False),
            (G_KCD, "K_cd", "N·m·s/rad", False),
            (G_KCI, "K_ci", "N·m/(rad·s)", False),
            (G_KOD, "K_od", "1/s", True),
            (G_KOP, "K_op", "N·m/rad", True),
        ):
            value = diagonal_gain(name, getattr(self, name), unit, positive=positive)
            setattr(self, name, value)
            self.gains[column : column + 2] = value
        target = np.asarray(self.target, dtype=np.float64)
        if target.shape != (2,) or not np.all(np.isfinite(target)):
            raise ValueError(
                f"target must be 2 finite angles [rad], got {self.target!r}"
            )
        disturbance = np.asarray(self.disturbance, dtype=np.float64)
        if disturbance.shape != (2,) or not np.all(np.isfinite(disturbance)):
            raise ValueError(
                f"disturbance must be 2 finite torques [N·m], got {self.disturbance!r}"
            )
        if not (self.torque_bound > 0):
            raise ValueError(
                f"torque_bound must be positive [N·m] (inf: none), got {self.torque_bound!r}"
            )
        self.gains[G_TARGET : G_TARGET + 2] = target
        self.gains[G_TAU_E : G_TAU_E + 2] = disturbance
        self.gains[G_TORQUE_BOUND] = self.torque_bound
        self.model = FingerModel(self.params)
        self.packed_params = pack_plant_params(self.params)[None, :]
        self._equilibrium: Array | None = None

    def rates(self, x: npt.ArrayLike) -> Array:
        """``Ẋ`` at states ``x`` ``(N, 10)`` (or ``(10,)``), from the compiled kernel."""
        states = np.ascontiguousarray(np.atleast_2d(x), dtype=np.float64)
        if states.shape[-1] != N_CLOSED_LOOP:
            raise ValueError(
                f"x must have {N_CLOSED_LOOP} columns {STATE_NAMES}, got shape {states.shape}"
            )
        out = np.empty_like(states)
        rates_batch(states, self.gains, self.packed_params, out)
        return out if np.ndim(x) > 1 else out[0]

    def z_rates(self, x: npt.ArrayLike) -> Array:
        """``ż`` at closed-loop states ``x`` ``(N, 10)`` (``z`` is affine in ``X``)."""
        return self.rates(np.atleast_2d(x)) @ Z_OF_X.T

    def equilibrium(self) -> Array:
        """The closed-loop equilibrium ``X*``, solved numerically from the nominal one.

        Without a disturbance it is the target at rest, a perfect estimate and a
        zero integrator. A constant ``τ_e`` biases the velocity estimate at rest
        and the integrator holds what the observer's bias asks for
        (docs/paper-deviations.md §7); :func:`scipy.optimize.fsolve` finds it.

        Raises:
            RuntimeError: If the solver does not converge.
        """
        if self._equilibrium is None:
            guess = np.zeros(N_CLOSED_LOOP)
            guess[0:2] = guess[4:6] = self.gains[G_TARGET : G_TARGET + 2]
            guess[8:10] = -self.gains[G_TAU_E : G_TAU_E + 2]
            solution, _, flag, message = fsolve(
                self.rates, guess, full_output=True, xtol=1e-13
            )
            if flag != 1 or np.max(np.abs(self.rates(solution))) > 1e-8:
                raise RuntimeError(f"no closed-loop equilibrium found: {message}")
            self._equilibrium = solution
        return self._equilibrium.copy()

    def jacobian(self, step: float = 1e-6) -> Array:
        """``∂Ẋ/∂X`` at the equilibrium, by central differences (10 × 10)."""
        x_star = self.equilibrium()
        probes = np.repeat(x_star[None, :], 2 * N_CLOSED_LOOP, axis=0)
        for k in range(N_CLOSED_LOOP):
            probes[2 * k, k] += step
            probes[2 * k + 1, k] -= step
        values = self.rates(probes)
        return ((values[0::2] - values[1::2]) / (2.0 * step)).T

    def to_z(self, x: npt.ArrayLike) -> Array:
        """Theorem 1's ``z`` of closed-loop states (see the module docstring)."""
        return (np.asarray(x, dtype=np.float64) - self.equilibrium()) @ Z_OF_X.T

    def from_z(self, z: npt.ArrayLike) -> Array:
        """Closed-loop states of Theorem 1's ``z`` (the inverse of :meth:`to_z`)."""
        return (
            np.asarray(z, dtype=np.float64) @ np.linalg.inv(Z_OF_X).T
            + self.equilibrium()
        )

    def simulate(
        self,
        x0: npt.ArrayLike,
        terminal: npt.ArrayLike,
        rho: float,
        horizon: float,
        dt: float = 1e-5,
        check_every: int = 100,
    ) -> tuple[Array, npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        """Batched RK4 from ``x0`` ``(N, 10)`` until the terminal set, divergence or ``horizon``.

        Args:
            x0: Initial closed-loop states.
            terminal: ``T`` of the terminal set ``(X − X*)ᵀ T (X − X*) ≤ rho``.
            rho: Its level.
            horizon: Longest simulated time [s].
            dt: RK4 step [s] (1e-5: 100 kHz).
            check_every: Steps between terminal-set checks.

        Returns:
            ``(x_end, outcome, steps)``: final states, ``OUTCOME_*`` codes, steps taken.
        """
        states = np.ascontiguousarray(np.atleast_2d(x0), dtype=np.float64)
        if states.shape[-1] != N_CLOSED_LOOP:
            raise ValueError(
                f"x0 must have {N_CLOSED_LOOP} columns, got {states.shape}"
            )
        if not (dt > 0 and horizon > 0):
            raise ValueError(
                f"dt and horizon must be positive [s], got {dt!r}, {horizon!r}"
            )
        terminal = np.ascontiguousarray(terminal, dtype=np.float64)
        x_end = np.empty_like(states)
        outcome = np.empty(states.shape[0], dtype=np.int64)
        steps = np.empty(states.shape[0], dtype=np.int64)
        simulate_batch(
            states, self.gains, self.packed_params, float(dt),
            math.ceil(horizon / dt - 1e-9), int(check_every), self.equilibrium(),
            terminal, float(rho), x_end, outcome, steps,
        )  # fmt: skip
        return x_end, outcome, steps


def reference_rates(loop: ClosedLoop, x: npt.ArrayLike) -> Array:
    """``Ẋ`` of one state ``(10,)`` written out in numpy on :class:`FingerModel`.

    An independent statement of the same closed loop, for tests and for the
    ``solve_ivp`` reference of the benchmark.
    """
    x = np.asarray(x, dtype=np.float64)
    params, model = loop.params, loop.model
    q, qdot, q_hat, qdot_hat, integrator = x[0:2], x[2:4], x[4:6], x[6:8], x[8:10]
    target = np.asarray(loop.target, dtype=np.float64)
    spring = model.spring_torque(q)
    error = q - target
    tau = np.clip(
        spring - loop.K_cp * error - loop.K_cd * qdot_hat + integrator,
        -loop.torque_bound,
        loop.torque_bound,
    )
    qddot = model.forward_dynamics(q, qdot, tau + np.asarray(loop.disturbance))
    mass = model.mass_matrix(q)
    innovation = q - q_hat
    observer_force = (
        tau
        - model.coriolis_matrix(q, qdot_hat) @ qdot_hat
        - params.damping * qdot_hat
        - spring
        + loop.K_op * innovation
    )
    return np.concatenate(
        [
            qdot,
            qddot,
            qdot_hat + loop.K_od * innovation,
            np.linalg.solve(mass, observer_force),
            -loop.K_ci * error,
        ]
    )
