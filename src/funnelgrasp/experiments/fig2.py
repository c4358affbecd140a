"""The paper's Fig. 2: GAC with the nonlinear observer against GAC with numerical differentiation.

Scenario: start at rest at ``q_rest`` with the observer initialised at
the first measurement; a minimum-jerk reference from ``q_rest`` to
``(π/4, π/2)`` over 1 s, then hold, 2 s in all; Table II gains,
``D = 5e-3 N·m·s/rad``; measurement noise ``a sin(5000 t)`` on both joints;
controller and observer at ``rate`` Hz. In ``joint_torque`` mode the torque is
unbounded (the paper's idealisation; numerically 100 N·m); in ``tendon`` mode
the tension is bounded by ``[0, 10] N`` and the default target is the
reachable pose nearest to ``(π/4, π/2)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from funnelgrasp.checks import check_finite, check_nonnegative, check_positive
from funnelgrasp.controllers import (
    FIG2_TARGET,
    GraspApproachController,
    TendonActuation,
)
from funnelgrasp.options import option
from funnelgrasp.plant import FingerParams, FingerPlant, SinusoidalNoise
from funnelgrasp.progress import bar
from funnelgrasp.results import prepare_output, replacing, write_json
from funnelgrasp.sim import DEFAULT_PHYSICS_DT, SimulationResult, simulate

__all__ = [
    "Fig2Config",
    "fig2_metrics",
    "format_fig2",
    "format_sweep",
    "plot_fig2",
    "run_fig2",
    "run_fig2_sweep",
    "write_fig2",
]

METHODS = ("observer", "numdiff")
#: the README table's grid: noise amplitudes [rad] × control rates [Hz]
SWEEP_AMPLITUDES = (0.0, 1e-3, 1e-2)
SWEEP_RATES = (1e3, 1e4, 1e5)
#: [N·m] the "unbounded" joint torque of the paper's idealisation
UNBOUNDED_TORQUE = 100.0
#: the most controller samples one run may take (memory: a few records per sample)
MAX_SAMPLES = 2e6


@dataclass(frozen=True)
class Fig2Config:
    """One Fig. 2 run.

    Attributes:
        amplitude: Noise amplitude ``a`` [rad].
        frequency: Noise frequency [rad/s].
        rate: Controller and observer rate [Hz].
        action_mode: ``"joint_torque"`` (the paper's) or ``"tendon"``.
        target: Target pose [rad]; ``None``: ``(π/4, π/2)`` in joint-torque
            mode, its nearest reachable pose in tendon mode.
        duration: Simulated time [s].
        move: Length of the minimum-jerk move [s].
        damping: Joint damping ``d_p = d_d`` [N·m·s/rad].
    """

    amplitude: float = option(0.01, help="noise amplitude a", unit="rad")
    frequency: float = option(5000.0, help="noise frequency", unit="rad/s")
    rate: float = option(100_000.0, help="controller and observer rate", unit="Hz")
    action_mode: str = option(
        "joint_torque", help="actuation", choices=("joint_torque", "tendon")
    )
    target: tuple[float, float] | None = option(
        None,
        help="target pose 'q_p,q_d' (the paper's if omitted, or its nearest "
        "reachable pose in tendon mode)",
        unit="rad",
    )
    duration: float = option(2.0, help="simulated time", unit="s")
    move: float = option(1.0, help="length of the minimum-jerk move", unit="s")
    damping: float = option(5e-3, help="joint damping d_p = d_d", unit="N·m·s/rad")

    def __post_init__(self) -> None:
        """Check every field (named, with its range and unit)."""
        check_nonnegative("amplitude", self.amplitude, "rad")
        check_finite("frequency", self.frequency, "rad/s")
        check_positive("rate", self.rate, "Hz")
        check_positive("duration", self.duration, "s")
        check_positive("move", self.move, "s")
        check_nonnegative("damping", self.damping, "N·m·s/rad")
        if self.action_mode not in ("joint_torque", "tendon"):
            raise ValueError(
                "action_mode must be 'joint_torque' or 'tendon', "
                f"got {self.action_mode!r}"
            )
        if self.rate * self.duration > MAX_SAMPLES:
            raise ValueError(
                f"rate × duration must be at most {MAX_SAMPLES:.0e} samples, got "
                f"{self.rate!r} Hz × {self.duration!r} s"
            )
        if self.target is not None:
            target = np.asarray(self.target, dtype=np.float64)
            if target.shape != (2,) or not np.all(np.isfinite(target)):
                raise ValueError(
                    f"target must be two finite angles [rad], got {self.target!r}"
                )

    def resolved_target(self, params: FingerParams) -> tuple[float, float]:
        """The target actually used."""
        if self.target is not None:
            return (float(self.target[0]), float(self.target[1]))
        if self.action_mode == "tendon":
            q, _ = TendonActuation(params).nearest_reachable(FIG2_TARGET)
            return (float(q[0]), float(q[1]))
        return FIG2_TARGET


def fig2_metrics(
    result: SimulationResult, action_mode: str, tendon: TendonActuation
) -> dict[str, Any]:
    """Tracking, velocity-estimate and effort figures of one run (per joint)."""
    q_ref = result.internals["q_ref"][:-1]
    error = result.q[:-1] - q_ref
    velocity_error = result.internals["qdot_hat"][:-1] - result.qdot[:-1]
    if action_mode == "tendon":
        torque = tendon.torque(result.inputs[:-1, 0])
    else:
        torque = result.inputs[:-1, 1:3]
    metrics: dict[str, Any] = {
        "rms_tracking_error": np.sqrt(np.mean(error**2, axis=0)).tolist(),
        "max_tracking_error": np.abs(error).max(axis=0).tolist(),
        "final_tracking_error": np.abs(result.q[-1] - q_ref[-1]).tolist(),
        "rms_velocity_error": np.sqrt(np.mean(velocity_error**2, axis=0)).tolist(),
        "rms_torque": np.sqrt(np.mean(torque**2, axis=0)).tolist(),
        "max_torque": np.abs(torque).max(axis=0).tolist(),
        "max_abs_integrator": np.abs(result.internals["integrator"][:-1])
        .max(axis=0)
        .tolist(),
        "success": result.success,
    }
    if action_mode == "tendon":
        tension = result.inputs[:-1, 0]
        metrics["min_tension"] = float(tension.min())
        metrics["max_tension"] = float(tension.max())
    return metrics


def fig2_periods(config: Fig2Config) -> int:
    """The control periods :func:`run_fig2` simulates: both methods' runs."""
    return len(METHODS) * round(config.duration * config.rate)


def run_fig2(
    config: Fig2Config, progress: Callable[[int], None] | None = None
) -> tuple[dict[str, Any], dict[str, SimulationResult]]:
    """Simulate both methods; return the JSON report and the two records.

    ``progress`` is called with the control periods simulated (both methods:
    :func:`fig2_periods` in all); ``None``: a progress bar on a terminal.
    """
    params = FingerParams(d_p=config.damping, d_d=config.damping)
    plant = FingerPlant(params)
    target = config.resolved_target(params)
    tendon = TendonActuation(params)
    control_dt = 1.0 / config.rate
    bound = UNBOUNDED_TORQUE if config.action_mode == "joint_torque" else None
    results: dict[str, SimulationResult] = {}
    methods: dict[str, Any] = {}
    shown = bar(fig2_periods(config), "fig2", "step", show=progress is None)
    for method in METHODS:
        controller = GraspApproachController(
            params,
            target=target,
            duration=config.move,
            estimator=method,
            action_mode=config.action_mode,
            action_bound=bound,
        )
        results[method] = simulate(
            plant,
            controller,
            [*params.q_rest, 0.0, 0.0],
            config.duration,
            control_dt=control_dt,
            dt=min(DEFAULT_PHYSICS_DT, control_dt),
            noise=SinusoidalNoise(config.amplitude, config.frequency),
            progress=shown.update if progress is None else progress,
        )
        methods[method] = fig2_metrics(results[method], config.action_mode, tendon)
        if method == "observer":  # the gains the runs used, read back
            observer = controller.estimator
            gains = {
                "K_cp": controller.K_cp.tolist(),
                "K_cd": controller.K_cd.tolist(),
                "K_ci": controller.K_ci.tolist(),
                "K_od": observer.K_od.tolist(),
                "K_op": observer.K_op.tolist(),
            }
    shown.close()
    reachable = bool(tendon.is_reachable(target, tolerance=1e-6))
    report = {
        "config": {
            **asdict(config),
            "target": list(target),
            "control_dt": control_dt,
            "physics_dt": min(DEFAULT_PHYSICS_DT, control_dt),
            "params": params.to_dict(),
            "gains": gains,
            "target_reachable_by_tendon": reachable,
        },
        "methods": methods,
    }
    return report, results


def _block_means(
    t: np.ndarray, x: np.ndarray, width: float
) -> tuple[np.ndarray, np.ndarray]:
    """``x`` averaged over consecutive windows of ``width`` seconds (and their mid times)."""
    n = max(1, round(width / float(t[1] - t[0])))
    blocks = len(t) // n
    shape = (blocks, n, *x.shape[1:])
    return t[: blocks * n].reshape(blocks, n).mean(axis=1), np.nanmean(
        x[: blocks * n].reshape(shape), axis=1
    )


#: [s] the window the tracking error and the torque are averaged over: at the
#: 100 kHz rate the noise makes both chatter in a band as wide as their range
PLOT_WINDOW = 1e-3


def plot_fig2(results: dict[str, SimulationResult], path: Path, title: str) -> Path:
    """Per joint the angle and the velocity estimates against the truth; the tracking error and the torque.

    The velocity panels have a symmetric-log axis (linear within ±1 rad/s), so
    the observer's estimate over the truth and the differentiator's, tens of
    rad/s off under the noise, are both in view; the truth is drawn as a wide
    grey line beneath the estimates. The tracking error and the torque are
    means over each :data:`PLOT_WINDOW` (the noise makes them chatter in a
    band), the differentiator's drawn under the observer's.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        6, 1, sharex=True, figsize=(7.5, 14), constrained_layout=True
    )
    observer = results["observer"]
    t = observer.time[:-1]
    q_ref = observer.internals["q_ref"][:-1]
    drawn = (("numdiff", "C3"), ("observer", "C0"))  # the observer on top
    for joint, name in enumerate(("q_p", "q_d")):
        axis = axes[joint]
        for method, colour in drawn:
            axis.plot(
                t,
                results[method].q[:-1, joint],
                colour,
                lw=0.9,
                label=f"GAC + {method}: {name}",
            )
        axis.plot(t, q_ref[:, joint], "k--", lw=1.2, label="reference")
        axis.set_ylabel(f"{name} [rad]")
        axis.legend(fontsize="small")
        _velocity_panel(axes[2 + joint], results, joint, name, t, drawn)
    for method, colour in drawn:
        style = {"lw": 1.0, "alpha": 1.0 if method == "observer" else 0.6}
        mid, error = _block_means(t, results[method].q[:-1] - q_ref, PLOT_WINDOW)
        axes[4].plot(mid, error[:, 0], colour, label=f"{method}: q_p", **style)
        axes[4].plot(mid, error[:, 1], colour, ls=":", label=f"{method}: q_d", **style)
        mid, torque = _block_means(
            t, results[method].internals["torque"][:-1], PLOT_WINDOW
        )
        axes[5].plot(mid, torque[:, 0], colour, label=f"{method}: τ_p", **style)
        axes[5].plot(mid, torque[:, 1], colour, ls=":", label=f"{method}: τ_d", **style)
    window = f"mean over each {PLOT_WINDOW * 1e3:g} ms"
    axes[4].set_ylabel(f"tracking error [rad]\n({window})")
    axes[4].legend(fontsize="small", ncol=2)
    axes[5].set_ylabel(f"joint torque [N·m]\n({window})")
    axes[5].set_xlabel("time [s]")
    axes[5].legend(fontsize="small", ncol=2)
    axes[0].set_title(title)
    path.parent.mkdir(parents=True, exist_ok=True)
    with replacing(path) as temporary:
        fig.savefig(temporary, dpi=120)
    plt.close(fig)
    return path


def _velocity_panel(
    speed: Any,
    results: dict[str, SimulationResult],
    joint: int,
    name: str,
    t: np.ndarray,
    drawn: tuple[tuple[str, str], ...],
) -> None:
    """One joint's velocity estimates against the truth (a symmetric-log axis)."""
    for method, colour in drawn:
        estimate = results[method].internals["qdot_hat"][:-1, joint]
        error = estimate - results[method].qdot[:-1, joint]
        rms = float(np.sqrt(np.nanmean(error**2)))
        if method == "observer":  # the truth beneath the observer's estimate
            speed.plot(
                t,
                results[method].qdot[:-1, joint],
                color="0.6",
                lw=3.0,
                label=f"true d{name}/dt (observer run)",
            )
        speed.plot(
            t,
            estimate,
            colour,
            lw=0.6,
            alpha=1.0 if method == "observer" else 0.4,
            label=f"{method} estimate (rms error {rms:.2g} rad/s)",
        )
    speed.set_yscale("symlog", linthresh=1.0)
    speed.set_ylabel(f"d{name}/dt [rad/s]")
    speed.legend(fontsize="small", loc="upper right")


def write_fig2(config: Fig2Config, out: str | Path) -> dict[str, Any]:
    """Run, write ``fig2.json`` and ``fig2.png`` (with the ``plot`` extra) into ``out``."""
    out = prepare_output(out)
    report, results = run_fig2(config)
    write_json(out / "fig2.json", report)
    try:
        title = (
            f"{config.action_mode}, a = {config.amplitude:g} rad, "
            f"{config.rate / 1000:g} kHz"
        )
        plot_fig2(results, out / "fig2.png", title)
    except ImportError:
        pass
    return report


def run_fig2_sweep(
    out: str | Path,
    action_mode: str = "joint_torque",
    amplitudes: tuple[float, ...] = SWEEP_AMPLITUDES,
    rates: tuple[float, ...] = SWEEP_RATES,
) -> list[dict[str, Any]]:
    """The README table: every amplitude × rate, written to ``fig2_sweep.json``."""
    out = prepare_output(out)
    rows = []
    grid = [
        Fig2Config(amplitude=amplitude, rate=rate, action_mode=action_mode)
        for rate in rates
        for amplitude in amplitudes
    ]
    with bar(sum(map(fig2_periods, grid)), "fig2 --sweep", "step") as shown:
        for config in grid:
            report, _ = run_fig2(config, progress=shown.update)
            rows.append(
                {
                    "amplitude": config.amplitude,
                    "rate": config.rate,
                    **report["methods"],
                }
            )
    write_json(
        out / "fig2_sweep.json",
        {
            "action_mode": action_mode,
            "amplitudes": list(amplitudes),
            "rates": list(rates),
            "rows": rows,
        },
    )
    return rows


def format_fig2(report: dict[str, Any]) -> str:
    """A short table of one run's figures."""
    lines = [
        f"{'method':9} {'rms err p/d [rad]':>22} {'rms vel err p/d [rad/s]':>25} "
        f"{'rms torque p/d [N·m]':>22}"
    ]
    for method, m in report["methods"].items():
        lines.append(
            f"{method:9} {m['rms_tracking_error'][0]:>10.2e} {m['rms_tracking_error'][1]:>10.2e} "
            f"{m['rms_velocity_error'][0]:>12.2e} {m['rms_velocity_error'][1]:>11.2e} "
            f"{m['rms_torque'][0]:>10.2e} {m['rms_torque'][1]:>10.2e}"
        )
    return "\n".join(lines)


def format_sweep(rows: list[dict[str, Any]]) -> str:
    """The sweep as a Markdown table."""
    lines = [
        "| rate | a [rad] | RMS tracking error p/d [rad] (obs; numdiff) | "
        "RMS velocity error p/d [rad/s] (obs; numdiff) | RMS torque p/d [N·m] (obs; numdiff) |",
        "|---:|---:|---|---|---|",
    ]

    def pair(values: list[float]) -> str:
        return "/".join(f"{v:.2g}" for v in values)

    for row in rows:
        obs, num = row["observer"], row["numdiff"]
        lines.append(
            f"| {row['rate'] / 1000:g} kHz | {row['amplitude']:g} | "
            f"{pair(obs['rms_tracking_error'])}; {pair(num['rms_tracking_error'])} | "
            f"{pair(obs['rms_velocity_error'])}; {pair(num['rms_velocity_error'])} | "
            f"{pair(obs['rms_torque'])}; {pair(num['rms_torque'])} |"
        )
    return "\n".join(lines)
