"""Theorem 1's closed loop (plant + GAC + observer) and the Python classes over the analysed loops' kernel.

:class:`BatchedLoop` is what every analysed closed loop offers (rates,
equilibrium, linearisation, state map, batched simulation) on top of the
compiled kernel of :mod:`.loop_kernel`; :class:`ClosedLoop` is the approach
loop below and :mod:`.stabilization` holds the other. :class:`LoopRuns` holds
the ends of a batch of runs; :func:`reference_rates` and
:func:`observer_reference_rates` state the same rates again in numpy, for the
tests and the benchmark.

The paper's eq. (20) in the continuous time its Theorem 1 is about: the finger
(the plant kernel's own derivative), the Grasp Approach Controller (16)–(17)
holding a fixed target, and the Nicosia–Tomei observer in the one form this
package implements (:func:`~funnelgrasp.controllers.observer.observer_rates`).
No sampling, no noise: the object of a domain-of-attraction estimate.

Closed-loop state ``X`` (length :data:`N_CLOSED_LOOP`)::

    [q_p, q_d, q̇_p, q̇_d, x̂₁_p, x̂₁_d, x̂₂_p, x̂₂_d, ε_p, ε_d]

(angles [rad], rates [rad/s], integrator [N·m]). Theorem 1's coordinates
``z = [x̃₁, x₂, z₁, z₂, ε̃]`` are ``X`` less the equilibrium ``X*`` (with
``x̃₁ = q − q_ref``, ``z₁ = x̂₁ − q``, ``z₂ = x̂₂ − q̇``, ``ε̃ = ε − ε*``):
:meth:`ClosedLoop.to_z` and :meth:`ClosedLoop.from_z` map between them.

The gains are packed into the kernel's gain columns so that a batch of closed
loops is one call. The joint torque may be bounded (``torque_bound``; Theorem 1
has none) and a constant unknown torque ``τ_e`` may act on the plant (the
observer does not know it; the equilibrium then moves, see
:meth:`ClosedLoop.equilibrium`). The integrator has no anti-windup here: the
theorem's loop has none.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from scipy.optimize import fsolve

from funnelgrasp.controllers.approach import FIG2_TARGET
from funnelgrasp.controllers.gains import TABLE_II, diagonal_gain
from funnelgrasp.funnels.loop_kernel import (
    G_KCD,
    G_KCI,
    G_KCP,
    G_KOD,
    G_KOP,
    G_MODE,
    G_TARGET,
    G_TAU_E,
    G_TORQUE_BOUND,
    MODE_APPROACH,
    N_GAINS,
    Outcome,
    rates_batch,
    simulate_approach_batch,
    simulate_stabilize_batch,
)
from funnelgrasp.plant import FingerModel, FingerParams, kernel, pack_plant_params

__all__ = [
    "N_CLOSED_LOOP",
    "STATE_NAMES",
    "BatchedLoop",
    "ClosedLoop",
    "LoopRuns",
    "Outcome",
    "observer_reference_rates",
    "reference_rates",
]

Array = npt.NDArray[np.float64]

N_CLOSED_LOOP = 10
STATE_NAMES = (
    "q_p",
    "q_d",
    "qdot_p",
    "qdot_d",
    "q_hat_p",
    "q_hat_d",
    "qdot_hat_p",
    "qdot_hat_d",
    "integrator_p",
    "integrator_d",
)

#: the linear part of X ↦ z: z₁ = x̂₁ − q and z₂ = x̂₂ − q̇ (the rest as they are)
Z_OF_X = np.eye(N_CLOSED_LOOP)
Z_OF_X[4:8, 0:4] = -np.eye(4)


class LoopRuns(NamedTuple):
    """The ends of a batch of closed-loop runs (:meth:`BatchedLoop.simulate`).

    Attributes:
        x_end: Final closed-loop states ``(N, n_states)``.
        outcome: :class:`Outcome` code of each run ``(N,)``.
        steps: RK4 steps each run took ``(N,)``.
    """

    x_end: Array
    outcome: npt.NDArray[np.int64]
    steps: npt.NDArray[np.int64]

    @property
    def converged(self) -> npt.NDArray[np.bool_]:
        """Which runs entered the terminal set."""
        return self.outcome == Outcome.CONVERGED

    @property
    def diverged(self) -> npt.NDArray[np.bool_]:
        """Which runs diverged."""
        return self.outcome == Outcome.DIVERGED


#: [rad/s] a rate or velocity estimate beyond this is divergence
MAX_RATE = kernel.MAX_RATE
#: [N·m] an integrator beyond this is divergence
MAX_INTEGRATOR = 1e3


class BatchedLoop(abc.ABC):
    """What every analysed closed loop offers on top of the compiled kernel.

    Subclasses set :attr:`state_names`, :attr:`units` (the :class:`Scaling`
    unit of each column of ``z``), :attr:`z_of_x` (the linear part of
    ``X ↦ z``), :attr:`limits` (``(2, n_states)``: lower and upper bounds per
    column; leaving them stops a sample as diverged), the packed
    ``gains`` and ``packed_params``, and :meth:`equilibrium`.
    """

    state_names: tuple[str, ...]
    units: tuple[str, ...]
    z_of_x: Array
    limits: Array
    gains: Array
    packed_params: Array
    params: FingerParams
    model: FingerModel
    disturbance: tuple[float, float]

    @property
    def n_states(self) -> int:
        """Length of the closed-loop state ``X``."""
        return len(self.state_names)

    @abc.abstractmethod
    def equilibrium(self) -> Array:
        """The closed-loop equilibrium ``X*``."""

    @abc.abstractmethod
    def config(self) -> dict[str, object]:
        """The loop's gains and settings, for the JSON records."""

    def _pack_gains(
        self, controller: tuple[tuple[int, str, str], ...], mode: int
    ) -> None:
        """Validate into :attr:`gains` the controller's gains, the observer's and ``τ_e``.

        Args:
            controller: ``(column, attribute, unit)`` of each controller gain
                (diagonal, non-negative); the observer's ``K_od`` and ``K_op``
                (positive) and the ``disturbance`` are every loop's.
            mode: ``MODE_*`` of the loop.
        """
        self.gains = np.zeros(N_GAINS)
        gains = [(column, name, unit, False) for column, name, unit in controller]
        gains += [(G_KOD, "K_od", "1/s", True), (G_KOP, "K_op", "N·m/rad", True)]
        for column, name, unit, positive in gains:
            value = diagonal_gain(name, getattr(self, name), unit, positive=positive)
            setattr(self, name, value)
            self.gains[column : column + 2] = value
        disturbance = np.asarray(self.disturbance, dtype=np.float64)
        if disturbance.shape != (2,) or not np.all(np.isfinite(disturbance)):
            raise ValueError(
                f"disturbance must be 2 finite torques [N·m], got {self.disturbance!r}"
            )
        self.gains[G_TAU_E : G_TAU_E + 2] = disturbance
        self.gains[G_MODE] = mode

    def _states(self, x: npt.ArrayLike, name: str) -> Array:
        states = np.ascontiguousarray(np.atleast_2d(x), dtype=np.float64)
        if states.ndim != 2 or states.shape[-1] != self.n_states:
            raise ValueError(
                f"{name} must have {self.n_states} columns {self.state_names}, "
                f"got shape {states.shape}"
            )
        return states

    def rates(self, x: npt.ArrayLike) -> Array:
        """``Ẋ`` at states ``x`` ``(N, n_states)`` (or one state), from the compiled kernel."""
        states = self._states(x, "x")
        out = np.empty_like(states)
        rates_batch(states, self.gains, self.packed_params, out)
        return out if np.ndim(x) > 1 else out[0]

    def z_rates(self, x: npt.ArrayLike) -> Array:
        """``ż`` at closed-loop states ``x`` (``z`` is affine in ``X``)."""
        return self.rates(np.atleast_2d(x)) @ self.z_of_x.T

    def _solve_equilibrium(self, guess: Array) -> Array:
        """:func:`scipy.optimize.fsolve` on ``Ẋ = 0`` from ``guess``.

        Raises:
            RuntimeError: If the solver does not converge.
        """
        solution, _, flag, message = fsolve(
            self.rates, guess, full_output=True, xtol=1e-13
        )
        if flag != 1 or np.max(np.abs(self.rates(solution))) > 1e-8:
            raise RuntimeError(f"no closed-loop equilibrium found: {message}")
        return solution

    def jacobian(self, step: float = 1e-6) -> Array:
        """``∂Ẋ/∂X`` at the equilibrium, by central differences."""
        x_star = self.equilibrium()
        n = self.n_states
        probes = np.repeat(x_star[None, :], 2 * n, axis=0)
        for k in range(n):
            probes[2 * k, k] += step
            probes[2 * k + 1, k] -= step
        values = self.rates(probes)
        return ((values[0::2] - values[1::2]) / (2.0 * step)).T

    def to_z(self, x: npt.ArrayLike) -> Array:
        """Theorem 1's ``z`` of closed-loop states (``X − X*`` with the estimates as errors)."""
        return (np.asarray(x, dtype=np.float64) - self.equilibrium()) @ self.z_of_x.T

    def from_z(self, z: npt.ArrayLike) -> Array:
        """Closed-loop states of ``z`` (the inverse of :meth:`to_z`)."""
        return (
            np.asarray(z, dtype=np.float64) @ np.linalg.inv(self.z_of_x).T
            + self.equilibrium()
        )

    def simulate(
        self,
        x0: npt.ArrayLike,
        horizon: float,
        dt: float = 1e-5,
        terminal: npt.ArrayLike | None = None,
        rho: float | None = None,
        check_every: int = 100,
    ) -> LoopRuns:
        """Batched RK4 from ``x0`` ``(N, n_states)`` until the terminal set, divergence or ``horizon``.

        Args:
            x0: Initial closed-loop states.
            horizon: Longest simulated time [s].
            dt: RK4 step [s] (1e-5: 100 kHz).
            terminal: ``T`` of the terminal set ``(X − X*)ᵀ T (X − X*) ≤ rho``;
                ``None`` (with ``rho``) runs every sample to the horizon.
            rho: The terminal set's level.
            check_every: Steps between terminal-set checks.

        Raises:
            ValueError: On a non-positive ``dt`` or ``horizon``, or ``terminal``
                given without ``rho`` (or the reverse).
        """
        states = self._states(x0, "x0")
        if not (dt > 0 and horizon > 0):
            raise ValueError(
                f"dt and horizon must be positive [s], got {dt!r}, {horizon!r}"
            )
        return self._integrate(
            states,
            self.equilibrium(),
            terminal,
            rho,
            math.ceil(horizon / dt - 1e-9),
            dt,
            check_every,
        )

    def _integrate(
        self,
        states: Array,
        x_star: Array,
        terminal: npt.ArrayLike | None,
        rho: float | None,
        max_steps: int,
        dt: float,
        check_every: int,
    ) -> LoopRuns:
        """The loop's simulation kernel (:mod:`.loop_kernel`'s ``simulate_*_batch``) on checked ``states`` around ``x_star``."""
        if (terminal is None) != (rho is None):
            raise ValueError(
                "terminal and rho must be given together (or neither: run to the "
                f"horizon), got terminal={terminal!r}, rho={rho!r}"
            )
        if terminal is None:  # a level below every value: no run ever enters
            terminal, rho = np.zeros((self.n_states,) * 2), -1.0
        terminal = np.ascontiguousarray(terminal, dtype=np.float64)
        x_end = np.empty_like(states)
        outcome = np.empty(states.shape[0], dtype=np.int64)
        steps = np.empty(states.shape[0], dtype=np.int64)
        approach = self.gains[G_MODE] == MODE_APPROACH
        simulate = simulate_approach_batch if approach else simulate_stabilize_batch
        simulate(
            states,
            self.gains,
            self.packed_params,
            float(dt),
            int(max_steps),
            int(check_every),
            np.ascontiguousarray(x_star, dtype=np.float64),
            terminal,
            float(rho),
            self.limits,
            x_end,
            outcome,
            steps,
        )
        return LoopRuns(x_end, outcome, steps)


