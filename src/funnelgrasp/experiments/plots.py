"""Matplotlib figures (the ``plot`` extra); imported only when a figure is asked for."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from funnelgrasp.results import replacing
from funnelgrasp.sim.result import SimulationResult

__all__ = [
    "compare_metrics",
    "learning_curve_figure",
    "plot_compare",
    "plot_grasp",
    "plot_learning_curves",
    "plot_response",
    "save_animation",
]

#: a colour per funnel of the grasp (others cycle through the rest)
FUNNEL_COLOURS = {
    "preshape": "#dddddd",
    "approach": "#cfe2f3",
    "close": "#cfe2f3",
    "stabilize": "#d9ead3",
    "manipulate": "#fce5cd",
}


def plot_response(result: SimulationResult, path: str | Path, title: str = "") -> Path:
    """Joint angles, tendon tension and contact force of a single run, as a PNG.

    Raises:
        ImportError: Without matplotlib (install the ``plot`` extra).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(7, 7), constrained_layout=True)
    t = result.time
    # the measurement as a wide pale line under the truth: both show, even
    # where a noise-free sensor makes them equal
    measured = {"lw": 3.0, "alpha": 0.35}
    for joint, name in enumerate(("q_p", "q_d")):
        colour = f"C{joint}"
        axes[0].plot(
            t,
            result.measured_q[:, joint],
            colour,
            label=f"{name} (measured)",
            **measured,
        )
        axes[0].plot(t, result.q[:, joint], colour, lw=1.0, label=f"{name} (true)")
    axes[0].set_ylabel("joint angle [rad]")
    axes[0].legend(ncol=2, fontsize="small")
    axes[1].plot(t, result.inputs[:, 0], color="C3", label="tendon tension")
    axes[1].set_ylabel("tendon tension [N]")
    axes[1].legend(fontsize="small")
    axes[2].plot(
        t, result.measured_contact_force, "C2", label="sensor (measured)", **measured
    )
    axes[2].plot(t, result.contact_force, "C2", lw=1.0, label="true (fingertip)")
    axes[2].set_ylabel("contact force [N]")
    axes[2].set_xlabel("time [s]")
    axes[2].legend(fontsize="small")
    return _finish(fig, axes, path, title)


