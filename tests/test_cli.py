import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from funnelgrasp.cli import main


def test_demo_writes_results_with_config_and_seed(tmp_path, capsys, mplcleanup):
    assert main(["demo", "--out", str(tmp_path), "--seed", "3"]) == 0
    summary = json.loads((tmp_path / "demo.json").read_text())
    assert summary["seed"] == 3
    assert summary["success"]
    assert summary["verify"]["ok"]
    assert summary["config"]["object"] is not None
    names = [s["destination"] for s in summary["switches"]]
    assert names[:4] == ["preshape", "approach", "hold", "stabilize"]
    assert names[-1] == "manipulate"
    trace = np.load(tmp_path / "demo.npz")
    assert trace["time"].shape == trace["tension"].shape
    assert set(trace["active"]) == {
        "preshape",
        "approach",
        "hold",
        "stabilize",
        "manipulate",
    }
    assert (tmp_path / "demo.png").stat().st_size > 10_000
    assert (tmp_path / "demo.gif").stat().st_size > 10_000
    out = capsys.readouterr().out
    assert "approach -> hold" in out
    assert "time_to_contact" in out


def test_demo_without_a_seed_draws_one_and_says_which(tmp_path, capsys, mplcleanup):
    status = main(["demo", "--out", str(tmp_path), "--no-animation"])
    summary = json.loads((tmp_path / "demo.json").read_text())
    # the drawn object may be one the grasp fails on (about 1 in 50): exit 1 then
    assert status == (0 if summary["success"] else 1)
    assert summary["seed_drawn"] is True
    assert f"funnelgrasp demo --seed {summary['seed']}" in capsys.readouterr().out


def test_demo_is_reproducible(tmp_path, mplcleanup):
    main(["demo", "--out", str(tmp_path / "a"), "--seed", "5"])
    main(["demo", "--out", str(tmp_path / "b"), "--seed", "5"])
    a = json.loads((tmp_path / "a" / "demo.json").read_text())
    b = json.loads((tmp_path / "b" / "demo.json").read_text())
    assert a.pop("provenance")["funnelgrasp"] == b.pop("provenance")["funnelgrasp"]
    assert a == b  # all but when it ran