@dataclass
class ClosedLoop(BatchedLoop):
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
    target: tuple[float, float] = FIG2_TARGET
    K_cp: npt.ArrayLike = TABLE_II.K_cp
    K_cd: npt.ArrayLike = TABLE_II.K_cd
    K_ci: npt.ArrayLike = TABLE_II.K_ci
    K_od: npt.ArrayLike = TABLE_II.K_od
    K_op: npt.ArrayLike = TABLE_II.K_op
    disturbance: tuple[float, float] = (0.0, 0.0)
    torque_bound: float = math.inf

    state_names = STATE_NAMES
    units = (
        ("angle",) * 2
        + ("rate",) * 2
        + ("angle",) * 2
        + ("rate",) * 2
        + ("torque",) * 2
    )
    z_of_x = Z_OF_X
    limits = np.array([-1.0, 1.0])[:, None] * np.array(
        [kernel.MAX_ANGLE] * 2
        + [MAX_RATE] * 2
        + [kernel.MAX_ANGLE] * 2
        + [MAX_RATE] * 2
        + [MAX_INTEGRATOR] * 2
    )

    def __post_init__(self) -> None:
        """Validate and pack the gains."""
        self._pack_gains(
            (
                (G_KCP, "K_cp", "N·m/rad"),
                (G_KCD, "K_cd", "N·m·s/rad"),
                (G_KCI, "K_ci", "N·m/(rad·s)"),
            ),
            MODE_APPROACH,
        )
        target = np.asarray(self.target, dtype=np.float64)
        if target.shape != (2,) or not np.all(np.isfinite(target)):
            raise ValueError(
                f"target must be 2 finite angles [rad], got {self.target!r}"
            )
        if not (self.torque_bound > 0):
            raise ValueError(
                f"torque_bound must be positive [N·m] (inf: none), got {self.torque_bound!r}"
            )
        self.gains[G_TARGET : G_TARGET + 2] = target
        self.gains[G_TORQUE_BOUND] = self.torque_bound
        self.model = FingerModel(self.params)
        self.packed_params = pack_plant_params(self.params)[None, :]
        self._equilibrium: Array | None = None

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
            self._equilibrium = self._solve_equilibrium(guess)
        return self._equilibrium.copy()

    def config(self) -> dict[str, object]:
        """The gains and settings, for the JSON records."""
        return {
            "loop": "approach",
            "target": list(self.target),
            "K_cp": self.K_cp.tolist(),
            "K_cd": self.K_cd.tolist(),
            "K_ci": self.K_ci.tolist(),
            "K_od": self.K_od.tolist(),
            "K_op": self.K_op.tolist(),
            "disturbance": list(self.disturbance),
            # JSON has no infinity: null is "unbounded" (Theorem 1's loop)
            "torque_bound": None
            if math.isinf(self.torque_bound)
            else self.torque_bound,
        }


