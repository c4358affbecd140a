"""Velocity estimators: the Nicosia–Tomei nonlinear observer and a numerical differentiator.

Velocities are not measured on the finger. The controllers ask an estimator at
every sample; both kinds share one small interface (``reset``, ``update``,
``position``, ``velocity``, ``internals``). Both are views onto rows of a
:class:`~.kernel.ControllerRows`: their own (an estimator used alone) or their
controller's, and both advance through the one compiled pass
:func:`~.kernel.advance_rows` the controllers and the batched runner run.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers import kernel
from funnelgrasp.controllers.gains import TABLE_II, diagonal_gain, scalar_gain
from funnelgrasp.controllers.observer import OBSERVER_DT, observer_rates_batch
from funnelgrasp.plant import FingerModel, FingerParams, pack_plant_params

__all__ = [
    "OBSERVER_DT",
    "NonlinearObserver",
    "NumericalDifferentiator",
    "VelocityEstimator",
    "measured_contact_torque",
]

Array = npt.NDArray[np.float64]


def measured_contact_torque(model: FingerModel, q: Array, force: Array) -> Array:
    """Joint torque of the measured fingertip force, as the paper models it.

    A precision grasp (``F_cp = 0``) with the measured normal force acting
    perpendicular to the distal link at the fingertip, against flexion:
    ``τ_c = J_c(q)ᵀ [0, −F]`` (eq. 2–3 with ``a_d = l_d``). The real contact
    point and normal may differ; the estimator treats the difference as model
    error. The readable reference of what the controllers' runtime computes
    (:func:`~.kernel.contact_row`).

    Args:
        model: The finger model.
        q: Measured joint angles ``(N, 2)`` [rad].
        force: Measured normal force ``(N,)`` [N].
    """
    jacobian = model.contact_jacobian(q)
    return -np.asarray(force)[..., None] * jacobian[..., 1, :]


class VelocityEstimator(Protocol):
    """What a controller needs from a velocity estimator (batched over ``N``)."""

    def reset(self, t: float, q: Array) -> None:
        """Start from the first measurement."""
        ...

    def update(self, t: float, q: Array, torque: Array) -> Array:
        """Advance to time ``t`` with the torque held since the last sample; velocity ``(N, 2)``."""
        ...

    @property
    def position(self) -> Array:
        """Position estimate ``(N, 2)`` [rad]."""
        ...

    @property
    def velocity(self) -> Array:
        """Velocity estimate ``(N, 2)`` [rad/s]."""
        ...


class _RowsView:
    """An estimator's view onto rows of a :class:`~.kernel.ControllerRows` (its own or a controller's)."""

    #: the estimator's kind in the rows' settings (``H_ESTIMATOR``)
    kind = kernel.ESTIMATOR_OBSERVER

    def __init__(self, params: FingerParams | None) -> None:
        self.params = params if params is not None else FingerParams()
        self.model = FingerModel(self.params)
        self._plant = pack_plant_params(self.params)[None, :]  # the finger only
        self._packed_model = kernel.pack_model(self.params)
        self.rows: kernel.ControllerRows | None = None

    def settings(self, row: Array) -> None:
        """Write the estimator's settings into a row's settings header."""
        row[kernel.H_ESTIMATOR] = self.kind

    def bind(self, rows: kernel.ControllerRows) -> None:
        """Read and write ``rows`` (a controller's) from now on."""
        self.rows = rows

    def _own(self, n: int) -> kernel.ControllerRows:
        """The rows of an estimator used alone, ``n`` of them."""
        if self.rows is None or self.rows.n != n:
            self.rows = kernel.ControllerRows(n, self._plant, self._packed_model)
            for i in range(n):
                self.settings(self.rows.settings[i])
        return self.rows

    def reset(self, t: float, q: Array, qdot: Array | None = None) -> None:
        """Start at the first measurement ``q`` ``(N, 2)`` with velocity ``qdot`` (0)."""
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        rows = self._own(q.shape[0]) if self.rows is None else self.rows
        if rows.n != q.shape[0]:
            rows = self._own(q.shape[0])
        rows.estimate[:, 0:2] = q
        rows.estimate[:, 2:4] = 0.0 if qdot is None else qdot
        rows.last_q[:] = q
        rows.last_t[:] = t

    def update(self, t: float, q: Array, torque: Array | None = None) -> Array:
        """Integrate from the last sample to ``t``; the velocity estimate ``(N, 2)`` [rad/s].

        Args:
            t: Time of this sample [s].
            q: The newest measured angles ``(N, 2)`` [rad]; the observer sees the
                measurement move linearly to it from the last sample's.
            torque: Torque on the finger since the last sample, actuation plus
                measured contact ``(N, 2)`` [N·m] (the observer's; the
                differentiator reads none).
        """
        rows = self.rows
        if rows is None:
            raise RuntimeError("Call reset before update.")
        n = rows.n
        q = np.ascontiguousarray(np.broadcast_to(q, (n, 2)), dtype=np.float64)
        held = 0.0 if torque is None else np.broadcast_to(torque, (n, 2))
        rows.torque[:] = held  # used alone: the torque given is what acted
        rows.contact_torque[:] = 0.0
        index = np.arange(n)
        kernel.advance_rows(
            index, np.full(n, float(t)), q, np.zeros(n), rows.settings,
            rows.estimate, rows.last_q, rows.last_t, rows.torque,
            rows.contact_torque, rows.force, rows.plant, rows.model,
            OBSERVER_DT, np.empty(n),
        )  # fmt: skip
        return self.velocity

    @property
    def position(self) -> Array:
        """The position estimate ``(N, 2)`` [rad] (the differentiator's: the last measurement)."""
        return self._state()[:, 0:2].copy()

    @property
    def velocity(self) -> Array:
        """The velocity estimate ``(N, 2)`` [rad/s]."""
        return self._state()[:, 2:4].copy()

    def _state(self) -> Array:
        return np.zeros((1, 4)) if self.rows is None else self.rows.estimate

    def internals(self) -> dict[str, Array]:
        """The estimates, for the records."""
        return {"q_hat": self.position, "qdot_hat": self.velocity}


class NonlinearObserver(_RowsView):
    """The Nicosia–Tomei velocity observer, in one consistent form (docs/paper-deviations.md §7).

    With the estimation error ``e = y − x̂₁`` (measurement minus estimate):

    - ``d x̂₁/dt = x̂₂ + K_od e``
    - ``d x̂₂/dt = M(y)⁻¹ (τ + τ_c − C(y, x̂₂) x̂₂ − D x̂₂ − K (y − q_rest) + K_op e)``

    ``x̂₂`` is the velocity estimate the controllers use (eq. 20: ``x̂₂`` in
    place of ``x₂``). Linearised, the error obeys
    ``s² + (K_od + d/m) s + (K_od d + K_op)/m``: convergent for any positive
    gains, faster and noisier as they grow. Between samples the observer is
    integrated with RK4 (steps of at most :data:`OBSERVER_DT`), the measurement
    interpolated linearly from the last sample to the newest and the torque
    applied since the last sample held (:func:`~.observer.observer_rk4`).

    Args:
        params: The finger's parameters (the finger is known; the object is not).
        K_od: Position-injection gain [1/s] (Table II: 500).
        K_op: Velocity-injection gain [N·m/rad] (Table II: 5.8).
    """

    kind = kernel.ESTIMATOR_OBSERVER

    def __init__(
        self,
        params: FingerParams | None = None,
        K_od: npt.ArrayLike = TABLE_II.K_od,
        K_op: npt.ArrayLike = TABLE_II.K_op,
    ) -> None:
        """Validate the gains."""
        super().__init__(params)
        self.K_od = diagonal_gain("K_od", K_od, "1/s", positive=True)
        self.K_op = diagonal_gain("K_op", K_op, "N·m/rad", positive=True)

    def settings(self, row: Array) -> None:
        """The observer and its gains, in a row's settings header."""
        super().settings(row)
        row[kernel.H_K_OD : kernel.H_K_OD + 2] = self.K_od
        row[kernel.H_K_OP : kernel.H_K_OP + 2] = self.K_op

    def rates(self, q: npt.ArrayLike, torque: npt.ArrayLike) -> Array:
        """``d/dt [x̂₁, x̂₂]`` ``(N, 4)`` at the current estimate, for a measurement and a torque.

        The law :meth:`update` integrates between samples, evaluated once: for
        tests that set the analysed closed loop beside the running observer.

        Args:
            q: Measured angles ``(N, 2)`` [rad].
            torque: Torque known to act, actuation plus measured contact ``(N, 2)`` [N·m].
        """
        state = self._state()
        shape = state[:, 0:2].shape
        q = np.ascontiguousarray(np.broadcast_to(q, shape), dtype=np.float64)
        torque = np.ascontiguousarray(np.broadcast_to(torque, shape), dtype=np.float64)
        out = np.empty_like(state)
        observer_rates_batch(state, q, torque, self._plant, self.K_od, self.K_op, out)
        return out


class NumericalDifferentiator(_RowsView):
    """Backward difference of the measured angles, optionally low-pass filtered.

    ``v_k = (y_k − y_{k−1}) / T`` at the sample period ``T``; with ``cutoff``
    [rad/s] a first-order filter ``v̄_k = v̄_{k−1} + α (v_k − v̄_{k−1})``,
    ``α = T ω_c / (1 + T ω_c)`` (backward Euler of ``1 / (1 + s/ω_c)``). The
    paper's baseline ("GAC + NumDiff"); the first sample's velocity is zero.

    Args:
        cutoff: Filter cut-off [rad/s]; ``None`` for the raw difference.
        params: The finger (only for the rows it keeps; the difference knows
            no model).
    """

    kind = kernel.ESTIMATOR_NUMDIFF

    def __init__(
        self, cutoff: float | None = None, params: FingerParams | None = None
    ) -> None:
        """Validate the cut-off."""
        super().__init__(params)
        self.cutoff = None if cutoff is None else scalar_gain("cutoff", cutoff, "rad/s")

    def settings(self, row: Array) -> None:
        """The differentiator and its cut-off, in a row's settings header."""
        super().settings(row)
        row[kernel.H_CUTOFF] = np.nan if self.cutoff is None else self.cutoff