def test_bench_quick_writes_json(tmp_path):
    assert main(["bench", "--quick", "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "bench.json").read_text())
    plant, env = report["plant"], report["env"]
    assert {row["batch"] for row in plant["rk4"]} == {1, 100, 10_000, 100_000}
    assert all(row["steps_per_second"] > 0 for row in plant["rk4"])
    assert plant["in_contact"] == {"free": False, "object": True}
    tasks = {"free", "approach", "full"}
    # both workloads, each task under each, every figure with its spread
    assert {(r["task"], r["workload"]) for r in env["single"]} == {
        (task, workload) for task in tasks for workload in ("constant", "random")
    }
    for row in env["single"]:
        spread = row["ratio_to_acrobot_spread"]
        assert 0 < spread["min"] <= row["ratio_to_acrobot"] <= spread["max"]
    assert {r["workload"] for r in env["vector"]} == {"constant", "random"}
    assert all(row["env_steps_per_second"] > 0 for row in env["vector"])
    closed_loop = report["closed_loop"]
    assert closed_loop["sample_steps_per_second"] > 0
    supervision = report["supervision"]
    agents = {"ppo batched"} if importlib.util.find_spec("stable_baselines3") else set()
    assert {row["controller"] for row in supervision["rows"]} == {
        "supervisor batched",
        "events batched",
        "supervisor batched, 2 processes of 8 at once",
        "supervisor batched, 16 episodes",
        "supervisor batched, 16 episodes, 2 processes",
        "supervisor one at a time",
        *agents,  # the shipped agent, where SB3 is there
    }
    for row in supervision["rows"]:
        spread = row["ratio_to_acrobot"]
        assert 0 < spread["min"] <= spread["median"] <= spread["max"]
    assert closed_loop["ratio_to_solve_ivp"] > 0


def test_doa_writes_the_documented_json(tmp_path, capsys, mplcleanup):
    argv = [
        "doa",
        "--loop",
        "approach",
        "--kod",
        "100,1000",
        "--samples",
        "6",
        "--seed",
        "2",
        "--slice-points",
        "5",
        "--lyapunov-samples",
        "300",
        "--out",
        str(tmp_path),
    ]
    assert main(argv) == 0
    report = json.loads((tmp_path / "doa.json").read_text())
    assert report["funnel"] == "approach"
    assert report["config"]["loop"] == "approach"
    assert report["seed"] == 2
    assert report["scaling"]["angle_rad"] > 0
    assert [row["kod"] for row in report["sweep"]] == [100.0, 1000.0]
    for row in report["sweep"]:
        assert {
            "kod",
            "radius_full",
            "radius_observer",
            "samples",
            "lyapunov_rho",
        } <= set(row)
        assert row["samples"] == 6
        assert row["radius_full"] > 0
    assert (tmp_path / "doa_radius.png").stat().st_size > 5_000
    assert (tmp_path / "doa_slice.png").stat().st_size > 5_000
    out = capsys.readouterr()
    assert "r_observer" in out.out
    assert "2/2" not in out.err  # no progress bar when stderr is not a terminal


def test_doa_runs_the_stabilization_loop(tmp_path, capsys, mplcleanup):
    argv = [
        "doa",
        "--funnel",  # the earlier name of --loop
        "stabilize",
        "--kod",
        "500",
        "--samples",
        "3",
        "--seed",
        "1",
        "--slice-points",
        "3",
        "--lyapunov-samples",
        "300",
        "--out",
        str(tmp_path),
    ]
    assert main(argv) == 0
    report = json.loads((tmp_path / "doa.json").read_text())
    assert report["funnel"] == "stabilize"
    assert report["config"]["loop"] == "stabilize"
    assert report["config"]["dt"] == 5e-5  # the stabilization loop's default step
    assert report["loop"]["object"]["radius"] > 0
    (row,) = report["sweep"]
    assert row["paper_rho"] is None  # the paper gives no V for the force loop
    assert row["radius_full"] > 0
    assert row["radius_observer"] > 0
    assert "stabilize" in capsys.readouterr().out


def test_evaluate_writes_the_documented_json(tmp_path, capsys):
    argv = [
        "evaluate",
        "--controller",
        "timed",
        "--task",
        "full",
        "--episodes",
        "3",
        "--seed",
        "4",
        "--out",
        str(tmp_path),
    ]
    assert main(argv) == 0
    report = json.loads((tmp_path / "evaluate.json").read_text())
    assert {
        "controller",
        "task",
        "episodes",
        "seed",
        "success_rate",
        "metrics",
        "per_episode",
    } <= set(report)
    assert (report["controller"], report["task"], report["seed"]) == (
        "timed",
        "full",
        4,
    )
    assert [e["seed"] for e in report["per_episode"]] == [4, 5, 6]
    assert 0.0 <= report["success_rate"] <= 1.0
    for name in (
        "time_to_contact",
        "force_overshoot",
        "steady_force_error",
        "manipulation_error",
        "control_effort",
    ):
        assert {"mean", "std"} <= set(report["metrics"][name])
    assert all(e["switches"] for e in report["per_episode"])
    assert "success" in capsys.readouterr().out
    again = tmp_path / "again"
    assert main([*argv[:-1], str(again)]) == 0
    repeat = json.loads((again / "evaluate.json").read_text())
    assert repeat["per_episode"] == report["per_episode"]  # seeded: the same episodes


def test_evaluate_scales_the_noise(tmp_path):
    """Ten times the noise: the config says so, the sensors get it, the episodes differ."""
    from funnelgrasp.experiments.evaluate import EvaluateConfig
    from funnelgrasp.plant.sensors import default_sensors

    joints, sensor = default_sensors(10.0)
    assert sensor.noise_std == pytest.approx(0.1)
    assert joints.parts[0].std == pytest.approx(5e-3)
    base = ["evaluate", "--episodes", "2", "--seed", "1", "--out"]
    assert main([*base, str(tmp_path / "a")]) == 0
    assert main([*base, str(tmp_path / "b"), "--noise-scale", "10"]) == 0
    quiet, noisy = (
        json.loads((tmp_path / k / "evaluate.json").read_text()) for k in "ab"
    )
    assert noisy["config"]["noise_scale"] == 10.0
    assert quiet["per_episode"] != noisy["per_episode"]
    with pytest.raises(ValueError, match="noise_scale"):
        EvaluateConfig(noise_scale=-1.0)


def test_evaluate_the_supervisor_with_pushes(tmp_path):
    argv = [
        "evaluate",
        "--controller",
        "supervisor",
        "--episodes",
        "2",
        "--seed",
        "0",
        "--pushes",
        "--out",
        str(tmp_path),
    ]
    assert main(argv) == 0
    report = json.loads((tmp_path / "evaluate.json").read_text())
    assert report["controller"] == "supervisor"
    assert report["config"]["pushes"]
    assert report["config"]["push_config"]["phases"] == ["stabilize", "manipulate"]
    for episode in report["per_episode"]:
        assert episode["pushes"], (
            "every episode that reaches the stabilize phase is pushed"
        )
        assert episode["switches"][0]["destination"] == "preshape"


def test_fig2_writes_the_documented_json(tmp_path, mplcleanup):
    assert (
        main(["fig2", "--rate", "1000", "--amplitude", "0.001", "--out", str(tmp_path)])
        == 0
    )
    report = json.loads((tmp_path / "fig2.json").read_text())
    assert report["config"]["rate"] == 1000.0
    assert report["config"]["amplitude"] == 0.001
    for method in ("observer", "numdiff"):
        figures = report["methods"][method]
        for key in (
            "rms_tracking_error",
            "max_tracking_error",
            "rms_velocity_error",
            "rms_torque",
            "max_torque",
        ):
            assert len(figures[key]) == 2
            assert all(value >= 0 for value in figures[key])
    assert (tmp_path / "fig2.png").stat().st_size > 10_000


def test_funnels_writes_the_evidence_and_stores_only_when_asked(tmp_path, capsys):
    from funnelgrasp.funnels.evidence import DATA_FOLDER

    package = {p: p.stat().st_mtime_ns for p in DATA_FOLDER.iterdir()}
    argv = ["funnels", "--samples", "2", "--episodes", "1", "--seed", "1"]
    assert main([*argv, "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "funnels.json").read_text())
    assert report["verify"]["ok"]
    assert list(report["funnels"]) == [
        "preshape",
        "approach",
        "hold",
        "stabilize",
        "manipulate",
    ]
    for record in report["funnels"].values():
        assert record["status"] == "measured"
        assert record["samples"] == 2
        assert len(record["starts"]) == 2
        assert set(record["margin"]) >= {"force", "speed", "rest_tension"}
    assert report["config"]["seed"] == 1
    assert report["sensors"]["force_sensor"]["noise_std"] == 0.01
    assert "95% lower" in capsys.readouterr().out
    assert not list(tmp_path.glob("grasp-*"))  # stored only when asked
    # for objects of one's own, into the folder named: found there, not elsewhere
    ranges = tmp_path / "objects.json"
    ranges.write_text(json.dumps({"force_reference": [0.2, 0.4]}))
    store = tmp_path / "evidence"
    assert main([*argv, "--object-ranges", str(ranges), "--store", str(store),
                 "--out", str(tmp_path / "mine")]) == 0  # fmt: skip
    (stored,) = store.glob("grasp-noise-1-objects-*.json")
    record = json.loads(stored.read_text())
    assert record["objects"]["force_reference"] == [0.2, 0.4]
    assert f"--object-ranges {ranges}" in record["command"]
    assert {p: p.stat().st_mtime_ns for p in DATA_FOLDER.iterdir()} == package


def _subcommand_configs():
    import importlib

    from funnelgrasp.cli import subcommands

    for name, _, _, path in subcommands():
        module, cls = path.split(":")
        yield name, getattr(importlib.import_module(module), cls)


def _option_blocks(text: str) -> dict[str, str]:
    """Each option's lines of a ``--help`` text, joined: ``{"--seed": "..."}``."""
    blocks: dict[str, str] = {}
    current = None
    for line in text.splitlines():
        stripped = line.strip()
        if line.startswith("  -") and stripped.startswith("--"):
            current = stripped.split()[0].rstrip(",")
            blocks[current] = stripped
        elif current is not None and line.startswith("    "):
            blocks[current] += " " + stripped
        else:
            current = None
    return blocks


@pytest.mark.parametrize(("name", "config"), list(_subcommand_configs()))
def test_each_command_takes_its_configurations_defaults_choices_and_units(
    name, config, capsys
):
    """Each option is a configuration field: its default, choices, help and unit."""
    import dataclasses

    from funnelgrasp.cli import build_parser, config_from_args

    parser = build_parser()
    args = parser.parse_args([name])
    assert config_from_args(config, args) == config()
    with pytest.raises(SystemExit):
        parser.parse_args([name, "--help"])
    blocks = _option_blocks(capsys.readouterr().out)
    for field in dataclasses.fields(config):
        if not field.metadata.get("command_line", True):
            continue
        block = blocks[f"--{field.name.replace('_', '-')}"]
        assert field.metadata["help"].split()[0] in block
        assert "(default:" in block
        if field.metadata.get("unit"):
            assert f"[{field.metadata['unit']}]" in block
        for choice in field.metadata.get("choices") or ():
            assert str(choice) in block


def test_a_value_the_configuration_refuses_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["evaluate", "--episodes", "0", "--out", "/nonexistent/never"])
    assert exit_info.value.code == 2
    assert "episodes must be at least 1, got 0" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["fig2", "--rate", "0"])
    assert "rate must be positive and finite" in capsys.readouterr().err


def test_the_yaml_entries_are_the_trainable_tasks():
    from importlib import resources

    import yaml

    from funnelgrasp import ENV_ID, TASK_IDS
    from funnelgrasp.rl.train import ALGOS, TRAINABLE_TASKS

    for algo in ALGOS:
        text = resources.files("funnelgrasp.rl").joinpath(f"hyperparams/{algo}.yml")
        entries = yaml.safe_load(text.read_text())
        ids = [TASK_IDS[task] for task in TRAINABLE_TASKS]
        assert sorted(entries) == sorted([*ids, ENV_ID])
        # the bare id's task is the full task's: the same entry
        assert entries[ENV_ID] == entries[TASK_IDS["full"]]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            [
                "evaluate",
                "--controller",
                "ppo",
                "--model",
                "policies/ppo-full/best_model.zip",
                "--task",
                "approach",
            ],
            "task must be the one the policy was trained on ('full'), got 'approach'",
        ),
        (
            [
                "evaluate",
                "--controller",
                "sac",
                "--model",
                "policies/ppo-full/best_model.zip",
            ],
            "was trained with 'ppo', not 'sac'",
        ),
        (
            ["evaluate", "--seed", "-1"],
            "seed must be a whole number in [0, 2**63) (a reset's seed), got -1",
        ),
        (["evaluate", "--noise-scale", "1e300"], "no stored funnel evidence holds"),
    ],
)
def test_a_users_mistake_is_one_line_and_exit_status_2(argv, message, tmp_path, capsys):
    _refused([*argv, "--episodes", "1"], message, tmp_path, capsys)


