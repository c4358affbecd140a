"""What the paper's controllers share: estimator, actuation, integrator, records.

:class:`PIDController` is a view onto rows of a
:class:`~funnelgrasp.controllers.kernel.ControllerRows`: one row per finger it
controls. Its :meth:`~PIDController.update` runs the three compiled passes of
:mod:`.kernel` over its rows (the estimator, its law, the actuator and the
integrator), the same passes the batched runner runs over the rows of many
episodes, so a controller gives the same numbers alone or among many.
"""

from __future__ import annotations

import abc
import math
from typing import Any, ClassVar, NamedTuple

import numpy as np
import numpy.typing as npt

from funnelgrasp.checks import check_nonnegative
from funnelgrasp.controllers import kernel
from funnelgrasp.controllers.actuation import ACTION_BOUNDS, TendonActuation
from funnelgrasp.controllers.estimators import (
    OBSERVER_DT,
    NonlinearObserver,
    NumericalDifferentiator,
)
from funnelgrasp.controllers.gains import scalar_gain
from funnelgrasp.plant import FingerModel, FingerParams, pack_plant_params
from funnelgrasp.sim.closed_loop import ACTION_MODES, Measurement

__all__ = [
    "Feedback",
    "PIDController",
    "clamp_integrator",
    "make_estimator",
]

Array = npt.NDArray[np.float64]
Estimator = NonlinearObserver | NumericalDifferentiator


class Feedback(NamedTuple):
    """A PID law's feedback at one sample (:meth:`PIDController.feedback`).

    Attributes:
        torque: Proportional and damping torque ``(N, 2)`` [N·m] (the design
            adds the elasticity compensation and the integrator to it).
        integrator_rate: ``dε/dt`` ``(N, 2)`` [N·m/s].
    """

    torque: Array
    integrator_rate: Array


def clamp_integrator(integrator: Array, limit: float | Array) -> Array:
    """``integrator`` ``(N, 2)`` scaled so that no entry exceeds ``limit`` [N·m] (its direction kept).

    ``limit`` a number or one per row ``(N, 1)``. The readable statement of
    the clamp :func:`~.kernel.finish_rows` applies.
    """
    peak = np.abs(integrator).max(axis=-1, keepdims=True)
    return integrator * np.minimum(1.0, limit / np.maximum(peak, 1e-300))


def make_estimator(estimator: str | Estimator, params: FingerParams) -> Estimator:
    """``"observer"`` (Table II gains), ``"numdiff"``, or an estimator object.

    Raises:
        ValueError: For another name.
        TypeError: For an object that is neither estimator: the controllers'
            runtime steps those two (:func:`~.kernel.advance_rows`).
    """
    if estimator == "observer":
        return NonlinearObserver(params)
    if estimator == "numdiff":
        return NumericalDifferentiator(params=params)
    if isinstance(estimator, str):
        raise ValueError(
            f"estimator must be 'observer', 'numdiff' or an estimator, got {estimator!r}"
        )
    if not isinstance(estimator, NonlinearObserver | NumericalDifferentiator):
        raise TypeError(
            "estimator must be a NonlinearObserver or a NumericalDifferentiator "
            f"(what the controllers' runtime steps), got {type(estimator).__name__}"
        )
    return estimator


