"""Shipped SB3 policies: they load, act in physical units and evaluate deterministically."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("stable_baselines3")

from funnelgrasp.cli import main
from funnelgrasp.envs.sb3 import rescale_action
from funnelgrasp.experiments.evaluate import EvaluateConfig, make_env, run_evaluate
from funnelgrasp.rl import SB3Policy, TrainConfig, make_vec_env, train

POLICIES = Path(__file__).resolve().parents[2] / "policies"
SHIPPED = [f"{algo}-{task}" for task in ("approach", "full") for algo in ("ppo", "sac")]


@pytest.mark.parametrize("name", SHIPPED)
def test_a_shipped_policy_is_small_and_has_its_config_and_log(name) -> None:
    folder = POLICIES / name
    for model in ("best_model.zip", "model.zip"):
        assert (folder / model).stat().st_size < 1_000_000
    config = yaml.safe_load((folder / "config.yaml").read_text())
    algo, task = name.split("-")
    assert config["run"]["algo"] == algo
    assert config["env_kwargs"]["task"] == task
    curve = json.loads((folder / "learning_curve.json").read_text())
    assert curve["timesteps"] == config["timesteps"]
    assert len(curve["eval_timesteps"]) == len(curve["success_rate"]) > 0
    assert curve["best"]["success_rate"] == max(curve["success_rate"])
    assert (folder / "progress.csv").stat().st_size > 0  # SB3's training log


@pytest.mark.parametrize("name", SHIPPED)
def test_a_shipped_policy_loads_and_evaluates_deterministically(name, tmp_path) -> None:
    algo, task = name.split("-")
    shipped = str(POLICIES / name / "best_model.zip")
    config = EvaluateConfig(
        controller=algo, task=task, episodes=2, seed=7, model=shipped
    )
    first = run_evaluate(config, tmp_path / "a")
    second = run_evaluate(config, tmp_path / "b")
    assert first["per_episode"] == second["per_episode"]
    # an episode does not depend on the one before it (one policy, both episodes)
    alone = run_evaluate(
        EvaluateConfig(controller=algo, task=task, episodes=1, seed=8, model=shipped),
        tmp_path / "c",
    )
    assert alone["per_episode"][0] == first["per_episode"][1]
    policy = SB3Policy.load(shipped)
    assert policy.hold == 10  # acts every 10 ms
    assert policy.rate is not None
    assert policy.task == task
    assert policy.algo == algo


@pytest.fixture(scope="module")
def short_run(tmp_path_factory) -> Path:
    """One short PPO run, trained once for the module's tests (they only read it)."""
    out = tmp_path_factory.mktemp("short_run")
    train(
        TrainConfig(
            "ppo",
            "approach",
            timesteps=1024,
            seed=0,
            n_envs=4,
            eval_freq=1024,
            eval_episodes=2,
            progress=False,
        ),
        out,
    )
    return out


def test_the_policy_maps_its_unit_action_onto_the_tension_bounds_and_holds_it(
    short_run,
) -> None:
    np.testing.assert_array_equal(
        rescale_action(np.array([-1.0, 0.0, 1.0, 3.0]), 0.0, 10.0), [0, 5, 10, 10]
    )
    policy = SB3Policy.load(short_run)
    config = yaml.safe_load((short_run / "config.yaml").read_text())
    assert policy.hold == config["action_repeat"]
    rng = np.random.default_rng(0)
    actions = []
    for step in range(3 * policy.hold):
        obs = rng.uniform(-1, 1, 8).astype(np.float32)
        action, _ = policy.predict(obs, episode_start=step == 0)
        assert 0.0 <= action[0] <= 10.0
        actions.append(float(action[0]))
    held = np.asarray(actions).reshape(3, policy.hold)
    assert np.all(held == held[:, :1])  # one decision per hold
    # a new episode decides at once
    first, _ = policy.predict(np.zeros(8, np.float32), episode_start=True)
    assert policy.steps_since_decision == 1
    assert first.shape == (1,)


