"""One evaluation protocol for every controller: same seeds, objects, noise, metrics.

Episode ``k`` of an evaluation with seed ``S`` resets the environment with
seed ``S + k``, so every controller meets the same unknown objects, references
and noise. Anything with SB3's ``predict(obs, state, episode_start,
deterministic)`` can be evaluated, in tendon mode with the default sensors or
their noise scaled (``noise_scale``); ``evaluate.json`` holds the configuration,
the seed, the success rate, each metric's mean and spread, and every episode.

Metrics per episode (``null`` where the episode never got there):

- ``time_to_contact`` [s]: first time the true fingertip force exceeds
  ``TaskLimits.touch_force``;
- ``force_overshoot`` [N]: the largest true force less ``F_ref`` (``F_ref`` is
  0 in ``approach``: the peak force);
- ``steady_force_error`` [N]: mean ``|F − F_ref|`` over the last 0.2 s spent in
  the stabilize phase;
- ``manipulation_error`` [m]: ``|s − s*|`` at the end, for tasks that manipulate;
- ``control_effort`` [s]: ``∑ (a / a_max)² · control_dt``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from funnelgrasp.checks import check_seed
from funnelgrasp.envs.core import FingerBatch
from funnelgrasp.envs.finger import make_batch
from funnelgrasp.envs.pushes import PushConfig, Pushes
from funnelgrasp.options import option
from funnelgrasp.plant.sensors import default_sensors
from funnelgrasp.progress import bar
from funnelgrasp.results import EpisodeLog, Interrupted, prepare_output, write_json
from funnelgrasp.tasks import (
    MAX_EPISODE_STEPS,
    OBS_FORCE_REFERENCE,
    OBS_TARGET,
    OUTSIDE_RANGES,
    TASKS,
    ObjectRanges,
    TaskLimits,
)

__all__ = [
    "CONTROLLERS",
    "LEARNED",
    "METRICS",
    "METRIC_DISPLAY",
    "METRIC_UNITS",
    "NEEDS_MODEL",
    "OBJECTS",
    "EvaluateConfig",
    "episode_cause",
    "format_evaluate",
    "make_controller",
    "make_env",
    "make_env_batch",
    "metric_label",
    "metric_shown",
    "run_episode",
    "run_episodes",
    "run_evaluate",
]

#: the controllers ``funnelgrasp evaluate`` can build by name (``ppo`` and
#: ``sac`` load a ``funnelgrasp train`` output given as ``model``)
CONTROLLERS = (
    "supervisor",
    "supervisor-learned",
    "events",
    "timed",
    "approach-only",
    "ppo",
    "sac",
)
#: controllers that are a trained model
LEARNED = ("ppo", "sac")
#: controllers that need a model (``--model``)
NEEDS_MODEL = (*LEARNED, "supervisor-learned")
#: the tasks an evaluation can run (all but the finger alone)
EVALUATED_TASKS = tuple(task for task in TASKS if task != "free")
#: where the unknown objects come from: the ranges the agents were trained on,
#: or every physical property of the object past them (:data:`OUTSIDE_RANGES`)
OBJECTS = {"training": ObjectRanges(), "outside": OUTSIDE_RANGES}
METRICS = (
    "time_to_contact",
    "force_overshoot",
    "steady_force_error",
    "manipulation_error",
    "control_effort",
)
#: each metric's unit in ``evaluate.json`` (SI)
METRIC_UNITS = {
    "time_to_contact": "s",
    "force_overshoot": "N",
    "steady_force_error": "N",
    "manipulation_error": "m",
    "control_effort": "s",
}
#: each metric as the tables and plots show it: ``(unit, scale from the SI value)``
METRIC_DISPLAY = {
    name: ("mm", 1e3) if unit == "m" else (unit, 1.0)
    for name, unit in METRIC_UNITS.items()
}


def metric_label(name: str) -> str:
    """A metric's name with its display unit, as every printed table heads it."""
    return f"{name} [{METRIC_DISPLAY[name][0]}]"


def metric_shown(name: str, value: float | None, spec: str = ".4g") -> str:
    """A metric's value (SI, as ``evaluate.json`` holds it) in its display unit."""
    return "-" if value is None else f"{METRIC_DISPLAY[name][1] * value:{spec}}"


