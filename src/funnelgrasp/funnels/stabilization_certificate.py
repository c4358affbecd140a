"""The sum-of-squares program for the stabilization loop's level, and an attempt to solve it (needs Drake).

The approach loop's method (:mod:`.certificate`), carried to the force loop
through its lifted form (:class:`~funnelgrasp.funnels.lifted.LiftedStabilizationLoop`).
``V = wᵀ P w`` is the linearisation's; ``y`` holds the lifted quantities; the
equalities ``h_i(w, y) = 0`` tie ``y`` to ``w``; and ``g_j(w, y) ≥ 0`` are the
angles' inequalities and the region where the lifted form is the loop's law.
The program maximises ``ρ`` subject to

    s(w) (V − ρ) − λ V̇(w, y) + Σ μ_i h_i − Σ σ_j g_j  is a sum of squares,

with ``s = wᵀw``, ``λ ≥ 0``, free polynomials ``μ_i`` and SOS ``σ_j``, every
polynomial of degree 4 (the least that holds the equalities' degree-4
terms: the friction's sigmoid, the lever's norm, the integrator's rate).
On the set where the equalities and inequalities hold, it gives
``λ V̇ ≤ s (V − ρ) < 0`` inside ``{0 < V < ρ}``. The bound on ``ρ`` keeps
``{V ≤ ρ}`` in the angle box. A solved program would still need a check of
its solution (as :func:`.certificate.check_gram`) and the containment of
``{V ≤ ρ}`` in the region, a program of its own; neither is built, since the
level program is not solved here (docs/funnels.md).

:func:`attempt_stabilization_certificate` builds and solves it in a child
process under a time limit, and reports the program's size, the solver's
status and the time; a build or solve the time or memory limit stops is reported as such,
with the child's peak memory.
"""

from __future__ import annotations

import math
import multiprocessing
import resource
import signal
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.funnels.certificate import DEFAULT_SOLVER, require_drake, sdp_solver
from funnelgrasp.funnels.lifted import LiftedStabilizationLoop

__all__ = [
    "PROGRAM_DEGREE",
    "SOLVED",
    "StabilizationAttempt",
    "angle_box_level",
    "attempt_stabilization_certificate",
    "build_level_program",
    "program_size",
]

Array = npt.NDArray[np.float64]

#: the degree of the SOS identity and of its multipliers' products
PROGRAM_DEGREE = 4
#: the status of a program the solver solved (its solution is not yet checked)
SOLVED = "solved, unchecked"


@dataclass
class StabilizationAttempt:
    """What one attempt at the stabilization loop's level program found.

    Attributes:
        status: :data:`SOLVED`, the solver's result name on a failed solve,
            ``"time limit"``, ``"out of memory"``, ``"killed"`` (by a
            signal) or ``"failed"`` (the error in ``detail``).
        rho: The level found [-] (``nan`` unless solved).
        multiplier: ``λ`` (``nan`` unless solved).
        indeterminates: ``(w, y)``'s length.
        gram_size: Rows of the main SOS's Gram matrix.
        decision_variables: The program's decision variables.
        equality_rows: Rows of its linear equality constraints (the SOS
            identities' coefficients).
        build_s: Seconds to build it.
        solve_s: Seconds the solver ran (to the limit if stopped).
        time_limit_s: The limit on build and solve together.
        memory_limit_gb: The memory the child could take.
        peak_rss_mib: The child's peak resident memory [MiB] (``VmHWM``,
            pages shared with the parent included).
        solver: The solver's name.
        detail: A sentence on the outcome.
    """

    status: str
    rho: float
    multiplier: float
    indeterminates: int
    gram_size: int
    decision_variables: int
    equality_rows: int
    build_s: float
    solve_s: float
    time_limit_s: float
    memory_limit_gb: float
    peak_rss_mib: float
    solver: str
    detail: str

    @property
    def solved(self) -> bool:
        """Whether the solver returned a solution."""
        return self.status == SOLVED

    def as_dict(self) -> dict[str, Any]:
        """For the JSON records (``None`` for what was not reached: a level, a time)."""
        return {
            key: None if isinstance(value, float) and math.isnan(value) else value
            for key, value in asdict(self).items()
        }


def _poly_degree(poly: Any) -> int:
    return int(poly.TotalDegree())


