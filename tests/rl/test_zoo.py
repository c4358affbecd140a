"""RL Zoo trains and enjoys on the shipped hyperparameter files exactly as they are."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from importlib import resources

import pytest

# found, not imported: importing rl_zoo3 patches Gymnasium's TimeLimit for the
# whole process (an episode that terminates on its last step is then not also
# truncated), which would change what every later test's single envs report;
# the zoo runs in its own processes below
if importlib.util.find_spec("rl_zoo3") is None:
    pytest.skip(
        "RL Zoo is not installed: pip install 'funnelgrasp[zoo]'",
        allow_module_level=True,
    )


def _zoo(script: str, *args: str, cwd) -> str:
    """Run ``python -m rl_zoo3.<script>``; its output (the test fails on a non-zero exit)."""
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            f"rl_zoo3.{script}",
            "--gym-packages",
            "funnelgrasp",
            *args,
        ],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-4000:]
    return done.stdout


def _conf(algo: str) -> str:
    return str(resources.files("funnelgrasp.rl").joinpath(f"hyperparams/{algo}.yml"))


def test_rl_zoo_trains_and_enjoys_ppo_on_the_shipped_file(tmp_path) -> None:
    env = "UnderactuatedFingerApproach-v0"
    out = _zoo(
        "train",
        "--algo", "ppo", "--env", env, "--conf-file", _conf("ppo"),
        "-n", "2048", "--eval-freq", "1024", "--eval-episodes", "2",
        "-f", "logs", "--seed", "0",
        # a smaller run than the file's, through the zoo's own override flag
        "-params", "n_envs:2", "n_steps:64", "batch_size:64", "n_epochs:1",
        cwd=tmp_path,
    )  # fmt: skip
    assert "ActionRepeatVecEnv" in out
    assert "TensionRateVecEnv" in out
    run = tmp_path / "logs" / "ppo" / f"{env}_1"
    assert (run / f"{env}.zip").stat().st_size > 0
    assert (run / env / "vecnormalize.pkl").stat().st_size > 0

    from stable_baselines3 import PPO

    model = PPO.load(run / f"{env}.zip", device="cpu")
    # the agent acts through the wrappers: a rate in [-1, 1], the tension observed
    assert model.action_space.low.tolist() == [-1.0]
    assert model.observation_space.shape == (9,)

    shown = _zoo(
        "enjoy",
        "--algo", "ppo", "--env", env, "-f", "logs", "--exp-id", "1",
        "--no-render", "-n", "600",
        cwd=tmp_path,
    )  # fmt: skip
    assert "Episode Length 500" in shown  # 5 s of 1 ms steps, every 10th an action


def test_rl_zoo_reads_the_sac_file_and_the_bare_id(tmp_path) -> None:
    out = _zoo(
        "train",
        "--algo", "sac", "--env", "UnderactuatedFinger-v0", "--conf-file", _conf("sac"),
        "-n", "300", "--eval-freq", "-1", "-f", "logs", "--seed", "0",
        "-params", "n_envs:2", "learning_starts:100", "buffer_size:1000",
        cwd=tmp_path,
    )  # fmt: skip
    assert "TensionRateVecEnv" in out
    assert (tmp_path / "logs" / "sac" / "UnderactuatedFinger-v0_1").is_dir()
