"""SB3 training: a short run completes and saves everything; the same seed trains the same agent."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO

from funnelgrasp.cli import main
from funnelgrasp.rl import TrainConfig, load_hyperparams, train


def _short(seed: int = 0, algo: str = "ppo") -> TrainConfig:
    return TrainConfig(
        algo,
        "approach",
        timesteps=2048,
        seed=seed,
        n_envs=4,
        eval_freq=2048,
        eval_episodes=2,
        progress=False,
    )


def test_a_short_run_saves_model_normalisation_config_and_curve(tmp_path) -> None:
    argv = [
        "train",
        "--algo",
        "ppo",
        "--task",
        "approach",
        "--timesteps",
        "2048",
        "--seed",
        "3",
        "--n-envs",
        "4",
        "--eval-freq",
        "1024",
        "--eval-episodes",
        "2",
        "--checkpoints",
        "1024",
        "--no-progress",
        "--out",
        str(tmp_path),
        "--hyperparams",
        "n_epochs=2",
        "vec_env_wrapper.ActionRepeatVecEnv.repeat=5",
    ]
    assert main(argv) == 0
    for name in (
        "model.zip",
        "vecnormalize.json",
        "config.yaml",
        "evaluations.npz",
        "best_model.zip",
        "best_vecnormalize.json",
        "progress.csv",
    ):
        assert (tmp_path / name).stat().st_size > 0, name
    checkpoints = sorted((tmp_path / "checkpoints").glob("ppo_*_steps.zip"))
    assert checkpoints
    # a checkpoint loads like the run's model: its normalisation and config beside it
    from funnelgrasp.rl import SB3Policy

    policy = SB3Policy.load(checkpoints[0])
    assert policy.task == "approach"
    assert policy.normalization is not None
    config = yaml.safe_load((tmp_path / "config.yaml").read_text())
    assert config["run"]["seed"] == 3
    assert config["env_kwargs"]["task"] == "approach"
    assert config["action_repeat"] == 5  # overridden
    assert config["hyperparams"]["n_epochs"] == 2  # overridden
    assert config["timesteps"] == 2048
    assert config["hyperparams"]["n_steps"] == 256  # the YAML's, resolved
    assert config["tension_rate"] == 20.0
    curve = json.loads((tmp_path / "learning_curve.json").read_text())
    assert curve["eval_timesteps"] == [1024, 2048]
    assert len(curve["mean_return"]) == len(curve["success_rate"]) == 2
    model = PPO.load(tmp_path / "model.zip")
    assert model.action_space.low.tolist() == [-1.0]  # actions rescaled to [-1, 1]


def test_evaluations_scale_with_the_budget() -> None:
    """Without --eval-freq a run evaluates about ten times, however short."""
    from funnelgrasp.rl.train import EVAL_FREQ, evaluation_interval

    assert evaluation_interval(None, 20_000) == 2_000
    assert evaluation_interval(None, 10**7) == EVAL_FREQ
    assert evaluation_interval(None, 5) == 1
    assert evaluation_interval(700, 20_000) == 700


def test_the_same_seed_trains_the_same_agent(tmp_path) -> None:
    parameters = []
    for run in ("a", "b", "c"):
        train(_short(seed=1 if run != "c" else 2), tmp_path / run)
        policy = PPO.load(tmp_path / run / "model.zip").policy.state_dict()
        parameters.append(np.concatenate([v.numpy().ravel() for v in policy.values()]))
    np.testing.assert_array_equal(parameters[0], parameters[1])
    assert not np.array_equal(parameters[0], parameters[2])  # the seed matters


def test_hyperparams_follow_rl_zoo_and_bad_names_are_refused() -> None:
    for algo in ("ppo", "sac"):
        for task in ("approach", "full"):
            entry = load_hyperparams(algo, task)
            assert {
                "n_envs",
                "n_timesteps",
                "policy",
                "normalize",
                "env_kwargs",
            } <= set(entry)
            assert "task" not in entry["env_kwargs"]  # the id says which
    with pytest.raises(ValueError, match="algo must be one of"):
        load_hyperparams("dqn", "full")
    with pytest.raises(ValueError, match="task must be one of"):
        load_hyperparams("ppo", "stabilize")
    with pytest.raises(ValueError, match="timesteps"):
        TrainConfig(timesteps=0)
    assert load_hyperparams("ppo", "full", {"policy_kwargs.net_arch": [8]})[
        "policy_kwargs"
    ]["net_arch"] == [8]
    with pytest.raises(ValueError, match="must reach into mappings or wrapper lists"):
        load_hyperparams("ppo", "full", {"gamma.x": 1})
    # a dotted key reaches a wrapper's keywords by its class name; None removes it
    entry = load_hyperparams(
        "ppo",
        "full",
        {
            "vec_env_wrapper.TensionRateVecEnv.max_rate": 5.0,
            "vec_env_wrapper.ActionRepeatVecEnv": None,
        },
    )
    assert entry["vec_env_wrapper"] == [
        {"funnelgrasp.rl.rate.TensionRateVecEnv": {"max_rate": 5.0}}
    ]
    with pytest.raises(ValueError, match="must name a wrapper of the list"):
        load_hyperparams("ppo", "full", {"vec_env_wrapper.FrameStack.n": 2})


def test_only_the_wrappers_the_evaluation_reproduces_are_trained() -> None:
    from funnelgrasp.rl import make_vec_env

    kwargs = {"task": "approach"}
    with pytest.raises(ValueError, match="vec_env_wrapper must list some of"):
        make_vec_env(
            kwargs,
            1,
            0,
            vec_env_wrapper=["stable_baselines3.common.vec_env.VecFrameStack"],
        )
    with pytest.raises(ValueError, match="in that order"):
        make_vec_env(
            kwargs,
            1,
            0,
            vec_env_wrapper=[
                {"funnelgrasp.rl.rate.TensionRateVecEnv": {"max_rate": 20.0}},
                {"funnelgrasp.rl.rate.ActionRepeatVecEnv": {"repeat": 10}},
            ],
        )
