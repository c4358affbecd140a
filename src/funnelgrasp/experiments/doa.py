"""The domain-of-attraction sweep: does the domain grow with ``K_od`` (Theorem 1, Remark 1)?

It measures the domain of attraction of Theorem 1's loop (GAC + observer at
Table II gains, no torque bound and no joint stops) or of the stabilization
loop (force controller in tendon mode + observer on the middle object of the
environment's ranges), in continuous time without sampling or noise, by
Monte-Carlo shells and sampled Lyapunov levels. For each ``K_od`` a
:class:`~funnelgrasp.funnels.analysis.LoopAnalysis` gives the largest sampled
level of the linearisation's Lyapunov function, for the approach the paper's
``V = zᵀ B(y) z`` (where ``B`` is positive definite, its largest sampled level;
the paper gives no ``V`` for the force loop), and Monte-Carlo radii on full
shells and on observer-error shells. These are analyses of the loops, not the
supervisor's funnels.
Writes ``doa.json``, ``doa_radius.png`` (radius against ``K_od``) and
``doa_slice.png`` (a 2-D slice of the domain), and prints the table.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from funnelgrasp.backends import Backend, LocalBackend, Work, run_in_order
from funnelgrasp.checks import check_positive, check_seed
from funnelgrasp.controllers.approach import FIG2_TARGET
from funnelgrasp.funnels.analysis import (
    DomainEstimate,
    LoopAnalysis,
    approach_analysis,
    stabilization_analysis,
)
from funnelgrasp.funnels.closed_loop import BatchedLoop
from funnelgrasp.funnels.lyapunov import paper_lyapunov, sampled_level
from funnelgrasp.funnels.montecarlo import failing_points
from funnelgrasp.funnels.theorem1 import KOD_LADDER, gain_conditions
from funnelgrasp.options import option
from funnelgrasp.progress import bar
from funnelgrasp.results import prepare_output, replacing, write_json

__all__ = ["LOOPS", "DoaConfig", "doa_row", "format_doa", "run_doa"]

#: the loops a sweep can analyse: Theorem 1's and the stabilization loop
LOOPS = ("approach", "stabilize")
#: [s] default RK4 step per loop: the stabilization loop's friction is stiff
#: (a pole near −2e4 1/s at F_ref, growing with the force), so it gets half of
#: the approach's step (docs/funnels.md)
DEFAULT_LOOP_STEP = {"approach": 1e-4, "stabilize": 5e-5}


@dataclass
class DoaConfig:
    """What a sweep runs (all of it goes into ``doa.json``)."""

    loop: str = option(
        "approach",
        help="the closed loop analysed: approach, Theorem 1's (GAC + observer); "
        "stabilize, the force controller (tendon) + observer on the middle object "
        "of the environment's ranges",
        choices=LOOPS,
    )
    kod: Sequence[float] = option(
        KOD_LADDER, help="observer gains K_od, comma-separated", unit="1/s"
    )
    samples: int = option(100, help="Monte-Carlo samples per shell")
    seed: int = option(0, help="seed of every sample")
    lyapunov_samples: int = option(
        2000, help="points per round of a Lyapunov level's sampled check"
    )
    dt: float | None = option(
        None,
        help="RK4 step; the loop's if omitted ("
        + ", ".join(f"{step:g} for {name}" for name, step in DEFAULT_LOOP_STEP.items())
        + ")",
        unit="s",
    )
    horizon: float = option(60.0, help="longest run", unit="s")
    bisections: int = option(6, help="bisection steps after the first failing shell")
    r_max: float = option(1e3, help="largest shell radius tried (scaled units)")
    slice_kod: float | None = option(
        None, help="K_od of the 2-D slice; the ladder's middle if omitted", unit="1/s"
    )
    slice_points: int = option(21, help="grid points per axis of the slice")
    target: tuple[float, float] = option(
        FIG2_TARGET, help="approach: the target pose 'q_p,q_d'", unit="rad"
    )
    force_reference: float = option(
        0.35, help="stabilize: the reference force F_ref", unit="N"
    )
    extra: dict[str, Any] = option(
        help="anything else to record", default_factory=dict, command_line=False
    )

    def __post_init__(self) -> None:
        """Validate; ``dt`` ``None`` takes the loop's :data:`DEFAULT_LOOP_STEP`."""
        check_seed("seed", self.seed)
        if self.loop not in LOOPS:
            raise ValueError(f"loop must be one of {LOOPS}, got {self.loop!r}")
        if self.dt is None:
            self.dt = DEFAULT_LOOP_STEP[self.loop]
        if not self.kod or any(not (k > 0 and math.isfinite(k)) for k in self.kod):
            raise ValueError(f"kod must be positive values [1/s], got {self.kod!r}")
        if self.samples < 1:
            raise ValueError(f"samples must be at least 1, got {self.samples!r}")
        check_positive("dt", self.dt, "s")
        check_positive("horizon", self.horizon, "s")


