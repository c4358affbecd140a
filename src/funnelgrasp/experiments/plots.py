"""Matplotlib figures (the ``plot`` extra); imported only when a figure is asked for."""

from __future__ import annotations

from pathlib import Path

from funnelgrasp.sim.result import SimulationResult

__all__ = ["plot_response"]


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
    axes[0].plot(t, result.q[:, 0], label="q_p (true)")
    axes[0].plot(t, result.q[:, 1], label="q_d (true)")
    axes[0].plot(t, result.measured_q[:, 0], lw=0.5, alpha=0.6, label="q_p (measured)")
    axes[0].plot(t, result.measured_q[:, 1], lw=0.5, alpha=0.6, label="q_d (measured)")
    axes[0].set_ylabel("joint angle [rad]")
    axes[0].legend(ncol=2, fontsize="small")
    axes[1].plot(t, result.inputs[:, 0], color="C3")
    axes[1].set_ylabel("tendon tension [N]")
    axes[2].plot(t, result.contact_force, label="true (fingertip)")
    axes[2].plot(t, result.measured_contact_force, lw=0.5, alpha=0.7, label="sensor")
    axes[2].set_ylabel("contact force [N]")
    axes[2].set_xlabel("time [s]")
    axes[2].legend(fontsize="small")
    if title:
        axes[0].set_title(title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