def angle_box_level(lifted: LiftedStabilizationLoop, P: Array) -> float:
    """The largest level of ``wᵀ P w`` whose ellipsoid keeps both ``|e| ≤ angle_max``."""
    inverse = np.linalg.inv(P)
    return float(
        min((lifted.angle_max / lifted.scale[j]) ** 2 / inverse[j, j] for j in range(2))
    )


def build_level_program(lifted: LiftedStabilizationLoop, P: Array) -> dict[str, Any]:
    """The level program for ``V = wᵀ P w``: ``{"prog", "rho", "lam", "gram", "basis", "sizes"}``.

    ``ρ`` is bounded by :func:`angle_box_level` (beyond it the angles'
    inequalities no longer hold on the whole set). The main identity's Gram
    matrix is indexed by the full basis, every monomial of degree up to 2 in
    ``(w, y)``: Drake's own basis (the Newton polytope's) cannot be built in
    31 variables here (it took more than 16 GB), while the full one takes
    one to two and a half minutes and well under 1 GB.
    """
    drake = require_drake()
    prog = drake.MathematicalProgram()
    w = prog.NewIndeterminates(lifted.n_states, "w")
    y = prog.NewIndeterminates(lifted.n_lifted, "y")
    every = drake.Variables(np.concatenate([w, y]))

    def poly(expression: Any) -> Any:
        return drake.Polynomial(expression, every)

    n = len(w)
    value = poly(sum(w[i] * sum(P[i, j] * w[j] for j in range(n)) for i in range(n)))
    weight = poly(sum(w[i] * w[i] for i in range(n)))
    rates = lifted.rates(list(w), list(y))
    rate = poly(
        2.0 * sum(w[i] * sum(P[i, j] * rates[j] for j in range(n)) for i in range(n))
    )
    rho = prog.NewContinuousVariables(1, "rho")[0]
    lam = prog.NewContinuousVariables(1, "lam")[0]
    prog.AddBoundingBoxConstraint(0.0, angle_box_level(lifted, P), rho)
    prog.AddBoundingBoxConstraint(0.0, np.inf, lam)
    prog.AddLinearCost(-rho)
    identity = weight * (value - drake.Polynomial(rho)) - drake.Polynomial(lam) * rate
    for k, h in enumerate(lifted.equalities(list(w), list(y))):
        h = poly(h)
        free = prog.NewFreePolynomial(every, PROGRAM_DEGREE - _poly_degree(h), f"mu{k}")
        identity += free * h
    constraints = lifted.inequalities(list(w), list(y)) + lifted.region(
        list(w), list(y)
    )
    for k, g in enumerate(constraints):
        g = poly(g)
        degree = 2 * ((PROGRAM_DEGREE - _poly_degree(g)) // 2)
        if degree == 0:
            sigma = prog.NewContinuousVariables(1, f"sigma{k}")[0]
            prog.AddBoundingBoxConstraint(0.0, np.inf, sigma)
            identity -= drake.Polynomial(sigma) * g
        else:
            sigma, _ = prog.NewSosPolynomial(every, degree)
            identity -= sigma * g
    basis = drake.MonomialBasis(every, PROGRAM_DEGREE // 2)
    gram = prog.AddSosConstraint(identity, basis)
    rows = sum(
        c.evaluator().num_constraints() for c in prog.linear_equality_constraints()
    )
    sizes = {
        "indeterminates": len(w) + len(y),
        "gram_size": int(np.asarray(gram).shape[0]),
        "decision_variables": int(prog.num_vars()),
        "equality_rows": int(rows),
    }
    return {
        "prog": prog,
        "rho": rho,
        "lam": lam,
        "gram": gram,
        "basis": basis,
        "sizes": sizes,
    }


def program_size(lifted: LiftedStabilizationLoop) -> dict[str, int]:
    """The level program's size over the full bases, counted before it is built.

    The main identity has degree :data:`PROGRAM_DEGREE` in all ``(w, y)``;
    its Gram matrix is indexed by every monomial of degree up to 2 (the basis
    :func:`build_level_program` uses) and its coefficients give one equation
    per monomial of degree up to 4. ``schur_complement_gb`` is the dense
    Schur complement of those equations that an interior-point solver
    (CSDP) forms at every iteration, counted, not measured; removing the
    free multipliers' coefficients first makes it smaller.
    """
    variables = lifted.n_states + lifted.n_lifted
    half = PROGRAM_DEGREE // 2
    equations = math.comb(variables + PROGRAM_DEGREE, PROGRAM_DEGREE)
    return {
        "indeterminates": variables,
        "gram_size": math.comb(variables + half, half),
        "coefficient_equations": equations,
        "schur_complement_gb": round(equations * equations * 8 / 1e9, 1),
    }


def _status_kb(pid: int | str, field: str) -> int:
    """A ``/proc/<pid>/status`` entry [kB] (``VmSize``, ``VmHWM``); 0 once the process is gone."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as status:
            for line in status:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def _child(
    lifted: LiftedStabilizationLoop,
    P: Array,
    solver: str,
    memory_limit_gb: float,
    channel: Any,
) -> None:
    """Build, report the sizes, solve, report the outcome (in a child process).

    The child's address space may grow by ``memory_limit_gb`` beyond what it
    inherited; an allocation past it fails (``MemoryError``), reported. Each
    message carries the child's own peak resident memory [kB].
    """
    limit = int(_status_kb("self", "VmSize") * 1024 + memory_limit_gb * 1e9)
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

    def send(kind: str, payload: Any, seconds: float) -> None:
        # a pipe's send is written before it returns: a message survives a
        # crash right after it, and a long solve holding the interpreter (a
        # Queue's feeder thread needs it to write)
        channel.send((kind, payload, seconds, _status_kb("self", "VmHWM")))

    try:
        started = time.perf_counter()
        program = build_level_program(lifted, P)
        send("built", program["sizes"], time.perf_counter() - started)
        started = time.perf_counter()
        result = sdp_solver(solver).Solve(program["prog"])
        solve_s = time.perf_counter() - started
        if result.is_success():
            outcome = (
                SOLVED,
                float(result.GetSolution(program["rho"])),
                float(result.GetSolution(program["lam"])),
            )
        else:
            outcome = (result.get_solution_result().name, math.nan, math.nan)
    except Exception as error:  # reported, whatever it is
        send("failed", f"{type(error).__name__}: {error}", math.nan)
        return
    send("solved", outcome, solve_s)


def _checked_settings(
    lifted: LiftedStabilizationLoop,
    P: Array,
    solver: str,
    **limits: float,
) -> Array:
    """``P`` as a float array, once every setting of an attempt is checked (ValueError)."""
    units = {"time_limit": "s", "memory_limit_gb": "GB"}
    for name, limit in limits.items():
        if not (limit > 0.0 and math.isfinite(limit)):
            raise ValueError(
                f"{name} must be positive and finite [{units[name]}], got {limit!r}"
            )
    P = np.asarray(P, dtype=np.float64)
    n = lifted.n_states
    if P.shape != (n, n) or not np.allclose(P, P.T) or np.linalg.eigvalsh(P)[0] <= 0.0:
        raise ValueError(
            f"P must be a symmetric positive definite ({n}, {n}) matrix, got shape "
            f"{P.shape}"
        )
    sdp_solver(solver)  # refuses an unknown name here, not in the child
    return P


def _wait(
    child: Any, receiving: Any, deadline: float
) -> tuple[dict[str, tuple[Any, float]], int, bool]:
    """The child's messages until its last word, its death or ``deadline``.

    Returns:
        ``({kind: (payload, seconds)}, peak [kB], running)``: ``running``
        says whether the child was still at work when the wait ended.
    """
    messages: dict[str, tuple[Any, float]] = {}
    peak_kb = 0

    def receive(timeout: float) -> bool:
        nonlocal peak_kb
        try:
            if not receiving.poll(timeout):
                return False
            kind, payload, seconds, child_peak = receiving.recv()
        except (EOFError, OSError):  # the child is gone, or died mid-message
            return False
        messages[kind] = (payload, seconds)
        peak_kb = max(peak_kb, child_peak)
        return True

    while not ({"solved", "failed"} & messages.keys()):
        left = deadline - time.perf_counter()
        if left <= 0.0:
            break
        peak_kb = max(peak_kb, _status_kb(child.pid, "VmHWM"))
        if not receive(min(left, 1.0)) and not child.is_alive():
            break  # ended without a last word: killed, or crashed outside Python
    running = child.is_alive() and not ({"solved", "failed"} & messages.keys())
    while receive(0.2):  # what it sent as it ended, or just at the limit
        pass
    peak_kb = max(peak_kb, _status_kb(child.pid, "VmHWM"))
    return messages, peak_kb, running


def _solve_in_child(
    lifted: LiftedStabilizationLoop,
    P: Array,
    solver: str,
    time_limit: float,
    memory_limit_gb: float,
) -> tuple[dict[str, tuple[Any, float]], int, bool, int, float]:
    """Run :func:`_child` in a forked process until it ends or ``time_limit`` [s].

    Returns:
        The messages it sent, its peak resident memory [kB], whether it was
        still running at the limit, its exit code and the seconds it took.
    """
    context = multiprocessing.get_context("fork")
    receiving, sending = context.Pipe(duplex=False)
    child = context.Process(
        target=_child, args=(lifted, P, solver, memory_limit_gb, sending)
    )
    started = time.perf_counter()
    child.start()
    sending.close()  # the child's end: EOF here once the child is gone
    try:
        messages, peak_kb, running = _wait(child, receiving, started + time_limit)
    finally:  # an exception here (Ctrl-C) must not leave the child solving
        if child.is_alive():
            child.terminate()
            child.join(5.0)
        if child.is_alive():
            child.kill()
        child.join()
    return messages, peak_kb, running, child.exitcode, time.perf_counter() - started


def attempt_stabilization_certificate(
    lifted: LiftedStabilizationLoop,
    P: Array,
    solver: str = DEFAULT_SOLVER,
    time_limit: float = 600.0,
    memory_limit_gb: float = 16.0,
) -> StabilizationAttempt:
    """Build and solve the level program in a child process, stopped at ``time_limit`` [s].

    Args:
        lifted: The loop's lifted form.
        P: ``V = wᵀ P w`` ``(n, n)``, symmetric positive definite.
        solver: ``"csdp"``, ``"clarabel"`` or ``"scs"``.
        time_limit: [s] for building and solving together.
        memory_limit_gb: [GB] the memory the child may take beyond its parent's.

    Raises:
        ValueError: If a limit is not positive and finite, ``P`` is not
            ``(n, n)`` symmetric positive definite, or ``solver`` is unknown.
    """
    P = _checked_settings(
        lifted,
        P,
        solver,
        time_limit=time_limit,
        memory_limit_gb=memory_limit_gb,
    )
    messages, peak_kb, running, exitcode, elapsed = _solve_in_child(
        lifted, P, solver, time_limit, memory_limit_gb
    )
    sizes, build_s = messages.get("built", ({}, math.nan))
    stage = "solving" if sizes else "building the program"
    rho = lam = solve_s = math.nan
    if "solved" in messages:
        (status, rho, lam), solve_s = messages["solved"]
        detail = (
            f"{solver} returned a level of {rho:.4g} in {solve_s:.0f} s; no Gram "
            "check is built for this program, so it is no proof yet"
            if status == SOLVED
            else f"{solver} returned {status} after {solve_s:.0f} s"
        )
    elif "failed" in messages:
        failure = messages["failed"][0]
        status = "out of memory" if failure.startswith("MemoryError") else "failed"
        detail = (
            f"{stage} failed after {elapsed:.0f} s under a {memory_limit_gb:g} GB "
            f"address-space limit: {failure}"
        )
    elif not running and exitcode < 0:
        status = "killed"
        number = -exitcode
        try:
            name = f" ({signal.Signals(number).name})"
        except ValueError:  # a real-time signal has no name
            name = ""
        detail = f"{stage}, the child was killed by signal {number}{name}"
    elif not running:
        status = "failed"
        detail = f"{stage}, the child ended with exit code {exitcode}"
    else:
        status = "time limit"
        solve_s = elapsed - build_s if sizes else math.nan
        detail = f"still {stage} at the {time_limit:.0f} s limit; stopped"
    return StabilizationAttempt(
        status=status,
        rho=rho,
        multiplier=lam,
        indeterminates=lifted.n_states + lifted.n_lifted,
        gram_size=sizes.get("gram_size", -1),
        decision_variables=sizes.get("decision_variables", -1),
        equality_rows=sizes.get("equality_rows", -1),
        build_s=build_s,
        solve_s=solve_s,
        time_limit_s=time_limit,
        memory_limit_gb=memory_limit_gb,
        peak_rss_mib=peak_kb / 1024.0,
        solver=solver,
        detail=detail,
    )
