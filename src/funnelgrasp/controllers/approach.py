"""The Grasp Approach Controller (GAC), eqs. (16)–(17) of the paper."""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers import kernel
from funnelgrasp.controllers.base import PIDController
from funnelgrasp.controllers.estimators import NonlinearObserver, VelocityEstimator
from funnelgrasp.controllers.gains import TABLE_II, diagonal_gain, scalar_gain
from funnelgrasp.plant import FingerParams
from funnelgrasp.sim.closed_loop import Measurement

__all__ = [
    "APPROACH_LAW",
    "FIG2_TARGET",
    "GraspApproachController",
    "approach_feedback",
    "approach_reference",
]

Array = npt.NDArray[np.float64]

#: [rad] the paper's Fig. 2 target pose
FIG2_TARGET = (math.pi / 4, math.pi / 2)

# the law's gains and memory (APPROACH_LAW.gains, .memory)
_K_CP, _K_CD, _K_CI, _DURATION, _SPEED = 0, 2, 4, 6, 7
_STARTED, _START, _TARGET, _REFERENCE, _ERROR = 0, 1, 3, 5, 7


@numba.njit(cache=True, inline="always")
def approach_reference(t, gains, memory):
    """``q_ref(t)`` ``(p, d)`` [rad]: from the start to the target with minimum jerk, or at a speed.

    ``gains[_SPEED]`` NaN: the minimum-jerk move over ``gains[_DURATION]``;
    otherwise a straight ramp at that speed [rad/s] (then a hold).
    """
    start_p, start_d = memory[_START], memory[_START + 1]
    delta_p = memory[_TARGET] - start_p
    delta_d = memory[_TARGET + 1] - start_d
    elapsed = t - memory[_STARTED]
    speed = gains[_SPEED]
    if math.isnan(speed):
        share = kernel.minimum_jerk_share(elapsed, gains[_DURATION])
    else:
        length = math.sqrt(delta_p * delta_p + delta_d * delta_d)
        share = min(1.0, speed * max(elapsed, 0.0) / max(length, 1e-300))
    return start_p + share * delta_p, start_d + share * delta_d


@numba.njit(cache=True, inline="always")
def approach_feedback(error_p, error_d, v_p, v_d, gains):
    """The GAC's feedback ``−K_cp x̃₁ − K_cd x̂₂`` and its integrator's rate ``−K_ci x̃₁``.

    The law Theorem 1's analysed loop runs too (with a fixed target).
    """
    return (
        -gains[_K_CP] * error_p - gains[_K_CD] * v_p,
        -gains[_K_CP + 1] * error_d - gains[_K_CD + 1] * v_d,
        -gains[_K_CI] * error_p,
        -gains[_K_CI + 1] * error_d,
    )


@numba.njit(cache=True)
def _feedback(t, q_p, q_d, v_p, v_d, force, gains, memory, model):
    """The GAC's law over one row (:mod:`.kernel`'s signature)."""
    reference_p, reference_d = approach_reference(t, gains, memory)
    error_p, error_d = q_p - reference_p, q_d - reference_d  # x̃₁
    memory[_REFERENCE], memory[_REFERENCE + 1] = reference_p, reference_d
    memory[_ERROR], memory[_ERROR + 1] = error_p, error_d
    return approach_feedback(error_p, error_d, v_p, v_d, gains)


@numba.njit(cache=True)
def _start(t, q_p, q_d, force, references, gains, memory, model):
    """The GAC's start: the move from the measured pose (or a given start) to the target."""
    memory[_STARTED] = t
    if math.isnan(references[2]):
        memory[_START], memory[_START + 1] = q_p, q_d
    else:
        memory[_START], memory[_START + 1] = references[2], references[3]
    memory[_TARGET], memory[_TARGET + 1] = references[0], references[1]
    memory[_REFERENCE], memory[_REFERENCE + 1] = memory[_START], memory[_START + 1]
    memory[_ERROR] = q_p - memory[_START]
    memory[_ERROR + 1] = q_d - memory[_START + 1]


#: the GAC's law: gains ``K_cp``, ``K_cd``, ``K_ci`` (diagonal), the move's
#: ``duration`` [s] and ramp ``speed`` [rad/s] (NaN: the minimum-jerk move)
APPROACH_LAW = kernel.register_law(
    "approach",
    _feedback,
    _start,
    gains=(
        "K_cp_p", "K_cp_d", "K_cd_p", "K_cd_d", "K_ci_p", "K_ci_d", "duration",
        "speed",
    ),
    memory=(
        "started_at", "start_p", "start_d", "target_p", "target_d",
        "q_ref_p", "q_ref_d", "tracking_error_p", "tracking_error_d",
    ),
)  # fmt: skip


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
        anti_windup: Guard the tendon-mode integrator (:class:`PIDController`).
    """

    law = APPROACH_LAW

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
        anti_windup: bool = True,
    ) -> None:
        """Validate the gains and the reference."""
        super().__init__(
            params,
            estimator,
            action_mode,
            action_bound,
            integrator_limit,
            anti_windup=anti_windup,
        )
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

    def law_gains(self) -> dict[str, float]:
        """See :meth:`PIDController.law_gains`."""
        return {
            "K_cp_p": self.K_cp[0],
            "K_cp_d": self.K_cp[1],
            "K_cd_p": self.K_cd[0],
            "K_cd_d": self.K_cd[1],
            "K_ci_p": self.K_ci[0],
            "K_ci_d": self.K_ci[1],
            "duration": self.duration,
            "speed": math.nan if self.speed is None else self.speed,
        }

    def references(self, measurement: Measurement) -> Array:
        """The target (and the given start) of each row."""
        out = super().references(measurement)
        out[:, 0:2] = self.target
        if self.start is not None:
            out[:, 2:4] = self.start
        return out

    @property
    def tracking_error(self) -> Array:
        """``x̃₁ = y − q_ref`` at the last sample ``(N, 2)`` [rad]."""
        return self.rows.memory[:, _ERROR : _ERROR + 2].copy()

    def reference(self, t: float) -> Array:
        """``q_ref(t)`` ``(N, 2)`` [rad] of the move started at the last reset."""
        out = np.empty((self.rows.n, 2))
        gains = self.rows.settings[:, kernel.N_HEADER :]
        for i in range(self.rows.n):
            out[i] = approach_reference(float(t), gains[i], self.rows.memory[i])
        return out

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
        """The PID's internals plus the reference and the tracking error."""
        return {
            **super().internals(),
            "q_ref": self.rows.memory[:, _REFERENCE : _REFERENCE + 2].copy(),
            "tracking_error": self.tracking_error,
        }