#: [s] the window of the steady force error
STEADY_WINDOW = 0.2


@dataclass
class EvaluateConfig:
    """What an evaluation runs (all of it goes into ``evaluate.json``).

    Attributes:
        controller: One of :data:`CONTROLLERS`.
        task: The task.
        episodes: Episode ``k`` resets with ``seed + k``.
        seed: The first episode's seed.
        noise_scale: Multiplies the default sensors' noise.
        pushes: Push the finger once in stabilize and once in manipulate.
        objects: A key of :data:`OBJECTS`.
        model: For ``ppo`` and ``sac``: the ``funnelgrasp train`` output folder.
    """

    controller: str = option(
        "supervisor",
        help="supervisor: the funnel supervisor; supervisor-learned: the same with an "
        "SB3 approach agent (--model) as its approach funnel; events: the same "
        "controllers switched "
        "on the measured touch and the task's phase; timed: the grasp's controllers on a "
        "fixed timetable; approach-only: the approach controller alone; ppo, sac: a "
        "trained agent (--model)",
        choices=CONTROLLERS,
    )
    task: str = option("full", help="the task", choices=EVALUATED_TASKS)
    episodes: int = option(200, help="episodes; episode k resets with seed + k")
    seed: int = option(0, help="the first episode's seed")
    noise_scale: float = option(
        1.0, help="multiplies the default sensors' noise (10: ten times the noise)"
    )
    pushes: bool = option(
        False,
        help="push the finger once in the stabilize and once in the manipulate phase",
    )
    objects: str = option(
        "training",
        help="training: the environment's object ranges; outside: every physical "
        "property of the object past them",
        choices=tuple(OBJECTS),
    )
    model: str | None = option(
        None,
        help="for ppo, sac and supervisor-learned: a `funnelgrasp train` output folder "
        "(its final agent) or a model in one, e.g. policies/ppo-full/best_model.zip",
    )

    def __post_init__(self) -> None:
        """Validate."""
        if self.controller not in CONTROLLERS:
            raise ValueError(
                f"controller must be one of {CONTROLLERS}, got {self.controller!r}"
            )
        if self.task not in EVALUATED_TASKS:
            raise ValueError(
                f"task must be one of {EVALUATED_TASKS}, got {self.task!r}"
            )
        if self.episodes < 1:
            raise ValueError(f"episodes must be at least 1, got {self.episodes!r}")
        check_seed("seed", self.seed)
        if not (self.noise_scale >= 0 and math.isfinite(self.noise_scale)):
            raise ValueError(
                "noise_scale must be non-negative and finite (1: the default sensors), "
                f"got {self.noise_scale!r}"
            )
        if self.objects not in OBJECTS:
            raise ValueError(
                f"objects must be one of {tuple(OBJECTS)}, got {self.objects!r}"
            )
        if (self.model is not None) != (self.controller in NEEDS_MODEL):
            raise ValueError(
                f"model must be given for the controllers {NEEDS_MODEL} and only for them, "
                f"got model={self.model!r} for controller {self.controller!r}"
            )


def make_controller(
    name: str, model: str | None = None, noise_scale: float = 1.0
) -> Any:
    """The controller ``name`` (one of :data:`CONTROLLERS`); ``ppo``/``sac`` load ``model``.

    The supervisor is built for the sensors ``default_sensors(noise_scale)``:
    it loads the evidence (domains, margins) measured for them, or refuses
    (:class:`~funnelgrasp.funnels.MissingEvidence`).
    """
    if name in LEARNED:
        from funnelgrasp.rl import SB3Policy

        return SB3Policy.load(model, algo=name)
    from funnelgrasp.supervisors import (
        ApproachOnly,
        EventSwitching,
        FunnelSupervisor,
        TimedSwitching,
    )

    if name == "supervisor":
        return FunnelSupervisor(sensors=default_sensors(noise_scale))
    if name == "supervisor-learned":
        from funnelgrasp.rl.funnel import load_learned_chain

        return FunnelSupervisor(load_learned_chain(model, noise_scale))
    return {
        "events": EventSwitching,
        "timed": TimedSwitching,
        "approach-only": ApproachOnly,
    }[name]()