def _make_analysis(config: DoaConfig, kod: float) -> LoopAnalysis:
    if config.loop == "approach":
        return approach_analysis(target=config.target, K_od=kod)
    return stabilization_analysis(force_reference=config.force_reference, K_od=kod)


def _paper_estimate(analysis: LoopAnalysis, config: DoaConfig) -> dict[str, Any]:
    """The paper's ``V = zᵀ B(y) z`` for the approach loop; nothing for the others."""
    if config.loop != "approach":
        return {
            "paper_B_min_eigenvalue": None,
            "paper_rho": None,
            "paper_note": "the paper gives no Lyapunov function for this loop",
            "conditions": None,
        }
    paper = paper_lyapunov(analysis.loop, analysis.scaling)
    b_min = float(paper.smallest_eigenvalue(np.linspace(-math.pi, math.pi, 361)).min())
    level = sampled_level(
        paper.value, paper.rate, paper.sample, 1e3, config.lyapunov_samples, config.seed
    )
    return {
        "paper_B_min_eigenvalue": b_min,
        "paper_rho": level.rho,
        "paper_note": level.note,
        "conditions": gain_conditions(
            analysis.loop, float(np.max(np.abs(config.target))) + 1.0
        ).as_dict(),
    }


def _slice(
    loop: BatchedLoop,
    analysis: LoopAnalysis,
    observer: DomainEstimate,
    config: DoaConfig,
) -> dict[str, Any]:
    """Convergence over a plane through failing observer-error directions.

    The plane is spanned by the direction of the first sample that failed on
    the smallest failing observer shell and the next failing direction not
    nearly parallel to it (orthonormalised; the velocity-estimation error
    ``z₂_d`` if there is none), so it cuts the domain's boundary where the
    bisection found it. It spans twice the observer radius. Without a failing
    sample it is the plane of the two velocity-estimation errors.
    """
    n = config.slice_points
    radius = observer.radius
    failing = failing_points(loop, analysis.goal, observer.evidence, max_points=2)
    failing = failing / np.linalg.norm(failing, axis=1, keepdims=True)
    basis = np.zeros((2, loop.n_states))
    if failing.shape[0] == 0:
        basis[0, 6] = basis[1, 7] = 1.0
        axes = ["w[6]: z₂_p / rate unit", "w[7]: z₂_d / rate unit"]
    else:
        basis[0] = failing[0]
        others = [u for u in failing[1:] if abs(u @ basis[0]) < 0.95]
        # else the velocity-estimation error least aligned with the first
        fallback = np.eye(loop.n_states)[
            6 if abs(basis[0, 7]) > abs(basis[0, 6]) else 7
        ]
        second = others[0] if others else fallback
        second = second - (second @ basis[0]) * basis[0]
        basis[1] = second / np.linalg.norm(second)
        axes = [
            "u₁: first failing direction",
            "u₂: next failing direction"
            if others
            else "u₂: a velocity-estimation error",
        ]
    span = 2.0 * max(radius, 1.0)
    axis = np.linspace(-span, span, n)
    grid_a, grid_b = np.meshgrid(axis, axis, indexing="ij")
    w = grid_a.reshape(-1, 1) * basis[0] + grid_b.reshape(-1, 1) * basis[1]
    runs = loop.simulate(
        analysis.lyapunov.x_of_w(w),
        config.horizon,
        config.dt,
        analysis.lyapunov.terminal_matrix(),
        analysis.goal.rho,
    )
    return {
        "axes": axes,
        "basis": basis.tolist(),
        "values": axis.tolist(),
        "converged": runs.converged.reshape(n, n).astype(int).tolist(),
        "radius_observer": radius,
        "kod": loop.K_od.tolist(),
    }


