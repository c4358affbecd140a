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

from funnelgrasp.controllers import GraspControllers
from funnelgrasp.envs.pushes import PushConfig
from funnelgrasp.experiments.batch import KINDS, ControllerBank, batchable, run_batch
from funnelgrasp.experiments.evaluate import (
    OBJECTS,
    EvaluateConfig,
    evaluate_episodes,
    make_controller,
    make_env,
    make_env_batch,
    run_episode,
)
from funnelgrasp.sim.closed_loop import Measurement
from funnelgrasp.supervisors import FunnelSupervisor
from funnelgrasp.tasks import OBS_FORCE_REFERENCE, OBS_TARGET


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


def test_the_banks_step_is_each_controllers_update() -> None:
    """Every kind's compiled law against its controller's ``update``, float64 for float64.

    Forty rows of random kinds, poses, forces and references for 400 samples
    of a measurement that wanders, half of them handed over to another kind
    midway (the bumpless take-over): the tensions equal, bit for bit.
    """
    plan = GraspControllers()
    rng = np.random.default_rng(3)
    n, dt = 40, 1e-3
    bank = ControllerBank(plan, n)
    obs = np.zeros((n, 16))
    obs[:, OBS_FORCE_REFERENCE] = rng.uniform(0.2, 1.5, n)
    obs[:, OBS_TARGET] = rng.uniform(0.0, 0.008, n)
    q = np.column_stack([rng.uniform(0.2, 1.0, n), rng.uniform(0.2, 1.4, n)])
    force = rng.uniform(0.0, 1.5, n)
    kinds = rng.integers(0, len(KINDS), n)
    singles = []
    for i in range(n):
        controller = plan.build(KINDS[kinds[i]], obs[i])
        controller.reset(0.0, Measurement(q[i : i + 1].copy(), force[i : i + 1].copy()))
        singles.append(controller)
    for kind in range(len(KINDS)):
        rows = np.flatnonzero(kinds == kind)
        bank.start(
            rows, kind, np.zeros(rows.size), q[rows], force[rows], obs[rows], None
        )
    for step in range(400):
        t = step * dt
        tensions = bank.update(np.arange(n), np.full(n, t), q, force)
        for i in range(n):
            measured = Measurement(q[i : i + 1].copy(), force[i : i + 1].copy())
            assert singles[i].update(t, measured)[0] == tensions[i], (step, i)
        if step == 200:  # half the rows to another kind, as a switch hands over
            for i in range(0, n, 2):
                kind = int((kinds[i] + rng.integers(1, len(KINDS))) % len(KINDS))
                measured = Measurement(q[i : i + 1].copy(), force[i : i + 1].copy())
                controller = plan.build(KINDS[kind], obs[i])
                controller.reset(t + dt, measured)
                controller.take_over(singles[i], measured)
                singles[i] = controller
                bank.start(
                    np.array([i]), kind, np.array([t + dt]), q[i : i + 1],
                    force[i : i + 1], obs[i : i + 1], None,
                )  # fmt: skip
        q = q + rng.normal(size=q.shape) * 2e-3
        force = np.abs(force + rng.normal(size=n) * 0.02)
    assert len(set(kinds.tolist())) == len(KINDS)  # every law ran