def make_env(
    task: str,
    noise_scale: float = 1.0,
    pushes: bool = False,
    object_ranges: ObjectRanges | None = None,
) -> gym.Env:
    """The evaluations' env: tendon mode, the default sensors (noise scaled), pushes or not.

    Args:
        task: The task.
        noise_scale: Multiplies the default sensors' noise.
        pushes: Wrap in :class:`~funnelgrasp.envs.pushes.Pushes` (its defaults).
        object_ranges: Where the unknown objects are drawn from; the
            environment's defaults if ``None``.
    """
    env = gym.make(
        "UnderactuatedFinger-v0", **_env_kwargs(task, noise_scale, object_ranges)
    )
    return Pushes(env, PushConfig()) if pushes else env


def _env_kwargs(
    task: str, noise_scale: float, object_ranges: ObjectRanges | None
) -> dict[str, Any]:
    """The evaluations' env arguments (the single env's and the batch's)."""
    joints, sensor = default_sensors(noise_scale)
    return {
        "task": task,
        "observation_noise": joints,
        "force_sensor": sensor,
        "object_ranges": object_ranges,
    }


def make_env_batch(
    task: str,
    num_envs: int,
    noise_scale: float = 1.0,
    object_ranges: ObjectRanges | None = None,
) -> FingerBatch:
    """:func:`make_env`'s env as ``num_envs`` fingers in one batch (its time limit too).

    Finger ``i`` reset with seed ``s`` meets what :func:`make_env`'s env reset
    with ``s`` meets (the pushes are the batched runner's, :func:`run_episodes`).
    """
    return make_batch(
        num_envs, MAX_EPISODE_STEPS, **_env_kwargs(task, noise_scale, object_ranges)
    )


#: episodes a batched evaluation runs at once (each holds a few kB of state)
BATCH_SIZE = 256


def run_episodes(
    config: EvaluateConfig,
    policy: Any,
    seeds: list[int],
    keep: Callable[[dict[str, Any]], None],
    stop: Callable[[], bool] | None = None,
    batch_size: int = BATCH_SIZE,
) -> None:
    """Run ``config``'s episodes for ``seeds``, handing each record to ``keep`` in seed order.

    A switching policy over the grasp's controllers runs ``batch_size``
    episodes at once (:func:`~funnelgrasp.supervisors.batch.run_batch`: the
    same records as one at a time); any other policy, one episode at a time
    on :func:`make_env`'s env (:func:`run_episode`).

    Raises:
        KeyboardInterrupt: When ``stop()`` says so (after the episodes kept).
    """
    from funnelgrasp.supervisors.batch import batchable, run_batch

    if batchable(policy):
        for first in range(0, len(seeds), batch_size):
            chunk = seeds[first : first + batch_size]
            batch = make_env_batch(
                config.task, len(chunk), config.noise_scale, OBJECTS[config.objects]
            )
            run_batch(
                policy,
                batch,
                chunk,
                pushes=PushConfig() if config.pushes else None,
                on_episode=_InOrder(keep),
                stop=stop,
            )
        return
    env = make_env(
        config.task, config.noise_scale, config.pushes, OBJECTS[config.objects]
    )
    try:
        for seed in seeds:
            if stop is not None and stop():
                raise KeyboardInterrupt
            keep(run_episode(env, policy, seed))
    finally:
        env.close()


class _InOrder:
    """Hands ``(k, record)`` pairs that arrive in any order on to ``keep`` in ``k``'s order."""

    def __init__(self, keep: Callable[[dict[str, Any]], None]) -> None:
        self.keep = keep
        self.waiting: dict[int, dict[str, Any]] = {}
        self.next = 0

    def __call__(self, k: int, record: dict[str, Any]) -> None:
        self.waiting[k] = record
        while self.next in self.waiting:
            self.keep(self.waiting.pop(self.next))
            self.next += 1


