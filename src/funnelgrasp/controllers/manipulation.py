"""The Manipulation controller: push the grasped object along its slide to a target.

Not in the paper (it stops at stabilization). The design, its assumptions and
its limits are in docs/manipulation.md.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers.base import Feedback, PIDController
from funnelgrasp.controllers.estimators import VelocityEstimator
from funnelgrasp.controllers.force import contact_normal
from funnelgrasp.controllers.gains import diagonal_gain, scalar_gain
from funnelgrasp.controllers.reference import MinimumJerkReference
from funnelgrasp.plant import FingerModel, FingerParams
from funnelgrasp.sim.closed_loop import Measurement
from funnelgrasp.tasks import SLIDE_DIRECTION, TaskLimits

__all__ = ["ManipulationController", "manipulation_law", "slide_travel"]

Array = npt.NDArray[np.float64]


def _unit_vector(direction: tuple[float, float]) -> Array:
    """``direction`` normalised; refused unless a non-zero finite ``(2,)`` vector."""
    vector = np.asarray(direction, dtype=np.float64)
    norm = float(np.linalg.norm(vector)) if vector.shape == (2,) else 0.0
    if not (norm > 0 and np.isfinite(norm)):
        raise ValueError(
            f"slide_direction must be a non-zero finite (2,) vector, got {direction!r}"
        )
    return vector / norm


def _guard_band(force_band: tuple[float, float], margin: float) -> tuple[float, float]:
    """The band the guard keeps [N]: ``force_band`` narrowed by ``margin`` on each side."""
    low, high = (float(v) for v in force_band)
    inset = scalar_gain("band_margin", margin, "N")
    if not (0 <= low + inset < high - inset):
        raise ValueError(
            "force_band narrowed by band_margin must be a non-empty range of "
            f"non-negative forces [N], got {force_band!r} with margin {margin!r}"
        )
    return low + inset, high - inset


def slide_travel(model: FingerModel, q: Array, anchor: Array, slide: Array) -> Array:
    """``ŝ = dᵀ (p(q) − p_touch)`` [m]: the fingertip's travel along the slide since ``anchor``."""
    return (model.fingertip_position(q) - anchor) @ slide


def manipulation_law(
    gains: Any, q: Array, error: Array, force: Array, velocity: Array
) -> Feedback:
    """The manipulation's feedback for a travel error ``e`` [m] and the guard's force [N].

    Args:
        gains: What holds the law's settings (``model``, ``slide_direction``,
            ``K_sp``, ``K_sd``, ``K_si``, ``K_band``, ``K_band_i``,
            ``guard_band``): a :class:`ManipulationController`.
        q: Measured angles ``(N, 2)`` [rad].
        error: ``ŝ − s_ref`` ``(N,)`` [m].
        force: The force the guard reads ``(N,)`` [N].
        velocity: The velocity estimate ``(N, 2)`` [rad/s].
    """
    model = gains.model
    error = error[..., None]
    # g = Jᵀ d: joint torque of a unit fingertip force along the slide
    push = np.einsum(
        "...ij,i->...j", model.fingertip_jacobian(q), gains.slide_direction
    )
    outside = (force - np.clip(force, *gains.guard_band))[..., None]
    normal = contact_normal(model, q)
    feedback = (
        -gains.K_sp * error * push
        - gains.K_sd * velocity
        - gains.K_band * outside * normal
    )
    rate = -gains.K_si * error * push - gains.K_band_i * outside * normal
    return Feedback(feedback, rate)


