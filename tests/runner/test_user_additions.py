"""What a user adds — a law, a funnel, a state machine, a policy — runs through the same doors.

A compiled law of one's own runs on the fast path (the same numbers alone or
among many); a plain-Python law and a Python ``decide`` run row by row, say so
when they start, and the records name them; ``evaluate`` and ``compare`` take
a policy of one's own by ``NAME=module:attribute`` and several agents of one
algorithm side by side; the old ``_decide`` keeps working, with a warning.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numba
import pytest

from funnelgrasp.controllers import kernel
from funnelgrasp.controllers.base import PIDController
from funnelgrasp.experiments.compare import CompareConfig, run_compare
from funnelgrasp.experiments.evaluate import make_env_batch
from funnelgrasp.funnels import PROPOSAL, Funnel, grasp_funnels
from funnelgrasp.runner import policy_path, run_episodes
from funnelgrasp.supervisors import EventSwitching, FunnelSupervisor, SwitchingPolicy

REPO = Path(__file__).resolve().parents[2]
SEEDS = [0, 3, 5]


@numba.njit(cache=True)
def _hold_feedback(t, q_p, q_d, v_p, v_d, force, gains, memory, model):
    error = memory[0] - force
    r_p, r_d = model[kernel.M_TENDON_P], model[kernel.M_TENDON_D]
    return (
        gains[0] * error * r_p - gains[2] * v_p,
        gains[0] * error * r_d - gains[2] * v_d,
        gains[1] * error * r_p,
        gains[1] * error * r_d,
    )


@numba.njit(cache=True)
def _hold_start(t, q_p, q_d, force, references, gains, memory, model):
    memory[0] = references[0]


def _python_feedback(t, q_p, q_d, v_p, v_d, force, gains, memory, model):
    return _hold_feedback.py_func(t, q_p, q_d, v_p, v_d, force, gains, memory, model)


def _python_start(t, q_p, q_d, force, references, gains, memory, model):
    memory[0] = references[0]


COMPILED = kernel.register_law(
    "test-press", _hold_feedback, _hold_start, gains=("k_p", "k_i", "k_d"),
    memory=("force_reference",), replace=True,
)  # fmt: skip
PYTHON = kernel.register_law(
    "test-press-python", _python_feedback, _python_start,
    gains=("k_p", "k_i", "k_d"), memory=("force_reference",), replace=True,
)  # fmt: skip


def _controller(law: kernel.Law):
    class Press(PIDController):
        def __init__(self, reference: float) -> None:
            super().__init__(None, "observer", "tendon", None, 1.0, 0.05)
            self.reference = reference

        def law_gains(self):
            return {"k_p": 1.5, "k_i": 25.0, "k_d": 0.005}

        def references(self, measurement):
            out = super().references(measurement)
            out[:, 0] = self.reference
            return out

    Press.law = law
    return Press


def _supervisor(law: kernel.Law) -> FunnelSupervisor:
    preshape, approach, hold, stabilize, manipulate = grasp_funnels()
    press = _controller(law)
    mine = Funnel(
        "mine",
        stabilize.domain,
        stabilize.goal,
        make=lambda obs, estimate: press(float(obs[3])),
        evidence={**PROPOSAL, "margin": stabilize.evidence["margin"]},
    )
    return FunnelSupervisor([preshape, approach, hold, mine, manipulate])


def _records(policy, fingers: int) -> list[dict]:
    return run_episodes(policy, make_env_batch("full", fingers), SEEDS)


def test_a_compiled_law_of_ones_own_runs_on_the_fast_path(capsys) -> None:
    supervisor = _supervisor(COMPILED)
    assert policy_path(supervisor).compiled
    one, many = _records(supervisor, 1), _records(supervisor, 3)
    assert one == many  # a row's numbers do not depend on the rows beside it
    assert all(r["path"]["compiled"] for r in one)
    assert any("mine" in [s["destination"] for s in r["switches"]] for r in one)
    assert "slow path" not in capsys.readouterr().err


def test_a_plain_python_law_runs_row_by_row_and_says_so(capsys) -> None:
    """The same law in Python: the same episodes (it is the same arithmetic in
    float64), announced at the start and recorded per episode."""
    compiled = _records(_supervisor(COMPILED), 3)
    python = _records(_supervisor(PYTHON), 3)
    assert (
        "law 'test-press-python' runs row by row in Python" in capsys.readouterr().err
    )
    for a, b in zip(compiled, python, strict=True):
        assert b["path"]["compiled"] is False
        assert b["path"]["laws"]["test-press-python"] is False
        assert (a["termination_reason"], a["duration"]) == (
            b["termination_reason"],
            b["duration"],
        )


class _MyEvents(SwitchingPolicy):
    """The event switcher's rule, written in Python."""

    def decide(self, t, estimate, measurement, active):
        if active == "":
            return "preshape", "start"
        if active == "preshape" and t >= self.controllers.preshape_time:
            return "close", "timetable"
        if active in ("preshape", "close") and estimate[3] > 0.1:
            return "hold", "touch measured"
        if active == "hold" and estimate[8] > 0.5:
            return "stabilize", "the task confirms the touch"
        if active in ("hold", "stabilize") and estimate[7] > 0.5:
            return "manipulate", "the task asks for manipulation"
        return None


