"""The batched runner gives every episode the record it gets one at a time.

Episode by episode on fixed seeds, for every switching controller, in the
conditions the comparison runs (pushes, ten times the noise, objects outside
the ranges): the outcome, the switches (time, destination, reason), the pushes
and every metric equal, bit for bit.
"""

from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from funnelgrasp.envs.pushes import PushConfig
from funnelgrasp.experiments.batch import batchable, run_batch
from funnelgrasp.experiments.evaluate import (
    OBJECTS,
    EvaluateConfig,
    evaluate_episodes,
    make_controller,
    make_env,
    make_env_batch,
    run_episode,
)
from funnelgrasp.supervisors import FunnelSupervisor


def _one_at_a_time(
    controller: str, task: str, seeds: list[int], model: str | None = None, **condition
):
    noise = condition.get("noise_scale", 1.0)
    env = make_env(
        task,
        noise,
        condition.get("pushes", False),
        OBJECTS[condition.get("objects", "training")],
    )
    policy = make_controller(controller, model, noise)
    return [run_episode(env, policy, seed) for seed in seeds]


def _batched(
    controller: str,
    task: str,
    seeds: list[int],
    fingers: int | None = None,
    model: str | None = None,
    **condition,
):
    noise = condition.get("noise_scale", 1.0)
    batch = make_env_batch(
        task,
        fingers or len(seeds),
        noise,
        OBJECTS[condition.get("objects", "training")],
    )
    policy = make_controller(controller, model, noise)
    pushes = PushConfig() if condition.get("pushes", False) else None
    return run_batch(policy, batch, seeds, pushes=pushes)


SEEDS = [3, 11, 12, 40, 7]
CASES = [
    ("supervisor", "full", {}, SEEDS),
    # falls back from a push on 14 and 29; fails on 7 and 13
    ("supervisor", "full", {"pushes": True}, [14, 29, 7, 13, 3]),
    ("supervisor", "full", {"noise_scale": 10.0}, SEEDS),
    ("supervisor", "full", {"objects": "outside"}, SEEDS),
    ("supervisor", "approach", {}, SEEDS),
    ("events", "full", {"pushes": True}, SEEDS),
    ("events", "stabilize", {}, SEEDS),
    ("timed", "full", {}, SEEDS),
    ("approach-only", "approach", {}, SEEDS),
]


@pytest.mark.parametrize(("controller", "task", "condition", "seeds"), CASES)
def test_a_batch_gives_each_episode_its_one_at_a_time_record(
    controller: str, task: str, condition: dict, seeds: list[int]
) -> None:
    single = _one_at_a_time(controller, task, seeds, **condition)
    # every episode at once, and two fingers taking the seeds in turn
    for fingers in (len(seeds), 2):
        batched = _batched(controller, task, seeds, fingers, **condition)
        assert [r["seed"] for r in batched] == seeds
        for expected, got in zip(single, batched, strict=True):
            assert got == expected, f"seed {expected['seed']} with {fingers} fingers"
    # the cases are not trivial: they switch, and the pushed one falls back and fails
    assert any(r["switches"] for r in single)
    if condition.get("pushes") and controller == "supervisor":
        reasons = [s["reason"] for r in single for s in r["switches"]]
        assert any(reason.startswith("left") for reason in reasons), reasons
        assert not all(r["success"] for r in single)


POLICIES = Path(__file__).resolve().parents[1] / "policies"
AGENT_CASES = [
    ("ppo", "full", {}),
    ("sac", "full", {"pushes": True}),
    ("ppo", "approach", {"noise_scale": 10.0}),
    ("sac", "approach", {"objects": "outside"}),
    # the supervisor with the PPO agent in the approach's place: handovers both ways
    ("supervisor-learned", "full", {}),
    ("supervisor-learned", "full", {"pushes": True}),
]


@pytest.mark.parametrize(("controller", "task", "condition"), AGENT_CASES)
def test_a_batch_gives_each_agent_episode_its_one_at_a_time_record(
    controller: str, task: str, condition: dict
) -> None:
    """The shipped agents (rate agents acting every 10 steps) batched: the same records."""
    pytest.importorskip("stable_baselines3")
    agent = "ppo" if controller == "supervisor-learned" else controller
    model = str(POLICIES / f"{agent}-{task}" / "best_model.zip")
    seeds = SEEDS[:4]
    single = _one_at_a_time(controller, task, seeds, model, **condition)
    for fingers in (len(seeds), 3):
        batched = _batched(controller, task, seeds, fingers, model, **condition)
        for expected, got in zip(single, batched, strict=True):
            assert got == expected, f"seed {expected['seed']} with {fingers} fingers"
    # not trivial: the agents act (the episodes differ in length), and hand over
    assert len({r["duration"] for r in single}) > 1
    if controller == "supervisor-learned":
        destinations = [s["destination"] for r in single for s in r["switches"]]
        assert "learned-approach" in destinations
        assert "hold" in destinations


def test_evaluate_episodes_batches_and_keeps_seed_order_across_chunks() -> None:
    config = EvaluateConfig(controller="events", task="stabilize", episodes=5)
    seeds = [5, 6, 7, 8, 9]
    kept = evaluate_episodes(config, seeds, make_controller("events"), batch_size=2)
    assert [r["seed"] for r in kept] == seeds
    assert kept == _one_at_a_time("events", "stabilize", seeds)


def test_a_batch_stops_when_asked() -> None:
    ended: list[int] = []
    with pytest.raises(KeyboardInterrupt):
        run_batch(
            make_controller("timed"),
            make_env_batch("full", 3),
            [0, 1, 2],
            on_episode=lambda k, record: ended.append(k),
            stop=lambda: True,
        )
    assert ended == []


def test_what_the_batch_runs() -> None:
    assert batchable(make_controller("supervisor"))
    assert batchable(make_controller("approach-only"))
    if importlib.util.find_spec("stable_baselines3") is not None:
        model = str(POLICIES / "ppo-full" / "best_model.zip")
        assert batchable(make_controller("ppo", model))
        assert batchable(make_controller("supervisor-learned", model))
    assert not batchable(object())
    # a chain without the grasp's funnels runs one episode at a time
    funnels = make_controller("supervisor").funnels[:2]
    renamed = [dataclasses.replace(f, name=f"my-{f.name}") for f in funnels]
    assert not batchable(FunnelSupervisor(renamed))


def test_a_batch_refuses_a_policy_it_cannot_run() -> None:
    batch = make_env_batch("full", 2)
    with pytest.raises(ValueError, match="policy must be"):
        run_batch(object(), batch, [0, 1])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="batch must hold 1 to 1 fingers"):
        run_batch(make_controller("timed"), batch, [0])


def test_the_lent_policy_is_left_as_it_was() -> None:
    policy = make_controller("supervisor")
    before = {k: v for k, v in vars(policy).items() if not isinstance(v, np.ndarray)}
    _ = run_batch(policy, make_env_batch("full", 2), [0, 1])
    after = {k: v for k, v in vars(policy).items() if not isinstance(v, np.ndarray)}
    assert after.keys() == before.keys()
    assert policy.active == ""
    assert policy.switches == []
