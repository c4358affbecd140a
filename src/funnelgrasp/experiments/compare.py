"""The head-to-head comparison: funnel supervisor, SB3 agents and simple baselines, same seeds.

``funnelgrasp compare --task full --ppo policies/ppo-full/best_model.zip --sac
policies/sac-full/best_model.zip --out results/compare`` runs the one evaluation protocol
(:mod:`funnelgrasp.experiments.evaluate`) for every controller under every
condition, on the same seeds, and writes:

- ``<condition>/<controller>/episodes.jsonl`` and ``evaluate.json``: each
  evaluation, its episodes written as they end (an interrupted comparison
  keeps them; ``--resume`` goes on from them) and its report;
- ``compare.json``: the configuration and, per condition and controller, the
  success rate and each metric's mean and spread;
- ``compare.md``: the same as Markdown tables (what the README shows);
- ``compare.png``: success per condition and controller, and the metrics under
  default conditions;
- ``learning_curves.png``: the agents' evaluation success during training
  (from their ``learning_curve.json``) with the supervisor's success under
  default conditions as a line beside it.

Conditions: ``default`` (the default sensors), ``noise10`` (ten times their
noise), ``pushes`` (:class:`~funnelgrasp.envs.pushes.Pushes`) and ``outside``
(objects outside the training ranges, :data:`~funnelgrasp.experiments.evaluate.OBJECTS`).
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from funnelgrasp.backends import Backend, LocalBackend, Work, chunks
from funnelgrasp.checks import check_seed
from funnelgrasp.envs.pushes import PushConfig
from funnelgrasp.experiments.evaluate import (
    EPISODES_FILE,
    METRICS,
    NEEDS_MODEL,
    REPORT_FILE,
    USER_POLICY,
    EvaluateConfig,
    EvaluationLog,
    batch_of,
    check_trained_task,
    evaluate_episodes,
    make_config_controller,
    metric_label,
    metric_shown,
    release_setups,
    remote_config,
)
from funnelgrasp.options import option
from funnelgrasp.progress import bar
from funnelgrasp.results import Interrupted, prepare_output, write_json, write_text
from funnelgrasp.tasks import task_phases

__all__ = [
    "CONDITIONS",
    "CompareConfig",
    "format_causes",
    "format_compare",
    "format_supervisor_failures",
    "model_label",
    "render_compare",
    "run_compare",
]

#: condition name → the evaluation settings it changes
CONDITIONS: dict[str, dict[str, Any]] = {
    "default": {},
    "noise10": {"noise_scale": 10.0},
    "pushes": {"pushes": True},
    "outside": {"objects": "outside"},
}
#: the comparison's summary, beside a folder per condition
RESULT_FILE = "compare.json"
#: the tasks the shipped agents were trained on
COMPARED_TASKS = ("approach", "full")
#: the simple baselines every comparison includes
BASELINES = ("supervisor", "events", "timed", "approach-only")


@dataclass
class CompareConfig:
    """What a comparison runs (all of it goes into ``compare.json``).

    Attributes:
        task: The task (the agents must have been trained on it).
        episodes: Episodes per controller and condition.
        seed: Episode ``k`` resets with ``seed + k``, for every controller.
        models: Controller with a model (``ppo``, ``sac``, ``supervisor-learned``)
            → its ``funnelgrasp train`` output folder or model; several models
            of one (a list): a row each, named by its model
            (:func:`model_label`).
        policies: A policy of your own per row name → ``module:attribute``
            (:func:`~funnelgrasp.runner.loading.load_policy`).
        conditions: Names from :data:`CONDITIONS`; ``None``: every one the
            task has (no pushes for ``approach``: they come in later phases).
        jobs: Episodes run at once (processes of the local backend).
    """

    task: str = option(
        "full",
        help="the task (the agents must have been trained on it)",
        choices=COMPARED_TASKS,
    )
    episodes: int = option(100, help="episodes per controller and condition")
    seed: int = option(0, help="episode k resets with seed + k, for every controller")
    models: dict[str, str | list[str]] = option(
        help="controller with a model (ppo, sac, supervisor-learned) -> its model "
        "(or several)",
        default_factory=dict,
        command_line=False,
    )
    policies: dict[str, str] = option(
        help="a row name -> a policy of your own, module:attribute",
        default_factory=dict,
        command_line=False,
    )
    conditions: tuple[str, ...] | None = option(
        None,
        help="default, noise10 (ten times the noise), pushes, outside (objects "
        "outside the training ranges); every one the task has if omitted (the "
        "pushes come in the stabilize and manipulate phases: not in approach)",
        choices=tuple(CONDITIONS),
    )
    jobs: int = option(2, help="episodes run at once (processes; --backend local only)")

    def __post_init__(self) -> None:
        """Validate."""
        check_seed("seed", self.seed)
        if self.task not in COMPARED_TASKS:
            raise ValueError(f"task must be one of {COMPARED_TASKS}, got {self.task!r}")
        if self.episodes < 1:
            raise ValueError(f"episodes must be at least 1, got {self.episodes!r}")
        for name in self.models:
            if name not in NEEDS_MODEL:
                raise ValueError(f"models keys must be in {NEEDS_MODEL}, got {name!r}")
        names = [name for name, _, _ in self.rows()]
        if len(set(names)) != len(names):
            raise ValueError(
                f"the rows must have distinct names (a policy may not take a "
                f"built-in controller's), got {names}"
            )
        pushed = set(PushConfig().phases) & set(task_phases(self.task))
        if self.conditions is None:  # the conditions the task has
            self.conditions = tuple(
                name for name in CONDITIONS if name != "pushes" or pushed
            )
        for name in self.conditions:
            if name not in CONDITIONS:
                raise ValueError(
                    f"conditions must be in {tuple(CONDITIONS)}, got {name!r}"
                )
        if "pushes" in self.conditions and not pushed:
            raise ValueError(
                f"conditions must not hold 'pushes' for task {self.task!r}: the "
                f"pushes come in the phases {PushConfig().phases}, which it does "
                f"not have (its phases: {task_phases(self.task)})"
            )
        if self.jobs < 1:
            raise ValueError(f"jobs must be at least 1, got {self.jobs!r}")
        self.conditions = tuple(self.conditions)

    def rows(self) -> list[tuple[str, str, str | None]]:
        """``(name, controller, model or policy)`` of each row, in the table's order.

        The supervisor, the agents given, the policies of your own, then the
        simple baselines.
        """
        rows: list[tuple[str, str, str | None]] = [(BASELINES[0], BASELINES[0], None)]
        for controller, given in self.models.items():
            if isinstance(given, str):
                rows.append((controller, controller, given))
            else:
                rows += [
                    (f"{controller} {model_label(m)}", controller, m) for m in given
                ]
        rows += [(name, USER_POLICY, spec) for name, spec in self.policies.items()]
        return rows + [(name, name, None) for name in BASELINES[1:]]

    def controllers(self) -> tuple[str, ...]:
        """The rows' names."""
        return tuple(name for name, _, _ in self.rows())

    def evaluations(self) -> list[tuple[str, EvaluateConfig]]:
        """Every evaluation with its condition, condition by condition."""
        pairs = []
        for condition in self.conditions:
            for name, controller, given in self.rows():
                evaluation = EvaluateConfig(
                    controller=controller,
                    task=self.task,
                    episodes=self.episodes,
                    seed=self.seed,
                    model=given if controller in NEEDS_MODEL else None,
                    policy=given if controller == USER_POLICY else None,
                    name=None if name == controller else name,
                    **CONDITIONS[condition],
                )
                pairs.append((condition, evaluation))
        return pairs

    def models_by_row(self) -> dict[str, str]:
        """Each agent row's model (for its learning curve)."""
        return {
            name: given
            for name, controller, given in self.rows()
            if controller in NEEDS_MODEL and given is not None
        }


