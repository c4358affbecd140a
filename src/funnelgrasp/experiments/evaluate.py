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

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from funnelgrasp.backends import Backend, LocalBackend, Work, chunks
from funnelgrasp.checks import check_seed
from funnelgrasp.envs.core import FingerBatch
from funnelgrasp.envs.finger import make_batch
from funnelgrasp.envs.pushes import PushConfig, Pushes
from funnelgrasp.options import option
from funnelgrasp.plant.sensors import default_sensors
from funnelgrasp.progress import bar
from funnelgrasp.results import (
    EpisodeLog,
    Interrupted,
    prepare_output,
    write_json,
    write_text,
)
from funnelgrasp.runner import episode_cause, policy_path, run_episode, run_episodes
from funnelgrasp.runner.loading import PolicySettings, absolute_spec, load_policy
from funnelgrasp.tasks import (
    MAX_EPISODE_STEPS,
    OUTSIDE_RANGES,
    TASK_SPECS,
    ObjectRanges,
)

__all__ = [
    "CONTROLLERS",
    "LEARNED",
    "METRICS",
    "METRIC_DISPLAY",
    "METRIC_UNITS",
    "NEEDS_MODEL",
    "OBJECTS",
    "USER_POLICY",
    "EvaluateConfig",
    "EvaluationLog",
    "episode_cause",
    "evaluate_episodes",
    "format_evaluate",
    "make_config_controller",
    "make_controller",
    "make_env",
    "make_env_batch",
    "metric_label",
    "metric_shown",
    "release_setups",
    "remote_config",
    "run_episode",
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
    "policy",
)
#: a policy of the user's own (``policy="module:attribute"``, under its ``name``)
USER_POLICY = "policy"
#: controllers that are a trained model
LEARNED = ("ppo", "sac")
#: controllers that need a model (``--model``)
NEEDS_MODEL = (*LEARNED, "supervisor-learned")
#: the tasks an evaluation can run (all but the finger alone)
EVALUATED_TASKS = tuple(name for name, task in TASK_SPECS.items() if task.has_object)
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


@dataclass
class EvaluateConfig:
    """What an evaluation runs (all of it goes into ``evaluate.json``).

    Attributes:
        controller: One of :data:`CONTROLLERS`.
        task: The task; ``None``: the one a ``ppo`` or ``sac`` model was
            trained on, else ``full``.
        episodes: Episode ``k`` resets with ``seed + k``.
        seed: The first episode's seed.
        noise_scale: Multiplies the default sensors' noise.
        pushes: Push the finger once in stabilize and once in manipulate.
        objects: A key of :data:`OBJECTS`.
        model: For ``ppo`` and ``sac``: the ``funnelgrasp train`` output folder.
        policy: For ``policy``: a policy of your own, ``module:attribute``
            (:func:`~funnelgrasp.runner.loading.load_policy`).
        name: What the records call the controller (its folder in a
            comparison); ``controller`` if ``None``.
    """

    controller: str = option(
        "supervisor",
        help="supervisor: the funnel supervisor; supervisor-learned: the same with an "
        "SB3 approach agent (--model) as its approach funnel; events: the same "
        "controllers switched "
        "on the measured touch and the task's phase; timed: the grasp's controllers on a "
        "fixed timetable; approach-only: the approach controller alone; ppo, sac: a "
        "trained agent (--model); policy: your own (--policy NAME=module:attribute)",
        choices=CONTROLLERS,
    )
    task: str | None = option(
        None,
        help="the task; the one a ppo or sac model was trained on if omitted, "
        "else full",
        choices=EVALUATED_TASKS,
    )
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
    policy: str | None = option(
        None,
        help="for policy: module:attribute, anything with SB3's predict or a factory "
        "called with the env's configuration",
        command_line=False,
    )
    name: str | None = option(
        None, help="what the records call the controller", command_line=False
    )

    @property
    def label(self) -> str:
        """What the records call the controller."""
        return self.name or self.controller

    def __post_init__(self) -> None:
        """Validate."""
        if self.controller not in CONTROLLERS:
            raise ValueError(
                f"controller must be one of {CONTROLLERS}, got {self.controller!r}"
            )
        if self.task is None:  # an agent's own task, else the whole grasp
            self.task = "full"
            if self.controller in LEARNED and self.model is not None:
                from funnelgrasp.rl.policy import trained_task

                self.task = trained_task(self.model)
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
        if (self.policy is not None) != (self.controller == USER_POLICY):
            raise ValueError(
                f"policy (module:attribute) must be given for controller "
                f"{USER_POLICY!r} and only for it, got policy={self.policy!r} for "
                f"controller {self.controller!r}"
            )
        if self.name is not None and not (
            isinstance(self.name, str) and self.name.strip()
        ):
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")

    def settings(self) -> PolicySettings:
        """The env configuration a policy factory is called with."""
        return PolicySettings(
            self.task,
            self.noise_scale,
            self.pushes,
            self.objects,
            _env_kwargs(self.task, self.noise_scale, OBJECTS[self.objects]),
        )