class ManipulationController(PIDController):
    """Fingertip position PID along the object's slide, with a contact-force band guard.

    The object's displacement is not measured. With the fingertip on the
    object (friction holds it), the object moves with the fingertip less the
    change of penetration ``(F/k)^{2/3}`` (1.2 mm at 0.4 N on the softest
    object of the environment's ranges, inside its 2 mm tolerance),
    so ``ŝ = dᵀ (p(y) − p_touch)``: the fingertip's travel along the slide
    direction ``d`` since ``p_touch``, where it first touched the object at rest
    (``s = 0``). With ``e = ŝ − s*``, ``g = J(y)ᵀ d`` (the torque of a unit
    fingertip force along the slide) and ``n = J_cᵀ [0, 1] / |·|``:

    ``τ₃ = K (y − q_rest) − K_sp e g − K_sd x̂₂ − K_band (F − clip(F, F_lo, F_hi)) n + ε₃``,
    ``dε₃/dt = −K_si e g − K_band_i (F − clip(F, F_lo, F_hi)) n``.

    The band terms are zero inside the band ``[F_lo, F_hi]`` (the environment's
    ``[0.05, 3] N`` narrowed by ``band_margin``) and push the force back into
    it outside; with integral action on both, a target whose force would leave
    the band settles where the two integrals balance, the force held near the
    band's edge and the position short of the target (``K_band_i`` large
    against ``K_si``: the force wins). In tendon mode (the default) only ``J_a``'s component of the
    design acts and only it is integrated (:class:`~funnelgrasp.controllers.
    actuation.TendonActuation`): one tendon cannot set position and force
    apart, so the position is controlled and the force is guarded.

    Args:
        params: The finger.
        target: ``s*`` [m], scalar or ``(N,)``.
        touch_point: ``p_touch`` [m], ``(2,)`` or ``(N, 2)``: the fingertip
            where it first touched the object; the fingertip at reset if
            ``None`` (the object then counts as at rest at reset).
        slide_direction: ``d`` (normalised) [-]; the environment's by default.
        K_sp: Position gain [N/m] (fingertip force per metre of error).
        K_sd: Damping gain on ``x̂₂`` [N·m·s/rad].
        K_si: Integral gain [N/(m·s)].
        K_band: Force-band gain [-] (torque-space force error to torque).
        K_band_i: Force-band integral gain [1/s].
        force_band: ``(F_lo, F_hi)`` [N] the contact force must stay in.
        band_margin: The guard acts this far inside the band [N].
        estimator: ``"observer"``, ``"numdiff"`` or an estimator object.
        action_mode: ``"tendon"`` (default) or ``"joint_torque"``.
        action_bound: Actuator bound [N or N·m]; the environment's by default.
        integrator_limit: Anti-windup clamp of ``ε₃`` [N·m].
        move_time: When positive, the reference moves from ``ŝ`` at reset to
            ``s*`` along a minimum-jerk path of this length [s] (a step if 0):
            a grasp that pushed the object far past ``s*`` then follows it
            back at the object's pace instead of dropping the tension and
            losing contact.
        force_time_constant: Low-pass filter on the measured force the band
            guard reads [s] (:class:`~.base.PIDController`; 0: raw).
    """

    def __init__(
        self,
        params: FingerParams | None = None,
        target: npt.ArrayLike = 0.006,
        touch_point: npt.ArrayLike | None = None,
        slide_direction: tuple[float, float] = SLIDE_DIRECTION,
        K_sp: float = 100.0,
        K_sd: npt.ArrayLike = 0.01,
        K_si: float = 300.0,
        K_band: float = 0.3,
        K_band_i: float = 30.0,
        force_band: tuple[float, float] = TaskLimits().force_band,
        band_margin: float = 0.03,
        estimator: str | VelocityEstimator = "observer",
        action_mode: str = "tendon",
        action_bound: float | None = None,
        integrator_limit: float = 1.0,
        move_time: float = 0.0,
        force_time_constant: float = 0.0,
    ) -> None:
        """Validate the gains, the target and the band."""
        super().__init__(
            params,
            estimator,
            action_mode,
            action_bound,
            integrator_limit,
            force_time_constant,
        )
        self.target = np.asarray(target, dtype=np.float64)
        if not np.all(np.isfinite(self.target)) or self.target.ndim > 1:
            raise ValueError(
                f"target must be finite, scalar or (N,) [m], got {target!r}"
            )
        self.touch_point = (
            None if touch_point is None else np.asarray(touch_point, dtype=np.float64)
        )
        if self.touch_point is not None and (
            self.touch_point.shape[-1:] != (2,)
            or not np.all(np.isfinite(self.touch_point))
        ):
            raise ValueError(
                f"touch_point must be finite with shape (2,) or (N, 2) [m], got {touch_point!r}"
            )
        self.slide_direction = _unit_vector(slide_direction)
        self.K_sp = scalar_gain("K_sp", K_sp, "N/m")
        self.K_sd = diagonal_gain("K_sd", K_sd, "N·m·s/rad")
        self.K_si = scalar_gain("K_si", K_si, "N/(m·s)")
        self.K_band = scalar_gain("K_band", K_band, "-")
        self.K_band_i = scalar_gain("K_band_i", K_band_i, "1/s")
        self.guard_band = _guard_band(force_band, band_margin)
        if not (move_time >= 0 and np.isfinite(move_time)):
            raise ValueError(
                f"move_time must be non-negative and finite [s], got {move_time!r}"
            )
        self.move_time = float(move_time)
        self.reference: MinimumJerkReference | None = None
        self.displacement = np.zeros(1)
        self.anchor = np.zeros((1, 2))

    def _start(self, t: float, measurement: Measurement) -> None:
        q = np.atleast_2d(measurement.q)
        self.anchor = (
            self.model.fingertip_position(q)
            if self.touch_point is None
            else np.broadcast_to(self.touch_point, q.shape).copy()
        )
        self.displacement = self._displacement(q)
        self.reference = (
            MinimumJerkReference(
                self.displacement.copy(),
                np.broadcast_to(self.target, self.displacement.shape).copy(),
                self.move_time,
                t0=t,
            )
            if self.move_time > 0
            else None
        )

    def _displacement(self, q: Array) -> Array:
        return slide_travel(self.model, q, self.anchor, self.slide_direction)

    def feedback(self, t: float, measurement: Measurement, velocity: Array) -> Feedback:
        """See :meth:`PIDController.feedback`."""
        q = np.atleast_2d(measurement.q)
        self.displacement = self._displacement(q)  # ŝ
        reference = self.target if self.reference is None else self.reference(t)[0]
        force = self._filtered_force(t, measurement)
        return manipulation_law(self, q, self.displacement - reference, force, velocity)

    def internals(self) -> dict[str, Array]:
        """The PID's internals plus the displacement estimate ``ŝ`` [m]."""
        return {
            **super().internals(),
            "displacement": np.array(self.displacement, copy=True),
        }
