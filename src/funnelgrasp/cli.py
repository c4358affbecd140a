"""The ``funnelgrasp`` command: each subcommand runs one study and writes its results.

Every subcommand's options are built from the fields of its configuration
dataclass (:func:`funnelgrasp.options.option`): the names, types, defaults,
choices and help, with units, are typed once, in the configuration.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import sys
import types
import typing
import zipfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from funnelgrasp.options import option_help
from funnelgrasp.results import Interrupted

__all__ = [
    "add_config_options",
    "build_parser",
    "config_from_args",
    "main",
    "subcommands",
]

DESCRIPTION = (
    "funnelgrasp: funnel-based control of an under-actuated, tendon-driven finger. "
    "Each command runs one study, prints a table and writes JSON (and plots with "
    "the plot extra) into --out."
)


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows each option's default after its help."""


def _numbers(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from None


def _pair(text: str) -> tuple[float, float]:
    values = _numbers(text)
    if len(values) != 2:
        raise argparse.ArgumentTypeError(
            f"expected two comma-separated numbers, got {text!r}"
        )
    return values[0], values[1]


def _argument(hint: Any) -> dict[str, Any]:
    """``add_argument`` keywords for a field's type (``X | None`` as ``X``)."""
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        hint = next(a for a in typing.get_args(hint) if a is not type(None))
    if hint is bool:
        return {"action": argparse.BooleanOptionalAction}
    if hint in (int, float, str):
        return {"type": hint}
    origin = typing.get_origin(hint)
    if origin is not None and issubclass(origin, Sequence):
        items = typing.get_args(hint)
        if items and items[0] is str:
            return {"nargs": "+", "type": str}
        if len(items) == 2 and items[1] is not Ellipsis:
            return {"type": _pair, "metavar": "A,B"}
        return {"type": _numbers, "metavar": "X,Y,..."}
    raise TypeError(f"no command-line form for a field of type {hint!r}")


def add_config_options(
    parser: argparse.ArgumentParser, config: type, skip: Sequence[str] = ()
) -> None:
    """One option per field of the dataclass ``config`` made with :func:`option`.

    Args:
        parser: The subcommand's parser.
        config: The configuration dataclass.
        skip: Fields the subcommand sets otherwise.
    """
    hints = typing.get_type_hints(config)
    for field in dataclasses.fields(config):
        if field.name in skip or not field.metadata.get("command_line", True):
            continue
        keywords = _argument(hints[field.name])
        default = (
            field.default_factory()  # type: ignore[misc]
            if field.default is dataclasses.MISSING
            else field.default
        )
        choices = field.metadata.get("choices")
        if choices is not None:
            keywords["choices"] = choices
        if keywords.get("nargs") == "+":
            default = None if default is None else list(default)
        elif keywords.get("type") in (_numbers, _pair) and default is not None:
            # as the command line writes it (argparse parses a string default);
            # repr-exact, so the parsed default is the field's to the last bit
            default = ",".join(str(float(value)) for value in default)
        parser.add_argument(
            f"--{field.name.replace('_', '-')}",
            dest=field.name,
            default=default,
            help=option_help(field),
            **keywords,
        )


def config_from_args(config: type, args: argparse.Namespace, **values: Any) -> Any:
    """The ``config`` dataclass from the parsed options (and ``values`` besides).

    A configuration that refuses a value (``ValueError``, ``TypeError``) ends
    the command with its message and exit status 2, as argparse does.
    """
    for field in dataclasses.fields(config):
        from_line = field.metadata.get("command_line", True)
        if from_line and field.name not in values and hasattr(args, field.name):
            value = getattr(args, field.name)
            values[field.name] = tuple(value) if isinstance(value, list) else value
    try:
        return config(**values)
    except (TypeError, ValueError) as error:
        args.parser.error(str(error))


#: the fields a command takes several values of (a sweep of runs)
SWEPT = {"train": ("algo", "task")}
#: the commands whose work can run on another backend (``--backend``, ``--address``)
DISTRIBUTED = ("evaluate", "compare", "doa", "funnels", "train")


@contextlib.contextmanager
def _backend(args: argparse.Namespace, jobs: int = 1) -> Iterator[Any]:
    """The backend ``--backend`` and ``--address`` ask for, closed after the command.

    ``--address`` without ``--backend ray``, or ``--backend ray`` without Ray
    installed, end the command with one line and exit status 2.
    """
    from funnelgrasp.backends import RAY_EXTRA, make_backend

    if args.address is not None and args.backend != "ray":
        args.parser.error(
            f"--address is a Ray cluster's: it needs --backend ray, got --address "
            f"{args.address!r} with --backend {args.backend}"
        )
    if args.backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            args.parser.error(RAY_EXTRA)
    try:
        backend = make_backend(args.backend, args.address, jobs)
    except ConnectionError as error:  # no cluster at --address
        args.parser.error(f"--address {args.address!r}: {_one_line(error)}")
    try:
        yield backend
    finally:
        backend.close()


def _written(path: Path) -> None:
    print(f"written to {path.resolve()}")


def _demo(args: argparse.Namespace) -> int:
    from funnelgrasp.experiments.demo import DemoConfig, run_demo

    summary = run_demo(config_from_args(DemoConfig, args), args.out)
    print(f"results in {Path(args.out).resolve()}")
    return 0 if summary["success"] else 1


def _evaluate(args: argparse.Namespace) -> int:
    from funnelgrasp.experiments.evaluate import (
        EvaluateConfig,
        format_evaluate,
        run_evaluate,
    )

    values = {}
    if args.policy is not None:
        from funnelgrasp.runner.loading import split_named

        name, spec = split_named(args.policy)
        values = {"controller": "policy", "name": name, "policy": spec}
    config = config_from_args(EvaluateConfig, args, **values)
    with _backend(args) as backend:
        report = run_evaluate(
            config,
            args.out,
            overwrite=args.overwrite,
            resume=args.resume,
            backend=backend,
        )
    print(format_evaluate(report))
    _written(Path(args.out) / "evaluate.json")
    return 0


def _compare(args: argparse.Namespace) -> int:
    from funnelgrasp.experiments.compare import (
        CompareConfig,
        render_compare,
        run_compare,
    )

    if args.render:  # the tables and plots again, from the folder's compare.json
        render_compare(args.out)
        print((Path(args.out) / "compare.md").read_text())
        _written(Path(args.out))
        return 0

    from funnelgrasp.runner.loading import split_named

    given = (
        ("ppo", args.ppo or []),
        ("sac", args.sac or []),
        (
            "supervisor-learned",
            [args.supervisor_learned] if args.supervisor_learned else [],
        ),
    )
    models = {
        name: paths[0] if len(paths) == 1 else list(paths)
        for name, paths in given
        if paths
    }
    policies = dict(split_named(text) for text in args.policy)
    config = config_from_args(CompareConfig, args, models=models, policies=policies)
    with _backend(args, config.jobs) as backend:
        result = run_compare(
            config,
            args.out,
            overwrite=args.overwrite,
            resume=args.resume,
            backend=backend,
        )
    print((Path(args.out) / "compare.md").read_text())
    print(f"{result['seconds']:.0f} s")
    _written(Path(args.out))
    return 0


def _funnels(args: argparse.Namespace) -> int:
    from funnelgrasp.experiments.funnels import (
        FunnelsConfig,
        format_funnels,
        run_funnels,
    )

    config = config_from_args(FunnelsConfig, args)
    with _backend(args) as backend:
        report = run_funnels(config, args.out, backend=backend)
    print(format_funnels(report))
    _written(Path(args.out) / "funnels.json")
    return 0


def _key_values(pairs: Sequence[str]) -> dict[str, object]:
    """``KEY=VALUE`` arguments as a mapping, each value read as YAML."""
    import yaml

    parsed: dict[str, object] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"--hyperparams takes KEY=VALUE, got {pair!r}")
        try:
            parsed[key] = yaml.safe_load(value)
        except yaml.YAMLError as error:
            raise ValueError(
                f"--hyperparams {key}: the value is not YAML, got {value!r}"
            ) from error
    return parsed


