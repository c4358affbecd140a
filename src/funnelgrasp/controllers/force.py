"""The contact force controller (CFC), eq. (26) of the paper."""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers import kernel
from funnelgrasp.controllers.base import PIDController
from funnelgrasp.controllers.estimators import VelocityEstimator
from funnelgrasp.controllers.gains import FORCE_GAINS, diagonal_gain
from funnelgrasp.plant import FingerParams
from funnelgrasp.sim.closed_loop import Measurement

__all__ = [
    "FORCE_LAW",
    "ContactForceController",
    "contact_normal",
    "force_feedback",
    "force_reference_at",
]

Array = npt.NDArray[np.float64]

# the law's gains and memory (FORCE_LAW.gains, .memory)
_K_FP, _K_FD, _K_FI, _K_HOLD, _RAISING, _LOWERING = 0, 2, 4, 6, 8, 9
_STARTED, _F_REF, _FORCE_START, _HOLD, _REFERENCE, _FORCE_ERROR = 0, 1, 2, 3, 5, 6


@numba.njit(cache=True, inline="always")
def contact_normal(model, q_d):
    """``n = J_cᵀ [0, 1] / |J_cᵀ [0, 1]|`` ``(n_p, n_d)``: the joint direction of the fingertip's force."""
    lever_p, lever_d = kernel.contact_row(model, q_d)
    norm = math.sqrt(lever_p * lever_p + lever_d * lever_d)
    return lever_p / norm, lever_d / norm


@numba.njit(cache=True, inline="always")
def force_reference_at(t, gains, memory):
    """``F_ref`` at ``t`` [N]: from the force it started at toward ``F_ref``, at most as fast as the rates.

    ``gains[_RAISING]``, ``gains[_LOWERING]`` [N/s], NaN: a step that way.
    """
    reference = memory[_F_REF]
    raising, lowering = gains[_RAISING], gains[_LOWERING]
    if math.isnan(raising) and math.isnan(lowering):
        return reference
    elapsed = max(t - memory[_STARTED], 0.0)
    up = math.inf if math.isnan(raising) else raising * elapsed
    down = math.inf if math.isnan(lowering) else lowering * elapsed
    start = memory[_FORCE_START]
    return start + min(max(reference - start, -down), up)


@numba.njit(cache=True, inline="always")
def force_feedback(force_error, n_p, n_d, v_p, v_d, gains):
    """The force law along ``n``: feedback ``−K_fp F̃ n − K_fd x̂₂`` and rate ``−K_fi F̃ n`` kept along ``n``.

    The law the analysed stabilization loop runs too.
    """
    error_p, error_d = force_error * n_p, force_error * n_d
    feedback_p = -gains[_K_FP] * error_p - gains[_K_FD] * v_p
    feedback_d = -gains[_K_FP + 1] * error_d - gains[_K_FD + 1] * v_d
    rate_p, rate_d = -gains[_K_FI] * error_p, -gains[_K_FI + 1] * error_d
    along = rate_p * n_p + rate_d * n_d  # one force: one direction
    return feedback_p, feedback_d, along * n_p, along * n_d


@numba.njit(cache=True)
def _feedback(t, q_p, q_d, v_p, v_d, force, gains, memory, model):
    """The CFC's law over one row (:mod:`.kernel`'s signature)."""
    reference = force_reference_at(t, gains, memory)
    error = force - reference  # F̃
    memory[_REFERENCE], memory[_FORCE_ERROR] = reference, error
    n_p, n_d = contact_normal(model, q_d)
    feedback_p, feedback_d, rate_p, rate_d = force_feedback(
        error, n_p, n_d, v_p, v_d, gains
    )
    hold_p, hold_d = gains[_K_HOLD], gains[_K_HOLD + 1]
    if hold_p != 0.0 or hold_d != 0.0:  # joint-torque mode: hold across n
        drift_p, drift_d = q_p - memory[_HOLD], q_d - memory[_HOLD + 1]
        along = drift_p * n_p + drift_d * n_d
        feedback_p -= hold_p * (drift_p - along * n_p)
        feedback_d -= hold_d * (drift_d - along * n_d)
    return feedback_p, feedback_d, rate_p, rate_d