class PIDController(abc.ABC):
    """A sampled nonlinear PID with elasticity compensation and a velocity estimator.

    A subclass names its law (:attr:`law`, a :class:`~.kernel.Law`: its
    feedback and its start over one row, compiled) and says what the law is
    given: its gains (:meth:`law_gains`) and each row's references
    (:meth:`references`). This class holds the rest, in the rows every
    controller shares (:class:`~.kernel.ControllerRows`): the integrator
    ``ε``, the estimator, the actuation mapping and the anti-windup:

    - the integrator is clamped to ``±integrator_limit`` [N·m] (by scaling, so
      it keeps its direction);
    - ``joint_torque`` mode: a joint's integrator stops when its torque is at
      the bound and the increment pushes further;
    - ``tendon`` mode: only the component the tendon acts on is integrated,
      and not into a clipped bound (``anti_windup=False``: a plain projected
      joint-space PID, which winds up).

    Args:
        params: The finger (known to the controller).
        estimator: Velocity estimator: ``"observer"``, ``"numdiff"`` or an object.
        action_mode: ``"tendon"`` or ``"joint_torque"``.
        action_bound: Tension bound [N] or joint-torque bound [N·m]; the
            environment's bounds by default.
        integrator_limit: Clamp of the integrator [N·m].
        force_time_constant: Time constant of the first-order low-pass filter
            on the measured force that :attr:`force` holds for the law [s]; 0
            for the raw measurement.
        anti_windup: Guard the tendon-mode integrator (see above).
    """

    #: the law this controller runs (a subclass's)
    law: ClassVar[kernel.Law]

    def __init__(
        self,
        params: FingerParams | None,
        estimator: str | Estimator,
        action_mode: str,
        action_bound: float | None,
        integrator_limit: float,
        force_time_constant: float = 0.0,
        anti_windup: bool = True,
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
        self.anti_windup = bool(anti_windup)
        self.estimator = make_estimator(estimator, self.params)
        self.tendon = (
            TendonActuation(self.params, self.action_bound)
            if action_mode == "tendon"
            else None
        )
        self.rows = kernel.ControllerRows(
            1, pack_plant_params(self.params)[None, :], kernel.pack_model(self.params)
        )
        self.estimator.bind(self.rows)
        self._t = 0.0

    # -- what a subclass says ---------------------------------------------------------
    @abc.abstractmethod
    def law_gains(self) -> dict[str, float]:
        """The law's gains by name (:attr:`Law.gains`)."""

    def references(self, measurement: Measurement) -> Array:
        """Each row's references ``(N, N_REFERENCES)`` for the law's start (NaN: none)."""
        return np.full(
            (np.atleast_2d(measurement.q).shape[0], kernel.N_REFERENCES), np.nan
        )

    # -- the rows -----------------------------------------------------------------------
    def settings(self) -> Array:
        """One row's settings ``(N_SETTINGS,)``: the header and the law's gains."""
        row = np.zeros(kernel.N_SETTINGS)
        tendon = self.action_mode == "tendon"
        row[kernel.H_MODE] = kernel.MODE_TENDON if tendon else kernel.MODE_JOINT_TORQUE
        row[kernel.H_BOUND] = self.action_bound
        row[kernel.H_INTEGRATOR_LIMIT] = self.integrator_limit
        row[kernel.H_FORCE_TIME_CONSTANT] = self.force_time_constant
        row[kernel.H_GUARD] = 1.0 if self.anti_windup else 0.0
        self.estimator.settings(row)
        row[kernel.N_HEADER :] = self.law.gain_vector(self.law_gains())
        return row

    def _ensure_rows(self, n: int) -> kernel.ControllerRows:
        if self.rows.n != n:
            self.rows = kernel.ControllerRows(n, self.rows.plant, self.rows.model)
            self.estimator.bind(self.rows)
        return self.rows

    @staticmethod
    def _arrays(t: float, measurement: Measurement) -> tuple[Array, Array, Array]:
        q = np.ascontiguousarray(np.atleast_2d(measurement.q), dtype=np.float64)
        force = np.ascontiguousarray(
            np.broadcast_to(np.ravel(measurement.contact_force), q.shape[:1]),
            dtype=np.float64,
        )
        return np.full(q.shape[0], float(t)), q, force

    def _begin(self, t: float, measurement: Measurement, previous: Array) -> None:
        times, q, force = self._arrays(t, measurement)
        rows = self._ensure_rows(q.shape[0])
        index = np.arange(rows.n)
        rows.settings[:] = self.settings()
        rows.law = [self.law.name] * rows.n
        kernel.begin_rows(
            index, times, q, force, previous, rows.settings, rows.estimate,
            rows.last_q, rows.last_t, rows.torque, rows.contact_torque,
            rows.force, rows.integrator, rows.model,
        )  # fmt: skip
        references = np.ascontiguousarray(self.references(measurement))
        kernel.law_start_rows(self.law, index, times, q, references, rows)
        self._t = t

    # -- controller protocol --------------------------------------------------------
    def reset(self, t: float, measurement: Measurement) -> None:
        """Zero the integrator and start the estimator at the first measurement."""
        n = np.atleast_2d(measurement.q).shape[0]
        self._begin(t, measurement, np.full((n, 7), -1.0))

    def take_over(self, previous: PIDController, measurement: Measurement) -> None:
        """Continue from ``previous`` (call right after :meth:`reset`): bumpless transfer.

        The estimator starts from ``previous``'s velocity estimate (and the
        force filter from its filtered force, if it filtered), and in
        tendon mode the integrator starts at what makes the first tension
        ``previous``'s last one plus this controller's own feedback
        (:func:`~.kernel.begin_rows`, the one statement of the handover).
        """
        handed = previous.rows.previous(np.arange(previous.rows.n))
        self._begin(self._t, measurement, handed)

    def update(self, t: float, measurement: Measurement) -> Array:
        """The action to hold until the next sample: tensions ``(N,)`` or torques ``(N, 2)``."""
        times, q, force = self._arrays(t, measurement)
        rows = self.rows
        index = np.arange(rows.n)
        span = np.empty(rows.n)
        # the estimator integrates over the last period with what acted on the finger
        # then: the torque applied since the last sample and the contact torque
        # measured at it (both held, zero-order)
        kernel.advance_rows(
            index, times, q, force, rows.settings, rows.estimate, rows.last_q,
            rows.last_t, rows.torque, rows.contact_torque, rows.force, rows.plant,
            rows.model, OBSERVER_DT, span,
        )  # fmt: skip
        outputs = kernel.law_rows(self.law, index, times, q, rows)
        action = np.empty((rows.n, 2))
        kernel.finish_rows(
            index, q, span, outputs, rows.settings, rows.torque, rows.integrator,
            rows.model, action,
        )  # fmt: skip
        self._t = t
        return action[:, 0].copy() if self.tendon is not None else action

    def feedback(self, t: float, measurement: Measurement, velocity: Array) -> Feedback:
        """The law's feedback at time ``t`` for a measurement and a velocity estimate.

        The law evaluated once, on the measured force and the rows' memory,
        leaving the rows' state as it was (for tests and analyses that set the
        law beside another statement of it). The torque the controller designs
        is ``K (y − q_rest) + feedback.torque + ε``.
        """
        times, q, force = self._arrays(t, measurement)
        rows = self.rows
        n = q.shape[0]
        index = np.arange(n)
        scratch = kernel.ControllerRows(n, rows.plant, rows.model)
        scratch.settings[:] = self.settings()
        if rows.law[0] == self.law.name and rows.n == n:  # started: its memory
            scratch.memory[:] = rows.memory
        else:  # not started: the law as it would start here
            scratch.force[:] = force
            references = np.ascontiguousarray(self.references(measurement))
            kernel.law_start_rows(self.law, index, times, q, references, scratch)
        scratch.estimate[:, 2:4] = velocity
        scratch.force[:] = force
        outputs = kernel.law_rows(self.law, index, times, q, scratch)
        return Feedback(outputs[:, 0:2].copy(), outputs[:, 2:4].copy())

    def external_rows(self, n: int) -> Any:
        """For a law whose action comes from elsewhere: its run-time rows for ``n`` episodes.

        An agent's (:class:`funnelgrasp.rl.funnel.LearnedController`): an
        object with ``start(rows, tensions)`` and ``act(rows, obs) -> tensions``.

        Raises:
            NotImplementedError: For a designed law (the kernel's passes act).
        """
        raise NotImplementedError(f"law {self.law.name!r} acts through the kernel")

    def external_key(self) -> Any:
        """What rows sharing one external runtime have in common (the agent)."""
        return self

    def observe(self, observation: npt.ArrayLike) -> None:
        """The env's whole observation at this sample, before :meth:`update`.

        The designed controllers act on the measurement alone and ignore it; a
        controller that reads the rest of the observation (a learned agent's,
        :class:`funnelgrasp.rl.funnel.LearnedController`) overrides it.
        """
        del observation  # unused here: the law reads the measurement

    # -- what the rows hold ---------------------------------------------------------
    @property
    def integrator(self) -> Array:
        """``ε`` ``(N, 2)`` [N·m]."""
        return self.rows.integrator.copy()

    @integrator.setter
    def integrator(self, value: npt.ArrayLike) -> None:
        self.rows.integrator[:] = value

    @property
    def torque(self) -> Array:
        """What the last action applies ``(N, 2)`` [N·m]."""
        return self.rows.torque.copy()

    @torque.setter
    def torque(self, value: npt.ArrayLike) -> None:
        self.rows.torque[:] = value

    @property
    def contact_torque(self) -> Array:
        """The measured force's joint torque at the last sample ``(N, 2)`` [N·m]."""
        return self.rows.contact_torque.copy()

    @property
    def force(self) -> Array:
        """The (filtered) measured force the law reads ``(N,)`` [N]."""
        return self.rows.force.copy()

    def memory(self, name: str) -> Array:
        """The law's memory column ``name`` ``(N,)`` (:attr:`Law.memory`)."""
        return self.rows.memory[:, self.law.column(name)].copy()

    def internals(self) -> dict[str, Array]:
        """Integrator, estimates and the applied torque, for the records."""
        return {
            "integrator": self.integrator,
            "torque": self.torque,
            **self.estimator.internals(),
        }

    def describe(self) -> dict[str, Any]:
        """Which law runs, compiled or not, and its gains (for the records)."""
        values = self.law_gains()
        return {
            "law": self.law.name,
            "compiled": self.law.compiled,
            "gains": {
                name: (float(v) if math.isfinite(float(v)) else None)
                for name, v in values.items()
            },
        }