def model_label(model: str | Path) -> str:
    """A model's short name: its run's folder and its file (``ppo-full/best_model``)."""
    path = Path(model)
    return path.name if path.is_dir() else f"{path.parent.name}/{path.stem}"


def _folder_name(name: str) -> str:
    """A row's name as a folder's (no path separators or colons)."""
    return re.sub(r"[^\w.+-]+", "-", name).strip("-") or "row"


def run_compare(
    config: CompareConfig,
    out: str | Path,
    *,
    overwrite: bool = False,
    resume: bool = False,
    backend: Backend | None = None,
) -> dict[str, Any]:
    """Run every evaluation, write the table, the JSON and the plots; return the report.

    Each agent given is loaded once first, for every sensor setting it runs
    with, so that a model that is not one (or is another task's) is refused
    before any output is written. The evaluations' episodes are pieces of
    work for ``backend`` (a pool of ``config.jobs`` processes here if
    ``None``), all at once; each is written as it ends
    (``<condition>/<controller>/episodes.jsonl``): on Ctrl-C every finished
    episode is kept, and ``resume=True`` runs the rest, on any backend.

    Raises:
        FileExistsError: If ``out`` holds a comparison and neither
            ``overwrite`` nor ``resume`` is asked (before any episode runs).
        Interrupted: On Ctrl-C, after keeping the finished episodes.
    """
    labelled = config.evaluations()
    policies = {_key(e): make_config_controller(e) for _, e in labelled}
    for (_, model, _, _, _), policy in policies.items():
        if model:
            check_trained_task(policy, config.task)
    out = prepare_output(
        out,
        (RESULT_FILE, *config.conditions),
        overwrite=overwrite,
        resume=resume,
    )
    if backend is None:
        backend = LocalBackend(config.jobs)
    started = time.perf_counter()
    logs: list[EvaluationLog] = []
    try:
        _run_cells(config, labelled, policies, out, resume, backend, logs)
    except KeyboardInterrupt:
        for log in logs:
            log.close()
        raise Interrupted(
            f"interrupted: {sum(log.kept() for log in logs)} of "
            f"{len(labelled) * config.episodes} episodes "
            f"kept in {out}/<condition>/<controller>/{EPISODES_FILE}; the same "
            "command with --resume goes on from them"
        ) from None
    except BaseException:
        for log in logs:
            log.close()
        raise
    finally:
        release_setups()
    where = backend.describe()
    reports = [
        log.report(policies[_key(e)], started, where)
        for log, (_, e) in zip(logs, labelled, strict=True)
    ]
    result = {
        "config": asdict(config),
        "conditions": {name: CONDITIONS[name] for name in config.conditions},
        "table": _table(labelled, reports),
        "learning_curves": {
            name: _read_curve(Path(model))
            for name, model in config.models_by_row().items()
        },
        "seconds": time.perf_counter() - started,
        "backend": where,  # how it ran, not what: resumable on another
    }
    write_json(out / RESULT_FILE, result)
    render_compare(out)
    return result