def _finish(fig: Any, axes: Any, path: str | Path, title: str) -> Path:
    """Title the top axes, write the PNG and close the figure."""
    import matplotlib.pyplot as plt

    if title:
        axes[0].set_title(title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with replacing(path) as temporary:
        fig.savefig(temporary, dpi=120)
    plt.close(fig)
    return path


def _funnel_bands(
    axes: Any, switches: Sequence[Mapping[str, Any]], end: float
) -> dict[str, Any]:
    """Shade each funnel's run [s] on every axes; returns the colour of each funnel."""
    import matplotlib.pyplot as plt

    spare = iter(plt.get_cmap("Pastel2").colors)
    colours: dict[str, Any] = {}
    for k, switch in enumerate(switches):
        name = str(switch["destination"])
        colour = colours.setdefault(name, FUNNEL_COLOURS.get(name) or next(spare))
        stop = float(switches[k + 1]["time"]) if k + 1 < len(switches) else end
        for ax in axes:
            ax.axvspan(float(switch["time"]), stop, color=colour, lw=0, zorder=0)
    return colours


def _phase_changes(axes: Any, t: np.ndarray, phase: np.ndarray) -> None:
    """A dotted line on every axes where the task's phase changes (``t`` [s])."""
    changes = np.flatnonzero(np.diff(phase) != 0) + 1
    for k in changes:
        for ax in axes:
            ax.axvline(t[k], color="k", ls=":", lw=0.8)


def _grasp_signals(axes: Any, t: np.ndarray, trace: Mapping[str, np.ndarray]) -> None:
    """Joint angles [rad], tendon tension [N], contact force [N] and (a fourth axes) the object's travel [mm]."""
    q, measured = np.asarray(trace["q"]), np.asarray(trace["measured_q"])
    for joint, name in enumerate(("q_p", "q_d")):  # measured: wide, pale, beneath
        colour = f"C{joint}"
        axes[0].plot(
            t, measured[:, joint], colour, lw=3.0, alpha=0.35, label=f"{name} measured"
        )
        axes[0].plot(t, q[:, joint], colour, lw=1.0, label=f"{name} true")
    axes[0].set_ylabel("joint angle [rad]")
    axes[1].plot(t, trace["tension"], color="C3", label="tendon tension (command)")
    axes[1].set_ylabel("tendon tension [N]")
    axes[2].plot(
        t, trace["measured_force"], lw=0.4, alpha=0.6, color="C7", label="sensor"
    )
    axes[2].plot(t, trace["contact_force"], color="C2", label="true")
    axes[2].plot(t, trace["force_reference"], color="k", ls="--", lw=0.8, label="F_ref")
    axes[2].set_ylabel("contact force [N]")
    if len(axes) > 3:  # the object's travel on its slide against the task's target
        axes[3].plot(
            t, 1e3 * np.asarray(trace["object_position"]), color="C4", label="object s"
        )
        axes[3].plot(
            t, 1e3 * np.asarray(trace["target"]), "k--", lw=0.8, label="target s*"
        )
        axes[3].set_ylabel("object travel [mm]")
    axes[-1].set_xlabel("time [s]  (dotted: the task's phase changes)")


def _grasp_legends(axes: Any, colours: Mapping[str, Any]) -> None:
    """The joint angles' legend with a patch per funnel, and the force's legend."""
    from matplotlib.patches import Patch

    handles = [Patch(color=c, label=n) for n, c in colours.items()]
    axes[0].legend(
        handles=axes[0].get_legend_handles_labels()[0] + handles,
        ncol=3,
        fontsize="small",
        loc="upper left",
        title="shading: the funnel running",
        title_fontsize="small",
    )
    for ax in axes[2:]:
        ax.legend(fontsize="small", loc="upper left")


def plot_grasp(
    trace: Mapping[str, np.ndarray],
    switches: Sequence[Mapping[str, Any]],
    path: str | Path,
    title: str = "",
) -> Path:
    """Joint angles, tendon tension, contact force and the object's travel of a grasp, the funnels as bands.

    Args:
        trace: :meth:`~funnelgrasp.experiments.demo.GraspTrace.arrays`.
        switches: The switch log (``time``, ``destination``): a band per funnel run.
        path: The PNG.
        title: Figure title.

    Raises:
        ImportError: Without matplotlib (install the ``plot`` extra).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(trace["time"])
    rows = 4 if "target" in trace and "object_position" in trace else 3
    fig, axes = plt.subplots(
        rows, 1, sharex=True, figsize=(8, 2.5 * rows), constrained_layout=True
    )
    end = float(t[-1]) if t.size else 0.0
    colours = _funnel_bands(axes, switches, end)
    _phase_changes(axes, t, np.asarray(trace["phase"]))
    _grasp_signals(axes, t, trace)
    _grasp_legends(axes, colours)
    return _finish(fig, axes, path, title)


def save_animation(
    frames: Sequence[np.ndarray], path: str | Path, fps: int = 25
) -> Path:
    """Write RGB frames as an animated GIF (Pillow, which matplotlib brings).

    Raises:
        ImportError: Without Pillow.
    """
    from PIL import Image

    images = [Image.fromarray(np.asarray(frame, dtype=np.uint8)) for frame in frames]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with replacing(path) as temporary:
        images[0].save(
            temporary,
            save_all=True,
            append_images=images[1:],
            duration=round(1000 / fps),
            loop=0,
        )
    return path


#: the metrics that are never negative (the overshoot is, when the force stays under F_ref)
NONNEGATIVE_METRICS = frozenset(
    {"time_to_contact", "steady_force_error", "manipulation_error", "control_effort"}
)


def plot_compare(result: Mapping[str, Any], path: str | Path) -> Path:
    """Success per condition and controller; the metrics under default conditions.

    Args:
        result: What :func:`funnelgrasp.experiments.compare.run_compare` returns.
        path: The PNG.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from funnelgrasp.experiments.evaluate import METRIC_DISPLAY

    table = result["table"]
    conditions = list(table)
    controllers = list(next(iter(table.values())))
    reference = conditions[0]
    metrics = compare_metrics(table, reference)
    fig = plt.figure(figsize=(12, 6.5), constrained_layout=True)
    grid = fig.add_gridspec(2, max(1, len(metrics)))
    top = fig.add_subplot(grid[0, :])
    width = 0.8 / len(controllers)
    for j, controller in enumerate(controllers):
        rates = [100 * table[c][controller]["success_rate"] for c in conditions]
        bars = top.bar(
            np.arange(len(conditions)) + (j - (len(controllers) - 1) / 2) * width,
            rates,
            width,
            label=controller,
            color=f"C{j}",
        )
        # each bar's value over it: a bar at 0 % is a number, not nothing
        top.bar_label(bars, fmt="%.0f", fontsize=5, padding=1)
    top.set_xticks(np.arange(len(conditions)), conditions)
    top.set_ylabel("success [%]")
    top.set_ylim(0, 120)  # the legend sits above the 100 % line
    top.set_yticks(range(0, 101, 20))
    top.legend(ncol=len(controllers), fontsize="small", loc="upper center")
    for k, metric in enumerate(metrics):
        axis = fig.add_subplot(grid[1, k])
        unit, scale = METRIC_DISPLAY[metric]
        for j, controller in enumerate(controllers):
            summary = table[reference][controller]["metrics"][metric]
            if summary["mean"] is None:  # no episode got there
                axis.text(j, 0, "n/a", ha="center", va="bottom", fontsize="x-small")
                continue
            mean, std = scale * summary["mean"], scale * summary["std"]
            # a metric that cannot be negative: its error bar stops at zero
            below = min(std, mean) if metric in NONNEGATIVE_METRICS else std
            axis.bar(j, mean, yerr=[[below], [std]], color=f"C{j}", capsize=2)
        axis.set_xticks(
            range(len(controllers)), controllers, rotation=60, fontsize="x-small"
        )
        axis.set_title(f"{metric} [{unit}]\n(mean ± std)", fontsize="small")
    config = result["config"]
    title = (
        f"{config['task']} task, {config['episodes']} episodes from seed "
        f"{config['seed']}; metrics under '{reference}'"
    )
    return _finish(fig, [top], path, title)


def compare_metrics(table: Mapping[str, Any], condition: str) -> list[str]:
    """The metrics some controller has under ``condition`` (a task without one shows no panel)."""
    from funnelgrasp.experiments.evaluate import METRICS

    rows = table[condition].values()
    return [
        m for m in METRICS if any(r["metrics"][m]["mean"] is not None for r in rows)
    ]


def learning_curve_figure(result: Mapping[str, Any]) -> tuple[Any, Any]:
    """The learning curves' figure and axes ``(2, agents)``: a column per agent, its own x-range.

    A short run beside a long one is not squeezed against the long one's steps.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = result["learning_curves"]
    fig, axes = plt.subplots(
        2,
        max(1, len(curves)),
        sharex="col",
        sharey="row",
        figsize=(4.5 * max(1, len(curves)), 6),
        constrained_layout=True,
        squeeze=False,
    )
    table = result["table"]
    condition = "default" if "default" in table else next(iter(table))
    supervisor = table[condition]["supervisor"]["success_rate"]
    for j, (name, curve) in enumerate(curves.items()):
        steps = np.asarray(curve["eval_timesteps"], dtype=float)
        top, bottom = axes[0, j], axes[1, j]
        top.plot(steps, 100 * np.asarray(curve["success_rate"]), "o-", ms=3,
                 color=f"C{j + 1}", label=name)  # fmt: skip
        bottom.plot(steps, curve["mean_return"], "o-", ms=3, color=f"C{j + 1}")
        top.axhline(
            100 * supervisor,
            color="C0",
            ls="--",
            label=f"funnel supervisor, {condition} (no training)",
        )
        top.set_title(
            f"{name} ({curve['seconds']:.0f} s of training)", fontsize="small"
        )
        top.set_ylim(-2, 102)
        top.legend(fontsize="x-small")
        bottom.set_xlabel("training steps (all environments)")
    axes[0, 0].set_ylabel("evaluation success [%]")
    axes[1, 0].set_ylabel("mean evaluation return")
    return fig, axes


def plot_learning_curves(result: Mapping[str, Any], path: str | Path) -> Path:
    """The agents' evaluation success and return during training, the supervisor beside.

    Args:
        result: What :func:`funnelgrasp.experiments.compare.run_compare` returns
            (its ``learning_curves`` and the supervisor's default-condition row).
        path: The PNG.
    """
    fig, axes = learning_curve_figure(result)
    fig.suptitle(f"{result['config']['task']} task: learning curves")
    return _finish(fig, axes[0], path, "")
