"""The runner gives every episode the record a plain Gymnasium loop gives it.

Episode by episode on fixed seeds, for every switching controller and the
shipped agents, in the conditions the comparison runs (pushes, ten times the
noise, objects outside the ranges): a ``gym.make`` env stepped with the
policy's own ``predict`` (one observation at a time, the metrics summed here
from ``info``) against the runner with every episode at once and with two
fingers taking the seeds in turn. The outcome, the switches (time,
destination, reason), the pushes and every metric equal, bit for bit: a row's
numbers do not depend on the rows beside it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from funnelgrasp.controllers import GraspControllers
from funnelgrasp.controllers.bank import ControllerBank
from funnelgrasp.envs.pushes import PushConfig
from funnelgrasp.experiments.evaluate import (
    OBJECTS,
    EvaluateConfig,
    evaluate_episodes,
    make_controller,
    make_env,
    make_env_batch,
)
from funnelgrasp.runner import STEADY_WINDOW, episode_record, policy_path, run_episodes
from funnelgrasp.sim.closed_loop import Measurement
from funnelgrasp.supervisors import FunnelSupervisor
from funnelgrasp.tasks import OBS_FORCE_REFERENCE, OBS_TARGET

KINDS = GraspControllers.NAMES


def _gym_episode(env: Any, policy: Any, seed: int) -> dict[str, Any]:
    """One episode as a Gymnasium user runs it: ``predict`` and ``step`` in a loop."""
    obs, info = env.reset(seed=seed)
    bound = float(env.action_space.high.max())
    control_dt = float(env.unwrapped.dt)
    touch_force = env.unwrapped.batch.limits.touch_force
    reference, target = float(obs[OBS_FORCE_REFERENCE]), float(obs[OBS_TARGET])
    contact_at, peak, effort, errors, start = None, 0.0, 0.0, [], True
    while True:
        action, _ = policy.predict(obs, episode_start=start, deterministic=True)
        start = False
        obs, _, terminated, truncated, info = env.step(action)
        force = float(info["contact_force"])
        if contact_at is None and force > touch_force:
            contact_at = float(info["time"])
        peak = max(peak, force)
        scaled = np.asarray(info["action"], dtype=np.float64) / bound
        effort += float(np.sum(scaled * scaled)) * control_dt
        if info["phase"] == "stabilize":
            errors.append(abs(force - reference))
        if terminated or truncated:
            break
    window = max(1, round(STEADY_WINDOW / control_dt))
    return episode_record(
        seed=seed,
        termination_reason=info["termination_reason"],
        phase=info.get("phase", "free"),
        active=getattr(policy, "active", ""),
        duration=float(info["time"]),
        time_to_contact=contact_at,
        peak_force=peak,
        force_reference=reference,
        steady_force_error=float(np.mean(errors[-window:])) if errors else None,
        manipulation_error=abs(float(info["object_position"]) - target)
        if env.unwrapped.task in ("manipulate", "full")
        else None,
        control_effort=effort,
        switches=policy.switch_log() if hasattr(policy, "switch_log") else [],
        pushes=list(getattr(env, "pushes", [])),
    )


def _one_at_a_time(controller, task, seeds, model=None, **condition):
    noise = condition.get("noise_scale", 1.0)
    env = make_env(
        task,
        noise,
        condition.get("pushes", False),
        OBJECTS[condition.get("objects", "training")],
    )
    objects = condition.get("objects", "training")
    policy = make_controller(controller, model, noise, objects=objects)
    return [_gym_episode(env, policy, seed) for seed in seeds]


def _batched(controller, task, seeds, fingers=None, model=None, **condition):
    noise = condition.get("noise_scale", 1.0)
    batch = make_env_batch(
        task,
        fingers or len(seeds),
        noise,
        OBJECTS[condition.get("objects", "training")],
    )
    objects = condition.get("objects", "training")
    policy = make_controller(controller, model, noise, objects=objects)
    pushes = PushConfig() if condition.get("pushes", False) else None
    return run_episodes(policy, batch, seeds, pushes=pushes)


def _assert_same(single, batched, fingers) -> None:
    for expected, got in zip(single, batched, strict=True):
        got = {k: v for k, v in got.items() if k != "path"}
        expected = {k: v for k, v in expected.items() if k != "path"}
        assert got == expected, f"seed {expected['seed']} with {fingers} fingers"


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
def test_the_runner_gives_each_episode_its_gym_loop_record(
    controller: str, task: str, condition: dict, seeds: list[int]
) -> None:
    single = _one_at_a_time(controller, task, seeds, **condition)
    # every episode at once, and two fingers taking the seeds in turn
    for fingers in (len(seeds), 2):
        batched = _batched(controller, task, seeds, fingers, **condition)
        assert [r["seed"] for r in batched] == seeds
        _assert_same(single, batched, fingers)
        assert all(r["path"]["compiled"] for r in batched)
    # the cases are not trivial: they switch, and the pushed one falls back and fails
    assert any(r["switches"] for r in single)
    if condition.get("pushes") and controller == "supervisor":
        reasons = [s["reason"] for r in single for s in r["switches"]]
        assert any(reason.startswith("left") for reason in reasons), reasons
        assert not all(r["success"] for r in single)


POLICIES = Path(__file__).resolve().parents[2] / "policies"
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
def test_the_runner_gives_each_agent_episode_its_gym_loop_record(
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
        _assert_same(single, batched, fingers)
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
    _assert_same(_one_at_a_time("events", "stabilize", seeds), kept, 2)


def test_a_run_stops_when_asked() -> None:
    ended: list[int] = []
    with pytest.raises(KeyboardInterrupt):
        run_episodes(
            make_controller("timed"),
            make_env_batch("full", 3),
            [0, 1, 2],
            on_episode=lambda k, record: ended.append(k),
            stop=lambda: True,
        )
    assert ended == []


def test_how_the_runner_runs_each_policy() -> None:
    """Every switching policy batched and compiled, a user's chain of the grasp's
    controllers too; an agent batched; a bare ``predict`` one episode at a time."""
    for name in ("supervisor", "events", "timed", "approach-only"):
        path = policy_path(make_controller(name))
        assert (path.kind, path.compiled, path.slow) == ("rows", True, ())
    funnels = make_controller("supervisor").funnels
    renamed = [dataclasses.replace(f, name=f"my-{f.name}") for f in funnels]
    path = policy_path(FunnelSupervisor(renamed))
    assert (path.kind, path.compiled) == ("rows", True)
    assert path.laws == {"approach": True, "force": True, "manipulation": True}

    class Bare:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.array([1.0], dtype=np.float32), state

    assert policy_path(Bare()).kind == "single"
    with pytest.raises(ValueError, match="policy must have SB3's predict"):
        policy_path(object())
    if (POLICIES / "ppo-full").is_dir():
        pytest.importorskip("stable_baselines3")
        model = str(POLICIES / "ppo-full" / "best_model.zip")
        assert policy_path(make_controller("ppo", model)).kind == "rows"
        assert policy_path(make_controller("supervisor-learned", model)).batched


def test_a_bare_predict_runs_one_episode_at_a_time_and_says_so(capsys) -> None:
    class Holding:
        """A policy of its own: a constant tension, no runtime."""

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.array([0.5], dtype=np.float32), state

    with pytest.raises(ValueError, match="batch must hold 1 finger"):
        run_episodes(Holding(), make_env_batch("approach", 2), [0, 1])
    records = run_episodes(Holding(), make_env_batch("approach", 1), [0, 1])
    assert [r["seed"] for r in records] == [0, 1]
    assert records[0]["path"] == {"kind": "single", "compiled": False, "laws": {}}
    assert "one episode at a time" in capsys.readouterr().err


def test_a_batch_that_does_not_fit_is_refused() -> None:
    with pytest.raises(ValueError, match="batch must hold 1 to 1 fingers"):
        run_episodes(make_controller("timed"), make_env_batch("full", 2), [0])


def test_the_policy_is_left_as_it_was() -> None:
    policy = make_controller("supervisor")
    _ = run_episodes(policy, make_env_batch("full", 2), [0, 1])
    assert policy.active == ""
    assert policy.switches == []


def test_the_banks_rows_are_each_controllers_update() -> None:
    """Every kind's compiled law in a bank of 40 rows against its controller's own ``update``.

    Forty rows of random kinds, poses, forces and references for 400 samples
    of a measurement that wanders, half of them handed over to another kind
    midway (the bumpless take-over): the tensions equal, bit for bit, though
    each controller computes its one row alone.
    """
    plan = GraspControllers()
    rng = np.random.default_rng(3)
    n, dt = 40, 1e-3
    bank = ControllerBank(plan.params, n)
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
    built = [plan.build(KINDS[k], obs[i]) for i, k in enumerate(kinds)]
    bank.begin(np.arange(n), np.zeros(n), q, force, built)
    for step in range(400):
        t = step * dt
        tensions = bank.act(np.arange(n), np.full(n, t), obs, q, force)[:, 0]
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
                bank.begin(
                    np.array([i]), np.array([t + dt]), q[i : i + 1],
                    force[i : i + 1], [plan.build(KINDS[kind], obs[i])],
                )  # fmt: skip
        q = q + rng.normal(size=q.shape) * 2e-3
        force = np.abs(force + rng.normal(size=n) * 0.02)
    assert len(set(kinds.tolist())) == len(KINDS)  # every law ran