def reference_rates(loop: ClosedLoop, x: npt.ArrayLike) -> Array:
    """``Ẋ`` of one state ``(N_CLOSED_LOOP,)`` written out in numpy on :class:`FingerModel`.

    An independent statement of the same closed loop, for tests and for the
    ``solve_ivp`` reference of the benchmark.
    """
    x = np.asarray(x, dtype=np.float64)
    model = loop.model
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
    return np.concatenate(
        [
            qdot,
            qddot,
            *observer_reference_rates(loop, q, q_hat, qdot_hat, tau),
            -loop.K_ci * error,
        ]
    )


def observer_reference_rates(
    loop: BatchedLoop, q: Array, q_hat: Array, qdot_hat: Array, torque: Array
) -> tuple[Array, Array]:
    """``(dx̂₁/dt, dx̂₂/dt)`` of the observer in numpy, knowing the joint ``torque`` [N·m].

    The reference statements' observer (the kernels call
    :func:`~funnelgrasp.controllers.observer.observer_rates`).
    """
    model = loop.model
    innovation = q - q_hat
    observer_force = (
        torque
        - model.coriolis_matrix(q, qdot_hat) @ qdot_hat
        - loop.params.damping * qdot_hat
        - model.spring_torque(q)
        + loop.K_op * innovation
    )
    return (
        qdot_hat + loop.K_od * innovation,
        np.linalg.solve(model.mass_matrix(q), observer_force),
    )