def make_controller(
    name: str,
    model: str | None = None,
    noise_scale: float = 1.0,
    policy: str | None = None,
    settings: PolicySettings | None = None,
    objects: str = "training",
) -> Any:
    """The controller ``name`` (one of :data:`CONTROLLERS`); ``ppo``/``sac`` load ``model``.

    The supervisor is built for the sensors ``default_sensors(noise_scale)``
    and the training objects: it loads the evidence (domains, margins)
    measured for them, or refuses (:class:`~funnelgrasp.funnels.MissingEvidence`).
    For the ``outside`` objects (past the ranges by design) it runs on that
    evidence marked as not holding. ``policy`` (for ``name="policy"``) is a
    user's ``module:attribute``, a factory of which is called with ``settings``.
    """
    if name == USER_POLICY:
        if policy is None or settings is None:
            raise ValueError("policy and settings must be given for a user's policy")
        return load_policy(policy, settings)
    if name in LEARNED:
        from funnelgrasp.rl import SB3Policy

        return SB3Policy.load(model, algo=name)
    from funnelgrasp.supervisors import (
        ApproachOnly,
        EventSwitching,
        FunnelSupervisor,
        TimedSwitching,
    )

    # outside objects are outside the evidence by design: run it marked so
    off = "mark" if objects == "outside" else "refuse"
    if name == "supervisor":
        return FunnelSupervisor(sensors=default_sensors(noise_scale), off_evidence=off)
    if name == "supervisor-learned":
        from funnelgrasp.rl.funnel import load_learned_chain

        return FunnelSupervisor(
            load_learned_chain(model, noise_scale), off_evidence=off
        )
    return {
        "events": EventSwitching,
        "timed": TimedSwitching,
        "approach-only": ApproachOnly,
    }[name]()