def _run_cells(
    config: CompareConfig,
    labelled: list[tuple[str, EvaluateConfig]],
    policies: dict[tuple[Any, ...], Any],
    out: Path,
    resume: bool,
    backend: Backend,
    logs: list[EvaluationLog],
) -> None:
    """Every cell's episodes as pieces of work for ``backend``, each written as it ends (into ``logs``)."""
    work: list[Work] = []
    owner: list[int] = []  # the evaluation each piece is of
    for condition, evaluation in labelled:
        folder = prepare_output(
            out / condition / _folder_name(evaluation.label),
            (EPISODES_FILE, REPORT_FILE),
            resume=resume,  # the comparison's folder is checked above
        )
        logs.append(EvaluationLog(evaluation, folder, resume))
        # whole cells a piece: the cells keep the workers busy
        pieces = chunks(
            logs[-1].missing,
            backend,
            batch=batch_of(policies[_key(evaluation)]),
            spread=False,
        )
        for seeds in pieces:
            work.append(
                Work(evaluate_episodes, (remote_config(evaluation), seeds), len(seeds))
            )
            owner.append(len(logs) - 1)

    def done(index: int, episodes: list[dict[str, Any]]) -> None:
        logs[owner[index]].add(episodes)
        shown.update(len(episodes))

    resumed = sum(log.resumed for log in logs)
    total = len(labelled) * config.episodes
    with bar(total, "compare", "episode", initial=resumed) as shown:
        backend.run(work, done)


def _table(
    labelled: list[tuple[str, EvaluateConfig]], reports: list[dict[str, Any]]
) -> dict[str, dict[str, Any]]:
    """Per condition and row: the success rate, the metrics, the ends, the failing seeds by cause."""
    table: dict[str, dict[str, Any]] = {}
    for (condition, evaluation), report in zip(labelled, reports, strict=True):
        table.setdefault(condition, {})[evaluation.label] = {
            "success_rate": report["success_rate"],
            "metrics": report["metrics"],
            "termination_reasons": report["termination_reasons"],
            "failures": {
                cause: [e["seed"] for e in report["per_episode"] if e["cause"] == cause]
                for cause in report["causes"]
                if cause != "success"
            },
        }
    return table


def _key(evaluation: EvaluateConfig) -> tuple[Any, ...]:
    """What builds an evaluation's controller (the sensors' noise included)."""
    return (
        evaluation.controller,
        evaluation.model,
        evaluation.noise_scale,
        evaluation.policy,
        (evaluation.pushes, evaluation.objects) if evaluation.policy else None,
    )


def render_compare(out: str | Path) -> dict[str, Any]:
    """Write ``compare.md`` and the plots from ``out/compare.json`` (no evaluation runs)."""
    out = Path(out)
    result = json.loads((out / RESULT_FILE).read_text())
    write_text(out / "compare.md", format_compare(result) + "\n")
    try:
        from funnelgrasp.experiments.plots import plot_compare, plot_learning_curves
    except ImportError:  # pragma: no cover - without the plot extra
        return result
    plot_compare(result, out / "compare.png")
    if result["config"]["models"]:
        plot_learning_curves(result, out / "learning_curves.png")
    return result


