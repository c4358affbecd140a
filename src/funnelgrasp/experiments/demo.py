"""The main job: the funnel supervisor grasps and moves an unknown object.

``funnelgrasp demo`` resets the full task with a seed (which draws the unknown
object, ``F_ref``, ``s*`` and the sensors' noise), runs the
:class:`~funnelgrasp.supervisors.FunnelSupervisor` through it in tendon mode
with the default sensors, prints the switch log and the evaluation's metrics,
and writes to ``--out``:

- ``demo.json``: the configuration, the seed, the outcome, the metrics, the
  switch log, the supervisor's ``verify()`` report and its funnels;
- ``demo.npz``: the trace (time, true and measured joint angles, tension, true
  and measured force, phase, active funnel, object position);
- ``demo.png``: joint angles, tendon tension and contact force over time, with
  bands for the running funnel and lines where the task's phase changes;
- ``demo.gif``: an animation of the finger (the env's frames), when Pillow is there.
"""

from __future__ import annotations

import secrets
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.checks import check_seed
from funnelgrasp.experiments.evaluate import (
    METRIC_UNITS,
    METRICS,
    make_env,
    metric_label,
    metric_shown,
    run_episode,
)
from funnelgrasp.options import option
from funnelgrasp.results import prepare_output, replacing, write_json
from funnelgrasp.tasks import (
    OBS_FORCE,
    OBS_FORCE_REFERENCE,
    OBS_Q_D,
    OBS_Q_P,
    OBS_TARGET,
    PHASES,
)

if TYPE_CHECKING:
    from funnelgrasp.plant import DiskObject
    from funnelgrasp.supervisors import FunnelSupervisor

__all__ = ["DemoConfig", "GraspTrace", "format_demo", "run_demo"]

#: one animation frame every this many control steps (25 frames per second)
FRAME_EVERY = 40


@dataclass
class GraspTrace:
    """Per-step record of an episode (the demo's ``on_step`` fills it)."""

    time: list[float] = field(default_factory=list)
    q: list[list[float]] = field(default_factory=list)
    measured_q: list[list[float]] = field(default_factory=list)
    tension: list[float] = field(default_factory=list)
    contact_force: list[float] = field(default_factory=list)
    measured_force: list[float] = field(default_factory=list)
    force_reference: list[float] = field(default_factory=list)
    phase: list[int] = field(default_factory=list)
    active: list[str] = field(default_factory=list)
    object_position: list[float] = field(default_factory=list)
    target: list[float] = field(default_factory=list)
    frames: list[npt.NDArray[np.uint8]] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        """The trace as arrays (frames left out)."""
        return {
            name: np.asarray(getattr(self, name))
            for name in self.__dataclass_fields__
            if name != "frames"
        }


def record(env: Any, policy: Any, trace: GraspTrace, frames: bool) -> Any:
    """An ``on_step`` for :func:`run_episode` that appends to ``trace``."""
    batch = env.unwrapped.batch

    def on_step(obs: np.ndarray, info: dict[str, Any]) -> None:
        trace.time.append(float(info["time"]))
        trace.q.append([float(v) for v in info["q"]])
        trace.measured_q.append([float(obs[OBS_Q_P]), float(obs[OBS_Q_D])])
        trace.tension.append(float(np.ravel(info["action"])[0]))
        trace.contact_force.append(float(info["contact_force"]))
        trace.measured_force.append(float(obs[OBS_FORCE]))
        trace.force_reference.append(float(obs[OBS_FORCE_REFERENCE]))
        trace.phase.append(
            PHASES.index(info["phase"]) if info["phase"] in PHASES else -1
        )
        trace.active.append(str(getattr(policy, "active", "")))
        trace.object_position.append(float(info["object_position"]))
        trace.target.append(float(obs[OBS_TARGET]))
        if frames and batch.steps_of(0) % FRAME_EVERY == 0:
            trace.frames.append(batch.frame(0, size=320))

    return on_step