def _refused(argv: list[str], message: str, tmp_path, capsys) -> None:
    """The command ends with one line naming the mistake, status 2, no output."""
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exit_:
        main([*argv, "--out", str(out)])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert message in err
    assert "Traceback" not in err
    assert len([line for line in err.splitlines() if "error:" in line]) == 1
    assert not out.exists()  # refused before any output was written


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["demo", "--seed", "-3"], "seed must be a whole number in [0, 2**63)"),
        (["doa", "--seed", "-1"], "seed must be a whole number in [0, 2**63)"),
        (["fig2", "--rate", "0"], "rate must be positive and finite, in (0, inf) [Hz]"),
        (["train", "--seed", "-1"], "seed must be a whole number in [0, 2**63)"),
        (
            ["train", "--timesteps", "64", "--hyperparams", "n_stepz=64"],
            "hyperparams must be keywords of PPO (YAML entry and --hyperparams), "
            "got ['n_stepz']",
        ),
        (
            ["train", "--timesteps", "64", "--hyperparams", "n_steps=abc"],
            "hyperparams must hold values PPO accepts (--hyperparams n_steps='abc'",
        ),
        (
            ["train", "--timesteps", "64", "--hyperparams", "n_steps=-4"],
            "hyperparams must hold values PPO accepts (--hyperparams n_steps=-4",
        ),
        (
            [
                "compare",
                "--task",
                "approach",
                "--ppo",
                "policies/ppo-full/best_model.zip",
            ],
            "task must be the one the policy was trained on ('full'), got 'approach'",
        ),
        (
            ["funnels", "--learned", "no/such/model.zip"],
            "model must be a `funnelgrasp train` output folder",
        ),
    ],
)
def test_every_commands_mistakes_are_one_line_before_any_output(
    argv, message, tmp_path, capsys
):
    _refused([*argv, "--no-progress"], message, tmp_path, capsys)


def test_out_naming_a_file_and_a_corrupt_model_are_refused(tmp_path, capsys):
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    with pytest.raises(SystemExit) as exit_:
        main(["evaluate", "--episodes", "1", "--out", str(a_file)])
    assert exit_.value.code == 2
    assert "--out must be a folder" in capsys.readouterr().err
    run = tmp_path / "run"
    run.mkdir()
    (run / "best_model.zip").write_text("not a zip")
    (run / "config.yaml").write_text(Path("policies/ppo-full/config.yaml").read_text())
    with pytest.raises(SystemExit) as exit_:
        main(
            [
                "evaluate",
                "--controller",
                "ppo",
                "--model",
                str(run / "best_model.zip"),
                "--episodes",
                "1",
                "--out",
                str(tmp_path / "out"),
            ]
        )
    assert exit_.value.code == 2
    assert "Traceback" not in capsys.readouterr().err