def _fastest_pole_times_dt(loop: BatchedLoop, kod: float, dt: float) -> float:
    """The loop's fastest pole [1/s] times the RK4 step [s]; warns near RK4's limit."""
    # RK4 is stable for |λ dt| < 2.8 on a real pole: say so when close
    lambda_dt = float(np.max(np.abs(np.linalg.eigvals(loop.jacobian())))) * dt
    if lambda_dt > 2.0:
        print(
            f"warning: K_od={kod:g}: the fastest pole times dt is {lambda_dt:.2f}, "
            "close to RK4's stability limit 2.8: choose a smaller --dt",
            file=sys.stderr,
        )
    return lambda_dt


def _sweep_row(
    analysis: LoopAnalysis, config: DoaConfig, kod: float
) -> tuple[dict[str, Any], DomainEstimate]:
    """One ``K_od``'s estimates: Lyapunov level, Monte-Carlo radii, the paper's ``V``.

    Returns:
        The sweep's row and the observer-error shells' estimate (the slice needs it).
    """
    lambda_dt = _fastest_pole_times_dt(analysis.loop, kod, config.dt)
    lyapunov = analysis.estimate_lyapunov(config.lyapunov_samples, config.seed)
    options = {
        "horizon": config.horizon,
        "dt": config.dt,
        "bisections": config.bisections,
        "r_max": config.r_max,
    }
    full = analysis.estimate_montecarlo(config.samples, config.seed, "full", **options)
    observer = analysis.estimate_montecarlo(
        config.samples, config.seed, "observer", **options
    )
    row = {
        "kod": kod,
        "radius_full": full.radius,
        "radius_observer": observer.radius,
        "samples": config.samples,
        "lyapunov_rho": lyapunov.level,
        "lyapunov_radius": lyapunov.radius,
        "lyapunov_samples": lyapunov.samples,
        "goal_rho": analysis.goal.rho,
        "fastest_pole_times_dt": lambda_dt,
        "full_evidence": full.evidence,
        "observer_evidence": observer.evidence,
        **_paper_estimate(analysis, config),
    }
    return row, observer


def _write_outputs(report: dict[str, Any], out: Path) -> None:
    """``doa.json`` and, with matplotlib, the plots."""
    write_json(out / "doa.json", report)
    try:
        _plot(report, out)
    except ImportError:
        print(
            "matplotlib missing (install the plot extra): no figures", file=sys.stderr
        )


def doa_row(config: DoaConfig, kod: float, with_slice: bool) -> dict[str, Any]:
    """One ``K_od``'s part of the sweep: a piece of work a backend runs anywhere.

    Returns:
        ``{"row", "slice" (``None`` unless ``with_slice``), "scaling", "loop"}``:
        the sweep's row, the 2-D slice, and the analysis' scaling and loop
        record.
    """
    analysis = _make_analysis(config, kod)
    row, observer = _sweep_row(analysis, config, kod)
    return {
        "row": row,
        "slice": _slice(analysis.loop, analysis, observer, config)
        if with_slice
        else None,
        "scaling": analysis.scaling.as_dict(),
        "loop": analysis.loop.config(),
    }


