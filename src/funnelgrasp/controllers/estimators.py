"""Velocity estimators: the Nicosia–Tomei nonlinear observer and a numerical differentiator.

Velocities are not measured on the finger. The controllers ask an estimator at
every sample; both kinds share one small interface (``reset``, ``update``,
``position``, ``velocity``, ``internals``).
"""

from __future__ import annotations

import math
from typing import Protocol

import numba
import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers.gains import TABLE_II, diagonal_gain, scalar_gain
from funnelgrasp.plant import FingerModel, FingerParams, kernel, pack_plant_params

__all__ = [
    "NonlinearObserver",
    "NumericalDifferentiator",
    "VelocityEstimator",
    "measured_contact_torque",
]

Array = npt.NDArray[np.float64]

#: [s] largest RK4 step of the observer between two samples
OBSERVER_DT = 1e-4


def measured_contact_torque(model: FingerModel, q: Array, force: Array) -> Array:
    """Joint torque of the measured fingertip force, as the paper models it.

    A precision grasp (``F_cp = 0``) with the measured normal force acting
    perpendicular to the distal link at the fingertip, against flexion:
    ``τ_c = J_c(q)ᵀ [0, −F]`` (eq. 2–3 with ``a_d = l_d``). The real contact
    point and normal may differ; the estimator treats the difference as model
    error.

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


@numba.njit(cache=True, inline="always")
def observer_rates(
    p,
    row,
    m11,
    m12,
    m22,
    hh,
    y0,
    y1,
    tau_p,
    tau_d,
    kod_p,
    kod_d,
    kop_p,
    kop_d,
    a0,
    a1,
    a2,
    a3,
):
    """``d/dt [x̂₁, x̂₂]`` of the observer (see :class:`NonlinearObserver`).

    ``m11, m12, m22, hh`` are :func:`~funnelgrasp.plant.kernel.mass_terms` at the
    measurement ``(y0, y1)``; ``tau_p, tau_d`` the torque known to act (actuation
    plus measured contact) [N·m]; ``a0..a3`` the estimate ``[x̂₁, x̂₂]``. The one
    statement of the observer law: the sampled observer and the funnels'
    closed-loop kernel both call it.
    """
    e0 = y0 - a0
    e1 = y1 - a1
    # C(y, x̂₂) x̂₂ in the plant's Christoffel form
    coriolis_p = -hh * a3 * (2.0 * a2 + a3)
    coriolis_d = hh * a2 * a2
    f_p = (
        tau_p
        - p[row, kernel.P_K_P] * (y0 - p[row, kernel.P_Q_P0])
        - coriolis_p
        - p[row, kernel.P_D_P] * a2
        + kop_p * e0
    )
    f_d = (
        tau_d
        - p[row, kernel.P_K_D] * (y1 - p[row, kernel.P_Q_D0])
        - coriolis_d
        - p[row, kernel.P_D_D] * a3
        + kop_d * e1
    )
    inverse_det = 1.0 / (m11 * m22 - m12 * m12)
    return (
        a2 + kod_p * e0,
        a3 + kod_d * e1,
        (m22 * f_p - m12 * f_d) * inverse_det,
        (m11 * f_d - m12 * f_p) * inverse_det,
    )


@numba.njit(cache=True)
def _observer_derivative(p, row, y0, y1, torque, kod, kop, a0, a1, a2, a3, i):
    """``d/dt [x̂₁, x̂₂]`` at measurement ``(y0, y1)`` for sample ``i``."""
    m11, m12, m22, hh = kernel.mass_terms(p, row, math.cos(y1), math.sin(y1))
    return observer_rates(
        p,
        row,
        m11,
        m12,
        m22,
        hh,
        y0,
        y1,
        torque[i, 0],
        torque[i, 1],
        kod[0],
        kod[1],
        kop[0],
        kop[1],
        a0,
        a1,
        a2,
        a3,
    )


@numba.njit(cache=True)
def _observer_rates_batch(state, q, torque, p, kod, kop, out):
    """``d/dt [x̂₁, x̂₂]`` of every row at measurement ``q`` and torque ``torque``."""
    for i in range(state.shape[0]):
        row = i if p.shape[0] > 1 else 0
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = _observer_derivative(
            p,
            row,
            q[i, 0],
            q[i, 1],
            torque,
            kod,
            kop,
            state[i, 0],
            state[i, 1],
            state[i, 2],
            state[i, 3],
            i,
        )


@numba.njit(cache=True, inline="always")
def _observer_stage(s, k, g):
    """The RK4 stage estimate ``s + g · k`` of the 4-tuples ``s`` and ``k`` (``g`` [s])."""
    return s[0] + g * k[0], s[1] + g * k[1], s[2] + g * k[2], s[3] + g * k[3]


@numba.njit(cache=True, inline="always")
def _observer_combine(s, k1, k2, k3, k4, w):
    """The estimate 4-tuple after an RK4 step: ``s + w (k1 + 2 (k2 + k3) + k4)``, ``w = h / 6``."""
    return (
        s[0] + w * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
        s[1] + w * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
        s[2] + w * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
        s[3] + w * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]),
    )


@numba.njit(cache=True)
def observer_rk4(state, y_start, y_end, torque, p, kod, kop, h, n_steps):
    """Integrate the observer over ``n_steps`` RK4 steps of ``h``, in place.

    ``state`` is ``(N, 4)``: ``[x̂₁, x̂₂]``. The measurement moves linearly from
    ``y_start`` to ``y_end`` over the span (first-order hold, so the observer
    sees no staircase) and ``torque`` is held.
    """
    span = h * n_steps
    for i in range(state.shape[0]):
        row = i if p.shape[0] > 1 else 0
        # the mass matrix's constants once per row, and the trigonometry once per
        # measurement point (the two middle stages share theirs): the same numbers
        inertias = kernel.link_inertias(p, row)
        tau_p, tau_d = torque[i, 0], torque[i, 1]
        kod_p, kod_d, kop_p, kop_d = kod[0], kod[1], kop[0], kop[1]
        rate0 = (y_end[i, 0] - y_start[i, 0]) / span
        rate1 = (y_end[i, 1] - y_start[i, 1]) / span
        s0, s1, s2, s3 = state[i, 0], state[i, 1], state[i, 2], state[i, 3]
        for step in range(n_steps):
            t = step * h
            ya0, ya1 = y_start[i, 0] + rate0 * t, y_start[i, 1] + rate1 * t
            yb0, yb1 = ya0 + rate0 * 0.5 * h, ya1 + rate1 * 0.5 * h
            yd0, yd1 = ya0 + rate0 * h, ya1 + rate1 * h
            ma = kernel.mass_from_inertias(inertias, math.cos(ya1), math.sin(ya1))
            mb = kernel.mass_from_inertias(inertias, math.cos(yb1), math.sin(yb1))
            md = kernel.mass_from_inertias(inertias, math.cos(yd1), math.sin(yd1))
            s = (s0, s1, s2, s3)
            k1 = observer_rates(
                p, row, ma[0], ma[1], ma[2], ma[3], ya0, ya1, tau_p, tau_d,
                kod_p, kod_d, kop_p, kop_d, s0, s1, s2, s3,
            )  # fmt: skip
            g = 0.5 * h
            b0, b1, b2, b3 = _observer_stage(s, k1, g)
            k2 = observer_rates(
                p, row, mb[0], mb[1], mb[2], mb[3], yb0, yb1, tau_p, tau_d,
                kod_p, kod_d, kop_p, kop_d, b0, b1, b2, b3,
            )  # fmt: skip
            c0, c1, c2, c3 = _observer_stage(s, k2, g)
            k3 = observer_rates(
                p, row, mb[0], mb[1], mb[2], mb[3], yb0, yb1, tau_p, tau_d,
                kod_p, kod_d, kop_p, kop_d, c0, c1, c2, c3,
            )  # fmt: skip
            d0, d1, d2, d3 = _observer_stage(s, k3, h)
            k4 = observer_rates(
                p, row, md[0], md[1], md[2], md[3], yd0, yd1, tau_p, tau_d,
                kod_p, kod_d, kop_p, kop_d, d0, d1, d2, d3,
            )  # fmt: skip
            s0, s1, s2, s3 = _observer_combine(s, k1, k2, k3, k4, h / 6.0)
        state[i, 0], state[i, 1], state[i, 2], state[i, 3] = s0, s1, s2, s3


class NonlinearObserver:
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
    applied since the last sample held.

    Args:
        params: The finger's parameters (the finger is known; the object is not).
        K_od: Position-injection gain [1/s] (Table II: 500).
        K_op: Velocity-injection gain [N·m/rad] (Table II: 5.8).
    """

    def __init__(
        self,
        params: FingerParams | None = None,
        K_od: npt.ArrayLike = TABLE_II.K_od,
        K_op: npt.ArrayLike = TABLE_II.K_op,
    ) -> None:
        """Validate the gains."""
        self.params = params if params is not None else FingerParams()
        self.model = FingerModel(self.params)
        self.K_od = diagonal_gain("K_od", K_od, "1/s", positive=True)
        self.K_op = diagonal_gain("K_op", K_op, "N·m/rad", positive=True)
        self._p = pack_plant_params(self.params)[None, :]  # the finger only
        self._state = np.zeros((1, 4))
        self._last_q = np.zeros((1, 2))
        self._t = 0.0

    def reset(self, t: float, q: Array, qdot: Array | None = None) -> None:
        """Start at the first measurement ``q`` ``(N, 2)`` with velocity ``qdot`` (0)."""
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        self._state = np.zeros((q.shape[0], 4))
        self._state[:, 0:2] = q
        if qdot is not None:
            self._state[:, 2:4] = qdot
        self._last_q = q.copy()
        self._t = t

    def update(self, t: float, q: Array, torque: Array) -> Array:
        """Integrate from the last sample to ``t`` holding ``q`` and ``torque``.

        Args:
            t: Time of this sample [s].
            q: The newest measured angles ``(N, 2)`` [rad]; the observer sees the
                measurement move linearly to it from the last sample's.
            torque: Torque on the finger since the last sample, actuation plus
                measured contact ``(N, 2)`` [N·m].

        Returns:
            The velocity estimate ``x̂₂`` ``(N, 2)`` [rad/s].
        """
        q = np.ascontiguousarray(
            np.broadcast_to(q, self._last_q.shape), dtype=np.float64
        )
        span = t - self._t
        if span > 0.0:
            torque = np.ascontiguousarray(
                np.broadcast_to(torque, q.shape), dtype=np.float64
            )
            self.integrate(self._state, self._last_q, q, torque, span)
        self._last_q = q.copy()
        self._t = t
        return self.velocity

    def integrate(
        self, state: Array, q_start: Array, q_end: Array, torque: Array, span: float
    ) -> None:
        """Advance observer states ``state`` ``(N, 4)`` in place over ``span`` [s].

        The law :meth:`update` integrates (RK4 in steps of at most
        :data:`OBSERVER_DT`, the measurement moving linearly from ``q_start``
        to ``q_end``, ``torque`` held; the batched runner's compiled step
        calls :func:`observer_rk4` with the same steps). All arrays
        C-contiguous float64, ``(N, 2)``.
        """
        n_steps = max(1, math.ceil(span / OBSERVER_DT - 1e-9))
        observer_rk4(
            state, q_start, q_end, torque, self._p, self.K_od, self.K_op,
            span / n_steps, n_steps,
        )  # fmt: skip

    def rates(self, q: npt.ArrayLike, torque: npt.ArrayLike) -> Array:
        """``d/dt [x̂₁, x̂₂]`` ``(N, 4)`` at the current estimate, for a measurement and a torque.

        The law :meth:`update` integrates between samples, evaluated once: for
        tests that set the analysed closed loop beside the running observer.

        Args:
            q: Measured angles ``(N, 2)`` [rad].
            torque: Torque known to act, actuation plus measured contact ``(N, 2)`` [N·m].
        """
        shape = self._state[:, 0:2].shape
        q = np.ascontiguousarray(np.broadcast_to(q, shape), dtype=np.float64)
        torque = np.ascontiguousarray(np.broadcast_to(torque, shape), dtype=np.float64)
        out = np.empty_like(self._state)
        _observer_rates_batch(
            self._state, q, torque, self._p, self.K_od, self.K_op, out
        )
        return out

    @property
    def position(self) -> Array:
        """``x̂₁`` ``(N, 2)`` [rad]."""
        return self._state[:, 0:2].copy()

    @property
    def velocity(self) -> Array:
        """``x̂₂`` ``(N, 2)`` [rad/s]."""
        return self._state[:, 2:4].copy()

    def internals(self) -> dict[str, Array]:
        """The estimates, for the records."""
        return {"q_hat": self.position, "qdot_hat": self.velocity}


