"""The Manipulation controller: push the grasped object along its slide to a target.

Not in the paper (it stops at stabilization). The design, its assumptions and
its limits are in docs/manipulation.md.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers import kernel
from funnelgrasp.controllers.base import PIDController
from funnelgrasp.controllers.estimators import VelocityEstimator
from funnelgrasp.controllers.force import contact_normal
from funnelgrasp.controllers.gains import diagonal_gain, scalar_gain
from funnelgrasp.plant import FingerParams
from funnelgrasp.sim.closed_loop import Measurement
from funnelgrasp.tasks import SLIDE_DIRECTION, TaskLimits

__all__ = ["MANIPULATION_LAW", "ManipulationController", "slide_travel"]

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


@numba.njit(cache=True, inline="always")
def slide_travel(model, q_p, q_d, anchor_x, anchor_y, slide_x, slide_y):
    """``ŝ = dᵀ (p(q) − p_touch)`` [m]: the fingertip's travel along the slide since the anchor."""
    tip_x, tip_y = kernel.fingertip(model, q_p, q_d)
    return (tip_x - anchor_x) * slide_x + (tip_y - anchor_y) * slide_y


# the law's gains and memory (MANIPULATION_LAW.gains, .memory)
_K_SD, _K_SP, _K_SI, _K_BAND, _K_BAND_I, _GUARD, _SLIDE, _MOVE_TIME = (
    0, 2, 3, 4, 5, 6, 8, 10,
)  # fmt: skip
_STARTED, _TARGET, _ANCHOR, _BEGIN, _DISPLACEMENT = 0, 1, 2, 4, 5


@numba.njit(cache=True)
def _feedback(t, q_p, q_d, v_p, v_d, force, gains, memory, model):
    """The manipulation's law over one row (:mod:`.kernel`'s signature)."""
    slide_x, slide_y = gains[_SLIDE], gains[_SLIDE + 1]
    displacement = slide_travel(
        model, q_p, q_d, memory[_ANCHOR], memory[_ANCHOR + 1], slide_x, slide_y
    )  # ŝ
    memory[_DISPLACEMENT] = displacement
    move_time = gains[_MOVE_TIME]
    reference = memory[_TARGET]
    if move_time > 0:
        share = kernel.minimum_jerk_share(t - memory[_STARTED], move_time)
        begin = memory[_BEGIN]
        reference = begin + share * (memory[_TARGET] - begin)
    error = displacement - reference
    # g = Jᵀ d: the joint torque of a unit fingertip force along the slide
    angle = q_p + q_d
    column_d_x = model[kernel.M_L_D] * -math.sin(angle)
    column_d_y = model[kernel.M_L_D] * math.cos(angle)
    column_p_x = model[kernel.M_L_P] * -math.sin(q_p) + column_d_x
    column_p_y = model[kernel.M_L_P] * math.cos(q_p) + column_d_y
    push_p = column_p_x * slide_x + column_p_y * slide_y
    push_d = column_d_x * slide_x + column_d_y * slide_y
    outside = force - min(max(force, gains[_GUARD]), gains[_GUARD + 1])
    n_p, n_d = contact_normal(model, q_d)
    k_sp, k_band = gains[_K_SP], gains[_K_BAND]
    k_si, k_band_i = gains[_K_SI], gains[_K_BAND_I]
    return (
        -k_sp * error * push_p - gains[_K_SD] * v_p - k_band * outside * n_p,
        -k_sp * error * push_d - gains[_K_SD + 1] * v_d - k_band * outside * n_d,
        -k_si * error * push_p - k_band_i * outside * n_p,
        -k_si * error * push_d - k_band_i * outside * n_d,
    )


@numba.njit(cache=True)
def _start(t, q_p, q_d, force, references, gains, memory, model):
    """The manipulation's start: ``s*``, the anchor (the touch point, or the fingertip now)."""
    memory[_STARTED], memory[_TARGET] = t, references[0]
    if math.isnan(references[1]):
        memory[_ANCHOR], memory[_ANCHOR + 1] = kernel.fingertip(model, q_p, q_d)
    else:
        memory[_ANCHOR], memory[_ANCHOR + 1] = references[1], references[2]
    memory[_BEGIN] = slide_travel(
        model, q_p, q_d, memory[_ANCHOR], memory[_ANCHOR + 1],
        gains[_SLIDE], gains[_SLIDE + 1],
    )  # fmt: skip
    memory[_DISPLACEMENT] = memory[_BEGIN]


#: the manipulation's law: gains ``K_sd`` (diagonal), ``K_sp``, ``K_si``,
#: ``K_band``, ``K_band_i``, the guard's band [N], the slide direction and the
#: move's time [s] (0: a step to ``s*``)
MANIPULATION_LAW = kernel.register_law(
    "manipulation",
    _feedback,
    _start,
    gains=(
        "K_sd_p", "K_sd_d", "K_sp", "K_si", "K_band", "K_band_i", "guard_low",
        "guard_high", "slide_x", "slide_y", "move_time",
    ),
    memory=("started_at", "target", "anchor_x", "anchor_y", "begin", "displacement"),
)  # fmt: skip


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

    law = MANIPULATION_LAW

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

    def law_gains(self) -> dict[str, float]:
        """See :meth:`PIDController.law_gains`."""
        return {
            "K_sd_p": self.K_sd[0],
            "K_sd_d": self.K_sd[1],
            "K_sp": self.K_sp,
            "K_si": self.K_si,
            "K_band": self.K_band,
            "K_band_i": self.K_band_i,
            "guard_low": self.guard_band[0],
            "guard_high": self.guard_band[1],
            "slide_x": self.slide_direction[0],
            "slide_y": self.slide_direction[1],
            "move_time": self.move_time,
        }

    def references(self, measurement: Measurement) -> Array:
        """``s*`` and the touch point (NaN: the fingertip at the start) of each row."""
        out = super().references(measurement)
        out[:, 0] = self.target
        if self.touch_point is not None:
            out[:, 1:3] = self.touch_point
        return out

    @property
    def displacement(self) -> Array:
        """``ŝ`` at the last sample ``(N,)`` [m]."""
        return self.memory("displacement")

    @property
    def anchor(self) -> Array:
        """Where the travel is counted from ``(N, 2)`` [m]."""
        return self.rows.memory[:, _ANCHOR : _ANCHOR + 2].copy()

    def internals(self) -> dict[str, Array]:
        """The PID's internals plus the displacement estimate ``ŝ`` [m]."""
        return {**super().internals(), "displacement": self.displacement}
