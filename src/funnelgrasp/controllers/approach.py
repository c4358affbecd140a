"""The Grasp Approach Controller (GAC), eqs. (16)–(17) of the paper."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers.base import Feedback, PIDController
from funnelgrasp.controllers.estimators import NonlinearObserver, VelocityEstimator
from funnelgrasp.controllers.gains import TABLE_II, diagonal_gain, scalar_gain
from funnelgrasp.controllers.reference import MinimumJerkReference, RampReference
from funnelgrasp.plant import FingerParams
from funnelgrasp.sim.closed_loop import Measurement

__all__ = ["FIG2_TARGET", "GraspApproachController", "approach_law"]

Array = npt.NDArray[np.float64]

#: [rad] the paper's Fig. 2 target pose
FIG2_TARGET = (math.pi / 4, math.pi / 2)


def approach_law(
    error: Array, velocity: Array, K_cp: Array, K_cd: Array, K_ci: Array
) -> Feedback:
    """The GAC's feedback ``−K_cp x̃₁ − K_cd x̂₂`` and its integrator's rate ``−K_ci x̃₁``."""
    return Feedback(-K_cp * error - K_cd * velocity, -K_ci * error)


class GraspApproachController(PIDController):
    """Nonlinear PID with elasticity compensation tracking a minimum-jerk move.

    ``τ₁ = K (y − q_rest) − K_cp x̃₁ − K_cd x̂₂ + ε₁``, ``dε₁/dt = −K_ci x̃₁``
    with ``x̃₁ = y − q_ref(t)`` (eqs. 16–17 as printed: the damping acts on the
    estimated velocity, not on the velocity error). ``q_ref`` moves from the
    first measured pose (or ``start``) to ``target`` in ``duration`` seconds
    with minimum jerk and then holds, or, given ``speed``, along a straight
    ramp at that constant speed (a close whose impact is bounded,
    :mod:`~.impact`). Gains are diagonal; Table II's by default.

    At the closed-loop equilibrium the integrator holds whatever constant torque
    ``τ_u`` the model does not know (a disturbance ``τ_e``, the part of the
    contact torque the measured-force model misses). With measured velocities
    that is ``ε₁* = −τ_u``; with the observer, ``τ_u`` also biases the velocity
    estimate at rest, ``x̂₂* = −(D + K_op/K_od)⁻¹ τ_u`` (its linearised steady
    state), and ``ε₁* = −τ_u + K_cd x̂₂*``
    (:meth:`integrator_equilibrium`). The position error still goes to zero.

    Args:
        params: The finger.
        target: Target pose [rad], ``(2,)`` or ``(N, 2)``.
        duration: Length of the move [s] (the minimum-jerk move).
        start: Start pose [rad]; the first measurement if ``None``.
        speed: If given, the reference ramps to ``target`` at this constant
            speed [rad/s] instead (``duration`` is then unused).
        K_cp: Proportional gain [N·m/rad].
        K_cd: Damping gain [N·m·s/rad].
        K_ci: Integral gain [N·m/(rad·s)].
        estimator: ``"observer"`` (Nicosia–Tomei, Table II gains), ``"numdiff"``
            or an estimator object.
        action_mode: ``"joint_torque"`` (the paper's) or ``"tendon"``.
        action_bound: Actuator bound [N·m or N]; the environment's by default.
        integrator_limit: Anti-windup clamp of ``ε₁`` [N·m].
    """

    def __init__(
        self,
        params: FingerParams | None = None,
        target: npt.ArrayLike = FIG2_TARGET,
        duration: float = 1.0,
        start: npt.ArrayLike | None = None,
        K_cp: npt.ArrayLike = TABLE_II.K_cp,
        K_cd: npt.ArrayLike = TABLE_II.K_cd,
        K_ci: npt.ArrayLike = TABLE_II.K_ci,
        estimator: str | VelocityEstimator = "observer",
        action_mode: str = "joint_torque",
        action_bound: float | None = None,
        integrator_limit: float = 1.0,
        speed: float | None = None,
    ) -> None:
        """Validate the gains and the reference."""
        super().__init__(params, estimator, action_mode, action_bound, integrator_limit)
        self.K_cp = diagonal_gain("K_cp", K_cp, "N·m/rad")
        self.K_cd = diagonal_gain("K_cd", K_cd, "N·m·s/rad")
        self.K_ci = diagonal_gain("K_ci", K_ci, "N·m/(rad·s)")
        self.target = np.asarray(target, dtype=np.float64)
        if self.target.shape[-1:] != (2,) or not np.all(np.isfinite(self.target)):
            raise ValueError(
                f"target must be finite with shape (2,) or (N, 2) [rad], got {target!r}"
            )
        self.duration = scalar_gain("duration", duration, "s")
        self.start = None if start is None else np.asarray(start, dtype=np.float64)
        self.speed = None if speed is None else scalar_gain("speed", speed, "rad/s")
        self.reference: MinimumJerkReference | RampReference | None = None

    def _start(self, t: float, measurement: Measurement) -> None:
        start = np.atleast_2d(measurement.q) if self.start is None else self.start
        self.tracking_error = np.atleast_2d(measurement.q) - start
        if self.speed is not None:
            self.reference = RampReference(start, self.target, self.speed, t0=t)
        else:
            self.reference = MinimumJerkReference(
                start, self.target, self.duration, t0=t
            )

    def feedback(self, t: float, measurement: Measurement, velocity: Array) -> Feedback:
        """See :meth:`PIDController.feedback`."""
        if self.reference is None:  # not an assert: it must hold under python -O too
            raise RuntimeError("Call reset before update.")
        q_ref, _, _ = self.reference(t)
        error = np.atleast_2d(measurement.q) - q_ref  # x̃₁
        self.tracking_error = error
        return approach_law(error, velocity, self.K_cp, self.K_cd, self.K_ci)

    def integrator_equilibrium(self, unknown_torque: npt.ArrayLike) -> Array:
        """``ε₁*`` at rest on the target under a constant unmodelled torque ``τ_u`` [N·m].

        See the class docstring; exact for the numerical differentiator, the
        linearised steady state for the observer (the Coriolis term vanishes to
        first order).
        """
        if self.tendon is not None:
            raise ValueError(
                "integrator_equilibrium holds in joint_torque mode only: in tendon mode the "
                "integrator moves along J_aᵀ alone and the target need not be a rest pose"
            )
        tau = np.asarray(unknown_torque, dtype=np.float64)
        estimator = self.estimator
        if isinstance(estimator, NonlinearObserver):
            leak = self.params.damping + estimator.K_op / estimator.K_od
            velocity_bias = -tau / leak
            return -tau + self.K_cd * velocity_bias
        return -tau

    def internals(self) -> dict[str, Array]:
        """The PID's internals plus the reference."""
        q_ref = (
            self.reference(self._t)[0] if self.reference is not None else self.target
        )
        return {
            **super().internals(),
            "q_ref": np.broadcast_to(q_ref, self.integrator.shape).copy(),
            "tracking_error": np.broadcast_to(
                self.tracking_error, self.integrator.shape
            ).copy(),
        }
