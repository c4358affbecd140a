"""What the paper's two controllers share: estimator, actuation, integrator, records."""

from __future__ import annotations

import abc
import math
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from funnelgrasp.checks import check_nonnegative
from funnelgrasp.controllers.actuation import (
    ACTION_BOUNDS,
    TendonActuation,
    clip_torque,
)
from funnelgrasp.controllers.estimators import (
    NonlinearObserver,
    NumericalDifferentiator,
    VelocityEstimator,
    measured_contact_torque,
)
from funnelgrasp.controllers.gains import scalar_gain
from funnelgrasp.plant import FingerModel, FingerParams
from funnelgrasp.sim.closed_loop import ACTION_MODES, Measurement

__all__ = [
    "Feedback",
    "PIDController",
    "clamp_integrator",
    "low_pass",
    "make_estimator",
]

Array = npt.NDArray[np.float64]


class Feedback(NamedTuple):
    """A PID law's feedback at one sample (:meth:`PIDController.feedback`).

    Attributes:
        torque: Proportional and damping torque ``(N, 2)`` [N·m] (the design
            adds the elasticity compensation and the integrator to it).
        integrator_rate: ``dε/dt`` ``(N, 2)`` [N·m/s].
    """

    torque: Array
    integrator_rate: Array


def low_pass(previous: Any, measured: Any, span: float, time_constant: float) -> Any:
    """A first-order low-pass filter over ``span`` [s], exact for an input held that long.

    ``previous + (1 − e^{−span/τ}) (measured − previous)``, the gain in
    Python's arithmetic (``math.exp``, which the batched runner's compiled step
    calls too: numpy's exponential of an array rounds otherwise).
    """
    return previous + (1.0 - math.exp(-span / time_constant)) * (measured - previous)


def clamp_integrator(integrator: Array, limit: float | Array) -> Array:
    """``integrator`` ``(N, 2)`` scaled so that no entry exceeds ``limit`` [N·m] (its direction kept).

    ``limit`` a number or one per row ``(N, 1)``.
    """
    peak = np.abs(integrator).max(axis=-1, keepdims=True)
    return integrator * np.minimum(1.0, limit / np.maximum(peak, 1e-300))


def make_estimator(
    estimator: str | VelocityEstimator, params: FingerParams
) -> VelocityEstimator:
    """``"observer"`` (Table II gains), ``"numdiff"``, or an estimator object."""
    if estimator == "observer":
        return NonlinearObserver(params)
    if estimator == "numdiff":
        return NumericalDifferentiator()
    if isinstance(estimator, str):
        raise ValueError(
            f"estimator must be 'observer', 'numdiff' or an estimator, got {estimator!r}"
        )
    return estimator