def make_config_controller(config: EvaluateConfig) -> Any:
    """The controller of an evaluation's configuration (:func:`make_controller`)."""
    return make_controller(
        config.controller,
        config.model,
        config.noise_scale,
        config.policy,
        config.settings(),
        config.objects,
    )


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
    with ``s`` meets (the pushes are the runner's own, ``run_episodes(pushes=...)``).
    """
    return make_batch(
        num_envs, MAX_EPISODE_STEPS, **_env_kwargs(task, noise_scale, object_ranges)
    )


#: episodes a batched evaluation runs at once (each holds a few kB of state)
BATCH_SIZE = 256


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


def evaluate_episodes(
    config: EvaluateConfig,
    seeds: Sequence[int],
    policy: Any | None = None,
    env: Any = None,
    batch_size: int | None = None,
    each: Callable[[dict[str, Any]], None] | None = None,
    stop: Callable[[], bool] | None = None,
) -> list[dict[str, Any]]:
    """The episodes of ``config`` reset with ``seeds``, in that order: one piece of work.

    A backend runs it anywhere (:mod:`funnelgrasp.backends`): without
    ``policy`` it builds the controller of ``config`` once per process and
    keeps it for the next piece of the same evaluation. Episode ``seed``'s
    record does not depend on the episodes run before it or beside it, so any
    split of the seeds gives the same records.

    Args:
        config: The evaluation.
        seeds: The resets' seeds.
        policy: The controller (a caller's own); ``config``'s if ``None``.
        env: Unused (kept for callers of the earlier signature): the episodes
            run on the runner's batched env.
        batch_size: Episodes at once for a policy the runner batches
            (:func:`~funnelgrasp.runner.policy_path`), each finger starting
            the next seed when its episode ends; :data:`BATCH_SIZE` if
            ``None``. Any other policy runs one episode at a time.
        each: In this process: called with each record as its episode ends
            (in the order they end), and the piece returns none (an
            interruption then keeps every episode that ended).
        stop: In this process: asked as the episodes run; ``True`` stops
            the piece as Ctrl-C does.

    Raises:
        KeyboardInterrupt: When ``stop()`` says so.
    """
    del env
    if batch_size is None:
        batch_size = BATCH_SIZE
    if policy is None:
        policy = _process_setup(config)
    seeds = list(seeds)
    if not seeds:
        return []
    fingers = min(batch_size, len(seeds)) if policy_path(policy).batched else 1
    batch = make_env_batch(
        config.task, fingers, config.noise_scale, OBJECTS[config.objects]
    )
    records = run_episodes(
        policy,
        batch,
        seeds,
        pushes=PushConfig() if config.pushes else None,
        on_episode=None if each is None else lambda _, record: each(record),
        stop=stop,
    )
    return [] if each is not None else records


#: this process's controllers, by the evaluation they are for
_SETUPS: dict[tuple[Any, ...], Any] = {}
#: evaluations whose controller a process keeps at once
_SETUPS_KEPT = 4


def release_setups() -> None:
    """Forget the controllers :func:`evaluate_episodes` kept in this process."""
    _SETUPS.clear()


def _process_setup(config: EvaluateConfig) -> Any:
    """The controller of ``config`` in this process, built at its first piece."""
    key = tuple(v for k, v in asdict(config).items() if k not in ("episodes", "seed"))
    if key not in _SETUPS:
        if config.controller in LEARNED:  # as every worker: same numbers anywhere
            import torch

            torch.set_num_threads(1)
        policy = make_config_controller(config)
        while len(_SETUPS) >= _SETUPS_KEPT:
            _SETUPS.pop(next(iter(_SETUPS)))
        _SETUPS[key] = policy
    return _SETUPS[key]


class EvaluationLog:
    """An evaluation's episode log in the process that writes it: kept, missing, merged.

    Pieces of an evaluation may end in any order (on a process pool or Ray):
    each finished episode is appended to ``episodes.jsonl`` as it arrives, so
    an interruption keeps it; :attr:`missing` is what a resumed run still has
    to run, and :meth:`report` puts the episodes in seed order (and rewrites
    the log in that order) before summarizing.

    Args:
        config: The evaluation.
        out: Its folder (checked by :func:`~funnelgrasp.results.prepare_output`).
        resume: Go on from the episodes the folder's log holds.
    """

    def __init__(self, config: EvaluateConfig, out: Path, resume: bool) -> None:
        """Open (or start) the log; the backend is not part of what must match."""
        self.config = config
        self.path = out / EPISODES_FILE
        self.report_path = out / REPORT_FILE
        identity = {k: v for k, v in asdict(config).items() if k != "episodes"}
        self.log = EpisodeLog(self.path, identity, resume)
        wanted = range(config.seed, config.seed + config.episodes)
        kept = {e["seed"] for e in self.log.episodes}
        self.resumed = sum(seed in kept for seed in wanted)
        #: the seeds still to run, in order
        self.missing = [seed for seed in wanted if seed not in kept]

    def add(self, episodes: list[dict[str, Any]]) -> None:
        """Write finished episodes (flushed: they survive the process)."""
        for episode in episodes:
            self.log.append(episode)

    def kept(self) -> int:
        """How many of the evaluation's episodes the log holds."""
        wanted = range(self.config.seed, self.config.seed + self.config.episodes)
        return len({e["seed"] for e in self.log.episodes if e["seed"] in wanted})

    def close(self) -> None:
        """Close the file."""
        self.log.close()

    def report(
        self, policy: Any, started: float, backend: dict[str, Any]
    ) -> dict[str, Any]:
        """Close the log in seed order; write and return ``evaluate.json``."""
        self.log.close()
        seeds = [e["seed"] for e in self.log.episodes]
        if seeds != sorted(seeds):  # pieces that ended out of order
            header = self.path.read_text(encoding="utf-8").partition("\n")[0]
            ordered = sorted(self.log.episodes, key=lambda e: e["seed"])
            write_text(
                self.path,
                "".join(
                    line + "\n"
                    for line in [
                        header,
                        *(json.dumps(e, allow_nan=False) for e in ordered),
                    ]
                ),
            )
        wanted = range(self.config.seed, self.config.seed + self.config.episodes)
        by_seed = {e["seed"]: e for e in self.log.episodes}
        report = summarize(self.config, [by_seed[seed] for seed in wanted], policy)
        report["seconds"] = time.perf_counter() - started
        report["resumed_episodes"] = self.resumed
        report["backend"] = backend  # how it ran, not what: resumable on another
        write_json(self.report_path, report)
        return report


def run_evaluate(
    config: EvaluateConfig,
    out: str | Path,
    policy: Any | None = None,
    progress: Callable[[int], None] | None = None,
    *,
    overwrite: bool = False,
    resume: bool = False,
    stop: Callable[[], bool] | None = None,
    backend: Backend | None = None,
) -> dict[str, Any]:
    """Evaluate, writing each episode as it ends; write ``out/evaluate.json``; return it.

    Each finished episode is a line of ``out/episodes.jsonl`` (after a header
    line with the configuration), so that an interrupted evaluation keeps what
    it finished, and ``resume=True`` runs the seeds it does not hold yet (the
    file's configuration must be this one; ``episodes`` may differ, so a
    resumed run can also extend a finished one; the backend may differ). The
    summary is written at the end, the episodes in seed order.

    Args:
        config: What to run.
        out: Output folder.
        policy: Anything with SB3's ``predict``; ``make_controller(config.controller)``
            if ``None``. A policy of the caller's runs in this process only.
        progress: Called with the number of episodes that just ended (a
            caller's own count); ``None``: a progress bar on a terminal
            (:mod:`funnelgrasp.progress`).
        overwrite: Replace the results ``out`` holds.
        resume: Go on from the episodes ``out`` holds.
        stop: Asked before each piece of work; ``True`` stops the run as
            Ctrl-C does (a parent process stopping its workers).
        backend: Where the episodes run (:mod:`funnelgrasp.backends`); this
            process, one episode after another, if ``None``. The records are
            the same on every backend.

    Raises:
        FileExistsError: If ``out`` holds results and neither ``overwrite``
            nor ``resume`` is asked (before any episode runs).
        ValueError: If ``policy`` is given with a backend that runs the
            episodes in other processes.
        Interrupted: On Ctrl-C (or ``stop``), after keeping the finished
            episodes; its message says how many and how to go on.
    """
    if backend is None:
        backend = LocalBackend()
    if policy is not None and not backend.in_process:
        raise ValueError(
            "policy must be None with a backend of other processes (each builds "
            f"the controller of the configuration), got a policy and {backend.name!r}"
        )
    # everything that can refuse the configuration comes before the folder
    if policy is None:
        policy = make_config_controller(config)
    check_trained_task(policy, config.task)
    out = prepare_output(
        out, (EPISODES_FILE, REPORT_FILE), overwrite=overwrite, resume=resume
    )
    started = time.perf_counter()
    log = EvaluationLog(config, out, resume)
    try:
        _run_pieces(config, policy, log, backend, progress, stop)
    except KeyboardInterrupt:
        log.close()
        raise Interrupted(
            f"interrupted: {log.kept()} of {config.episodes} episodes "
            f"kept in {out / EPISODES_FILE}; the same command with --resume "
            "runs the rest"
        ) from None
    except BaseException:
        log.close()
        raise
    return log.report(policy, started, backend.describe())


def _run_pieces(
    config: EvaluateConfig,
    policy: Any,
    log: EvaluationLog,
    backend: Backend,
    progress: Callable[[int], None] | None,
    stop: Callable[[], bool] | None,
) -> None:
    """The episodes ``log`` still misses, as pieces of work for ``backend``, each kept as it ends."""
    remote = remote_config(config)
    with bar(
        config.episodes,
        f"evaluate {config.label} on {config.task}",
        "episode",
        show=progress is None,
        initial=log.resumed,
    ) as own:
        count = own.update if progress is None else progress

        def done(index: int, episodes: list[dict[str, Any]]) -> None:
            log.add(episodes)
            count(len(episodes))

        def ended(episode: dict[str, Any]) -> None:  # here: as each one ends
            done(-1, [episode])

        work = [
            Work(
                evaluate_episodes,
                (config, seeds, policy, None, None, ended, stop),
                len(seeds),
            )
            if backend.in_process
            else Work(evaluate_episodes, (remote, seeds), len(seeds))
            for seeds in chunks(log.missing, backend, batch=batch_of(policy))
        ]
        backend.run(work, done, stop)


def batch_of(what: EvaluateConfig | Any) -> int | None:
    """How many episodes a piece of work batches (``None``: one at a time).

    ``what``: an evaluation's configuration (its controllers are all
    batched) or a policy (:func:`~funnelgrasp.runner.policy_path`).
    """
    if isinstance(what, EvaluateConfig) or policy_path(what).batched:
        return BATCH_SIZE
    return None


def remote_config(config: EvaluateConfig) -> EvaluateConfig:
    """``config`` as another process or machine runs it: its paths made absolute."""
    if config.model is not None:
        config = replace(config, model=str(Path(config.model).resolve()))
    if config.policy is not None:
        config = replace(config, policy=absolute_spec(config.policy))
    return config


def summarize(
    config: EvaluateConfig, episodes: list[dict[str, Any]], policy: Any = None
) -> dict[str, Any]:
    """The evaluation's report from its episodes (in seed order)."""
    return {
        "controller": config.label,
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
        "paths": _paths(episodes),
        "evidence_holds": getattr(policy, "evidence_holds", None),
        "funnels": policy.evidence() if hasattr(policy, "evidence") else None,
        "config": {
            **asdict(config),
            "push_config": PushConfig().as_dict() if config.pushes else None,
            "object_ranges": OBJECTS[config.objects].to_dict(),
        },
    }


def _path_line(report: dict[str, Any]) -> str:
    """One line: which code ran the episodes."""
    paths = report.get("paths", {})
    laws = ", ".join(
        f"{law} ({'compiled' if compiled else 'Python'})"
        for law, compiled in paths.get("laws", {}).items()
    )
    return (
        f"  ran: {paths.get('compiled', 0)} episodes compiled, "
        f"{paths.get('python', 0)} in Python; laws: {laws or '-'}"
    )


def _paths(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Which code ran the episodes: how many compiled, how many in Python, the laws run."""
    laws: dict[str, bool] = {}
    for episode in episodes:
        laws.update(episode.get("path", {}).get("laws", {}))
    compiled = sum(bool(e.get("path", {}).get("compiled")) for e in episodes)
    return {"compiled": compiled, "python": len(episodes) - compiled, "laws": laws}


def format_evaluate(report: dict[str, Any]) -> str:
    """The report as a plain-text table."""
    objects = report["config"].get("objects", "training")
    lines = [
        f"{report['controller']} on {report['task']} ({objects} objects, noise "
        f"×{report['config']['noise_scale']:g}"
        f"{', pushes' if report['config']['pushes'] else ''}): {report['episodes']} episodes from "
        f"seed {report['seed']}, success {100 * report['success_rate']:.1f} %",
        f"  ends: {report['termination_reasons']}",
        _path_line(report),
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
