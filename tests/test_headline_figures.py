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

#: the README's success rates of the event switcher and PPO on the full task
EVENTS_FULL = 0.980
PPO_FULL = 0.650


def _run(tmp_path, *argv: str) -> dict:
    tmp_path.mkdir(parents=True, exist_ok=True)
    assert main([*argv, "--out", str(tmp_path)]) in (0, 1)
    name = {
        "evaluate": "evaluate.json",
        "doa": "doa.json",
        "funnels": "funnels.json",
        "certify": "certify.json",
    }
    return json.loads((tmp_path / name[argv[0]]).read_text())


def _evaluate(tmp_path, *argv: str) -> dict:
    """``funnelgrasp evaluate ... --episodes 200 --seed 0``: the report."""
    return _run(tmp_path, "evaluate", *argv, "--episodes", "200", "--seed", "0")


def _failures(report: dict) -> dict[str, list[int]]:
    """The failing seeds by cause."""
    failures: dict[str, list[int]] = {}
    for episode in report["per_episode"]:
        if not episode["success"]:
            failures.setdefault(episode["cause"], []).append(episode["seed"])
    return failures


SLID_OFF = "joint limit in stabilize (stabilize running)"
HELD_SHORT = "out of time in manipulate (manipulate running)"
EARLY_IMPACT = "impact in approach (hold running)"


@pytest.mark.parametrize(
    ("argv", "failures"),
    [
        (("--task", "full"), {SLID_OFF: [92, 110, 170]}),
        (
            ("--task", "full", "--pushes"),
            {SLID_OFF: [7, 13, 23, 92, 98, 110, 147, 170], HELD_SHORT: [82]},
        ),
        (("--task", "full", "--objects", "outside"), {}),
        (
            ("--task", "full", "--noise-scale", "10"),
            {
                HELD_SHORT: [17, 19, 56, 58, 68, 75, 117, 129, 144, 168, 185],
                SLID_OFF: [66, 92, 110, 170],
                EARLY_IMPACT: [49],
            },
        ),
        (("--task", "approach"), {}),
        (("--task", "approach", "--objects", "outside"), {}),
        (("--task", "approach", "--noise-scale", "10"), {}),
    ],
)
def test_the_supervisors_failing_seeds(tmp_path, argv, failures):
    """README, "The comparison": every failing seed of the supervisor's cells, by
    cause (98.5 %, 95.5 % with pushes, 100 % outside, 92.0 % at ten times the
    noise on the full task; 100 % in each of the approach task's cells)."""
    report = _evaluate(tmp_path, "--controller", "supervisor", *argv)
    assert _failures(report) == failures
    assert report["success_rate"] == pytest.approx(
        1 - sum(map(len, failures.values())) / 200, abs=1e-9
    )


def test_the_event_switcher_and_ppo_on_the_full_task(tmp_path):
    """README, "The comparison": the strong simple baseline and PPO, default conditions."""
    events = _evaluate(tmp_path / "events", "--controller", "events", "--task", "full")
    assert events["success_rate"] == pytest.approx(EVENTS_FULL, abs=1e-9)
    model = ("--model", "policies/ppo-full/best_model.zip")
    ppo = _evaluate(tmp_path / "ppo", "--controller", "ppo", "--task", "full", *model)
    assert ppo["success_rate"] == pytest.approx(PPO_FULL, abs=1e-9)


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


#: the README's certified level and full-state ball radius at K_od = 200
#: (funnelgrasp certify --funnel approach --kod 20,200,2000)
CERTIFIED_200 = (0.98755, 0.068323)


def test_the_certificate_at_kod_200(tmp_path):
    """README, "Certified domains": the K_od = 200 row, proved, checked and cross-checked."""
    pytest.importorskip("pydrake")
    report = _run(tmp_path, "certify", "--funnel", "approach", "--kod", "200")
    row = report["rows"][0]
    certificate = row["certificate"]
    assert certificate["holds"]
    # the SDP solver's tolerance (1e-8 relative) bounds how far a level moves
    assert certificate["rho"] == pytest.approx(CERTIFIED_200[0], rel=1e-3)
    assert certificate["ball_radius"] == pytest.approx(CERTIFIED_200[1], rel=1e-3)
    assert row["crosscheck"]["converged"] == row["crosscheck"]["samples"] == 10000
    assert row["sampled_level"]["refutation"]["refuted"]
    assert row["inside_montecarlo_ball"]


def test_the_stabilization_program_is_out_of_reach(tmp_path):
    """README, "Certified domains": the force loop's level program is built, handed
    to CSDP, and not solved within the README's limits (600 s, 16 GB)."""
    pytest.importorskip("pydrake")
    report = _run(tmp_path, "certify", "--funnel", "stabilize", "--kod", "500")
    row = report["rows"][0]
    assert row["lifted_check"]["largest_relative_error"] < 1e-8
    attempt = row["attempt"]
    # the program Drake built, as the README gives it
    assert attempt["gram_size"] == 528
    assert attempt["equality_rows"] == 52360
    assert attempt["decision_variables"] == 159007
    # the README's outcome: the solver still at work at the limit
    assert attempt["status"] == "time limit"
    assert "still solving" in attempt["detail"]
    assert attempt["rho"] is None


def test_the_stored_funnel_evidence_is_measured_again(tmp_path):
    """README, "The funnel supervisor": the command beside the table measures, from
    its seed, the outcomes and margins stored with the package."""
    from funnelgrasp.funnels.evidence import evidence_files

    stored = {}
    for path in evidence_files():
        record = json.loads(path.read_text())
        stored[record["noise_scale"]] = record
    for scale, record in stored.items():
        out = tmp_path / f"noise{scale:g}"
        argv = ("--samples", "100", "--seed", "0", "--noise-scale", f"{scale:g}")
        again = _run(out, "funnels", *argv)
        assert again["verify"]["ok"]
        for name, funnel in record["funnels"].items():
            assert again["funnels"][name]["outcomes"] == funnel["outcomes"], name
            assert again["funnels"][name]["margin"] == pytest.approx(funnel["margin"])


def test_the_observer_beats_numerical_differentiation_in_fig2(tmp_path):
    """README, Fig. 2: at 100 kHz and a = 0.01 rad, ≥ 100× on the velocity, ≥ 3× on the torque."""
    from funnelgrasp.experiments.fig2 import Fig2Config, write_fig2

    report = write_fig2(Fig2Config(), tmp_path)
    observer, numdiff = report["methods"]["observer"], report["methods"]["numdiff"]
    velocity = np.divide(numdiff["rms_velocity_error"], observer["rms_velocity_error"])
    torque = np.divide(numdiff["rms_torque"], observer["rms_torque"])
    assert np.all(velocity >= 100)
    assert np.all(torque >= 3)