class PIDController(abc.ABC):
    """A sampled nonlinear PID with elasticity compensation and a velocity estimator.

    Subclasses define the feedback and the error the integrator sees (:meth:`feedback`)
    and the reference; this class holds the integrator ``ε``, the estimator,
    the actuation mapping and the anti-windup:

    - the integrator is clamped to ``±integrator_limit`` [N·m] (by scaling, so
      it keeps its direction);
    - ``joint_torque`` mode: a joint's integrator stops when its torque is at
      the bound and the increment pushes further;
    - ``tendon`` mode: :meth:`TendonActuation.guard_increment` (only the
      component the tendon acts on, and not into a clipped bound).

    Args:
        params: The finger (known to the controller).
        estimator: Velocity estimator: ``"observer"``, ``"numdiff"`` or an object.
        action_mode: ``"tendon"`` or ``"joint_torque"``.
        action_bound: Tension bound [N] or joint-torque bound [N·m]; the
            environment's bounds by default.
        integrator_limit: Clamp of the integrator [N·m].
        force_time_constant: Time constant of the first-order low-pass filter
            on the measured force that :attr:`force` holds for the subclasses
            [s]; 0 for the raw measurement.
    """

    def __init__(
        self,
        params: FingerParams | None,
        estimator: str | VelocityEstimator,
        action_mode: str,
        action_bound: float | None,
        integrator_limit: float,
        force_time_constant: float = 0.0,
    ) -> None:
        """Set up the parts shared by the controllers."""
        if action_mode not in ACTION_MODES:
            raise ValueError(
                f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}"
            )
        self.params = params if params is not None else FingerParams()
        self.model = FingerModel(self.params)
        self.action_mode = action_mode
        bound = ACTION_BOUNDS[action_mode] if action_bound is None else action_bound
        self.action_bound = scalar_gain("action_bound", bound, "N or N·m")
        self.integrator_limit = scalar_gain("integrator_limit", integrator_limit, "N·m")
        self.force_time_constant = check_nonnegative(
            "force_time_constant", force_time_constant, "s"
        )
        self.force = np.zeros(1)  # the (filtered) measured force the design uses [N]
        self.estimator = make_estimator(estimator, self.params)
        self.tendon = (
            TendonActuation(self.params, self.action_bound)
            if action_mode == "tendon"
            else None
        )
        self.integrator = np.zeros((1, 2))
        self.torque = np.zeros((1, 2))  # what the last action applies [N·m]
        self.contact_torque = np.zeros(
            (1, 2)
        )  # the measured force's, at the last sample
        self._t = 0.0

    # -- hooks ------------------------------------------------------------------
    @abc.abstractmethod
    def _start(self, t: float, measurement: Measurement) -> None:
        """Subclass set-up at reset (the reference, the pose to hold)."""

    @abc.abstractmethod
    def feedback(self, t: float, measurement: Measurement, velocity: Array) -> Feedback:
        """The law's feedback at time ``t`` for a measurement and a velocity estimate.

        Called once per sample by :meth:`update` (it may update what the
        records show: the tracking error, the filtered force). The torque the
        controller designs is ``K (y − q_rest) + feedback.torque + ε``.
        """

    # -- controller protocol --------------------------------------------------------
    def reset(self, t: float, measurement: Measurement) -> None:
        """Zero the integrator and start the estimator at the first measurement."""
        q = np.atleast_2d(measurement.q)
        self.integrator = np.zeros_like(q)
        self.torque = np.zeros_like(q)
        self.contact_torque = measured_contact_torque(
            self.model, q, np.ravel(measurement.contact_force)
        )
        self.estimator.reset(t, q)
        self._t = t
        self.force = np.ravel(measurement.contact_force).astype(np.float64)
        self._start(t, measurement)

    def update(self, t: float, measurement: Measurement) -> Array:
        """The action to hold until the next sample: tensions ``(N,)`` or torques ``(N, 2)``."""
        q = np.atleast_2d(measurement.q)
        # the estimator integrates over the last period with what acted on the finger
        # then: the torque applied since the last sample and the contact torque
        # measured at it (both held, zero-order)
        velocity = self.estimator.update(t, q, self.torque + self.contact_torque)
        self.contact_torque = measured_contact_torque(
            self.model, q, np.ravel(measurement.contact_force)
        )
        feedback, rate = self.feedback(t, measurement, velocity)
        design = (
            self.model.spring_torque(q) + feedback + self.integrator
        )  # elasticity comp.
        span = t - self._t
        self._t = t
        if self.tendon is not None:
            unclipped = self.tendon.unclipped_tension(design)
            tension = self.tendon.tension(design)
            increment = self.tendon.guard_increment(span * rate, unclipped)
            self.torque = self.tendon.torque(tension)
            action: Array = tension
        else:
            torque = clip_torque(design, self.action_bound)
            increment = span * rate
            saturated = ((design >= self.action_bound) & (increment > 0)) | (
                (design <= -self.action_bound) & (increment < 0)
            )
            increment = np.where(saturated, 0.0, increment)
            self.torque = torque
            action = torque
        self.integrator = self._clamp(self.integrator + increment)
        return action

    def _filtered_force(self, t: float, measurement: Measurement) -> Array:
        """The measured force through the low-pass filter (raw if its time constant is 0).

        For :meth:`feedback` to call once per sample at time ``t``; it
        also leaves the result in :attr:`force`.
        """
        measured = np.ravel(measurement.contact_force)
        if self.force_time_constant > 0:
            self.force = low_pass(
                self.force, measured, t - self._t, self.force_time_constant
            )
        else:
            self.force = measured
        return self.force

    def _clamp(self, integrator: Array) -> Array:
        """Clamp by scaling, so that the integrator keeps its direction.

        In tendon mode it must stay along ``J_aᵀ``.
        """
        return clamp_integrator(integrator, self.integrator_limit)

    def observe(self, observation: npt.ArrayLike) -> None:
        """The env's whole observation at this sample, before :meth:`update`.

        The designed controllers act on the measurement alone and ignore it; a
        controller that reads the rest of the observation (a learned agent's,
        :class:`funnelgrasp.rl.funnel.LearnedController`) overrides it.
        """
        del observation  # unused here: the law reads the measurement

    def take_over(self, previous: PIDController, measurement: Measurement) -> None:
        """Continue from ``previous`` (call right after :meth:`reset`): bumpless transfer.

        The estimator starts from ``previous``'s velocity estimate (and the
        force filter from its filtered force, if it filtered), and in
        tendon mode the integrator starts at what makes the first tension
        ``previous``'s last one plus this controller's own feedback: the
        tension ``previous`` held less the spring compensation's, along
        ``J_aᵀ`` (where the tendon-mode integrator lives), clamped like the
        integrator. Without it, a handover drops the tension a previous
        integrator held (the force controller's, several newtons) in one sample.
        """
        q = np.atleast_2d(measurement.q)
        self.estimator.reset(self._t, q, previous.estimator.velocity)
        if previous.force_time_constant > 0:  # the filtered force too, not a raw sample
            self.force = previous.force.copy()
        if self.tendon is None or previous.tendon is None:
            return
        held = previous.tendon.unclipped_tension(previous.torque)
        spring = self.tendon.unclipped_tension(self.model.spring_torque(q))
        self.integrator = self._clamp(self.tendon.torque(held - spring))

    def internals(self) -> dict[str, Array]:
        """Integrator, estimates and the applied torque, for the records."""
        return {
            "integrator": self.integrator.copy(),
            "torque": self.torque.copy(),
            **self.estimator.internals(),
        }
