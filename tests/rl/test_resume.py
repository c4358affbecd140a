"""Training folders: nothing mixed, nothing lost on Ctrl-C, a resume goes on where it stopped."""

from __future__ import annotations

import csv
import functools
import json
import signal
import warnings

import numpy as np
import pytest
import yaml

pytest.importorskip("stable_baselines3")

from stable_baselines3 import SAC

from funnelgrasp.cli import main
from funnelgrasp.results import Interrupted
from funnelgrasp.rl import SB3Policy, TrainConfig, train
from funnelgrasp.rl.normalization import PickleWarning
from funnelgrasp.rl.train import last_checkpoint, resolved_config


def _ppo(seed: int = 0, **changes) -> TrainConfig:
    return TrainConfig(
        "ppo",
        "approach",
        timesteps=3072,
        seed=seed,
        n_envs=4,
        eval_freq=1024,
        eval_episodes=2,
        progress=False,
        hyperparams={"n_epochs": 1, **changes},
    )


def _sac() -> TrainConfig:
    return TrainConfig(
        "sac",
        "approach",
        timesteps=400,
        seed=0,
        n_envs=2,
        eval_freq=200,
        eval_episodes=2,
        progress=False,
        hyperparams={
            "learning_starts": 50,
            "buffer_size": 2000,
            "batch_size": 32,
            "gradient_steps": 1,
        },
    )


def _train_argv(out, timesteps: int) -> list[str]:
    """``funnelgrasp train`` of a short PPO run into ``out``; ``--hyperparams n_epochs=1`` last."""
    return [
        "train",
        "--timesteps",
        str(timesteps),
        "--n-envs",
        "4",
        "--eval-episodes",
        "2",
        "--no-progress",
        "--out",
        str(out),
        "--hyperparams",
        "n_epochs=1",
    ]