def run_episode(
    env: gym.Env,
    policy: Any,
    seed: int,
    on_step: Callable[[np.ndarray, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """One episode of ``policy`` on ``env`` reset with ``seed``: its metrics and outcome.

    Args:
        env: A single env.
        policy: Anything with SB3's ``predict``.
        seed: The reset's seed.
        on_step: Called after every step with the observation and ``info``
            (the demo records its trace and frames through it).
    """
    obs, info = env.reset(seed=seed)
    limits: TaskLimits = env.unwrapped.batch.limits
    bound = float(env.action_space.high.max())
    control_dt = float(env.unwrapped.batch.control_dt)
    force_reference, target = float(obs[OBS_FORCE_REFERENCE]), float(obs[OBS_TARGET])
    contact_at: float | None = None
    peak = 0.0
    effort = 0.0
    stabilize_errors: list[float] = []
    start = True
    while True:
        action, _ = policy.predict(obs, episode_start=start, deterministic=True)
        start = False
        obs, _, terminated, truncated, info = env.step(action)
        if on_step is not None:
            on_step(obs, info)
        force = float(info["contact_force"])
        if contact_at is None and force > limits.touch_force:
            contact_at = float(info["time"])
        peak = max(peak, force)
        effort += float(np.sum((np.asarray(info["action"]) / bound) ** 2)) * control_dt
        if info["phase"] == "stabilize":
            stabilize_errors.append(abs(force - force_reference))
        if terminated or truncated:
            break
    window = max(1, round(STEADY_WINDOW / control_dt))
    manipulates = env.unwrapped.task in ("manipulate", "full")
    reason = info["termination_reason"] or "truncated"
    return {
        "seed": seed,
        "success": bool(reason == "success"),
        "termination_reason": reason,
        "cause": episode_cause(
            reason, info.get("phase", "free"), getattr(policy, "active", "")
        ),
        "duration": float(info["time"]),
        "time_to_contact": contact_at,
        "force_overshoot": peak - force_reference if peak > 0 else None,
        "steady_force_error": float(np.mean(stabilize_errors[-window:]))
        if stabilize_errors
        else None,
        "manipulation_error": abs(float(info["object_position"]) - target)
        if manipulates
        else None,
        "control_effort": effort,
        "switches": policy.switch_log() if hasattr(policy, "switch_log") else [],
        "pushes": list(getattr(env, "pushes", [])),
    }


def episode_cause(reason: str, phase: str, active: str = "") -> str:
    """Why an episode ended, in words: the env's reason, the task's phase, the controller running.

    ``"success"``; otherwise e.g. ``"impact in approach (approach running)"``
    or ``"out of time in stabilize (preshape running)"``: the phase the task
    was in and, for a switching controller, the controller that ran last.
    """
    if reason == "success":
        return reason
    what = "out of time" if reason == "truncated" else reason.replace("_", " ")
    cause = f"{what} in {phase}"
    return f"{cause} ({active} running)" if active else cause


def _summary(values: list[float | None]) -> dict[str, float | int | None]:
    """Mean and spread over the episodes that have the metric (``None`` if none has)."""
    finite = np.asarray([v for v in values if v is not None], dtype=np.float64)
    if finite.size == 0:
        return {"mean": None, "std": None, "episodes": 0}
    return {
        "mean": float(finite.mean()),
        "std": float(finite.std()),
        "episodes": int(finite.size),
    }


def check_trained_task(policy: Any, task: str) -> None:
    """Refuse an agent trained for another task than the evaluation's.

    Raises:
        ValueError: If ``policy.task`` (an agent's) is not ``task``.
    """
    trained_on = getattr(policy, "task", task)
    if trained_on != task:
        raise ValueError(
            f"task must be the one the policy was trained on ({trained_on!r}), "
            f"got {task!r}"
        )


#: what an evaluation writes in its folder: every episode as it ends, then the summary
EPISODES_FILE, REPORT_FILE = "episodes.jsonl", "evaluate.json"


def run_evaluate(
    config: EvaluateConfig,
    out: str | Path,
    policy: Any | None = None,
    progress: Callable[[int], None] | None = None,
    *,
    overwrite: bool = False,
    resume: bool = False,
    stop: Callable[[], bool] | None = None,
) -> dict[str, Any]:
    """Evaluate, writing each episode as it ends; write ``out/evaluate.json``; return it.

    Each finished episode is a line of ``out/episodes.jsonl`` (after a header
    line with the configuration), so that an interrupted evaluation keeps what
    it finished, and ``resume=True`` goes on from the next seed (the file's
    configuration must be this one; ``episodes`` may differ, so a resumed run
    can also extend a finished one). The summary is written at the end.

    Args:
        config: What to run.
        out: Output folder.
        policy: Anything with SB3's ``predict``; ``make_controller(config.controller)``
            if ``None``.
        progress: Called with ``1`` after each episode (a caller's own
            count); ``None``: a progress bar on a terminal
            (:mod:`funnelgrasp.progress`).
        overwrite: Replace the results ``out`` holds.
        resume: Go on from the episodes ``out`` holds.
        stop: Asked before each episode; ``True`` stops the run as Ctrl-C
            does (a parent process stopping its workers).

    Raises:
        FileExistsError: If ``out`` holds results and neither ``overwrite``
            nor ``resume`` is asked (before any episode runs).
        Interrupted: On Ctrl-C (or ``stop``), after keeping the finished
            episodes; its message says how many and how to go on.
    """
    # everything that can refuse the configuration comes before the folder
    if policy is None:
        policy = make_controller(config.controller, config.model, config.noise_scale)
    check_trained_task(policy, config.task)
    out = prepare_output(
        out, (EPISODES_FILE, REPORT_FILE), overwrite=overwrite, resume=resume
    )
    identity = {k: v for k, v in asdict(config).items() if k != "episodes"}
    started = time.perf_counter()
    with EpisodeLog(out / EPISODES_FILE, identity, resume) as log:
        kept = len(log.episodes)
        done = min(kept, config.episodes)
        try:
            with bar(
                config.episodes,
                f"evaluate {config.controller} on {config.task}",
                "episode",
                show=progress is None,
                initial=done,
            ) as own:

                def keep(record: dict[str, Any]) -> None:
                    log.append(record)
                    (own.update if progress is None else progress)(1)

                seeds = [config.seed + k for k in range(done, config.episodes)]
                run_episodes(config, policy, seeds, keep, stop)
        except KeyboardInterrupt:
            raise Interrupted(
                f"interrupted: {len(log.episodes)} of {config.episodes} episodes "
                f"kept in {out / EPISODES_FILE}; the same command with --resume "
                "goes on from the next seed"
            ) from None
        episodes = log.episodes[: config.episodes]
    report = summarize(config, episodes, policy)
    report["seconds"] = time.perf_counter() - started
    report["resumed_episodes"] = done
    write_json(out / REPORT_FILE, report)
    return report


def summarize(
    config: EvaluateConfig, episodes: list[dict[str, Any]], policy: Any = None
) -> dict[str, Any]:
    """The evaluation's report from its episodes (in seed order)."""
    return {
        "controller": config.controller,
        "task": config.task,
        "episodes": config.episodes,
        "seed": config.seed,
        "success_rate": float(np.mean([e["success"] for e in episodes])),
        "metrics": {name: _summary([e[name] for e in episodes]) for name in METRICS},
        "metric_units": METRIC_UNITS,  # SI, as every value here
        "termination_reasons": {
            reason: sum(e["termination_reason"] == reason for e in episodes)
            for reason in sorted({e["termination_reason"] for e in episodes})
        },
        "causes": {
            cause: sum(e["cause"] == cause for e in episodes)
            for cause in sorted({e["cause"] for e in episodes})
        },
        "per_episode": episodes,
        "funnels": policy.evidence() if hasattr(policy, "evidence") else None,
        "config": {
            **asdict(config),
            "push_config": PushConfig().as_dict() if config.pushes else None,
            "object_ranges": OBJECTS[config.objects].to_dict(),
        },
    }


def format_evaluate(report: dict[str, Any]) -> str:
    """The report as a plain-text table."""
    objects = report["config"].get("objects", "training")
    lines = [
        f"{report['controller']} on {report['task']} ({objects} objects, noise "
        f"×{report['config']['noise_scale']:g}"
        f"{', pushes' if report['config']['pushes'] else ''}): {report['episodes']} episodes from "
        f"seed {report['seed']}, success {100 * report['success_rate']:.1f} %",
        f"  ends: {report['termination_reasons']}",
        *(
            f"    {count:>4} {cause}"
            for cause, count in report.get("causes", {}).items()
            if cause != "success"
        ),
        f"  {'metric [unit]':<26} {'mean':>10} {'std':>10} {'episodes':>9}",
    ]
    for name, summary in report["metrics"].items():
        mean = metric_shown(name, summary["mean"])
        std = metric_shown(name, summary["std"])
        lines.append(
            f"  {metric_label(name):<26} {mean:>10} {std:>10} {summary['episodes']:>9}"
        )
    return "\n".join(lines)
