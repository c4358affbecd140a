"""The stabilization loop's level program: its size, its limits, and the attempt's report (needs Drake)."""

from __future__ import annotations

import faulthandler
import itertools
import json
import math
import multiprocessing
import os
import signal
import time

import numpy as np
import pytest

pytest.importorskip("pydrake")

from funnelgrasp.experiments.certify import CertifyConfig, format_certify, run_certify
from funnelgrasp.funnels import stabilization_certificate
from funnelgrasp.funnels.lifted import LiftedStabilizationLoop
from funnelgrasp.funnels.lyapunov import Scaling, quadratic_lyapunov
from funnelgrasp.funnels.stabilization import StabilizationLoop
from funnelgrasp.funnels.stabilization_certificate import (
    SOLVED,
    angle_box_level,
    attempt_stabilization_certificate,
    program_size,
)


@pytest.fixture(scope="module")
def lifted_and_P():
    loop = StabilizationLoop()
    return LiftedStabilizationLoop(loop, Scaling()), quadratic_lyapunov(loop).P


def test_the_counted_size_is_the_number_of_monomials(lifted_and_P):
    lifted, _ = lifted_and_P
    size = program_size(lifted)
    n = lifted.n_states + lifted.n_lifted
    assert size["indeterminates"] == n == 31

    def monomials(degree):
        return sum(
            1
            for d in range(degree + 1)
            for _ in itertools.combinations_with_replacement(range(n), d)
        )

    assert size["gram_size"] == monomials(2)
    assert size["coefficient_equations"] == monomials(4)


def test_the_angle_box_level_touches_the_box(lifted_and_P):
    lifted, P = lifted_and_P
    rho = angle_box_level(lifted, P)
    inverse = np.linalg.inv(P)
    # the largest |w_j| on {wᵀPw ≤ ρ} is √(ρ (P⁻¹)_jj)
    largest = [math.sqrt(rho * inverse[j, j]) * lifted.scale[j] for j in range(2)]
    assert max(largest) == pytest.approx(lifted.angle_max, rel=1e-12)
    assert min(largest) <= lifted.angle_max


def test_a_stopped_attempt_says_where_it_stopped(lifted_and_P):
    lifted, P = lifted_and_P
    started = time.perf_counter()
    attempt = attempt_stabilization_certificate(lifted, P, time_limit=2.0)
    assert time.perf_counter() - started < 10.0  # the child is stopped, not awaited
    assert attempt.status == "time limit"
    assert not attempt.solved
    assert "building the program" in attempt.detail
    record = attempt.as_dict()
    assert record["rho"] is None
    assert record["build_s"] is None
    json.dumps(record, allow_nan=False)


def _tiny_program(lifted, P):
    """A program the solver solves at once: maximise ρ with 1 + x² − ρ SOS (ρ = 1)."""
    import pydrake.all as drake

    prog = drake.MathematicalProgram()
    x = prog.NewIndeterminates(1, "x")
    rho, lam = prog.NewContinuousVariables(2, "v")
    prog.AddBoundingBoxConstraint(0.0, 1.0, lam)
    prog.AddLinearCost(-rho)
    gram, basis = prog.AddSosConstraint(
        drake.Polynomial(1.0 + x[0] * x[0] - rho, drake.Variables(x))
    )
    return {
        "prog": prog,
        "rho": rho,
        "lam": lam,
        "gram": gram,
        "basis": basis,
        "sizes": {"gram_size": 2, "decision_variables": 5, "equality_rows": 3},
    }


def _raise(error):
    def build(lifted, P):
        raise error

    return build


def _kill(lifted, P):
    os.kill(os.getpid(), signal.SIGKILL)


def _built_then_abort(lifted, P):
    """Built; the solver then aborts the process (as Clarabel's failed allocation
    does): the report must still say that it was solving."""
    program = _tiny_program(lifted, P)

    class Aborting:
        def Solve(self, prog):
            faulthandler.disable()  # the abort is the test's, not a crash to trace
            os.abort()

    stabilization_certificate.sdp_solver = lambda name: Aborting()
    return program


