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
``λ V̇ ≤ s (V − ρ) < 0`` inside ``{0 < V < ρ}``. A solved program would still
need the containment of ``{V ≤ ρ}`` in the region and the angle box, each a
program of its own; they are not built, since the level program is not
solved here (docs/funnels.md).

:func:`attempt_stabilization_certificate` builds and solves it in a child
process under a time limit, and reports the program's size, the solver's
status and the time; a build or solve the time or memory limit stops is reported as such,
with the child's peak memory.
"""

from __future__ import annotations

import math
import multiprocessing
import queue as queue_module
import resource
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.funnels.certificate import DEFAULT_SOLVER, _solver, require_drake
from funnelgrasp.funnels.lifted import LiftedStabilizationLoop

__all__ = [
    "PROGRAM_DEGREE",
    "StabilizationAttempt",
    "angle_box_level",
    "attempt_stabilization_certificate",
    "build_level_program",
    "program_size",
]

Array = npt.NDArray[np.float64]

#: the degree of the SOS identity and of its multipliers' products
PROGRAM_DEGREE = 4


@dataclass
class StabilizationAttempt:
    """What one attempt at the stabilization loop's level program found.

    Attributes:
        status: ``"solved"``, the solver's result name on a failed solve,
            ``"time limit"``, ``"out of memory"`` or ``"failed"`` (the error
            in ``detail``).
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
        peak_rss_mb: The child's peak resident memory [MB].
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
    peak_rss_mb: float
    solver: str
    detail: str

    @property
    def solved(self) -> bool:
        """Whether the solver returned a solution."""
        return self.status == "solved"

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
    inequalities no longer hold on the whole set).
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
    gram, basis = prog.AddSosConstraint(identity)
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
    """The level program's size, counted: what the solver would be given.

    The main identity has degree :data:`PROGRAM_DEGREE` in all ``(w, y)``,
    so its Gram matrix is indexed by every monomial of degree up to 2 and
    its coefficients give one equation per monomial of degree up to 4. An
    interior-point solver (CSDP) forms the dense Schur complement of those
    equations at every iteration.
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


def _address_space_kb() -> int:
    """This process's virtual memory [kB] (``VmSize``)."""
    with open("/proc/self/status", encoding="ascii") as status:
        for line in status:
            if line.startswith("VmSize:"):
                return int(line.split()[1])
    return 0  # pragma: no cover - Linux always has it


def _child(
    lifted: LiftedStabilizationLoop,
    P: Array,
    solver: str,
    memory_limit_gb: float,
    queue: Any,
) -> None:
    """Build, report the sizes, solve, report the outcome (in a child process).

    The child's address space may grow by ``memory_limit_gb`` beyond what it
    inherited; an allocation past it fails (``MemoryError``), reported.
    """
    limit = int(_address_space_kb() * 1024 + memory_limit_gb * 1e9)
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    try:
        started = time.perf_counter()
        program = build_level_program(lifted, P)
        build_s = time.perf_counter() - started
        queue.put(("built", program["sizes"], build_s))
        started = time.perf_counter()
        result = _solver(solver).Solve(program["prog"])
        solve_s = time.perf_counter() - started
    except (MemoryError, RuntimeError) as error:
        queue.put(("failed", f"{type(error).__name__}: {error}", math.nan))
        return
    if result.is_success():
        outcome = (
            "solved",
            float(result.GetSolution(program["rho"])),
            float(result.GetSolution(program["lam"])),
        )
    else:
        outcome = (result.get_solution_result().name, math.nan, math.nan)
    queue.put(("solved", outcome, solve_s))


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
        ValueError: If a limit is not positive and finite, or ``P`` is not
            ``(n, n)`` symmetric positive definite.
    """
    for name, limit, unit in (
        ("time_limit", time_limit, "s"),
        ("memory_limit_gb", memory_limit_gb, "GB"),
    ):
        if not (limit > 0.0 and math.isfinite(limit)):
            raise ValueError(
                f"{name} must be positive and finite [{unit}], got {limit!r}"
            )
    P = np.asarray(P, dtype=np.float64)
    n = lifted.n_states
    if P.shape != (n, n) or not np.allclose(P, P.T) or np.linalg.eigvalsh(P)[0] <= 0.0:
        raise ValueError(
            f"P must be a symmetric positive definite ({n}, {n}) matrix, got shape "
            f"{P.shape}"
        )
    _solver(solver)  # refuses an unknown name here, not in the child
    context = multiprocessing.get_context("fork")
    queue = context.Queue()
    child = context.Process(
        target=_child, args=(lifted, P, solver, memory_limit_gb, queue)
    )
    started = time.perf_counter()
    child.start()
    sizes: dict[str, int] = {}
    build_s = solve_s = math.nan
    outcome: tuple[str, float, float] | None = None
    failure = ""
    while outcome is None and not failure:
        left = time_limit - (time.perf_counter() - started)
        if left <= 0.0:
            break
        try:
            kind, payload, seconds = queue.get(timeout=min(left, 1.0))
        except queue_module.Empty:
            if not child.is_alive():  # killed, or crashed outside Python
                failure = f"the child process ended with exit code {child.exitcode}"
            continue
        if kind == "built":
            sizes, build_s = payload, seconds
        elif kind == "failed":
            failure = payload
        else:
            outcome, solve_s = payload, seconds
    elapsed = time.perf_counter() - started
    if child.is_alive():
        child.terminate()
    child.join()
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    stage = "solving" if sizes else "building the program"
    rho = lam = math.nan
    if outcome is not None:
        status, rho, lam = outcome
        detail = (
            f"{solver} found level {rho:.4g} in {solve_s:.0f} s"
            if status == "solved"
            else f"{solver} returned {status} after {solve_s:.0f} s"
        )
    elif failure:
        status = "out of memory" if failure.startswith("MemoryError") else "failed"
        detail = (
            f"{stage} failed after {elapsed:.0f} s under a {memory_limit_gb:g} GB "
            f"limit: {failure}"
        )
    else:
        status = "time limit"
        solve_s = elapsed - build_s if sizes else math.nan
        detail = f"still {stage} at the {time_limit:.0f} s limit; stopped"
    return StabilizationAttempt(
        status=status,
        rho=rho,
        multiplier=lam,
        indeterminates=n + lifted.n_lifted,
        gram_size=sizes.get("gram_size", -1),
        decision_variables=sizes.get("decision_variables", -1),
        equality_rows=sizes.get("equality_rows", -1),
        build_s=build_s,
        solve_s=solve_s,
        time_limit_s=time_limit,
        memory_limit_gb=memory_limit_gb,
        peak_rss_mb=peak,
        solver=solver,
        detail=detail,
    )