def test_a_state_machine_in_python_is_the_compiled_one_row_by_row(capsys) -> None:
    """A ``decide`` of one's own that says what the event switcher says: the same
    records (the touch confirmed on the way into contact), its rule recorded as Python."""
    mine = _records(_MyEvents(), 3)
    assert "_MyEvents's rule runs row by row in Python" in capsys.readouterr().err
    events = _records(EventSwitching(), 3)
    for a, b in zip(events, mine, strict=True):
        assert {k: v for k, v in a.items() if k != "path"} == {
            k: v for k, v in b.items() if k != "path"
        }
        assert b["path"]["rule"] == "_MyEvents.decide"
        assert b["path"]["compiled"] is False


def test_the_old_decide_hook_warns_and_keeps_working() -> None:
    class Old(SwitchingPolicy):
        def _decide(self, estimate, measurement):
            if self.active == "":
                return "preshape", "start"
            if self.active == "preshape" and self.time >= 0.4:
                return "close", "timetable"
            return None

    with pytest.warns(DeprecationWarning, match=r"_decide is deprecated.*decide\("):
        old = Old()
    (record,) = run_episodes(old, make_env_batch("approach", 1), [0], quiet=True)
    assert [s["destination"] for s in record["switches"]] == ["preshape", "close"]
    assert record["switches"][1]["time"] == pytest.approx(0.4)


MODULE = '''
import numpy as np

class Hold:
    """A policy of its own: a constant tension."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.array([0.5], dtype=np.float32), state


def make(settings):
    assert settings.task == "approach"
    return Hold()
'''


def test_evaluate_takes_a_policy_of_ones_own_by_name(tmp_path) -> None:
    module = tmp_path / "mine.py"
    module.write_text(MODULE)
    out = tmp_path / "evaluate"
    done = subprocess.run(
        [
            sys.executable, "-m", "funnelgrasp.cli", "evaluate", "--task", "approach",
            "--policy", f"holding={module}:make", "--episodes", "2", "--out", str(out),
            "--no-progress",
        ],
        capture_output=True, text=True, check=False, cwd=REPO,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    report = json.loads((out / "evaluate.json").read_text())
    assert report["controller"] == "holding"
    assert report["paths"] == {"compiled": 0, "python": 2, "laws": {}}
    assert "one episode at a time" in done.stderr
    refused = subprocess.run(
        [sys.executable, "-m", "funnelgrasp.cli", "evaluate", "--policy", "nothing",
         "--out", str(tmp_path / "x")],
        capture_output=True, text=True, check=False, cwd=REPO,
    )  # fmt: skip
    assert refused.returncode == 2
    assert "policy must be NAME=module:attribute" in refused.stderr


def test_compare_runs_policies_of_ones_own_and_agents_side_by_side(tmp_path) -> None:
    """Two PPO agents each in a row named by its model, a user's policy beside them,
    its factory found in the pool's worker processes."""
    pytest.importorskip("stable_baselines3")
    module = tmp_path / "mine.py"
    module.write_text(MODULE)
    policies = REPO / "policies" / "ppo-approach"
    config = CompareConfig(
        task="approach",
        episodes=2,
        conditions=("default",),
        models={"ppo": [str(policies / "best_model.zip"), str(policies / "model.zip")]},
        policies={"holding": f"{module}:make"},
        jobs=2,
    )
    result = run_compare(config, tmp_path / "compare")
    rows = list(result["table"]["default"])
    assert rows == [
        "supervisor", "ppo ppo-approach/best_model", "ppo ppo-approach/model",
        "holding", "events", "timed", "approach-only",
    ]  # fmt: skip
    assert (tmp_path / "compare" / "default" / "ppo-ppo-approach-model").is_dir()
    assert set(result["learning_curves"]) == set(rows[1:3])
    with pytest.raises(ValueError, match="distinct names"):
        CompareConfig(policies={"events": f"{module}:make"})
