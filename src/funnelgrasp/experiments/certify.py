"""``funnelgrasp certify``: sum-of-squares certificates of the approach loop's domain, checked.

For each ``K_od`` it searches a quadratic ``V`` and proves a level of it
(:func:`~funnelgrasp.funnels.certificate.certify_approach`, Drake's SDP
solvers), checks each Gram matrix against the identity's residual, and
cross-checks by simulation: ``samples`` starts drawn uniformly in the
certified set must all converge (to 1 % of the level) in the batched closed
loop, and the certified set is set beside the Monte-Carlo radius and the
sampled level of the linearisation's ``V`` measured in the same run. A local
search for ``V̇ > 0`` on the sampled level's boundary says whether that
sampled level is refuted. Writes ``certify.json`` (everything, with the
configuration and the seed) and ``certify_slice.png``, and prints the table.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import minimize

from funnelgrasp.checks import check_positive, check_seed
from funnelgrasp.funnels.analysis import approach_analysis
from funnelgrasp.funnels.certificate import (
    DEFAULT_SOLVER,
    ApproachCertificate,
    certify_approach,
)
from funnelgrasp.funnels.closed_loop import ClosedLoop
from funnelgrasp.funnels.lifted import LIFTED_NAMES, LiftedStabilizationLoop
from funnelgrasp.funnels.lyapunov import Scaling, quadratic_lyapunov
from funnelgrasp.funnels.polynomial import PolynomialApproachLoop
from funnelgrasp.funnels.stabilization import StabilizationLoop
from funnelgrasp.funnels.stabilization_certificate import (
    angle_box_level,
    attempt_stabilization_certificate,
    program_size,
)
from funnelgrasp.options import option
from funnelgrasp.results import prepare_output, write_json

__all__ = [
    "CertifyConfig",
    "crosscheck",
    "format_certify",
    "refute_level",
    "run_certify",
]

Array = np.ndarray
#: the funnels a certificate is sought for
CERTIFIED_FUNNELS = ("approach", "stabilize")
RESULT_FILE = "certify.json"


@dataclass
class CertifyConfig:
    """What ``funnelgrasp certify`` runs (all of it goes into ``certify.json``)."""

    funnel: str = option(
        "approach",
        help="the loop certified: approach, Theorem 1's (GAC + observer, Table II "
        "gains, target (π/4, π/2)); stabilize, the force loop on the nominal object "
        "(its program is built and attempted under --time-limit and --memory-limit)",
        choices=CERTIFIED_FUNNELS,
    )
    kod: Sequence[float] = option(
        (20.0, 200.0, 2000.0), help="observer gains K_od, comma-separated", unit="1/s"
    )
    rounds: int = option(
        5, help="alternations between the multiplier and V, from the linearisation's V"
    )
    solver: str = option(
        DEFAULT_SOLVER, help="Drake's SDP solver", choices=("csdp", "clarabel", "scs")
    )
    jobs: int = option(2, help="processes sharing the box corners' programs")
    samples: int = option(10000, help="Monte-Carlo starts drawn in each certified set")
    montecarlo_samples: int = option(
        100, help="samples per shell of the Monte-Carlo radius beside it"
    )
    seed: int = option(0, help="seed of every sample")
    dt: float = option(1e-4, help="RK4 step of the simulations", unit="s")
    horizon: float = option(
        60.0, help="longest simulated run (as funnelgrasp doa's)", unit="s"
    )
    slice_points: int = option(31, help="grid points per axis of the slice plot")
    time_limit: float = option(
        600.0,
        help="stabilize: the limit on building and solving its program",
        unit="s",
    )
    memory_limit: float = option(
        16.0, help="stabilize: the memory its program's process may take", unit="GB"
    )
    angle_max: float = option(
        0.05,
        help="stabilize: the joint-angle error its angle inequalities hold for",
        unit="rad",
    )

    def __post_init__(self) -> None:
        """Validate."""
        check_seed("seed", self.seed)
        if self.funnel not in CERTIFIED_FUNNELS:
            raise ValueError(
                f"funnel must be one of {CERTIFIED_FUNNELS}, got {self.funnel!r}"
            )
        if not self.kod or any(not (k > 0 and math.isfinite(k)) for k in self.kod):
            raise ValueError(f"kod must be positive values [1/s], got {self.kod!r}")
        for name in ("samples", "montecarlo_samples", "jobs", "slice_points"):
            if getattr(self, name) < 1:
                raise ValueError(
                    f"{name} must be at least 1, got {getattr(self, name)!r}"
                )
        if self.rounds < 0:
            raise ValueError(f"rounds must be at least 0, got {self.rounds!r}")
        check_positive("dt", self.dt, "s")
        check_positive("horizon", self.horizon, "s")
        check_positive("time_limit", self.time_limit, "s")
        check_positive("memory_limit", self.memory_limit, "GB")
        if not (0.0 < self.angle_max <= math.pi / 2):
            raise ValueError(
                f"angle_max must be in (0, π/2] rad, got {self.angle_max!r}"
            )


def _ellipsoid_points(P: Array, rho: float, n: int, rng: np.random.Generator) -> Array:
    """``n`` points uniform in ``{wᵀ P w ≤ rho}``."""
    dim = P.shape[0]
    directions = rng.normal(size=(n, dim))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    ball = directions * rng.random((n, 1)) ** (1.0 / dim)
    factor = np.linalg.cholesky(P)  # P = L Lᵀ: wᵀPw = |Lᵀ w|²
    return math.sqrt(rho) * np.linalg.solve(factor.T, ball.T).T


def _terminal_matrix(loop: ClosedLoop, scale: Array, P: Array) -> Array:
    """``T`` with ``wᵀ P w = (X − X*)ᵀ T (X − X*)``."""
    scaled = loop.z_of_x / scale[:, None]
    return scaled.T @ P @ scaled


def crosscheck(
    ploop: PolynomialApproachLoop,
    certificate: ApproachCertificate,
    samples: int,
    seed: int,
    dt: float,
    horizon: float,
    inner: float = 0.01,
) -> dict[str, Any]:
    """Simulate ``samples`` starts uniform in the certified set; count those reaching ``inner × ρ``.

    The batched closed loop (:meth:`ClosedLoop.simulate`) is the plant
    kernel's own model, not the polynomial form: the check is independent
    of the reformulation.
    """
    loop = ploop.loop
    rng = np.random.default_rng([seed, 1])
    w = _ellipsoid_points(certificate.P, certificate.rho, samples, rng)
    x0 = loop.from_z(w * ploop.scale)
    runs = loop.simulate(
        x0,
        horizon,
        dt,
        _terminal_matrix(loop, ploop.scale, certificate.P),
        inner * certificate.rho,
    )
    failing = np.flatnonzero(~runs.converged)
    return {
        "samples": samples,
        "seed": seed,
        "dt_s": dt,
        "horizon_s": horizon,
        "inner_level": inner * certificate.rho,
        "converged": int(runs.converged.sum()),
        "diverged": int(runs.diverged.sum()),
        "undecided": int(samples - runs.converged.sum() - runs.diverged.sum()),
        "longest_time_s": float(runs.steps.max() * dt),
        "failing_starts": w[failing[:10]].tolist(),
    }


def refute_level(
    ploop: PolynomialApproachLoop,
    P: Array,
    rho: float,
    seed: int,
    starts: int = 30,
) -> dict[str, Any]:
    """A local search for ``V̇ > 0`` on ``{wᵀ P w = rho}`` (BFGS from ``starts`` random points).

    Finding one refutes ``rho`` as a level where ``V̇ < 0``; finding none
    proves nothing.
    """
    factor_t_inv = np.linalg.inv(np.linalg.cholesky(P)).T
    rng = np.random.default_rng([seed, 2])

    def point(u: Array) -> Array:
        return math.sqrt(rho) * factor_t_inv @ (u / np.linalg.norm(u))

    def rate(u: Array) -> float:
        w = point(u)
        return float(2.0 * w @ P @ ploop.rates(w[None])[0])

    best, best_w = -math.inf, None
    for _ in range(starts):
        found = minimize(lambda u: -rate(u), rng.normal(size=P.shape[0]), method="BFGS")
        if -found.fun > best:
            best, best_w = -found.fun, point(found.x)
    return {
        "rho": rho,
        "largest_rate_found": best,
        "refuted": best > 0.0,
        "at": None if best_w is None else best_w.tolist(),
        "starts": starts,
        "seed": seed,
    }


def _row(
    config: CertifyConfig, kod: float, say: Callable[[str], None]
) -> dict[str, Any]:
    """One ``K_od``: the certificate, its cross-check, and the sampled evidence beside it."""
    scaling = Scaling()
    loop = ClosedLoop(K_od=kod)
    ploop = PolynomialApproachLoop(loop, scaling)
    certificate = certify_approach(
        ploop, config.rounds, config.solver, config.jobs, progress=say
    )
    row: dict[str, Any] = {"K_od": kod, "certificate": certificate.as_dict()}
    if certificate.holds:
        row["crosscheck"] = crosscheck(
            ploop, certificate, config.samples, config.seed, config.dt, config.horizon
        )
        say(f"cross-check: {row['crosscheck']['converged']}/{config.samples} converged")
    analysis = approach_analysis(K_od=kod)
    sampled = analysis.estimate_lyapunov(samples=2000, seed=config.seed)
    linear = quadratic_lyapunov(loop, scaling)
    row["sampled_level"] = {
        "rho": sampled.level,
        "ball_radius": sampled.radius,
        "refutation": refute_level(ploop, linear.P, sampled.level, config.seed),
    }
    mc = analysis.estimate_montecarlo(
        config.montecarlo_samples,
        seed=config.seed,
        directions="full",
        dt=config.dt,
        horizon=config.horizon,
    )
    row["montecarlo_radius"] = mc.radius
    cert = row["certificate"]
    row["inside_montecarlo_ball"] = cert["longest_semi_axis"] <= mc.radius
    return row


def run_certify(
    config: CertifyConfig,
    out: str | Path,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Certify each ``K_od``, write ``certify.json`` and the slice plot; return the report."""
    say = progress or (lambda line: None)
    out = prepare_output(out, (RESULT_FILE,), overwrite=True)
    started = time.perf_counter()
    rows = []
    row_of = _row if config.funnel == "approach" else _stabilize_row
    for kod in config.kod:
        say(f"K_od = {kod:g} 1/s")
        rows.append(row_of(config, float(kod), say))
        # each finished K_od is kept at once: a long run loses at most one
        report = {
            "config": asdict(config),
            "rows": rows,
            "seconds": time.perf_counter() - started,
        }
        write_json(out / RESULT_FILE, report)
    if config.funnel == "approach":  # the stabilize program certifies no set to plot
        with contextlib.suppress(ImportError):  # matplotlib: the plot extra
            _plot_slice(config, rows, out / "certify_slice.png")
    return report


