"""The ``funnelgrasp`` subcommands, each registered once in :data:`COMMANDS`.

A :class:`Command` names everything the command line needs of a study: its
configuration class (as an import path, so a study whose extra is missing
still lists its command), its help, the handler that runs it, the options it
has beside its configuration's fields, and the shared options it takes
(``--resume``/``--overwrite``, ``--backend``/``--address``).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import importlib
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from funnelgrasp.cli.parser import add_config_options, config_from_args

__all__ = ["COMMANDS", "Command", "one_line"]


@dataclasses.dataclass(frozen=True)
class Command:
    """One subcommand of ``funnelgrasp``.

    Attributes:
        name: The subcommand, and the default ``--out`` ``results/<name>``.
        help: One line for ``funnelgrasp --help``, and the command's description.
        config: The configuration dataclass, ``"module:Class"``: imported
            only to build the parser, so that a missing extra refuses the
            one command that needs it rather than the whole program.
        run: The handler: the parsed arguments to an exit status.
        options: Adds the options the command has beside its configuration's
            fields and the shared ones; ``None`` if none.
        keeps_results: The help of ``--resume``: the command refuses to
            replace the results ``--out`` holds unless given ``--resume`` or
            ``--overwrite``; ``None`` if it replaces them.
        distributed: Its work can run on another backend (``--backend``,
            ``--address``).
        swept: The configuration's fields that take several values, a run
            each, set by ``options`` rather than one option per field.
    """

    name: str
    help: str
    config: str
    run: Callable[[argparse.Namespace], int]
    options: Callable[[argparse.ArgumentParser], None] | None = None
    keeps_results: str | None = None
    distributed: bool = False
    swept: tuple[str, ...] = ()

    def config_class(self) -> type:
        """The configuration dataclass (``ImportError`` if its extra is missing)."""
        module, name = self.config.split(":")
        return getattr(importlib.import_module(module), name)

    def add_options(self, parser: argparse.ArgumentParser, config: type) -> None:
        """The command's options: its configuration's, the shared ones, its own.

        Args:
            parser: The subcommand's parser.
            config: The configuration dataclass, :meth:`config_class`.
        """
        add_config_options(parser, config, skip=self.swept)
        if self.keeps_results is not None:
            _keep_options(parser, self.keeps_results)
        if self.distributed:
            fields = {field.name for field in dataclasses.fields(config)}
            _backend_options(parser, jobs="jobs" in fields)
        if self.options is not None:
            self.options(parser)


def _keep_options(parser: argparse.ArgumentParser, resume: str) -> None:
    """``--resume`` (what it does: ``resume``) or ``--overwrite``, not both."""
    keep = parser.add_mutually_exclusive_group()
    keep.add_argument("--resume", action="store_true", help=resume)
    keep.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the results OUT holds (refused without this or --resume)",
    )


def _backend_options(parser: argparse.ArgumentParser, jobs: bool) -> None:
    """``--backend`` and ``--address``; ``jobs``: local runs ``--jobs`` processes."""
    from funnelgrasp.backends import BACKENDS

    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default="local",
        help="where the work runs: local, this machine"
        + (" (--jobs processes)" if jobs else "")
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
        args.parser.error(f"--address {args.address!r}: {one_line(error)}")
    try:
        yield backend
    finally:
        backend.close()


def one_line(error: BaseException) -> str:
    """The error's message on one line."""
    return " ".join(str(error).split()) or type(error).__name__


def _written(path: Path) -> None:
    print(f"written to {path.resolve()}")


def _demo(args: argparse.Namespace) -> int:
    from funnelgrasp.experiments.demo import DemoConfig, run_demo

    summary = run_demo(config_from_args(DemoConfig, args), args.out)
    print(f"results in {Path(args.out).resolve()}")
    return 0 if summary["success"] else 1


def _fig2_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--sweep",
        action="store_true",
        help="the README table: every noise amplitude × control rate of "
        "experiments.fig2.SWEEP_AMPLITUDES and SWEEP_RATES",
    )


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


def _doa_options(parser: argparse.ArgumentParser) -> None:
    from funnelgrasp.experiments.doa import LOOPS

    parser.add_argument(
        "--funnel",
        dest="loop",
        choices=LOOPS,
        default=argparse.SUPPRESS,
        help="the earlier name of --loop",
    )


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


def _evaluate_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--policy",
        default=None,
        metavar="NAME=module:attribute",
        help="evaluate a policy of your own under NAME (instead of --controller): "
        "anything with SB3's predict, or a factory called with the env's "
        "configuration (runner.loading.PolicySettings)",
    )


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


def _compare_options(parser: argparse.ArgumentParser) -> None:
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


def _train_options(parser: argparse.ArgumentParser) -> None:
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


#: every subcommand, in the order ``funnelgrasp --help`` lists them
COMMANDS: tuple[Command, ...] = (
    Command(
        name="demo",
        help="the funnel supervisor grasps and moves a random unknown object (full "
        "task, tendon mode, default sensors)",
        config="funnelgrasp.experiments.demo:DemoConfig",
        run=_demo,
    ),
    Command(
        name="fig2",
        help="the paper's Fig. 2: observer against numerical differentiation",
        config="funnelgrasp.experiments.fig2:Fig2Config",
        run=_fig2,
        options=_fig2_options,
    ),
    Command(
        name="doa",
        help="the domain of attraction of Theorem 1's loop or the stabilization "
        "loop, by Monte-Carlo shells and sampled Lyapunov levels, against the "
        "observer gain K_od",
        config="funnelgrasp.experiments.doa:DoaConfig",
        run=_doa,
        options=_doa_options,
        distributed=True,
    ),
    Command(
        name="certify",
        help="sum-of-squares certificates of the approach loop's domain of "
        "attraction against K_od, checked and cross-checked by simulation "
        "(certify extra: Drake)",
        config="funnelgrasp.experiments.certify:CertifyConfig",
        run=_certify,
    ),
    Command(
        name="evaluate",
        help="success and metrics of a controller over seeded episodes",
        config="funnelgrasp.experiments.evaluate:EvaluateConfig",
        run=_evaluate,
        options=_evaluate_options,
        keeps_results="finish an interrupted evaluation (the episodes OUT holds, "
        "the same arguments; more --episodes extend a finished one)",
        distributed=True,
    ),
    Command(
        name="compare",
        help="the funnel supervisor, SB3 agents and simple baselines on the same seeds",
        config="funnelgrasp.experiments.compare:CompareConfig",
        run=_compare,
        options=_compare_options,
        keeps_results="finish an interrupted comparison (each evaluation's "
        "episodes OUT holds, the same arguments)",
        distributed=True,
    ),
    Command(
        name="funnels",
        help="measure the grasp funnels' evidence for a sensor setting: runtime "
        "margins (the estimate's error), each domain (sampled starts), verify()",
        config="funnelgrasp.experiments.funnels:FunnelsConfig",
        run=_funnels,
        distributed=True,
    ),
    Command(
        name="train",
        help="train an SB3 agent (PPO or SAC) on the batched finger (rl extra)",
        config="funnelgrasp.rl.train:TrainConfig",
        run=_train,
        options=_train_options,
        keeps_results="continue training from OUT's last checkpoint (its "
        "normalisation and replay buffer too)",
        distributed=True,
        swept=("algo", "task"),
    ),
    Command(
        name="bench",
        help="speed of the plant kernel, the env and the closed loop",
        config="funnelgrasp.experiments.bench:BenchConfig",
        run=_bench,
    ),
)