@numba.njit(cache=True)
def _start(t, q_p, q_d, force, references, gains, memory, model):
    """The CFC's start: ``F_ref``, the force the ramp starts from, the pose to hold."""
    memory[_STARTED], memory[_F_REF], memory[_FORCE_START] = t, references[0], force
    memory[_HOLD], memory[_HOLD + 1] = q_p, q_d
    memory[_REFERENCE] = force_reference_at(t, gains, memory)
    memory[_FORCE_ERROR] = force - memory[_REFERENCE]


#: the CFC's law: gains ``K_fp``, ``K_fd``, ``K_fi``, ``K_hold`` (diagonal; the
#: hold 0 in tendon mode) and the reference's rates [N/s] (NaN: a step)
FORCE_LAW = kernel.register_law(
    "force",
    _feedback,
    _start,
    gains=(
        "K_fp_p", "K_fp_d", "K_fd_p", "K_fd_d", "K_fi_p", "K_fi_d", "K_hold_p",
        "K_hold_d", "raising", "lowering",
    ),
    memory=(
        "started_at", "force_reference", "force_start", "hold_p", "hold_d",
        "reference", "force_error",
    ),
)  # fmt: skip


class ContactForceController(PIDController):
    """PID on the measured fingertip force, with elasticity compensation.

    Eq. (26) with its misprints mended (``K_{d,p}`` and ``H_{f,d}`` are ``K_fp``
    and ``K_fd``) and the force error taken to torque space through the paper's
    contact Jacobian: with ``F̃ = F − F_ref`` and ``g = J_c(y)ᵀ [0, F̃]`` (the
    precision grasp, a fingertip force perpendicular to the distal link),

    ``τ₂ = K (y − q_rest) − K_fp g − K_fd x̂₂ + ε₂ + τ_hold``, ``dε₂/dt = −K_fi g``.

    One force is one degree of freedom: ``g`` and the integrator act along
    ``n = J_cᵀ [0, 1] / |J_cᵀ [0, 1]|`` only. In ``joint_torque`` mode the
    direction across it (along the object's surface) would be left to drift —
    the fingertip slides off the object — so ``τ_hold = −K_hold P⊥ (y − q_hold)``
    holds the pose of the first sample there (``P⊥ = I − n nᵀ``). In ``tendon``
    mode the tendon itself has one degree of freedom and no hold is needed.

    A force that is too small (``F̃ < 0``) asks for more flexion. At rest on the
    reference, ``ε₂* = J_cᵀ [0, F_ref] − τ_u + K_fd x̂₂*`` with ``τ_u`` the torque
    the model does not know and ``x̂₂*`` the observer's bias (see
    :class:`~funnelgrasp.controllers.approach.GraspApproachController`), in
    the integrator's direction.

    Eq. (27): for a compliant contact the force fixes a virtual position, the
    penetration ``δ = (F / k)^{1/n}`` along the contact normal (Hunt–Crossley
    at rest), so ``δ → δ_ref`` implies ``F → F_ref`` and the force loop has the
    structure of the position loop. The controller never needs ``k``: it acts on
    the measured force, and the object's stiffness stays unknown to it.

    Args:
        params: The finger.
        force_reference: ``F_ref`` [N], scalar or ``(N,)``.
        K_fp: Proportional gain [-] (torque-space force error to torque).
        K_fd: Damping gain [N·m·s/rad].
        K_fi: Integral gain [1/s].
        K_hold: ``joint_torque`` mode: stiffness holding the pose across the
            force direction [N·m/rad].
        estimator: ``"observer"``, ``"numdiff"`` or an estimator object.
        action_mode: ``"tendon"`` (default) or ``"joint_torque"``.
        action_bound: Actuator bound [N or N·m]; the environment's by default.
        integrator_limit: Anti-windup clamp of ``ε₂`` [N·m].
        force_time_constant: Low-pass filter on the measured force the error
            is taken on [s] (:class:`~.base.PIDController`; 0, the paper's
            raw measurement, by default): with a noisy sensor the proportional
            term otherwise turns the sensor's noise into tension noise.
        reference_rate: If given, the reference moves from the force
            measured at the first sample to ``force_reference`` at most this
            fast [N/s] (the paper's step by default): one rate for both
            directions, or ``(raising, lowering)``, either ``None`` for a step
            that way. A hard press let off slowly does not lift the fingertip
            off the object, and a movable object pushed slowly does not
            overshoot the displacement its spring asks for.
    """

    law = FORCE_LAW

    def __init__(
        self,
        params: FingerParams | None = None,
        force_reference: npt.ArrayLike = 0.3,
        K_fp: npt.ArrayLike = FORCE_GAINS.K_fp,
        K_fd: npt.ArrayLike = FORCE_GAINS.K_fd,
        K_fi: npt.ArrayLike = FORCE_GAINS.K_fi,
        K_hold: npt.ArrayLike = FORCE_GAINS.K_hold,
        estimator: str | VelocityEstimator = "observer",
        action_mode: str = "tendon",
        action_bound: float | None = None,
        integrator_limit: float = 1.0,
        force_time_constant: float = 0.0,
        reference_rate: float | tuple[float | None, float | None] | None = None,
    ) -> None:
        """Validate the gains and the reference."""
        super().__init__(
            params,
            estimator,
            action_mode,
            action_bound,
            integrator_limit,
            force_time_constant,
        )
        self.K_fp = diagonal_gain("K_fp", K_fp, "-")
        self.K_fd = diagonal_gain("K_fd", K_fd, "N·m·s/rad")
        self.K_fi = diagonal_gain("K_fi", K_fi, "1/s")
        self.K_hold = diagonal_gain("K_hold", K_hold, "N·m/rad")
        reference = np.asarray(force_reference, dtype=np.float64)
        if not (np.all(np.isfinite(reference)) and np.all(reference >= 0)):
            raise ValueError(
                f"force_reference must be non-negative and finite [N], got {force_reference!r}"
            )
        self.force_reference = reference
        self.reference_rate = reference_rate
        self._rates = _raise_and_lower(reference_rate)

    def law_gains(self) -> dict[str, float]:
        """See :meth:`PIDController.law_gains` (the hold only in joint-torque mode)."""
        hold = self.K_hold if self.tendon is None else np.zeros(2)
        raising, lowering = self._rates
        return {
            "K_fp_p": self.K_fp[0],
            "K_fp_d": self.K_fp[1],
            "K_fd_p": self.K_fd[0],
            "K_fd_d": self.K_fd[1],
            "K_fi_p": self.K_fi[0],
            "K_fi_d": self.K_fi[1],
            "K_hold_p": hold[0],
            "K_hold_d": hold[1],
            "raising": math.nan if raising is None else raising,
            "lowering": math.nan if lowering is None else lowering,
        }

    def references(self, measurement: Measurement) -> Array:
        """``F_ref`` of each row."""
        out = super().references(measurement)
        out[:, 0] = self.force_reference
        return out

    def reference(self, t: float) -> Array:
        """``F_ref`` at time ``t`` [N] ``(N,)``: the ramp from the start's force, if any."""
        if self._rates == (None, None):
            return self.force_reference
        gains = self.rows.settings[:, kernel.N_HEADER :]
        return np.array(
            [
                force_reference_at(float(t), gains[i], self.rows.memory[i])
                for i in range(self.rows.n)
            ]
        )

    @property
    def force_error(self) -> Array:
        """``F̃ = F − F_ref`` at the last sample ``(N,)`` [N]."""
        return self.memory("force_error")

    @property
    def hold_pose(self) -> Array:
        """The pose held across the force's direction (joint-torque mode) ``(N, 2)`` [rad]."""
        return self.rows.memory[:, _HOLD : _HOLD + 2].copy()

    def internals(self) -> dict[str, Array]:
        """The PID's internals plus the force error [N]."""
        return {**super().internals(), "force_error": self.force_error}


def _raise_and_lower(
    rate: float | tuple[float | None, float | None] | None,
) -> tuple[float | None, float | None]:
    """``reference_rate`` as ``(raising, lowering)`` [N/s], each checked (``None``: a step)."""
    pair = isinstance(rate, tuple | list | np.ndarray)  # JSON and YAML give lists
    rates = tuple(np.ravel(rate).tolist()) if pair else (rate, rate)
    if len(rates) != 2:
        raise ValueError(
            f"reference_rate must be a rate or (raising, lowering) [N/s], got {rate!r}"
        )
    for value in rates:
        if value is not None and not (value > 0 and np.isfinite(value)):
            raise ValueError(
                f"reference_rate must be positive and finite [N/s] (or None), got {rate!r}"
            )
    return rates
