"""The approach loop's polynomial form: equal to the kernel, its box sound, multi-affine in θ."""

from __future__ import annotations

import math

import numpy as np
import pytest

from funnelgrasp.funnels.closed_loop import ClosedLoop
from funnelgrasp.funnels.lyapunov import Scaling, quadratic_lyapunov
from funnelgrasp.funnels.polynomial import ParameterBox, PolynomialApproachLoop


def _ploop(kod: float = 200.0) -> PolynomialApproachLoop:
    return PolynomialApproachLoop(ClosedLoop(K_od=kod), Scaling())


@pytest.mark.parametrize("kod", [20.0, 500.0, 2000.0])
def test_the_polynomial_form_at_the_true_parameters_is_the_kernels_loop(kod):
    ploop = _ploop(kod)
    loop = ploop.loop
    w = np.random.default_rng(0).normal(size=(2000, 10)) * 5.0  # δ up to ~2 rad
    mine = ploop.rates(w)
    kernel = (loop.rates(loop.from_z(w * ploop.scale)) @ loop.z_of_x.T) / ploop.scale
    # the two differ only by rounding: the kernel solves with 1/det, we with adj
    assert np.max(np.abs(mine - kernel) / (1.0 + np.abs(kernel))) < 1e-10


def test_its_linear_part_is_the_linearisation():
    ploop = _ploop()
    linear = quadratic_lyapunov(ploop.loop, ploop.scaling).A
    assert np.allclose(
        ploop.linear_part(), linear, rtol=1e-6, atol=1e-6 * np.abs(linear).max()
    )


@pytest.mark.parametrize("delta_max", [1e-3, 0.1, 1.0, math.pi / 2])
def test_the_box_holds_every_parameter_value_where_delta_is_within_its_bound(delta_max):
    ploop = _ploop()
    box = ploop.box(delta_max)
    w = np.zeros((4001, 10))
    w[:, 1] = np.linspace(-delta_max, delta_max, 4001) / ploop.scale[1]
    assert np.all(box.contains(ploop.theta(w)))
    # and it is no wider than it must be: just outside, the values leave it
    w[:, 1] *= 1.01
    assert not np.all(box.contains(ploop.theta(w)))


def test_the_rates_are_multi_affine_in_theta_so_the_corners_bound_them():
    ploop = _ploop()
    rng = np.random.default_rng(1)
    box = ploop.box(0.3)
    P = quadratic_lyapunov(ploop.loop, ploop.scaling).P
    w = rng.normal(size=(200, 10)).T

    def rate(theta):
        return 2.0 * np.einsum(
            "in,ij,jn->n", w, P, np.array(ploop.scaled_rates(w, theta))
        )

    lower, upper = box.lower, box.upper
    for k in range(3):  # affine along each entry: the midpoint is the mean of the ends
        a, b = lower.copy(), lower.copy()
        b[k] = upper[k]
        middle = 0.5 * (a + b)
        assert np.allclose(
            rate(middle), 0.5 * (rate(a) + rate(b)), rtol=1e-9, atol=1e-9
        )
    corners = np.max([rate(c) for c in box.corners()], axis=0)
    for theta in rng.uniform(lower, upper, size=(50, 3)):
        assert np.all(rate(theta) <= corners + 1e-9 * np.abs(corners))


def test_bad_loops_and_boxes_are_refused_with_what_was_given():
    with pytest.raises(ValueError, match="disturbance"):
        PolynomialApproachLoop(ClosedLoop(disturbance=(0.01, 0.0)), Scaling())
    with pytest.raises(ValueError, match="torque_bound"):
        PolynomialApproachLoop(ClosedLoop(torque_bound=1.0), Scaling())
    with pytest.raises(ValueError, match=r"π/2 rad.*0\.5"):
        PolynomialApproachLoop(ClosedLoop(target=(0.5, 0.5)), Scaling())
    with pytest.raises(ValueError, match=r"delta_max must be in \(0, π/2\] rad, got 2"):
        ParameterBox.of(1e-4, 2.0)