def run_doa(
    config: DoaConfig, out: str | Path, backend: Backend | None = None
) -> dict[str, Any]:
    """Run the sweep, write ``doa.json`` and the plots into ``out``; return the report.

    Each ``K_od`` is a piece of work for ``backend`` (this process if
    ``None``); the rows are in ``config.kod``'s order on every backend.
    """
    out = prepare_output(out)
    if backend is None:
        backend = LocalBackend()
    slice_kod = config.slice_kod or config.kod[len(config.kod) // 2]
    started = time.perf_counter()
    work = [Work(doa_row, (config, kod, kod == slice_kod)) for kod in config.kod]
    with bar(len(config.kod), "doa", "K_od") as shown:

        def done(index: int, part: dict[str, Any]) -> None:
            row = part["row"]
            shown.set_postfix_str(
                f"K_od={row['kod']:g}: r_full={row['radius_full']:.3g} "
                f"r_obs={row['radius_observer']:.3g}"
            )
            shown.update(1)

        parts = run_in_order(backend, work, done)
    sweep = [part["row"] for part in parts]
    slice_report = next((p["slice"] for p in parts if p["slice"] is not None), None)
    report = {
        # the analysed loop, under the key earlier doa.json files have
        "funnel": config.loop,
        "scaling": parts[-1]["scaling"],
        "seed": config.seed,
        "sweep": sweep,
        "slice": slice_report,
        "config": asdict(config) | {"kod": list(config.kod)},
        "loop": parts[-1]["loop"],
        "seconds": time.perf_counter() - started,
        "backend": backend.describe(),
    }
    _write_outputs(report, out)
    return report


def format_doa(report: dict[str, Any]) -> str:
    """The sweep as a plain-text table."""
    lines = [
        f"loop {report['funnel']}, seed {report['seed']}, "
        f"{report['sweep'][0]['samples']} samples per shell; radii in scaled units "
        f"({_scaled_units(report['scaling'])}); ρ, levels of V (dimensionless)",
        f"{'K_od [1/s]':>10} {'r_full':>8} {'r_observer':>10} {'lyap_rho':>9} "
        f"{'lyap_r':>7} {'paper_rho':>9}",
    ]
    for row in report["sweep"]:
        paper = "-" if row["paper_rho"] is None else f"{row['paper_rho']:.3g}"
        lines.append(
            f"{row['kod']:>10g} {row['radius_full']:>8.3g} {row['radius_observer']:>10.3g} "
            f"{row['lyapunov_rho']:>9.3g} {row['lyapunov_radius']:>7.3g} {paper:>9}"
        )
    return "\n".join(lines)


def _scaled_units(scaling: dict[str, Any]) -> str:
    """What one scaled unit is, for a figure's label (``Scaling.as_dict()``)."""
    units = {
        "angle_rad": "rad",
        "rate_rad_per_s": "rad/s",
        "torque_Nm": "N·m",
        "tension_N": "N",
        "displacement_m": "m",
        "speed_m_per_s": "m/s",
    }
    shown = ", ".join(
        f"{scaling[key]:g} {unit}" for key, unit in units.items() if key in scaling
    )
    return f"scaled units: one is {shown}"


def _plot(report: dict[str, Any], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    sweep = report["sweep"]
    kod = [row["kod"] for row in sweep]
    fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
    ax.loglog(
        kod,
        [row["radius_full"] for row in sweep],
        "o-",
        label="Monte Carlo, full state",
    )
    ax.loglog(
        kod,
        [row["radius_observer"] for row in sweep],
        "s-",
        label="Monte Carlo, observer error",
    )
    ax.loglog(
        kod, [row["lyapunov_radius"] for row in sweep], "^--", label="linearisation's V"
    )
    ax.set_xlabel("observer gain K_od [1/s]")
    ax.set_ylabel("radius [scaled units]")
    fig.text(0.01, 0.005, _scaled_units(report["scaling"]), fontsize="x-small")
    ax.set_title(f"{report['funnel']} loop: domain of attraction against K_od")
    ax.legend(fontsize="small")
    with replacing(out / "doa_radius.png") as temporary:
        fig.savefig(temporary, dpi=120)
    plt.close(fig)
    if report["slice"] is not None:
        data = report["slice"]
        values = np.asarray(data["values"])
        fig, ax = plt.subplots(figsize=(5.5, 5.5), constrained_layout=True)
        ax.pcolormesh(
            values,
            values,
            np.asarray(data["converged"]).T,
            cmap="RdYlGn",
            vmin=0,
            vmax=1,
            shading="nearest",
        )
        circle = plt.Circle(
            (0, 0), data["radius_observer"], fill=False, color="k", ls="--"
        )
        ax.add_patch(circle)
        scaled = _scaled_units(report["scaling"])
        ax.set_xlabel(f"{data['axes'][0]}\n[{scaled}]", fontsize="small")
        ax.set_ylabel(f"{data['axes'][1]}\n[{scaled}]", fontsize="small")
        ax.set_aspect("equal")
        ax.set_title(
            f"{report['funnel']} loop, K_od = {data['kod'][0]:g} 1/s:\n"
            "a slice of the sampled domain",
            fontsize="medium",
        )
        colours = plt.get_cmap("RdYlGn")
        ax.legend(
            handles=[
                Patch(color=colours(1.0), label="converged"),
                Patch(color=colours(0.0), label="did not converge"),
                Line2D([], [], color="k", ls="--", label="r_observer (sampled)"),
            ],
            fontsize="x-small",
            loc="upper right",
            framealpha=0.9,
        )
        with replacing(out / "doa_slice.png") as temporary:
            fig.savefig(temporary, dpi=120)
        plt.close(fig)