class NumericalDifferentiator:
    """Backward difference of the measured angles, optionally low-pass filtered.

    ``v_k = (y_k − y_{k−1}) / T`` at the sample period ``T``; with ``cutoff``
    [rad/s] a first-order filter ``v̄_k = v̄_{k−1} + α (v_k − v̄_{k−1})``,
    ``α = T ω_c / (1 + T ω_c)`` (backward Euler of ``1 / (1 + s/ω_c)``). The
    paper's baseline ("GAC + NumDiff"); the first sample's velocity is zero.

    Args:
        cutoff: Filter cut-off [rad/s]; ``None`` for the raw difference.
    """

    def __init__(self, cutoff: float | None = None) -> None:
        """Validate the cut-off."""
        self.cutoff = None if cutoff is None else scalar_gain("cutoff", cutoff, "rad/s")
        self._previous = np.zeros((1, 2))
        self._velocity = np.zeros((1, 2))
        self._t = 0.0

    def reset(self, t: float, q: Array, qdot: Array | None = None) -> None:
        """Start at the first measurement (velocity ``qdot`` or 0)."""
        self._previous = np.atleast_2d(np.asarray(q, dtype=np.float64)).copy()
        self._velocity = (
            np.zeros_like(self._previous)
            if qdot is None
            else np.array(qdot, dtype=np.float64)
        )
        self._t = t

    def update(self, t: float, q: Array, torque: Array | None = None) -> Array:
        """The difference quotient since the last sample (``torque`` is unused)."""
        q = np.asarray(q, dtype=np.float64)
        span = t - self._t
        if span > 0.0:
            raw = (q - self._previous) / span
            if self.cutoff is None:
                self._velocity = raw
            else:
                alpha = span * self.cutoff / (1.0 + span * self.cutoff)
                self._velocity = self._velocity + alpha * (raw - self._velocity)
        self._previous = q.copy()
        self._t = t
        return self.velocity

    @property
    def position(self) -> Array:
        """The last measurement ``(N, 2)`` [rad]."""
        return self._previous.copy()

    @property
    def velocity(self) -> Array:
        """The velocity estimate ``(N, 2)`` [rad/s]."""
        return self._velocity.copy()

    def internals(self) -> dict[str, Array]:
        """The estimates, for the records."""
        return {"q_hat": self.position, "qdot_hat": self.velocity}
