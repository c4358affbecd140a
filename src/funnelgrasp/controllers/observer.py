"""The Nicosia–Tomei observer's law, compiled: its rates and its RK4 between two samples.

The one statement of the observer: the controllers' runtime
(:mod:`.kernel`), the estimator classes (:mod:`.estimators`) and the analysed
closed loops (:mod:`funnelgrasp.funnels.closed_loop`) all call it.
"""

from __future__ import annotations

import math

import numba

from funnelgrasp.plant import kernel

__all__ = ["OBSERVER_DT", "observer_rates", "observer_rates_batch", "observer_rk4"]

#: [s] largest RK4 step of the observer between two samples
OBSERVER_DT = 1e-4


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
def observer_rates_batch(state, q, torque, p, kod, kop, out):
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