def _train(args: argparse.Namespace) -> int:
    from funnelgrasp.rl import TrainConfig, train

    try:
        overrides = _key_values(args.hyperparams)
    except ValueError as error:  # not KEY=VALUE, or a value YAML cannot read
        args.parser.error(str(error))
    runs = [
        config_from_args(
            TrainConfig,
            args,
            algo=algo,
            task=task,
            seed=args.seed if seed is None else seed,
            hyperparams=overrides,
        )
        for algo in dict.fromkeys(args.algos)
        for task in dict.fromkeys(args.tasks)
        for seed in (dict.fromkeys(args.seeds) if args.seeds else [None])
    ]
    if len(runs) > 1 or args.seeds:
        return _train_sweep(args, runs)
    config = runs[0]
    if args.backend == "local" and args.address is None:
        record = train(config, args.out, overwrite=args.overwrite, resume=args.resume)
    else:  # one task on Ray
        from funnelgrasp.backends import Work, run_in_order

        folder = str(Path(args.out).resolve())
        with _backend(args) as backend:
            work = Work(_train_task, (config, folder, args.overwrite, args.resume))
            (record,) = run_in_order(backend, [work])
    last = record["mean_return"][-1] if record["mean_return"] else None
    success = record["success_rate"][-1] if record["success_rate"] else None
    print(
        f"{config.algo} on {config.task}: {record['timesteps']} steps in "
        f"{record['seconds']:.0f} s ({record['steps_per_second']:.0f}/s); last "
        f"evaluation: return {last}, success {success}; best: {record['best']}"
    )
    _written(Path(args.out))
    return 0


