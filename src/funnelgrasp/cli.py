"""The ``funnelgrasp`` command: ``demo``, ``fig2``, ``doa``, ``funnels``, ``evaluate``, ``compare``, ``train``, ``bench``."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path


def _demo(args: argparse.Namespace) -> int:
    from funnelgrasp.experiments.demo import run_demo

    summary = run_demo(args.out, seed=args.seed, animate=not args.no_animation)
    print(f"results in {Path(args.out).resolve()}")
    return 0 if summary["success"] else 1


def _evaluate(args: argparse.Namespace) -> int:
    from funnelgrasp.experiments.evaluate import (
        EvaluateConfig,
        format_evaluate,
        print_progress,
        run_evaluate,
    )

    config = EvaluateConfig(
        controller=args.controller, task=args.task, episodes=args.episodes,
        seed=args.seed, noise_scale=args.noise_scale, pushes=args.pushes,
        objects=args.objects, model=args.model,
    )  # fmt: skip
    report = run_evaluate(config, args.out, progress=print_progress)
    print(format_evaluate(report))
    print(f"written to {(Path(args.out) / 'evaluate.json').resolve()}")
    return 0


def _compare(args: argparse.Namespace) -> int:
    from funnelgrasp.experiments.compare import CompareConfig, run_compare

    models = {
        name: path for name, path in (("ppo", args.ppo), ("sac", args.sac)) if path
    }
    config = CompareConfig(
        task=args.task, episodes=args.episodes, seed=args.seed, models=models,
        conditions=tuple(args.conditions), jobs=args.jobs,
    )  # fmt: skip
    result = run_compare(config, args.out)
    print((Path(args.out) / "compare.md").read_text())
    print(f"{result['seconds']:.0f} s; written to {Path(args.out).resolve()}")
    return 0


def _funnels(args: argparse.Namespace) -> int:
    from funnelgrasp.experiments.funnels import format_funnels, run_funnels

    report = run_funnels(args.out, samples=args.samples, seed=args.seed)
    print(format_funnels(report))
    print(f"written to {(Path(args.out) / 'funnels.json').resolve()}")
    return 0


def _key_values(pairs: Sequence[str]) -> dict[str, object]:
    """``KEY=VALUE`` arguments as a mapping, each value read as YAML."""
    import yaml

    parsed: dict[str, object] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise SystemExit(f"--hyperparams takes KEY=VALUE, got {pair!r}")
        parsed[key] = yaml.safe_load(value)
    return parsed


def _train(args: argparse.Namespace) -> int:
    from funnelgrasp.rl import TrainConfig, train

    config = TrainConfig(
        algo=args.algo, task=args.task, timesteps=args.timesteps, seed=args.seed,
        n_envs=args.n_envs, eval_freq=args.eval_freq, eval_episodes=args.eval_episodes,
        checkpoints=args.checkpoints, tensorboard=args.tensorboard,
        progress=not args.no_progress, hyperparams=_key_values(args.hyperparams),
    )  # fmt: skip
    record = train(config, args.out)
    last = record["mean_return"][-1] if record["mean_return"] else None
    success = record["success_rate"][-1] if record["success_rate"] else None
    print(
        f"{args.algo} on {args.task}: {record['timesteps']} steps in "
        f"{record['seconds']:.0f} s ({record['steps_per_second']:.0f}/s); last "
        f"evaluation: return {last}, success {success}; best: {record['best']}"
    )
    print(f"written to {Path(args.out).resolve()}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from funnelgrasp.experiments.bench import (
        format_closed_loop_report,
        format_env_report,
        format_report,
        run_closed_loop_benchmark,
        run_env_benchmark,
        run_plant_benchmark,
    )

    report = {}
    if args.what in ("plant", "all"):
        report["plant"] = run_plant_benchmark(quick=args.quick)
        print(format_report(report["plant"]))
    if args.what in ("env", "all"):
        report["env"] = run_env_benchmark(quick=args.quick)
        print(format_env_report(report["env"]))
    if args.what in ("closed-loop", "all"):
        report["closed_loop"] = run_closed_loop_benchmark(quick=args.quick)
        print(format_closed_loop_report(report["closed_loop"]))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench.json").write_text(json.dumps(report, indent=2))
    print(f"written to {(out / 'bench.json').resolve()}")
    return 0


def _doa(args: argparse.Namespace) -> int:
    from funnelgrasp.experiments.doa import DoaConfig, format_doa, run_doa

    config = DoaConfig(
        funnel=args.funnel,
        kod=args.kod,
        samples=args.samples,
        seed=args.seed,
        dt=args.dt,
        horizon=args.horizon,
        lyapunov_samples=args.lyapunov_samples,
        slice_points=args.slice_points,
    )
    report = run_doa(config, args.out)
    print(format_doa(report))
    print(f"written to {(Path(args.out) / 'doa.json').resolve()}")
    return 0


def _values(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError as error:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from error


def _pair(text: str) -> tuple[float, float]:
    values = tuple(float(v) for v in text.split(","))
    if len(values) != 2:
        raise argparse.ArgumentTypeError(
            f"expected two comma-separated angles [rad], got {text!r}"
        )
    return values  # type: ignore[return-value]


def _fig2(args: argparse.Namespace) -> int:
    from funnelgrasp.experiments.fig2 import (
        Fig2Config,
        format_fig2,
        format_sweep,
        run_fig2_sweep,
        write_fig2,
    )

    if args.sweep:
        rows = run_fig2_sweep(
            (0.0, 1e-3, 1e-2), (1e3, 1e4, 1e5), args.out, args.action_mode
        )
        print(format_sweep(rows))
        print(f"written to {(Path(args.out) / 'fig2_sweep.json').resolve()}")
        return 0
    config = Fig2Config(
        amplitude=args.amplitude,
        rate=args.rate,
        action_mode=args.action_mode,
        target=args.target,
    )
    report = write_fig2(config, args.out)
    print(
        f"target {report['config']['target']} rad (reachable by the tendon: "
        f"{report['config']['target_reachable_by_tendon']})"
    )
    print(format_fig2(report))
    print(f"written to {Path(args.out).resolve()}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``funnelgrasp`` command."""
    parser = argparse.ArgumentParser(prog="funnelgrasp", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    demo = commands.add_parser(
        "demo",
        help="the funnel supervisor grasps and moves a random unknown object "
        "(full task, tendon mode, default sensors)",
    )
    demo.add_argument("--out", default="results/demo", help="output folder")
    demo.add_argument("--seed", type=int, default=0, help="seed of object and noise")
    demo.add_argument("--no-animation", action="store_true", help="skip demo.gif")
    demo.set_defaults(func=_demo)
    fig2 = commands.add_parser(
        "fig2", help="the paper's Fig. 2: observer against numdiff"
    )
    fig2.add_argument("--out", default="results/fig2", help="output folder")
    fig2.add_argument(
        "--amplitude", type=float, default=0.01, help="noise amplitude [rad]"
    )
    fig2.add_argument("--rate", type=float, default=100_000.0, help="control rate [Hz]")
    fig2.add_argument(
        "--action-mode",
        choices=("joint_torque", "tendon"),
        default="joint_torque",
        help="actuation",
    )
    fig2.add_argument(
        "--target",
        type=_pair,
        default=None,
        help="target pose 'q_p,q_d' [rad] (default: the paper's, or its "
        "nearest reachable pose in tendon mode)",
    )
    fig2.add_argument(
        "--sweep",
        action="store_true",
        help="the README table: a in {0, 1e-3, 1e-2} x rates {1, 10, 100} kHz",
    )
    fig2.set_defaults(func=_fig2)
    doa = commands.add_parser(
        "doa", help="domain of attraction against the observer gain K_od"
    )
    doa.add_argument(
        "--funnel", default="approach", choices=("approach", "stabilize"),
        help="approach: GAC + observer; stabilize: force controller + observer on "
        "the middle object of the environment's ranges",
    )  # fmt: skip
    doa.add_argument(
        "--kod", type=_values, default=(20.0, 50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0),
        help="comma-separated K_od values [1/s]",
    )  # fmt: skip
    doa.add_argument("--samples", type=int, default=100, help="samples per shell")
    doa.add_argument("--seed", type=int, default=0)
    doa.add_argument(
        "--dt", type=float, default=None,
        help="RK4 step [s]; 1e-4 for approach, 5e-5 for stabilize by default",
    )  # fmt: skip
    doa.add_argument("--horizon", type=float, default=60.0, help="longest run [s]")
    doa.add_argument(
        "--lyapunov-samples",
        type=int,
        default=2000,
        help="points per certificate round",
    )
    doa.add_argument(
        "--slice-points", type=int, default=21, help="grid points per axis of the slice"
    )
    doa.add_argument("--out", default="results/doa", help="output folder")
    doa.set_defaults(func=_doa)
    from funnelgrasp.experiments.evaluate import CONTROLLERS, OBJECTS

    evaluate = commands.add_parser(
        "evaluate", help="success and metrics of a controller over seeded episodes"
    )
    evaluate.add_argument(
        "--controller", default="supervisor", choices=CONTROLLERS,
        help="supervisor: the funnel supervisor; timed: the grasp's controllers on a "
        "fixed timetable; approach-only: the approach controller alone; ppo, sac: "
        "a trained agent (--model)",
    )  # fmt: skip
    evaluate.add_argument(
        "--model", default=None,
        help="for ppo and sac: a `funnelgrasp train` output folder (its final agent) or a "
        "model in one, e.g. policies/ppo-full/best_model.zip (the shipped agent)",
    )  # fmt: skip
    evaluate.add_argument(
        "--objects", default="training", choices=tuple(OBJECTS),
        help="training: the environment's object ranges; outside: every physical "
        "property of the object past them (experiments.evaluate.OBJECTS)",
    )  # fmt: skip
    evaluate.add_argument(
        "--task",
        default="full",
        choices=("approach", "stabilize", "manipulate", "full"),
    )
    evaluate.add_argument("--episodes", type=int, default=200)
    evaluate.add_argument("--seed", type=int, default=0, help="episode k uses seed + k")
    evaluate.add_argument(
        "--noise-scale", type=float, default=1.0,
        help="multiplies the default sensors' noise (10: ten times the noise)",
    )  # fmt: skip
    evaluate.add_argument(
        "--pushes", action="store_true",
        help="push the finger once in the stabilize and once in the manipulate phase "
        "(envs.pushes.PushConfig)",
    )  # fmt: skip
    evaluate.add_argument("--out", default="results/evaluate", help="output folder")
    evaluate.set_defaults(func=_evaluate)
    from funnelgrasp.experiments.compare import CONDITIONS

    compare = commands.add_parser(
        "compare",
        help="the funnel supervisor, SB3 agents and simple baselines on the same seeds",
    )
    compare.add_argument("--task", default="full", choices=("approach", "full"))
    compare.add_argument(
        "--ppo", default=None, help="a PPO model, e.g. policies/ppo-full/best_model.zip"
    )
    compare.add_argument(
        "--sac", default=None, help="a SAC model, e.g. policies/sac-full/best_model.zip"
    )
    compare.add_argument("--episodes", type=int, default=100, help="per cell")
    compare.add_argument("--seed", type=int, default=0, help="episode k uses seed + k")
    compare.add_argument(
        "--conditions", nargs="+", default=list(CONDITIONS), choices=tuple(CONDITIONS),
        help="default, noise10 (ten times the noise), pushes, outside (objects outside "
        "the training ranges)",
    )  # fmt: skip
    compare.add_argument("--jobs", type=int, default=2, help="evaluations at once")
    compare.add_argument("--out", default="results/compare", help="output folder")
    compare.set_defaults(func=_compare)
    funnels = commands.add_parser(
        "funnels",
        help="verify the supervisor's composition and measure each grasp funnel's domain",
    )
    funnels.add_argument("--samples", type=int, default=100, help="starts per funnel")
    funnels.add_argument("--seed", type=int, default=0)
    funnels.add_argument("--out", default="results/funnels", help="output folder")
    funnels.set_defaults(func=_funnels)
    training = commands.add_parser(
        "train", help="train an SB3 agent (PPO or SAC) on the batched finger (rl extra)"
    )
    training.add_argument("--algo", default="ppo", choices=("ppo", "sac"))
    training.add_argument("--task", default="approach", choices=("approach", "full"))
    training.add_argument(
        "--timesteps", type=int, default=None, help="the YAML's n_timesteps if omitted"
    )
    training.add_argument(
        "--hyperparams", nargs="+", default=[], metavar="KEY=VALUE",
        help="override the YAML entry (values in YAML; dotted keys reach into "
        "mappings), e.g. env_kwargs.control_dt=0.001 n_epochs=5",
    )  # fmt: skip
    training.add_argument("--seed", type=int, default=0)
    training.add_argument(
        "--n-envs", type=int, default=None, help="the YAML's if omitted"
    )
    training.add_argument(
        "--eval-freq", type=int, default=25_000, help="steps between evaluations"
    )
    training.add_argument(
        "--eval-episodes", type=int, default=32, help="episodes per evaluation"
    )
    training.add_argument(
        "--checkpoints", type=int, default=0, help="steps between checkpoints (0: none)"
    )
    training.add_argument("--tensorboard", default=None, help="TensorBoard log folder")
    training.add_argument("--no-progress", action="store_true", help="no progress bar")
    training.add_argument("--out", default="results/train", help="output folder")
    training.set_defaults(func=_train)
    bench = commands.add_parser(
        "bench", help="speed of the plant kernel, the env and the closed loop"
    )
    bench.add_argument("--out", default="results/bench", help="output folder")
    bench.add_argument("--quick", action="store_true", help="short smoke run")
    bench.add_argument(
        "--what",
        choices=("plant", "env", "closed-loop", "all"),
        default="all",
        help="which benchmark to run",
    )
    bench.set_defaults(func=_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``funnelgrasp`` console script."""
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
