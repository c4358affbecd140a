"""Sum-of-squares certificates: the Gram check can fail, a proof holds, a false level is refused.

Needs Drake (the certify extra, which CI installs); skipped without it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("pydrake")

from pydrake.all import MathematicalProgram, Polynomial, Variables

from funnelgrasp.experiments.certify import crosscheck, refute_level
from funnelgrasp.funnels import certificate
from funnelgrasp.funnels.closed_loop import ClosedLoop
from funnelgrasp.funnels.lyapunov import Scaling, quadratic_lyapunov
from funnelgrasp.funnels.polynomial import PolynomialApproachLoop


def _square():
    """``p = (x − y)² + x² = [x, y] Q [x, y]ᵀ`` with ``Q = [[2, −1], [−1, 1]]``."""
    prog = MathematicalProgram()
    x = prog.NewIndeterminates(2, "x")
    p = Polynomial((x[0] - x[1]) ** 2 + x[0] ** 2, Variables(x))
    basis = np.array([Polynomial(x[0], Variables(x)), Polynomial(x[1], Variables(x))])
    monomials = np.array([next(iter(b.monomial_to_coefficient_map())) for b in basis])
    return p, monomials, x


def test_the_gram_check_accepts_a_true_decomposition_and_refuses_false_ones():
    p, basis, x = _square()
    good = np.array([[2.0, -1.0], [-1.0, 1.0]])
    assert certificate.check_gram(p, good, basis).holds
    # the identity off by a little more than the smallest eigenvalue allows
    off = good + np.array([[0.0, 0.0], [0.0, 0.5]])
    check = certificate.check_gram(p, off, basis)
    assert not check.holds
    assert check.residual == pytest.approx(0.5)
    # a Gram matrix that is not positive semidefinite, identity exact
    indefinite_p = Polynomial(x[0] ** 2 - x[1] ** 2, Variables(x))
    indefinite = np.diag([1.0, -1.0])
    assert not certificate.check_gram(indefinite_p, indefinite, basis).holds
    # a residual on a cross term the polynomial lacks (x·y) counts too
    cross = good + np.array([[0.0, 0.3], [0.3, 0.0]])
    check = certificate.check_gram(p, cross, basis)
    assert not check.holds
    assert check.residual == pytest.approx(0.6)
    # a monomial no product of the basis gives (x³) cannot be covered
    cubic = p + Polynomial(x[0] ** 3, Variables(x))
    check = certificate.check_gram(cubic, good, basis)
    assert check.uncovered == 1
    assert not check.holds


@pytest.fixture(scope="module")
def small_certificate():
    """The linearisation's V at K_od = 200, proved on every corner (no V search)."""
    ploop = PolynomialApproachLoop(ClosedLoop(K_od=200.0), Scaling())
    return ploop, certificate.certify_approach(ploop, rounds=0, jobs=2)


def test_a_small_certificate_holds_with_every_gram_matrix_checked(small_certificate):
    ploop, cert = small_certificate
    assert cert.holds
    assert cert.rho > 0.0
    record = cert.as_dict()
    assert record["kind"] == "certificate"
    assert len(record["corners"]) == 8
    for corner in record["corners"]:
        check = corner["check"]
        assert check["uncovered_monomials"] == 0
        assert (
            check["gram_min_eigenvalue"]
            >= check["basis_size"] * check["identity_residual"]
        )
    # the box the proof used holds every δ of the certified set
    assert ploop.delta_bound(cert.P, cert.rho) <= cert.proof.box.delta_max
    # the linearisation's own V: its quadratic part is −|w|² exactly
    assert record["linear_margin"] == pytest.approx(-1.0, rel=1e-6)


def test_the_certified_level_survives_a_search_for_a_counterexample(small_certificate):
    ploop, cert = small_certificate
    assert not refute_level(ploop, cert.P, cert.rho, seed=0, starts=10)["refuted"]
    # while ten times the level is refuted: the certificate is not vacuous
    assert refute_level(ploop, cert.P, 10.0 * cert.rho, seed=0, starts=10)["refuted"]


def test_the_program_refuses_a_level_that_is_false(small_certificate):
    ploop, cert = small_certificate
    corner = cert.proof.box.upper
    false = certificate.corner_level(ploop, cert.P, corner, 10.0 * cert.rho, "csdp")
    assert false.check is None or not false.check.holds


def test_simulated_starts_in_the_certified_set_all_converge(small_certificate):
    ploop, cert = small_certificate
    result = crosscheck(ploop, cert, samples=500, seed=0, dt=1e-4, horizon=30.0)
    assert result["converged"] == 500, result


def test_the_linearisations_v_is_where_the_search_starts():
    ploop = PolynomialApproachLoop(ClosedLoop(K_od=20.0), Scaling())
    P = quadratic_lyapunov(ploop.loop, ploop.scaling).P
    proof = certificate.corner_level(ploop, P, ploop.box(0.1).upper, None, "csdp")
    assert proof.rho > 0.0
    assert proof.multiplier >= 0.0


def test_a_proof_without_every_condition_does_not_hold(small_certificate):
    _ploop, cert = small_certificate
    proof = cert.proof
    assert proof.holds
    for broken in (
        {"linear_margin": 1e-3},  # the quadratic part not negative definite
        {"rho": 2.0 * proof.rho_box},  # a level beyond the box's
        {"P": -proof.P},  # V not positive definite
        {"corners": proof.corners[:-1]},  # a corner missing
    ):
        assert not dataclasses.replace(proof, **broken).holds, broken
    unproved = dataclasses.replace(proof.corners[0], multiplier=0.0)
    assert not dataclasses.replace(proof, corners=[unproved, *proof.corners[1:]]).holds