def _read_curve(model: Path) -> dict[str, Any]:
    """The learning curve of the run ``model`` (a folder or a model file in it) came from."""
    folder = model if model.is_dir() else model.parent
    record = json.loads((folder / "learning_curve.json").read_text())
    return {
        key: record[key]
        for key in ("eval_timesteps", "mean_return", "success_rate", "seconds")
    }


#: how each metric is printed (its display unit and scale: METRIC_DISPLAY)
_FORMATS = {
    "time_to_contact": ".2f",
    "force_overshoot": ".2f",
    "steady_force_error": ".2g",
    "manipulation_error": ".1f",
    "control_effort": ".2g",
}


def _cell(summary: dict[str, Any], metric: str) -> str:
    """``mean ± std`` of a metric (millimetres for the manipulation error)."""
    if summary["mean"] is None:
        return "–"
    spec = _FORMATS[metric]
    mean, std = (metric_shown(metric, summary[k], spec) for k in ("mean", "std"))
    return f"{mean} ± {std}"


def format_compare(result: dict[str, Any]) -> str:
    """The comparison as one Markdown table, a block of rows per condition.

    Metrics no episode of any cell reached (the approach task's stabilization
    and manipulation) are left out; ``ends`` counts the episodes that ended by
    impact, ran out of time, or ended otherwise (joint limit, force limit,
    lost contact).
    """
    config = result["config"]
    cells = [row for rows in result["table"].values() for row in rows.values()]
    metrics = [
        m for m in METRICS if any(c["metrics"][m]["mean"] is not None for c in cells)
    ]
    header = [
        "controller",
        "success",
        "ends (impact / out of time / other)",
        *map(metric_label, metrics),
    ]
    lines = [
        f"Task `{config['task']}`, {config['episodes']} episodes per cell from seed "
        f"{config['seed']}; mean ± std over the episodes that reach each metric.",
        "",
        "| " + " | ".join(header) + " |",
        "|---|" + "---:|" * (len(header) - 1),
    ]
    for condition, rows in result["table"].items():
        lines.append(f"| **{condition}** |" + " |" * (len(header) - 1))
        for controller, row in rows.items():
            ends = row["termination_reasons"]
            impact, late = ends.get("impact", 0), ends.get("truncated", 0)
            other = config["episodes"] - ends.get("success", 0) - impact - late
            cells_ = [
                f"{100 * row['success_rate']:.1f} %",
                f"{impact} / {late} / {other}",
            ]
            cells_ += [_cell(row["metrics"][m], m) for m in metrics]
            lines.append(f"| {controller} | " + " | ".join(cells_) + " |")
    lines += ["", format_causes(result), "", format_supervisor_failures(result)]
    return "\n".join(lines)


def format_supervisor_failures(result: dict[str, Any]) -> str:
    """Each episode the supervisor failed: its cause, and which controllers succeeded on it."""
    lines = [
        "| condition | seed | the supervisor's end | controllers that succeeded on this seed |",
        "|---|---:|---|---|",
    ]
    episodes = result["config"]["episodes"]
    seed0 = result["config"]["seed"]
    for condition, rows in result["table"].items():
        failed = rows.get("supervisor", {}).get("failures", {})
        by_seed = {seed: cause for cause, seeds in failed.items() for seed in seeds}
        for seed in sorted(by_seed):
            winners = [
                name
                for name, row in rows.items()
                if name != "supervisor"
                and seed0 <= seed < seed0 + episodes
                and all(seed not in seeds for seeds in row.get("failures", {}).values())
            ]
            lines.append(
                f"| {condition} | {seed} | {by_seed[seed]} | {', '.join(winners) or 'none'} |"
            )
    if len(lines) == 2:
        lines.append("| – | – | none failed | – |")
    return "\n".join(lines)


def format_causes(
    result: dict[str, Any], seeds_for: tuple[str, ...] = ("supervisor",)
) -> str:
    """Why episodes failed, per condition and controller: each cause and its count.

    For the controllers in ``seeds_for`` the failing seeds are listed too.
    """
    lines = [
        "| condition | controller | failures: cause (count) |",
        "|---|---|---|",
    ]
    for condition, rows in result["table"].items():
        for controller, row in rows.items():
            failures = row.get("failures", {})
            if not failures:
                text = "none"
            else:
                text = "; ".join(
                    f"{cause} ({len(seeds)}"
                    + (
                        f": seeds {', '.join(map(str, seeds))}"
                        if controller in seeds_for
                        else ""
                    )
                    + ")"
                    for cause, seeds in sorted(
                        failures.items(), key=lambda kv: -len(kv[1])
                    )
                )
            lines.append(f"| {condition} | {controller} | {text} |")
    return "\n".join(lines)