def _train_task(config: Any, out: str, overwrite: bool, resume: bool) -> Any:
    """One training run as a piece of work (``--backend ray`` without a sweep)."""
    from funnelgrasp.rl import train

    return train(config, out, overwrite=overwrite, resume=resume)


def _train_sweep(args: argparse.Namespace, runs: list[Any]) -> int:
    from funnelgrasp.rl.train import train_sweep

    with _backend(args) as backend:
        records = train_sweep(
            runs,
            args.out,
            backend=backend,
            overwrite=args.overwrite,
            resume=args.resume,
        )
    for name, record in records.items():
        success = record["success_rate"][-1] if record.get("success_rate") else None
        print(
            f"{name}: {record['timesteps']} steps in {record['seconds']:.0f} s; last "
            f"evaluation success {success}; best: {record.get('best')}"
        )
    _written(Path(args.out))
    return 0


def _bench(args: argparse.Namespace) -> int:
    from funnelgrasp.experiments.bench import BenchConfig, run_bench

    run_bench(config_from_args(BenchConfig, args), args.out)
    _written(Path(args.out) / "bench.json")
    return 0


def _doa(args: argparse.Namespace) -> int:
    from funnelgrasp.experiments.doa import DoaConfig, format_doa, run_doa

    config = config_from_args(DoaConfig, args)
    with _backend(args) as backend:
        report = run_doa(config, args.out, backend=backend)
    print(format_doa(report))
    _written(Path(args.out) / "doa.json")
    return 0


def _certify(args: argparse.Namespace) -> int:
    from funnelgrasp.experiments.certify import (
        CertifyConfig,
        format_certify,
        run_certify,
    )

    try:
        import pydrake  # noqa: F401
    except ImportError as error:
        args.parser.error(
            f"certify needs the certify extra (pip install 'funnelgrasp[certify]'): {error}"
        )
    config = config_from_args(CertifyConfig, args)
    report = run_certify(config, args.out, progress=print)
    print(format_certify(report))
    _written(Path(args.out) / "certify.json")
    return 0


def _fig2(args: argparse.Namespace) -> int:
    from funnelgrasp.experiments.fig2 import (
        Fig2Config,
        format_fig2,
        format_sweep,
        run_fig2_sweep,
        write_fig2,
    )

    config = config_from_args(Fig2Config, args)
    if args.sweep:
        rows = run_fig2_sweep(args.out, config.action_mode)
        print(format_sweep(rows))
        _written(Path(args.out) / "fig2_sweep.json")
        return 0
    report = write_fig2(config, args.out)
    print(
        f"target {report['config']['target']} rad (reachable by the tendon: "
        f"{report['config']['target_reachable_by_tendon']})"
    )
    print(format_fig2(report))
    _written(Path(args.out))
    return 0


def subcommands() -> list[tuple[str, str, Callable[[argparse.Namespace], int], str]]:
    """``(name, help, runner, configuration's import path)`` of each subcommand."""
    return [
        (
            "demo",
            "the funnel supervisor grasps and moves a random unknown object (full "
            "task, tendon mode, default sensors)",
            _demo,
            "funnelgrasp.experiments.demo:DemoConfig",
        ),
        (
            "fig2",
            "the paper's Fig. 2: observer against numerical differentiation",
            _fig2,
            "funnelgrasp.experiments.fig2:Fig2Config",
        ),
        (
            "doa",
            "the domain of attraction of Theorem 1's loop or the stabilization "
            "loop, by Monte-Carlo shells and sampled Lyapunov levels, against the "
            "observer gain K_od",
            _doa,
            "funnelgrasp.experiments.doa:DoaConfig",
        ),
        (
            "certify",
            "sum-of-squares certificates of the approach loop's domain of "
            "attraction against K_od, checked and cross-checked by simulation "
            "(certify extra: Drake)",
            _certify,
            "funnelgrasp.experiments.certify:CertifyConfig",
        ),
        (
            "evaluate",
            "success and metrics of a controller over seeded episodes",
            _evaluate,
            "funnelgrasp.experiments.evaluate:EvaluateConfig",
        ),
        (
            "compare",
            "the funnel supervisor, SB3 agents and simple baselines on the same seeds",
            _compare,
            "funnelgrasp.experiments.compare:CompareConfig",
        ),
        (
            "funnels",
            "measure the grasp funnels' evidence for a sensor setting: runtime "
            "margins (the estimate's error), each domain (sampled starts), verify()",
            _funnels,
            "funnelgrasp.experiments.funnels:FunnelsConfig",
        ),
        (
            "train",
            "train an SB3 agent (PPO or SAC) on the batched finger (rl extra)",
            _train,
            "funnelgrasp.rl.train:TrainConfig",
        ),
        (
            "bench",
            "speed of the plant kernel, the env and the closed loop",
            _bench,
            "funnelgrasp.experiments.bench:BenchConfig",
        ),
    ]


