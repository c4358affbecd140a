"""Sum-of-squares certificates of the approach loop's domain of attraction (needs Drake).

A certificate proves that for a quadratic ``V(w) = wᵀ P w`` in the scaled
coordinates ``w`` every sublevel set ``{V ≤ ρ'}`` with ``ρ' < ρ`` is invariant
and attracted to the equilibrium, for Theorem 1's loop (continuous time, no
noise, no joint limits, no torque bound). The loop is the exact polynomial
form of :mod:`funnelgrasp.funnels.polynomial`: ``N(w; θ) = (det M / det₀) V̇``
with ``θ`` in a box that holds wherever ``|δ| ≤ δ_max``.

The proof, per corner ``θ_v`` of the box (:func:`level_step`):

    s(w) (V(w) − ρ) − λ_v N(w; θ_v)  is a sum of squares,   λ_v > 0,

with ``s(w) = wᵀw``. Being nonnegative, it gives
``λ_v N(w; θ_v) ≤ s(w)(V(w) − ρ) < 0`` wherever ``w ≠ 0`` and ``V(w) < ρ``.
For each ``w`` the true ``N(w; θ(w))`` is at most the largest corner value
(``N`` is multi-affine in ``θ``) as long as ``θ(w)`` is in the box, which
``ρ ≤`` the level whose ``|δ|`` reaches ``δ_max`` ensures. ``det M > 0``,
so ``V̇ < 0`` on ``{0 < V < ρ}``; with ``P ≻ 0`` each ``{V ≤ ρ'}``,
``ρ' < ρ``, is compact, invariant and attracted to the origin. The checks
that this needs (``P ≻ 0``, every ``λ_v > 0``, ``ρ ≤`` the box's level,
every Gram matrix) make :attr:`LevelProof.holds`.

The level is maximised for a fixed ``V`` (one semidefinite program per
corner); ``V`` itself by alternation (:func:`shape_step`: ``λ`` fixed, ``P``
free, maximising the ball inside ``{V ≤ 1}``), starting from the
linearisation's. Each certificate is then *checked* (:func:`check_gram`):
the Gram matrix's smallest eigenvalue against the residual of the
polynomial identity, after the solve, in double precision.
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.funnels.polynomial import (
    OUTWARD,
    ParameterBox,
    PolynomialApproachLoop,
)

__all__ = [
    "ApproachCertificate",
    "CornerProof",
    "GramCheck",
    "LevelProof",
    "certify_approach",
    "check_gram",
    "corner_level",
    "level_step",
    "require_drake",
    "sdp_solver",
    "shape_step",
]

Array = npt.NDArray[np.float64]

#: the SDP solver shipped with Drake's wheel that solves these programs best here
DEFAULT_SOLVER = "csdp"


def require_drake() -> Any:
    """``pydrake.all``, or an ImportError that says how to install it."""
    try:
        import pydrake.all as drake
    except ImportError as error:  # pragma: no cover - depends on the install
        raise ImportError(
            "certificates need Drake: pip install 'funnelgrasp[certify]'"
        ) from error
    return drake


@dataclass
class GramCheck:
    """The post-solve check of one sum-of-squares identity ``p = mᵀ Q m``.

    Löfberg's test ("Pre- and post-processing sum-of-squares programs in
    practice", IEEE TAC 2009): if every monomial of the residual
    ``r = p − mᵀ Q m`` is a product of two monomials of ``m`` and
    ``λ_min(Q) ≥ dim(m) · max|r_α|``, then ``r = mᵀ R m`` for some ``R`` with
    ``‖R‖₂ ≤ dim(m) · max|r_α|`` and ``Q + R ⪰ 0``: ``p`` is a sum of squares.
    The test here also subtracts the rounding of both sides, counted in full:
    ``dim(m) · ε · ‖Q‖₂`` for the eigenvalue and ``4 dim(m) · ε · max|p_α|``
    for the residual (``ε`` the double's machine epsilon).

    Attributes:
        size: ``dim(m)``.
        min_eigenvalue: ``λ_min(Q)``.
        residual: ``max|r_α|``.
        uncovered: Monomials of the residual that no product of ``m`` gives.
        holds: Whether the test proves ``p`` a sum of squares.
    """

    size: int
    min_eigenvalue: float
    residual: float
    uncovered: int
    holds: bool

    def as_dict(self) -> dict[str, Any]:
        """For the JSON records."""
        return {
            "basis_size": self.size,
            "gram_min_eigenvalue": self.min_eigenvalue,
            "identity_residual": self.residual,
            "uncovered_monomials": self.uncovered,
            "holds": self.holds,
        }


def check_gram(polynomial: Any, gram: Array, basis: Any) -> GramCheck:
    """:class:`GramCheck` of the numeric ``polynomial`` (a pydrake Polynomial) against ``gram`` on ``basis``."""
    gram = 0.5 * (gram + gram.T)
    n = len(basis)
    # mᵀ Q m as monomial → coefficient
    square: dict[Any, float] = {}
    for i in range(n):
        for j in range(n):
            product = basis[i] * basis[j]
            square[product] = square.get(product, 0.0) + float(gram[i, j])
    residual = {m: -c for m, c in square.items()}
    uncovered = 0
    for monomial, coefficient in polynomial.monomial_to_coefficient_map().items():
        value = float(coefficient.Evaluate())
        if monomial in residual:
            residual[monomial] += value
        elif value != 0.0:
            residual[monomial] = value
            uncovered += 1
    worst = max((abs(v) for v in residual.values()), default=0.0)
    # rounding: the residual's coefficients carry about ε · |p_α| of error and
    # eigvalsh's smallest eigenvalue about dim · ε · ‖Q‖₂ (both counted in full)
    largest = max(
        (
            abs(float(c.Evaluate()))
            for c in polynomial.monomial_to_coefficient_map().values()
        ),
        default=0.0,
    )
    eigenvalues = np.linalg.eigvalsh(gram)
    smallest = float(eigenvalues[0])
    epsilon = float(np.finfo(np.float64).eps)
    rounding = (
        n * epsilon * float(np.abs(eigenvalues).max()) + n * 4 * epsilon * largest
    )
    return GramCheck(
        n,
        smallest,
        worst,
        uncovered,
        uncovered == 0 and smallest - rounding >= n * worst,
    )


@dataclass
class CornerProof:
    """The level step's result at one corner of the parameter box."""

    theta: Array
    rho: float
    multiplier: float
    check: GramCheck | None
    status: str
    seconds: float

    def as_dict(self) -> dict[str, Any]:
        """For the JSON records."""
        return {
            "theta": self.theta.tolist(),
            "rho": self.rho,
            "multiplier": self.multiplier,
            "status": self.status,
            "seconds": self.seconds,
            "check": None if self.check is None else self.check.as_dict(),
        }


@dataclass
class LevelProof:
    """A level certified for ``V = wᵀ P w`` at every corner of ``box``.

    Attributes:
        P: ``V``'s matrix.
        box: The parameter box (``|δ| ≤ box.delta_max``).
        rho: The certified level: every ``{V ≤ ρ'}``, ``ρ' < rho``, is
            invariant and attracted (0 if a corner failed).
        rho_box: The level at which ``|δ|`` reaches ``box.delta_max``.
        corners: Each corner's proof, at the certified level.
        linear_margin: ``λ_max(PA + AᵀP)`` (must be negative).
        corner_levels: Each corner's largest level (before the back-off).
    """

    P: Array
    box: ParameterBox
    rho: float
    rho_box: float
    corners: list[CornerProof] = field(default_factory=list)
    linear_margin: float = math.nan
    corner_levels: list[float] = field(default_factory=list)

    @property
    def holds(self) -> bool:
        """Whether the argument's every condition was checked and holds.

        A positive level within the box's, ``P ≻ 0``, ``PA + AᵀP ≺ 0`` (the
        programs' quadratic part), and at every corner a positive multiplier
        and a Gram matrix that passes :func:`check_gram`.
        """
        return (
            0.0 < self.rho <= self.rho_box
            and float(np.linalg.eigvalsh(self.P)[0]) > 0.0
            and self.linear_margin < 0.0
            and len(self.corners) == len(self.box.corners())
            and all(
                c.multiplier > 0.0 and c.check is not None and c.check.holds
                for c in self.corners
            )
        )

    @property
    def ball_radius(self) -> float:
        """Radius of the largest ball ``{|w| ≤ r}`` inside ``{V ≤ rho}``."""
        return math.sqrt(self.rho / float(np.linalg.eigvalsh(self.P)[-1]))


def sdp_solver(name: str) -> Any:
    """Drake's SDP solver ``name`` (``"csdp"``, ``"clarabel"``, ``"scs"``).

    Raises:
        ValueError: If ``name`` is none of them.
    """
    drake = require_drake()
    solvers = {
        "csdp": drake.CsdpSolver,
        "clarabel": drake.ClarabelSolver,
        "scs": drake.ScsSolver,
    }
    if name not in solvers:
        raise ValueError(f"solver must be one of {sorted(solvers)}, got {name!r}")
    return solvers[name]()


class _Program:
    """One corner's polynomial pieces in a fresh MathematicalProgram."""

    def __init__(self, ploop: PolynomialApproachLoop) -> None:
        drake = require_drake()
        self.drake = drake
        self.prog = drake.MathematicalProgram()
        self.w = self.prog.NewIndeterminates(ploop.n_states, "w")
        self.indeterminates = drake.Variables(self.w)
        self.ploop = ploop

    def poly(self, expression: Any) -> Any:
        return self.drake.Polynomial(expression, self.indeterminates)

    def form(self, P: Any, right: Any = None) -> Any:
        """The polynomial ``wᵀ P right`` (``right = w`` if omitted), summed term by term.

        (numpy's ``@`` on arrays of symbolic expressions takes a float path
        and warns.)
        """
        right = self.w if right is None else right
        n = len(self.w)
        return self.poly(
            sum(self.w[i] * sum(P[i, j] * right[j] for j in range(n)) for i in range(n))
        )

    def rate_polynomial(self, P: Any, theta: Array) -> Any:
        """``N(w; θ) = (det M / det₀) · 2 wᵀ P ẇ``."""
        rates = self.ploop.scaled_rates(list(self.w), theta)
        return 2.0 * self.form(P, rates)


def corner_level(
    ploop: PolynomialApproachLoop,
    P: Array,
    theta: Array,
    rho: float | None,
    solver: str,
) -> CornerProof:
    """One corner's program: maximise ``ρ`` (``rho=None``), or prove the level ``rho`` and check it.

    ``s(w)(V − ρ) − λ N(w; θ)`` SOS with ``λ ≥ 0`` (a proof needs ``λ > 0``,
    checked by :attr:`LevelProof.holds`), ``V = wᵀ P w``. With
    ``rho`` given, the solution's Gram matrix is checked
    (:func:`check_gram`); a failed solve returns level 0 and no check.
    """
    started = time.perf_counter()
    program = _Program(ploop)
    prog, w = program.prog, program.w
    value = program.form(P)
    multiplier = program.form(np.eye(len(w)))
    lam = prog.NewContinuousVariables(1, "lam")[0]
    prog.AddBoundingBoxConstraint(0.0, np.inf, lam)
    if rho is None:
        level = prog.NewContinuousVariables(1, "rho")[0]
        prog.AddBoundingBoxConstraint(0.0, np.inf, level)
        prog.AddLinearCost(-level)
        level_poly = program.drake.Polynomial(level)
    else:
        level = None
        level_poly = program.drake.Polynomial(rho)
    rate = program.rate_polynomial(P, theta)
    sos = multiplier * (value - level_poly) - program.drake.Polynomial(lam) * rate
    gram, basis = prog.AddSosConstraint(sos)
    result = sdp_solver(solver).Solve(prog)
    status = result.get_solution_result().name
    if not result.is_success():
        return CornerProof(
            theta, 0.0, math.nan, None, status, time.perf_counter() - started
        )
    lam_value = float(result.GetSolution(lam))
    rho_value = float(result.GetSolution(level)) if level is not None else rho
    check = None
    if rho is not None:
        numeric = (
            multiplier * (value - program.drake.Polynomial(rho_value))
            - program.drake.Polynomial(lam_value) * rate
        )
        check = check_gram(numeric, result.GetSolution(gram), basis)
    return CornerProof(
        theta, rho_value, lam_value, check, status, time.perf_counter() - started
    )


def level_step(
    ploop: PolynomialApproachLoop,
    P: Array,
    delta_max: float,
    solver: str = DEFAULT_SOLVER,
    backoff: float = 0.98,
    jobs: int = 1,
) -> LevelProof:
    """The largest level of ``V = wᵀ P w`` that the corners' programs prove, checked.

    Each corner's level is maximised; the certified level is their smallest,
    capped by the box's level and times ``backoff``, and every corner's
    program is solved again at it (an interior solution) and its Gram
    matrix checked (:func:`check_gram`). ``jobs`` processes share the
    corners' programs. The level is 0 unless every check holds and
    ``PA + AᵀP`` is negative definite.
    """
    P = 0.5 * (P + P.T)
    box = ploop.box(delta_max)
    a = ploop.linear_part()
    margin = float(np.linalg.eigvalsh(P @ a + a.T @ P)[-1])
    rho_box = (delta_max / ploop.delta_bound(P, 1.0)) ** 2
    corners = box.corners()
    if margin >= 0.0 or float(np.linalg.eigvalsh(P)[0]) <= 0.0:
        return LevelProof(P, box, 0.0, rho_box, [], margin)  # no program can help
    with contextlib.ExitStack() as stack:
        if jobs > 1:
            from concurrent.futures import ProcessPoolExecutor

            each: Any = stack.enter_context(ProcessPoolExecutor(jobs)).map
        else:
            each = map
        best = list(each(_corner_max, [(ploop, P, t, None, solver) for t in corners]))
        rho = backoff * min([c.rho for c in best] + [rho_box])
        proofs = list(each(_corner_max, [(ploop, P, t, rho, solver) for t in corners]))
    proof = LevelProof(
        P, box, rho, rho_box, proofs, margin, [float(c.rho) for c in best]
    )
    if not proof.holds:
        proof.rho = 0.0
    return proof


def _corner_max(args: tuple[Any, ...]) -> CornerProof:
    """:func:`corner_level` of one tuple of arguments (for a pool's ``map``)."""
    return corner_level(*args)


def shape_step(
    ploop: PolynomialApproachLoop,
    proof: LevelProof,
    corners: list[int],
    solver: str = DEFAULT_SOLVER,
    linear_margin: float = 1e-3,
) -> Array | None:
    """A new ``P`` (at level 1) with the largest ball, the multipliers of ``proof`` fixed.

    With ``λ_v`` of the chosen ``corners`` fixed, the programs are linear in
    ``P``: ``s(w)(wᵀPw − 1) − λ_v N_P(w; θ_v)`` SOS, ``PA + AᵀP ⪯ −ε I``,
    ``|δ| ≤ δ_max`` on ``{V ≤ 1}`` (a Schur complement), and ``P ⪯ t I``
    with ``t`` minimised. ``proof``'s ``P / ρ`` is feasible when it meets the
    last two (it need not). The result is not a certificate:
    :func:`level_step` proves (or not) its level.

    Returns:
        The new ``P``, or ``None`` if the solver failed.
    """
    drake = require_drake()
    program = _Program(ploop)
    prog, _w = program.prog, program.w
    n = ploop.n_states
    P = prog.NewSymmetricContinuousVariables(n, "P")
    prog.AddPositiveSemidefiniteConstraint(P)
    t = prog.NewContinuousVariables(1, "t")[0]
    prog.AddBoundingBoxConstraint(0.0, np.inf, t)
    a = ploop.linear_part()
    # numpy's arithmetic on arrays of symbolic expressions takes a float path
    # that warns of invalid values; the expressions it builds are exact
    with np.errstate(invalid="ignore"):
        prog.AddPositiveSemidefiniteConstraint(t * np.eye(n) - P)
        prog.AddPositiveSemidefiniteConstraint(
            -(P @ a + a.T @ P) - linear_margin * np.eye(n)
        )
    # |δ| ≤ δ_max on {wᵀPw ≤ 1}: (P⁻¹)₁₁ ≤ (δ_max / scale₁)², as [[P, e₁], [e₁ᵀ, c]] ⪰ 0
    bound = (proof.box.delta_max / ploop.scale[1]) ** 2
    schur = np.empty((n + 1, n + 1), dtype=object)
    schur[:n, :n] = P
    e1 = np.zeros(n)
    e1[1] = 1.0
    schur[:n, n] = e1
    schur[n, :n] = e1
    schur[n, n] = bound
    prog.AddPositiveSemidefiniteConstraint(schur)
    value = program.form(P)
    multiplier = program.form(np.eye(n))
    for index in corners:
        corner = proof.corners[index]
        lam = corner.multiplier  # unchanged at level 1 for P / ρ (N is linear in P)
        rate = program.rate_polynomial(P, corner.theta)
        prog.AddSosConstraint(
            multiplier * (value - drake.Polynomial(1.0)) - drake.Polynomial(lam) * rate
        )
    prog.AddLinearCost(t)
    result = sdp_solver(solver).Solve(prog)
    if not result.is_success():
        return None
    return np.asarray(result.GetSolution(P), dtype=np.float64)


@dataclass
class ApproachCertificate:
    """A checked certificate of the approach loop: ``{V ≤ ρ'}``, ``ρ' < rho``, invariant and attracted.

    Attributes:
        loop: The loop's configuration (:meth:`ClosedLoop.config`).
        scaling: The units of ``w``.
        degree: Degrees of ``V``, the multipliers and the SOS polynomials.
        proof: The final :func:`level_step` (every corner checked).
        history: Each alternation round's nominal level and ball radius.
        solver: The SDP solver.
        seconds: Wall time of the whole search.
    """

    loop: dict[str, Any]
    scaling: dict[str, Any]
    degree: dict[str, int]
    proof: LevelProof
    history: list[dict[str, float]]
    solver: str
    seconds: float
    backoff: float = 0.98

    @property
    def holds(self) -> bool:
        """Whether the final proof's every check passed."""
        return self.proof.holds

    @property
    def rho(self) -> float:
        """The certified level (0 if the proof failed)."""
        return self.proof.rho

    @property
    def P(self) -> Array:
        """``V``'s matrix in ``w``."""
        return self.proof.P

    def as_dict(self) -> dict[str, Any]:
        """For the JSON records: the proof, its checks, and how it was found."""
        proof = self.proof
        eig = np.linalg.eigvalsh(proof.P)
        return {
            "kind": "certificate",
            "holds": self.holds,
            "rho": proof.rho,
            "ball_radius": proof.ball_radius if proof.rho > 0 else 0.0,
            "longest_semi_axis": math.sqrt(proof.rho / eig[0])
            if proof.rho > 0
            else 0.0,
            "P": proof.P.tolist(),
            "linear_margin": proof.linear_margin,
            "rho_box": proof.rho_box,
            "corner_levels": proof.corner_levels,
            "delta_max_rad": proof.box.delta_max,
            "box": proof.box.as_dict(),
            "corners": [c.as_dict() for c in proof.corners],
            "degree": dict(self.degree),
            "solver": self.solver,
            "tolerances": {
                "backoff": self.backoff,
                "box_outward": OUTWARD,
                "check": "gram_min_eigenvalue >= basis_size * identity_residual "
                "(Löfberg 2009)",
            },
            "loop": self.loop,
            "scaling": self.scaling,
            "history": self.history,
            "seconds": self.seconds,
            "covers": COVERS,
        }


#: what a certificate of this module is about, in words, for the records
COVERS = (
    "Theorem 1's closed loop (finger, GAC, observer; joint-torque mode) in "
    "continuous time, with exact model knowledge, no measurement noise, no "
    "joint limits, no torque bound and no disturbance; not the 1 kHz sampled "
    "controller, not the environment's tendon-driven finger."
)
#: V quadratic; multiplier s(w) = wᵀw and constant λ: SOS polynomials of degree 4
DEGREE = {"lyapunov": 2, "multiplier": 2, "rate_multiplier": 0, "sos": 4}


def certify_approach(
    ploop: PolynomialApproachLoop,
    rounds: int = 4,
    solver: str = DEFAULT_SOLVER,
    jobs: int = 1,
    delta_guard: float = 0.5,
    backoff: float = 0.98,
    progress: Any = None,
) -> ApproachCertificate:
    """Search ``V`` and its level for the approach loop, then prove and check it at every corner.

    Starting from the linearisation's ``V``, ``rounds`` alternations at the
    nominal corner ``θ(0)`` (the box's upper corner): the largest level
    (:func:`corner_level`), then :func:`shape_step` with its multiplier,
    keeping the ``V`` with the largest ball. ``delta_guard`` [rad] bounds
    ``|δ|`` on the searched ellipsoids. The best ``V`` is then proved on the
    box its own ``|δ|`` spans, every corner checked (:func:`level_step`).
    ``jobs`` processes share the corners' programs.
    """
    from funnelgrasp.funnels.lyapunov import quadratic_lyapunov

    started = time.perf_counter()
    say = progress or (lambda line: None)
    P = quadratic_lyapunov(ploop.loop, ploop.scaling).P
    nominal = ploop.box(delta_guard).upper
    history: list[dict[str, float]] = []
    best_P, best_rho, best_ball = P, 0.0, -1.0
    for round_ in range(rounds + 1):
        level = corner_level(ploop, P, nominal, None, solver)
        ball = math.sqrt(level.rho / float(np.linalg.eigvalsh(P)[-1]))
        history.append({"round": round_, "rho": level.rho, "ball_radius": ball})
        say(f"round {round_}: nominal level {level.rho:.4g}, ball {ball:.4g}")
        if ball > best_ball:
            best_P, best_rho, best_ball = P, level.rho, ball
        if round_ == rounds or level.rho <= 0:
            break
        proof = LevelProof(P, ploop.box(delta_guard), level.rho, math.inf, [level])
        shaped = shape_step(ploop, proof, [0], solver)
        if shaped is None:
            say("shape step failed: keeping the best V")
            break
        P = shaped
    if best_rho > 0.0:
        delta_max = min(math.pi / 2, ploop.delta_bound(best_P, best_rho) * (1 + 1e-6))
        proof = level_step(ploop, best_P, delta_max, solver, backoff, jobs)
    else:  # not even the nominal corner's program found a level
        proof = LevelProof(best_P, ploop.box(delta_guard), 0.0, 0.0, [])
    say(f"proof: level {proof.rho:.4g}, holds {proof.holds}")
    return ApproachCertificate(
        ploop.loop.config(),
        ploop.scaling.as_dict(),
        dict(DEGREE),
        proof,
        history,
        solver,
        time.perf_counter() - started,
        backoff,
    )
