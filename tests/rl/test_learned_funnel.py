"""An SB3 agent as a funnel: composed by the supervisor, entered bumplessly, measured."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("stable_baselines3")

from funnelgrasp.experiments.evaluate import make_env
from funnelgrasp.funnels import MissingEvidence
from funnelgrasp.rl.funnel import (
    LEARNED_NAME,
    LearnedController,
    learned_evidence_path,
    load_learned_chain,
)
from funnelgrasp.supervisors import FunnelSupervisor

MODEL = "policies/ppo-approach/best_model.zip"


def test_the_supervisor_runs_the_agent_in_the_approach_place_bumplessly() -> None:
    supervisor = FunnelSupervisor(load_learned_chain(MODEL))
    env = make_env("full")
    obs, _ = env.reset(seed=0)
    start, tensions, names = True, [], []
    for _ in range(3000):
        action, _ = supervisor.predict(obs, episode_start=start)
        start = False
        tensions.append(float(action[0]))
        names.append(supervisor.active)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    assert LEARNED_NAME in names
    entered = names.index(LEARNED_NAME)
    # the agent commands tension rates: its first tension is the one held before
    # it, moved by at most one step of its rate (20 N/s over 10 ms)
    assert abs(tensions[entered] - tensions[entered - 1]) <= 0.2 + 1e-6
    assert all(0.0 <= t <= 10.0 for t in tensions)
    # while it runs, its controller is the agent (with an observer for the estimate)
    supervisor.reset()
    obs, _ = env.reset(seed=0)
    start = True
    for _ in range(entered + 1):
        action, _ = supervisor.predict(obs, episode_start=start)
        start = False
        obs, *_ = env.step(action)
    assert supervisor.active == LEARNED_NAME
    assert isinstance(supervisor.controller, LearnedController)
    assert supervisor.controller.estimator.velocity.shape == (1, 2)


def test_the_agent_is_measured_like_the_designed_funnels() -> None:
    """Its stored evidence: the approach's boxes, starts and outcomes, bounds from them."""
    record = json.loads(learned_evidence_path(MODEL, 1.0).read_text())
    stored = record["funnels"][LEARNED_NAME]
    outcomes = [s["outcome"] for s in stored["starts"]]
    assert stored["status"] == "measured"
    assert stored["samples"] == len(outcomes) == 100
    assert stored["reached"] == outcomes.count("reached")
    assert record["verify"]["ok"]
    chain = load_learned_chain(MODEL)
    assert chain[1].name == LEARNED_NAME
    assert chain[1].evidence["reached"] == stored["reached"]
    assert chain[1].domain.as_dict() == chain[1].evidence["domain"]


def test_an_unmeasured_setting_is_refused() -> None:
    with pytest.raises(
        MissingEvidence, match=r"funnelgrasp funnels --learned .* --store"
    ):
        load_learned_chain(MODEL, noise_scale=3.0)