@dataclass(frozen=True)
class DemoConfig:
    """What ``funnelgrasp demo`` runs.

    Attributes:
        seed: The reset's seed (object, references, noise); drawn at random,
            printed and stored if ``None``.
        animation: Also write ``demo.gif``.
    """

    seed: int | None = option(
        None,
        help="seed of the object, the references and the noise; drawn at random "
        "(and printed) if omitted",
    )
    animation: bool = option(True, help="write demo.gif")

    def __post_init__(self) -> None:
        """Validate the seed (``None``: drawn at random)."""
        if self.seed is not None:
            check_seed("seed", self.seed)


def _demo_summary(
    seed: int,
    episode: dict[str, Any],
    supervisor: FunnelSupervisor,
    obj: DiskObject | None,
) -> dict[str, Any]:
    """What ``demo.json`` holds: the outcome, the metrics, the switches, the set-up."""
    return {
        "seed": seed,
        "task": "full",
        "controller": "supervisor",
        "success": episode["success"],
        "termination_reason": episode["termination_reason"],
        "metrics": {name: episode[name] for name in METRICS},
        "metric_units": METRIC_UNITS,  # SI, as the values here
        "switches": episode["switches"],
        "verify": supervisor.verify().as_dict(),
        "config": {
            "action_mode": "tendon",
            "sensors": "plant.sensors.default_sensors(1.0)",
            "object": obj.to_dict() if obj is not None else None,
            "funnels": supervisor.evidence(),
            "margin": supervisor.margin,
            "entry_band": supervisor.entry_band,
            "dwell": supervisor.dwell,
        },
    }


def _write_figures(
    trace: GraspTrace, episode: dict[str, Any], seed: int, animate: bool, out: Path
) -> None:
    """``demo.png`` and, if asked, ``demo.gif``; nothing without the plot extra."""
    try:
        from funnelgrasp.experiments.plots import plot_grasp, save_animation

        plot_grasp(
            trace.arrays(),
            episode["switches"],
            out / "demo.png",
            title=f"funnel supervisor, seed {seed}: {episode['termination_reason']}",
        )
        if animate and trace.frames:
            save_animation(trace.frames, out / "demo.gif", fps=1000 // FRAME_EVERY)
    except ImportError:  # the plot extra is optional
        pass


def run_demo(
    config: DemoConfig, out: str | Path, quiet: bool = False
) -> dict[str, Any]:
    """Run the supervisor on one unknown object; write demo.{json,npz,png,gif}.

    Args:
        config: The seed and whether to animate.
        out: Output folder.
        quiet: Do not print the switch log and metrics.

    Returns:
        What ``demo.json`` holds.
    """
    animate = config.animation
    seed = config.seed if config.seed is not None else secrets.randbelow(2**31)
    if not quiet and config.seed is None:
        print(f"seed {seed} (drawn; funnelgrasp demo --seed {seed} runs it again)")
    from funnelgrasp.supervisors import FunnelSupervisor

    out = prepare_output(out)
    env = make_env("full")
    supervisor = FunnelSupervisor(control_dt=float(env.unwrapped.batch.control_dt))
    trace = GraspTrace()
    episode = run_episode(
        env, supervisor, seed, record(env, supervisor, trace, animate)
    )
    obj = env.unwrapped.batch.plants[0].obj
    env.close()
    summary = _demo_summary(seed, episode, supervisor, obj)
    summary["seed_drawn"] = config.seed is None
    write_json(out / "demo.json", summary)
    with replacing(out / "demo.npz") as temporary:
        np.savez_compressed(temporary, **trace.arrays())
    _write_figures(trace, episode, seed, animate, out)
    if not quiet:
        print(format_demo(summary))
    return summary


def format_demo(summary: dict[str, Any]) -> str:
    """The switch log and the metrics, as text."""
    lines = [f"seed {summary['seed']}: {summary['termination_reason']}", "switches:"]
    for s in summary["switches"]:
        source = s["source"] or "-"
        lines.append(
            f"  {s['time']:6.3f} s  {source:>10} -> {s['destination']:<10} {s['reason']}"
        )
    lines.append("metrics:")
    for name, value in summary["metrics"].items():
        lines.append(f"  {metric_label(name):<26} {metric_shown(name, value)}")
    return "\n".join(lines)