def test_the_policy_on_the_1_khz_env_does_what_its_training_env_did(short_run) -> None:
    """Noise-free, the same seed: the same tension every 10 ms, the same observations."""
    policy = SB3Policy.load(short_run)
    config = yaml.safe_load((short_run / "config.yaml").read_text())
    assert (policy.hold, config["tension_rate"]) == (10, 20.0)
    venv = make_vec_env(
        config["env_kwargs"],
        1,
        seed=5,
        noise_scale=0.0,
        vec_env_wrapper=config["vec_env_wrapper"],
    )
    finger = venv.venv.venv.venv  # VecMonitor > TensionRate > ActionRepeat > finger
    obs = venv.reset()
    trained = []
    for _ in range(40):
        unit, _ = policy.model.predict(
            policy.normalization.normalize_obs(obs), deterministic=True
        )
        obs, _, done, _ = venv.step(unit)
        trained.append((finger.batch.applied_action[0, 0], obs[0, :-1]))
        assert not done[0]
    env = make_env("approach", noise_scale=0.0)
    obs, _ = env.reset(seed=5)
    for step in range(400):
        action, _ = policy.predict(obs, episode_start=step == 0)
        obs, *_ = env.step(action)
        if step % 10 == 9:
            tension, observed = trained[step // 10]
            assert action[0] == pytest.approx(tension, abs=1e-6)
            np.testing.assert_allclose(obs, observed, atol=1e-6)
    # each decision moves the tension by at most 20 N/s for 10 ms
    steps = np.diff([0.0, *(t for t, _ in trained)])
    assert np.all(np.abs(steps) <= 0.2 + 1e-9)
    assert np.any(steps != 0)


def test_a_model_of_the_wrong_algorithm_or_task_is_refused(short_run, tmp_path) -> None:
    run = short_run
    with pytest.raises(ValueError, match="trained with 'ppo', not 'sac'"):
        SB3Policy.load(run, algo="sac")
    with pytest.raises(ValueError, match="task must be the one the policy was trained"):
        run_evaluate(
            EvaluateConfig(controller="ppo", task="full", episodes=1, model=str(run)),
            tmp_path / "e",
        )
    with pytest.raises(ValueError, match="model must be given"):
        EvaluateConfig(controller="ppo")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        SB3Policy.load(tmp_path / "nowhere")


def test_evaluate_and_compare_run_a_trained_agent(
    short_run, tmp_path, capsys, mplcleanup
) -> None:
    run = str(short_run)
    argv = [
        "evaluate",
        "--controller",
        "ppo",
        "--model",
        run,
        "--task",
        "approach",
        "--episodes",
        "2",
        "--objects",
        "outside",
        "--out",
        str(tmp_path / "e"),
    ]
    assert main(argv) == 0
    report = json.loads((tmp_path / "e" / "evaluate.json").read_text())
    assert report["controller"] == "ppo"
    assert report["config"]["model"] == run
    assert report["config"]["object_ranges"]["contact_stiffness"] == [5e4, 1e5]
    argv = [
        "compare",
        "--task",
        "approach",
        "--ppo",
        run,
        "--episodes",
        "2",
        "--conditions",
        "default",
        "outside",
        "--jobs",
        "1",
        "--out",
        str(tmp_path / "c"),
    ]
    assert main(argv) == 0
    result = json.loads((tmp_path / "c" / "compare.json").read_text())
    assert list(result["table"]) == ["default", "outside"]
    assert list(result["table"]["default"]) == [
        "supervisor",
        "ppo",
        "events",
        "timed",
        "approach-only",
    ]
    # every failing episode has its cause, and the table lists them
    for row in result["table"]["default"].values():
        failing = sum(len(seeds) for seeds in row["failures"].values())
        assert failing == 2 - row["termination_reasons"].get("success", 0)
    table = (tmp_path / "c" / "compare.md").read_text()
    assert "| condition | controller | failures: cause (count) |" in table
    assert "| condition | seed | the supervisor's end |" in table
    # the tables are rendered again from compare.json alone, the same
    (tmp_path / "c" / "compare.md").unlink()
    assert main(["compare", "--render", "--out", str(tmp_path / "c")]) == 0
    assert (tmp_path / "c" / "compare.md").read_text() == table
    # the compare's cell is the evaluation's: same seeds, same protocol
    ppo_outside = json.loads((tmp_path / "c/outside/ppo/evaluate.json").read_text())
    assert ppo_outside["per_episode"] == report["per_episode"]
    for name in ("compare.md", "compare.png", "learning_curves.png"):
        assert (tmp_path / "c" / name).stat().st_size > 0
    assert "| supervisor |" in capsys.readouterr().out


@pytest.mark.parametrize("agent", ["ppo-full/best_model", "sac-full/best_model"])
def test_the_agents_rows_act_as_sb3s_predict_of_one_observation(agent) -> None:
    """``unit_actions`` asks each row alone: SB3's ``predict`` of that observation, bit for bit.

    (A batch through ``predict`` rounds apart in the last float32 bit on some
    rows: the reason each row is asked alone.)
    """
    policy = SB3Policy.load(POLICIES / f"{agent}.zip")
    rng = np.random.default_rng(5)
    rows = rng.normal(size=(64, policy.model.observation_space.shape[0]))
    rows = rows.astype(np.float32) * 2.0
    one_by_one = np.array(
        [policy.model.predict(row, deterministic=True)[0] for row in rows]
    )
    np.testing.assert_array_equal(policy.unit_actions(rows), one_by_one)


def test_an_evaluation_of_an_agent_takes_its_task_from_the_model() -> None:
    """``evaluate --controller ppo --model M`` without ``--task``: the agent's own task."""
    from funnelgrasp.experiments.evaluate import EvaluateConfig

    approach = str(POLICIES / "ppo-approach" / "best_model.zip")
    assert EvaluateConfig(controller="ppo", model=approach).task == "approach"
    assert EvaluateConfig(controller="ppo", model=approach, task="full").task == "full"
    assert EvaluateConfig().task == "full"