@pytest.mark.parametrize(
    ("build", "status", "words"),
    [
        (_tiny_program, SOLVED, "returned a level of 1 in"),
        (_raise(MemoryError("std::bad_alloc")), "out of memory", "MemoryError"),
        (_raise(ValueError("no such term")), "failed", "ValueError: no such term"),
        (_kill, "killed", "killed by signal 9 (SIGKILL)"),
        (_built_then_abort, "killed", "solving, the child was killed by signal 6"),
    ],
)
def test_each_outcome_of_the_child_is_reported_as_it_happened(
    lifted_and_P, monkeypatch, build, status, words
):
    # the child is forked, so it runs the patched builder
    monkeypatch.setattr(stabilization_certificate, "build_level_program", build)
    lifted, P = lifted_and_P
    attempt = attempt_stabilization_certificate(lifted, P, time_limit=60.0)
    assert attempt.status == status
    assert words in attempt.detail
    assert attempt.solved == (status == SOLVED)
    if build is not _kill:  # a child killed at once may die before it is sampled
        assert attempt.peak_rss_mib > 0.0  # its own report of its peak
    if attempt.solved:
        assert attempt.rho == pytest.approx(1.0, abs=1e-6)
        assert attempt.gram_size == 2  # the sizes the builder reported
    else:
        assert math.isnan(attempt.rho)


def test_an_interrupted_wait_leaves_no_child_behind(lifted_and_P, monkeypatch):
    """Ctrl-C while the child builds or solves: the child is stopped, not awaited."""

    def interrupted(child, receiving, deadline):
        raise KeyboardInterrupt

    monkeypatch.setattr(
        stabilization_certificate, "build_level_program", lambda *a: time.sleep(60)
    )
    monkeypatch.setattr(stabilization_certificate, "_wait", interrupted)
    lifted, P = lifted_and_P
    started = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        attempt_stabilization_certificate(lifted, P, time_limit=60.0)
    assert time.perf_counter() - started < 10.0
    assert multiprocessing.active_children() == []


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"time_limit": 0.0}, r"time_limit must be positive and finite \[s\], got 0.0"),
        (
            {"memory_limit_gb": math.inf},
            r"memory_limit_gb must be positive and finite \[GB\], got inf",
        ),
        ({"P": np.eye(3)}, r"P must be a symmetric positive definite \(9, 9\)"),
        ({"P": -np.eye(9)}, r"P must be a symmetric positive definite"),
        ({"solver": "mosek"}, "solver must be one of"),
    ],
)
def test_bad_settings_are_refused_naming_the_argument(lifted_and_P, change, message):
    lifted, P = lifted_and_P
    arguments = {"P": P, **change}
    with pytest.raises(ValueError, match=message):
        attempt_stabilization_certificate(lifted, **arguments)


def test_the_command_records_the_check_the_size_and_the_outcome(tmp_path):
    config = CertifyConfig(
        funnel="stabilize", kod=(500.0,), samples=300, time_limit=2.0
    )
    report = run_certify(config, tmp_path)
    stored = json.loads((tmp_path / "certify.json").read_text())
    assert stored["config"]["funnel"] == "stabilize"
    row = stored["rows"][0]
    assert row["lifted_check"]["largest_relative_error"] < 1e-8
    assert row["lifted_check"]["inside_region"] > 0
    assert row["attempt"]["status"] == "time limit"
    assert row["linearisation"]["P_condition"] > 1e6  # the friction's stiff pole
    assert not (tmp_path / "certify_slice.png").exists()  # no certified set to draw
    table = format_certify(report).splitlines()
    assert len(table) == 3
    assert table[2].startswith("| 500 | csdp |")
    assert "time limit" in table[2]
    # as many cells as the header names (no stray separator in the outcome)
    assert table[2].count("|") == table[0].count("|")
