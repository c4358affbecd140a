"""The contact force controller (CFC), eq. (26) of the paper."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers.base import Feedback, PIDController
from funnelgrasp.controllers.estimators import VelocityEstimator
from funnelgrasp.controllers.gains import FORCE_GAINS, diagonal_gain
from funnelgrasp.plant import FingerModel, FingerParams
from funnelgrasp.sim.closed_loop import Measurement

__all__ = ["ContactForceController", "contact_normal", "force_law", "ramp_toward"]

Array = npt.NDArray[np.float64]

Array = npt.NDArray[np.float64]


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
        self._ramp: tuple[float, Array] | None = None  # (t0, the force it starts from)
        self.force_error = np.zeros(1)
        self.hold_pose = np.zeros((1, 2))

    def _start(self, t: float, measurement: Measurement) -> None:
        self.hold_pose = np.atleast_2d(measurement.q).copy()
        self.force_error = self.force - self.force_reference
        self._ramp = None  # set at the first sample (after a handover's filter)

    def reference(self, t: float) -> Array:
        """``F_ref`` at time ``t`` [N]: the ramp from the first sample's force, if any."""
        if self._rates == (None, None):
            return self.force_reference
        if self._ramp is None:
            self._ramp = (t, self.force.copy())
        t0, start = self._ramp
        return ramp_toward(start, self.force_reference, max(t - t0, 0.0), self._rates)

    def feedback(self, t: float, measurement: Measurement, velocity: Array) -> Feedback:
        """See :meth:`PIDController.feedback`."""
        q = np.atleast_2d(measurement.q)
        reference = self.reference(t)
        self.force_error = self._filtered_force(t, measurement) - reference  # F̃
        (feedback, rate), direction = force_law(
            self.model, q, self.force_error, velocity, self.K_fp, self.K_fd, self.K_fi
        )
        if self.tendon is None:
            drift = q - self.hold_pose
            across = (
                drift - np.sum(drift * direction, axis=-1, keepdims=True) * direction
            )
            feedback = feedback - self.K_hold * across
        return Feedback(feedback, rate)

    def internals(self) -> dict[str, Array]:
        """The PID's internals plus the force error [N]."""
        return {
            **super().internals(),
            "force_error": np.array(self.force_error, copy=True),
        }


def ramp_toward(
    start: Array,
    reference: Array,
    elapsed: float | Array,
    rates: tuple[float | None, float | None],
) -> Array:
    """A reference moving from ``start`` to ``reference`` [N] at ``(raising, lowering)`` [N/s].

    Where it is ``elapsed`` [s] after it started (``None`` rates: a step that way).
    """
    raising, lowering = (np.inf if rate is None else rate * elapsed for rate in rates)
    return start + np.clip(reference - start, -lowering, raising)


def contact_normal(model: FingerModel, q: Array) -> Array:
    """``n = J_cᵀ [0, 1] / |J_cᵀ [0, 1]|`` ``(N, 2)``: the joint direction of the fingertip's force."""
    direction = model.contact_jacobian(q)[..., 1, :]
    return direction / np.linalg.norm(direction, axis=-1, keepdims=True)


def force_law(
    model: FingerModel,
    q: Array,
    force_error: Array,
    velocity: Array,
    K_fp: Array,
    K_fd: Array,
    K_fi: Array,
) -> tuple[Feedback, Array]:
    """The force law's feedback along ``n`` (tendon mode's whole law), and ``n``.

    Args:
        model: The finger.
        q: Measured angles ``(N, 2)`` [rad].
        force_error: ``F̃ = F − F_ref`` ``(N,)`` [N].
        velocity: The velocity estimate ``(N, 2)`` [rad/s].
        K_fp: Proportional gain [-].
        K_fd: Damping gain [N·m·s/rad].
        K_fi: Integral gain [1/s].
    """
    direction = contact_normal(model, q)
    error = force_error[..., None] * direction  # along n only
    feedback = -K_fp * error - K_fd * velocity
    rate = -K_fi * error
    rate = np.sum(rate * direction, axis=-1, keepdims=True) * direction
    return Feedback(feedback, rate), direction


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
