"""The README's headline figures, each rerun by the command beside it (``pytest -m expensive``).

The seeds are fixed, so each figure is reproduced exactly on this code; a
change that moves one fails here. About ten minutes on two cores, so CI leaves
them out (``-m "not expensive"``).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from funnelgrasp.cli import main

pytestmark = pytest.mark.expensive


def _run(tmp_path, *argv: str) -> dict:
    assert main([*argv, "--out", str(tmp_path)]) in (0, 1)
    name = {"evaluate": "evaluate.json", "doa": "doa.json", "funnels": "funnels.json"}
    return json.loads((tmp_path / name[argv[0]]).read_text())


def _full_task_success(tmp_path, *controller: str) -> float:
    """``funnelgrasp evaluate ... --task full --episodes 200 --seed 0``: the success rate."""
    argv = ("--task", "full", "--episodes", "200", "--seed", "0")
    return _run(tmp_path, "evaluate", "--controller", *controller, *argv)[
        "success_rate"
    ]


@pytest.mark.parametrize(
    ("extra", "success"),
    [((), 0.970), (("--pushes",), 0.925), (("--noise-scale", "10"), 0.520)],
)
def test_the_supervisors_success_on_the_full_task(tmp_path, extra, success):
    """README, "Evaluation and the baselines": 97.0 %, 92.5 % with pushes, 52.0 % at 10× noise."""
    rate = _full_task_success(tmp_path, "supervisor", *extra)
    assert rate == pytest.approx(success, abs=1e-9)


def test_the_shipped_ppo_agent_on_the_full_task(tmp_path):
    """README, "The comparison": PPO 65.0 % on the full task, default conditions."""
    model = ("--model", "policies/ppo-full/best_model.zip")
    rate = _full_task_success(tmp_path, "ppo", *model)
    assert rate == pytest.approx(0.650, abs=1e-9)


def test_the_approach_domain_grows_with_the_observer_gain(tmp_path):
    """README, "Funnels": full-state radius 96.6 → 170, observer-error radius 132 → 459."""
    report = _run(
        tmp_path,
        "doa",
        "--loop",
        "approach",
        "--kod",
        "20,50,100,200,500,1000,2000",
        "--samples",
        "100",
        "--seed",
        "0",
    )
    full = [row["radius_full"] for row in report["sweep"]]
    observer = [row["radius_observer"] for row in report["sweep"]]
    np.testing.assert_allclose(full, [96.6, 96.6, 96.6, 96.6, 110, 121, 170], rtol=5e-3)
    np.testing.assert_allclose(observer, [132, 132, 144, 164, 211, 304, 459], rtol=5e-3)
    assert np.all(np.diff(observer) >= 0)


def test_every_grasp_funnel_reaches_its_goal_from_its_domain(tmp_path):
    """README, "The funnel supervisor": 100 / 100 starts per funnel, composition verified."""
    report = _run(tmp_path, "funnels", "--samples", "100", "--seed", "0")
    assert report["verify"]["ok"]
    for name, domain in report["domains"].items():
        assert domain["reached"] == domain["samples"] == 100, name


def test_the_observer_beats_numerical_differentiation_in_fig2(tmp_path):
    """README, Fig. 2: at 100 kHz and a = 0.01 rad, ≥ 100× on the velocity, ≥ 3× on the torque."""
    from funnelgrasp.experiments.fig2 import Fig2Config, write_fig2

    report = write_fig2(Fig2Config(), tmp_path)
    observer, numdiff = report["methods"]["observer"], report["methods"]["numdiff"]
    velocity = np.divide(numdiff["rms_velocity_error"], observer["rms_velocity_error"])
    torque = np.divide(numdiff["rms_torque"], observer["rms_torque"])
    assert np.all(velocity >= 100)
    assert np.all(torque >= 3)