def check_lifted_form(
    lifted: LiftedStabilizationLoop, samples: int, seed: int
) -> dict[str, Any]:
    """Compare the lifted form's ``ẇ`` with the compiled loop's at random states in its region.

    ``samples`` scaled states, a third each at radii 1e-3, 1e-2 and 1e-1
    (Gaussian directions); those inside the region and the angle box are
    kept. Reports how many, the largest relative error of ``ẇ`` (against
    ``|ẇ|∞`` of each state) and the largest equality residual.
    """
    rng = np.random.default_rng(seed)
    radii = np.repeat([1e-3, 1e-2, 1e-1], -(-samples // 3))[:samples]
    w = rng.normal(size=(samples, lifted.n_states)) * radii[:, None]
    y = lifted.lifted_values(w)
    conditions = lifted.region(w.T, y.T) + lifted.inequalities(w.T, y.T)
    inside = np.all(np.array(conditions) > 0.0, axis=0)
    w, y = w[inside], y[inside]
    if not inside.any():
        return {
            "samples": samples,
            "inside_region": 0,
            "seed": seed,
            "largest_relative_error": None,
            "largest_equality_residual": None,
        }
    loop = lifted.loop
    reference = loop.z_rates(loop.from_z(w * lifted.scale)) / lifted.scale
    lifted_rates = np.array(lifted.rates(w.T, y.T)).T
    size = np.max(np.abs(reference), axis=1, keepdims=True)
    residuals = np.array(lifted.equalities(w.T, y.T))
    return {
        "samples": samples,
        "inside_region": int(inside.sum()),
        "seed": seed,
        "largest_relative_error": float(
            np.max(np.abs(lifted_rates - reference) / size)
        ),
        "largest_equality_residual": float(np.max(np.abs(residuals))),
    }


def _stabilize_row(
    config: CertifyConfig, kod: float, say: Callable[[str], None]
) -> dict[str, Any]:
    """One ``K_od`` of the force loop: its lifted form checked, its program counted and attempted."""
    scaling = Scaling()
    loop = StabilizationLoop(K_od=kod)
    lifted = LiftedStabilizationLoop(loop, scaling, config.angle_max)
    linear = quadratic_lyapunov(loop, scaling)
    eigenvalues = np.linalg.eigvals(linear.A)
    p_eigenvalues = np.linalg.eigvalsh(linear.P)
    size = program_size(lifted)
    say(
        f"lifted form: {size['indeterminates']} indeterminates; the program's Gram "
        f"matrix has {size['gram_size']} rows, {size['coefficient_equations']} "
        "coefficient equations"
    )
    check = check_lifted_form(lifted, min(config.samples, 3000), config.seed)
    say(
        f"lifted form against the kernel: {check['largest_relative_error']:.2g} at "
        f"{check['inside_region']} states"
    )
    attempt = attempt_stabilization_certificate(
        lifted, linear.P, config.solver, config.time_limit, config.memory_limit
    )
    say(f"program: {attempt.detail}")
    return {
        "K_od": kod,
        "equilibrium": loop.equilibrium().tolist(),
        "lifted_names": list(LIFTED_NAMES),
        "lifted_check": check,
        "linearisation": {
            "fastest_pole": float(eigenvalues.real.min()),
            "slowest_pole": float(eigenvalues.real.max()),
            "P_condition": float(p_eigenvalues[-1] / p_eigenvalues[0]),
            "P": linear.P.tolist(),
        },
        "angle_box_level": angle_box_level(lifted, linear.P),
        "program_size": size,
        "attempt": attempt.as_dict(),
    }


def _plot_slice(config: CertifyConfig, rows: list[dict[str, Any]], path: Path) -> None:
    """The certified ellipse in the plane (δ, distal velocity-estimate error) inside simulated starts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    held = [r for r in rows if r["certificate"]["holds"]]
    if not held:
        return
    row = held[len(held) // 2]
    P = np.array(row["certificate"]["P"])
    rho = row["certificate"]["rho"]
    loop = ClosedLoop(K_od=row["K_od"])
    ploop = PolynomialApproachLoop(loop, Scaling())
    i, j = 1, 7  # w₁ = δ / 0.1 rad, w₇ = (x̂₂,d − q̇_d) / 1 rad/s
    # the slice of {wᵀPw ≤ ρ} in the (i, j) plane
    block = P[np.ix_([i, j], [i, j])]
    angles = np.linspace(0.0, 2.0 * math.pi, 200)
    circle = np.stack([np.cos(angles), np.sin(angles)])
    ellipse = np.linalg.solve(np.linalg.cholesky(block).T, circle) * math.sqrt(rho)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.5))
    for ax, reach in zip(
        axes, (3.0 * np.abs(ellipse).max(), row["montecarlo_radius"] * 1.5), strict=True
    ):
        grid = np.linspace(-reach, reach, config.slice_points)
        a, b = np.meshgrid(grid, grid)
        w = np.zeros((a.size, 10))
        w[:, i], w[:, j] = a.ravel(), b.ravel()
        runs = loop.simulate(
            loop.from_z(w * ploop.scale),
            config.horizon,
            config.dt,
            _terminal_matrix(loop, ploop.scale, P),
            0.01 * rho,
        )
        ok = runs.converged
        ax.scatter(w[ok, i], w[ok, j], s=6, c="tab:green", label="converged")
        ax.scatter(w[~ok, i], w[~ok, j], s=6, c="tab:red", label="did not")
        ax.plot(ellipse[0], ellipse[1], "k-", label="certified set")
        ax.set_xlabel("w₁: distal tracking error / 0.1 rad")
        ax.set_ylabel("w₇: distal velocity-estimate error / (1 rad/s)")
        ax.set_title(f"K_od = {row['K_od']:g} 1/s, half-width {reach:.3g}")
    axes[0].legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _observer_radius(P: Array, rho: float) -> float:
    """Radius of the largest ball of observer errors alone (``w₄..w₇``) inside ``{wᵀPw ≤ rho}``."""
    block = np.asarray(P)[4:8, 4:8]
    return math.sqrt(rho / float(np.linalg.eigvalsh(block)[-1])) if rho > 0 else 0.0


def format_certify(report: dict[str, Any]) -> str:
    """The README's table: certified level and balls beside the sampled evidence.

    Every column comes from ``certify.json``: the observer-error ball from
    the stored ``P`` and ``ρ``. A stabilize report gives its program's size
    and the attempt's outcome instead.
    """
    if report.get("config", {}).get("funnel") == "stabilize":
        return _format_stabilize(report)
    lines = [
        "| `K_od` [1/s] | certified `ρ` | ball radius, full state | ball radius, observer "
        "error only | distal error `δ` within ± [rad] | starts in it that converged | Monte-Carlo "
        "radius, full state | linearisation's `V`: sampled `ρ` (ball) | sampled `ρ` refuted |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for row in report["rows"]:
        cert = row["certificate"]
        check = row.get("crosscheck")
        converged = (
            f"{check['converged']}/{check['samples']}" if check is not None else "—"
        )
        sampled = row["sampled_level"]
        refuted = sampled["refutation"]
        held = cert["holds"]
        lines.append(
            f"| {row['K_od']:g} | "
            + (f"{cert['rho']:.3g}" if held else "no proof")
            + f" | {cert['ball_radius']:.3g} | "
            f"{_observer_radius(np.array(cert['P']), cert['rho']):.3g} | "
            f"{cert['box']['delta_max_rad']:.3g} | {converged} | "
            f"{row['montecarlo_radius']:.3g} | {sampled['rho']:.3g} "
            f"({sampled['ball_radius']:.3g}) | "
            + (
                f"yes (V̇ = {refuted['largest_rate_found']:.3g} > 0 found)"
                if refuted["refuted"]
                else "no"
            )
            + " |"
        )
    return "\n".join(lines)


def _format_stabilize(report: dict[str, Any]) -> str:
    """The stabilize report's table: the lifted form's check, the program's size, the outcome."""
    lines = [
        "| `K_od` [1/s] | solver | lifted form vs kernel (states) | indeterminates | "
        "Gram rows, full basis | coefficient equations, full basis | their dense Schur "
        "complement [GB] (counted) | `cond P` (linearisation) | outcome |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for row in report["rows"]:
        check, size = row["lifted_check"], row["program_size"]
        error = check["largest_relative_error"]
        lines.append(
            f"| {row['K_od']:g} | {row['attempt']['solver']} | "
            f"{'—' if error is None else f'{error:.2g}'} "
            f"({check['inside_region']}) | {size['indeterminates']} | "
            f"{size['gram_size']} | {size['coefficient_equations']} | "
            f"{size['schur_complement_gb']:g} | "
            f"{row['linearisation']['P_condition']:.2g} | "
            f"{row['attempt']['status']}: {row['attempt']['detail']} |"
        )
    return "\n".join(lines)