def _missing_extra(
    name: str, error: ImportError
) -> Callable[[argparse.Namespace], int]:
    def refuse(args: argparse.Namespace) -> int:
        args.parser.error(
            f"{name} needs the rl extra (pip install 'funnelgrasp[rl]'): {error}"
        )
        return 2

    return refuse


def _config_class(path: str) -> type:
    import importlib

    module, name = path.split(":")
    return getattr(importlib.import_module(module), name)


#: the commands that refuse to replace their results unless told
KEEPS_RESULTS = {
    "evaluate": "finish an interrupted evaluation (the episodes OUT holds, the "
    "same arguments; more --episodes extend a finished one)",
    "compare": "finish an interrupted comparison (each evaluation's episodes OUT "
    "holds, the same arguments)",
    "train": "continue training from OUT's last checkpoint (its normalisation "
    "and replay buffer too)",
}


def _extra_options(name: str, parser: argparse.ArgumentParser) -> None:
    """The options a subcommand has beside its configuration's fields."""
    if name in KEEPS_RESULTS:
        keep = parser.add_mutually_exclusive_group()
        keep.add_argument("--resume", action="store_true", help=KEEPS_RESULTS[name])
        keep.add_argument(
            "--overwrite",
            action="store_true",
            help="replace the results OUT holds (refused without this or --resume)",
        )
    if name in DISTRIBUTED:
        from funnelgrasp.backends import BACKENDS

        parser.add_argument(
            "--backend",
            choices=BACKENDS,
            default="local",
            help="where the work runs: local, this machine"
            + (" (--jobs processes)" if name == "compare" else "")
            + "; ray, a Ray cluster (--address) or a Ray started here for the "
            "command (the ray extra); the results are the same",
        )
        parser.add_argument(
            "--address",
            default=None,
            help="with --backend ray: the cluster's address, e.g. auto (the one "
            "`ray start` runs on this machine) or ray://HOST:10001; a Ray "
            "started here if omitted",
        )
    if name == "evaluate":
        parser.add_argument(
            "--policy",
            default=None,
            metavar="NAME=module:attribute",
            help="evaluate a policy of your own under NAME (instead of --controller): "
            "anything with SB3's predict, or a factory called with the env's "
            "configuration (runner.loading.PolicySettings)",
        )
    if name == "fig2":
        parser.add_argument(
            "--sweep",
            action="store_true",
            help="the README table: every noise amplitude × control rate of "
            "experiments.fig2.SWEEP_AMPLITUDES and SWEEP_RATES",
        )
    elif name == "doa":
        from funnelgrasp.experiments.doa import LOOPS

        parser.add_argument(
            "--funnel",
            dest="loop",
            choices=LOOPS,
            default=argparse.SUPPRESS,
            help="the earlier name of --loop",
        )
    elif name == "compare":
        for algo in ("ppo", "sac"):
            parser.add_argument(
                f"--{algo}",
                nargs="+",
                default=None,
                metavar="MODEL",
                help=f"a {algo.upper()} model, e.g. policies/{algo}-full/best_model.zip; "
                "several: a row each, named by its model",
            )
        parser.add_argument(
            "--policy",
            action="append",
            default=[],
            metavar="NAME=module:attribute",
            help="a policy of your own, a row named NAME: anything with SB3's "
            "predict, or a factory called with the cell's env configuration "
            "(runner.loading.PolicySettings); several: one --policy each",
        )
        parser.add_argument(
            "--render",
            action="store_true",
            help="write compare.md and the plots again from OUT/compare.json, "
            "without running the evaluations",
        )
        parser.add_argument(
            "--supervisor-learned",
            default=None,
            help="an SB3 agent the supervisor composes as its approach funnel, "
            "e.g. policies/ppo-full/best_model.zip (measured with "
            "funnelgrasp funnels --learned MODEL --store)",
        )
    elif name == "train":
        from funnelgrasp.rl.train import ALGOS, TRAINABLE_TASKS

        for field, choices, default in (
            ("algo", ALGOS, "ppo"),
            ("task", TRAINABLE_TASKS, "approach"),
        ):
            parser.add_argument(
                f"--{field}",
                dest=f"{field}s",  # lists: the configuration takes one of each
                nargs="+",
                choices=choices,
                default=[default],
                help=f"the {'algorithm' if field == 'algo' else 'task'}; several: "
                "a sweep, a run of each (see --seeds)",
            )
        parser.add_argument(
            "--seeds",
            nargs="+",
            type=int,
            default=None,
            metavar="SEED",
            help="a sweep: a run per seed × --algo × --task, each in "
            "OUT/<algo>-<task>-seed<k> (exactly the run `train --seed k` writes); "
            "instead of --seed",
        )
        parser.add_argument(
            "--hyperparams",
            nargs="+",
            default=[],
            metavar="KEY=VALUE",
            help="override the YAML entry, as RL Zoo's flag (values in YAML; dotted "
            "keys reach into mappings or a listed wrapper by its class name), e.g. "
            "env_kwargs.reward_weights.success=50 n_epochs=5 "
            "vec_env_wrapper.TensionRateVecEnv.max_rate=10",
        )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``funnelgrasp`` command."""
    parser = argparse.ArgumentParser(prog="funnelgrasp", description=DESCRIPTION)
    commands = parser.add_subparsers(dest="command", required=True)
    for name, text, runner, path in subcommands():
        sub = commands.add_parser(
            name, help=text, description=text, formatter_class=_HelpFormatter
        )
        sub.add_argument("--out", default=f"results/{name}", help="output folder")
        sub.set_defaults(func=runner, parser=sub)
        try:
            config = _config_class(path)
        except ImportError as error:  # an optional extra is missing
            sub.set_defaults(func=_missing_extra(name, error))
            continue
        add_config_options(sub, config, skip=SWEPT.get(name, ()))
        _extra_options(name, sub)
        if "progress" not in {field.name for field in dataclasses.fields(config)}:
            sub.add_argument(
                "--no-progress",
                dest="progress",
                action="store_false",
                default=argparse.SUPPRESS,  # a bar unless asked (no "default: True")
                help="no progress bar (there is none either when stderr is not "
                "a terminal)",
            )
    return parser


#: what a command raises on a user's mistake found while it runs (a model
#: trained for another task or algorithm, a file that is not a model, sensors
#: no evidence was measured for): one line and exit status 2, as argparse's own
USER_ERRORS = (
    ValueError,
    FileNotFoundError,
    NotADirectoryError,
    FileExistsError,
    PermissionError,
    OverflowError,
    zipfile.BadZipFile,
)


#: the exit status after Ctrl-C (a shell's 128 + SIGINT)
INTERRUPTED = 130


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``funnelgrasp`` console script.

    A user's mistake ends it with one line naming what was wrong and exit
    status 2 (``FUNNELGRASP_TRACEBACK=1`` shows the traceback instead).
    """
    args = build_parser().parse_args(argv)
    from funnelgrasp import progress

    if not getattr(args, "progress", True):
        progress.disable()
    progress.announce_compiles()
    out = Path(getattr(args, "out", "."))
    if out.exists() and not out.is_dir():
        args.parser.error(f"--out must be a folder, got {str(out)!r} (a file)")
    if os.environ.get("FUNNELGRASP_TRACEBACK", "0") not in ("", "0"):
        return int(args.func(args))
    try:
        return int(args.func(args))
    except USER_ERRORS as error:
        args.parser.error(_one_line(error))
    except MemoryError:
        args.parser.error("out of memory: a smaller study (fewer episodes, samples)")
    except Interrupted as stopped:  # what it finished is kept; it says where
        print(f"{args.parser.prog}: {stopped}", file=sys.stderr)
        return INTERRUPTED
    except KeyboardInterrupt:
        print(f"{args.parser.prog}: interrupted", file=sys.stderr)
        return INTERRUPTED
    return 2  # parser.error exits; for the type checker


def _one_line(error: BaseException) -> str:
    """The error's message on one line."""
    return " ".join(str(error).split()) or type(error).__name__


if __name__ == "__main__":
    sys.exit(main())