def ctrl_c_at(steps: int) -> list:
    """An SB3 callback that presses Ctrl-C (a real SIGINT) once training reaches ``steps``."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Press(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps >= steps and not getattr(self, "done", False):
                self.done = True
                signal.raise_signal(signal.SIGINT)
            return True

    return [Press()]


def _curve(out) -> dict:
    return json.loads((out / "learning_curve.json").read_text())


def _progress_steps(out) -> list[float]:
    with (out / "progress.csv").open() as file:
        return [float(row["time/total_timesteps"]) for row in csv.DictReader(file)]


def test_ctrl_c_keeps_a_loadable_agent_and_resume_goes_on_from_it(
    tmp_path, sigint_default
) -> None:
    out = tmp_path / "run"
    with pytest.raises(Interrupted, match="--resume") as stopped:
        train(_ppo(), out, callbacks=ctrl_c_at(1500))
    checkpoint = last_checkpoint(out, "ppo")
    # stopped at the step it was pressed in (after the step), as a whole agent
    assert checkpoint.timesteps == 1500
    assert str(checkpoint.model) in str(stopped.value)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    with warnings.catch_warnings():
        warnings.simplefilter("error", PickleWarning)
        policy = SB3Policy.load(checkpoint.model)  # as evaluate --model loads it
    assert policy.normalization.obs_count > 1000  # the training's statistics
    assert not (out / "model.zip").exists()  # no final agent claimed
    before = _curve(out)
    assert before["finished"] is False
    assert before["eval_timesteps"] == [1024]
    assert before["best"]["timesteps"] == 1024
    assert (out / "best_model.zip").is_file()
    assert max(_progress_steps(out)) <= 1500
    assert not [p for p in out.rglob(".*") if p.is_file()]  # no temporaries left

    record = train(_ppo(), out, resume=True)  # no Ctrl-C this time
    assert record["finished"] is True
    assert record["trained_timesteps"] >= 3072
    # the curve goes on: the earlier evaluation kept, the later ones on schedule
    assert record["eval_timesteps"] == [1024, 2048, 3072]
    assert record["mean_return"][0] == before["mean_return"][0]
    assert [s["from"] for s in record["sessions"]] == [0, 1500]
    # the best agent so far was kept, and is replaced only by a better one
    best = record["best"]
    index = record["eval_timesteps"].index(best["timesteps"])
    assert best["success_rate"] == max(record["success_rate"])
    assert best["mean_return"] == pytest.approx(record["mean_return"][index], abs=1e-4)
    steps = _progress_steps(out)
    assert steps == sorted(steps)  # the log goes on after the checkpoint's rows
    assert min(s for s in steps if s > 1500) > 1500
    from stable_baselines3 import PPO

    assert PPO.load(out / "model.zip").num_timesteps == record["trained_timesteps"]
    # a finished run is not resumed
    with pytest.raises(FileExistsError, match="finished run"):
        train(_ppo(), out, resume=True)


def test_sac_resumes_with_its_replay_buffer(tmp_path, monkeypatch) -> None:
    out = tmp_path / "run"
    with pytest.raises(Interrupted, match="replay buffer"):
        train(_sac(), out, callbacks=ctrl_c_at(250))
    checkpoint = last_checkpoint(out, "sac")
    assert checkpoint.timesteps == 250
    assert checkpoint.replay_buffer.is_file()
    stored = SAC.load(checkpoint.model)
    stored.load_replay_buffer(checkpoint.replay_buffer)
    # every transition of both envs but the last: SB3 stops before storing the
    # step in which a callback stopped it
    assert stored.replay_buffer.size() == 250 // 2 - 1
    seen = {}
    load = SAC.load_replay_buffer

    def spy(self, path, *args, **kwargs):
        load(self, path, *args, **kwargs)
        seen["size"] = self.replay_buffer.size()

    monkeypatch.setattr(SAC, "load_replay_buffer", spy)
    record = train(_sac(), out, resume=True)
    assert seen["size"] == 250 // 2 - 1
    assert record["eval_timesteps"] == [200, 400]
    assert not list(out.glob("checkpoints/*.pkl"))  # a finished run needs none


def test_a_folder_with_results_is_refused_unless_resumed_or_overwritten(
    tmp_path, capsys
) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    argv = _train_argv(out, 1024)
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "out must be a new or empty folder" in err
    assert "notes.txt" in err
    # neither flag offered: the file is not a training run's
    message = err.strip().splitlines()[-1]  # after argparse's usage lines
    assert "--resume" not in message
    assert "--overwrite" not in message
    assert "another --out" in message
    # and overwriting is refused
    with pytest.raises(SystemExit):
        main([*argv, "--overwrite"])
    assert "also holds notes.txt" in capsys.readouterr().err
    assert (out / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]  # nothing written

    (out / "notes.txt").unlink()
    assert main(argv) == 0
    first = (out / "model.zip").read_bytes()
    with pytest.raises(SystemExit):
        main(argv)  # the run is kept
    err = capsys.readouterr().err
    assert "--resume" in err
    assert "--overwrite" in err
    assert (out / "model.zip").read_bytes() == first
    # a resume of another configuration names what differs
    with pytest.raises(SystemExit):
        main([*argv[:-1], "n_epochs=2", "--resume"])
    err = capsys.readouterr().err
    assert "hyperparams.n_epochs (1 in the run, 2 now)" in err
    assert "run.hyperparams.n_epochs" in err
    # SAC over a PPO run: refused on resume, replaced whole on overwrite
    sac = ["--algo", "sac", "--hyperparams", "learning_starts=10"]
    with pytest.raises(SystemExit):
        main([*argv[:-2], *sac, "--resume"])
    assert "run.algo ('ppo' in the run, 'sac' now)" in capsys.readouterr().err
    (out / "checkpoints").mkdir()
    (out / "checkpoints" / "ppo_4_steps.zip").write_text("an old checkpoint")
    assert main([*argv[:-2], *sac, "--overwrite"]) == 0
    config = yaml.safe_load((out / "config.yaml").read_text())
    assert config["run"]["algo"] == "sac"
    assert not (out / "checkpoints").exists()  # the old run's went with it
    assert SB3Policy.load(out / "best_model.zip").algo == "sac"
    assert SB3Policy.load(out).algo == "sac"


def test_resume_needs_a_checkpoint_and_starts_an_empty_folder(tmp_path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "config.yaml").write_text(yaml.safe_dump(resolved_config(_ppo())))
    with pytest.raises(FileNotFoundError, match="needs a complete checkpoint"):
        train(_ppo(), out, resume=True)
    with pytest.raises(ValueError, match=r"run.seed \(0 in the run, 1 now\)"):
        train(_ppo(seed=1), out, resume=True)
    empty = tmp_path / "empty"
    record = train(
        TrainConfig(
            "ppo",
            "approach",
            timesteps=1024,
            n_envs=4,
            eval_episodes=2,
            progress=False,
            hyperparams={"n_epochs": 1},
        ),
        empty,
        resume=True,
    )
    assert record["finished"] is True
    assert np.isfinite(record["seconds"])


def test_ctrl_c_on_the_command_line_is_one_line_and_status_130(
    tmp_path, capsys, monkeypatch
) -> None:
    import funnelgrasp.rl

    # the command calls funnelgrasp.rl.train: this one presses Ctrl-C at step 600
    pressed = functools.partial(train, callbacks=ctrl_c_at(600))
    monkeypatch.setattr(funnelgrasp.rl, "train", pressed)
    out = tmp_path / "run"
    argv = _train_argv(out, 2048)
    assert main(argv) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "stopped by Ctrl-C at 600 of 2048 steps" in err[0]
    assert "ppo_600_steps.zip" in err[0]
    assert "--resume" in err[0]
