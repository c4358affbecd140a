"""The grasp funnels' stored evidence: it is data, it matches the code, it follows the sensors."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from scipy import stats

from funnelgrasp.controllers import ContactForceController, GraspControllers
from funnelgrasp.experiments.evaluate import make_env_batch
from funnelgrasp.experiments.funnels import margins_from_errors, measure_domain
from funnelgrasp.funnels import (
    GRASP_FUNNELS,
    Box,
    MissingEvidence,
    grasp_funnels,
    load_evidence,
    proposed_funnels,
)
from funnelgrasp.funnels.evidence import (
    DATA_FOLDER,
    Setting,
    fingerprint,
    measure_command,
    sensor_record,
)
from funnelgrasp.funnels.funnel import evidence_kind
from funnelgrasp.plant.sensors import default_sensors
from funnelgrasp.runner import run_episodes
from funnelgrasp.supervisors import FunnelSupervisor
from funnelgrasp.tasks import OUTSIDE_RANGES, ObjectRanges

STORED = [json.loads(path.read_text()) for path in sorted(DATA_FOLDER.glob("grasp-*"))]


def test_both_sensor_settings_are_stored() -> None:
    assert sorted(r["noise_scale"] for r in STORED) == [1.0, 10.0]


@pytest.mark.parametrize("record", STORED, ids=lambda r: f"noise{r['noise_scale']:g}")
def test_the_stored_evidence_matches_the_code(record) -> None:
    """Fails when a box, a controller (its law, its gains) or any part of the
    setting changed since the measurement: ``funnelgrasp funnels --noise-scale S
    --store src/funnelgrasp/funnels/data`` measures it again."""
    sensors = default_sensors(record["noise_scale"])
    setting = Setting(sensors)
    assert record["sensors"] == sensor_record(sensors)
    assert record["setting"] == setting.record()
    assert record["fingerprint"] == fingerprint(proposed_funnels(), setting)
    boxes = fingerprint(proposed_funnels(), setting, controllers=False)
    assert record["fingerprint_boxes"] == boxes
    assert load_evidence(setting, proposed_funnels()) == record
    for funnel in proposed_funnels():
        stored = record["funnels"][funnel.name]
        assert stored["status"] == "measured"
        assert stored["domain"] == funnel.domain.as_dict()
        assert stored["goal"] == funnel.goal.as_dict()


@pytest.mark.parametrize("record", STORED, ids=lambda r: f"noise{r['noise_scale']:g}")
def test_the_stored_numbers_follow_from_the_stored_samples(record) -> None:
    """Nothing typed in: the bounds from the outcomes, the margins from the errors."""
    assert set(record["funnels"]) == set(GRASP_FUNNELS)
    margins = margins_from_errors(record["estimate_errors"], record["margin_quantile"])
    for name, stored in record["funnels"].items():
        outcomes = [start["outcome"] for start in stored["starts"]]
        assert len(outcomes) == stored["samples"] == record["config"]["samples"]
        assert stored["reached"] == outcomes.count("reached")
        assert stored["outcomes"] == {o: outcomes.count(o) for o in set(outcomes)}
        reached, samples = stored["reached"], stored["samples"]
        bound = stats.beta.ppf(0.05, reached, samples - reached + 1) if reached else 0
        assert stored["lower_bound"] == pytest.approx(bound)
        assert stored["margin"] == pytest.approx(margins[name])
        # every start lies in the domain it is evidence for (its true features)
        domain = Box({k: tuple(v) for k, v in _bounds(stored["domain"]).items()})
        for start in stored["starts"]:
            features = np.array(list(start["features"].values()))
            assert domain.contains(features), (name, start)


def _bounds(data: dict) -> dict:
    """Box bounds from their JSON form (``None`` for an unbounded side)."""
    inf = float("inf")
    return {
        k: (-inf if lo is None else lo, inf if hi is None else hi)
        for k, (lo, hi) in data.items()
    }


def test_a_stored_start_replays_to_its_outcome() -> None:
    """The first starts of the stored stabilization measurement, measured again
    from the stored seed, end as stored: the evidence is this code's."""
    record = next(r for r in STORED if r["noise_scale"] == 1.0)
    stored = record["funnels"]["stabilize"]
    again = measure_domain(
        "stabilize",
        samples=3,
        seed=stored["seed"],
        observer_error=stored["margin"]["speed"],
    )
    assert [s["outcome"] for s in again.starts] == [
        s["outcome"] for s in stored["starts"][:3]
    ]
    assert [s["seed"] for s in again.starts] == [
        s["seed"] for s in stored["starts"][:3]
    ]


def test_other_sensors_are_refused_with_the_command_that_measures_them() -> None:
    sensors = default_sensors(3.0)
    with pytest.raises(
        MissingEvidence, match=r"funnelgrasp funnels --noise-scale 3 --store DIR"
    ):
        grasp_funnels(sensors=sensors)
    with pytest.raises(MissingEvidence, match="does not reuse another setting"):
        FunnelSupervisor(sensors=sensors)
    assert measure_command(default_sensors(10.0)).endswith(
        "--noise-scale 10 --store DIR"
    )


def test_a_changed_box_makes_the_stored_evidence_stale() -> None:
    funnels = proposed_funnels()
    funnels[1].domain = Box({**funnels[1].domain.bounds, "speed": (0.0, 2.5)})
    with pytest.raises(MissingEvidence, match="other funnel boxes"):
        load_evidence(default_sensors(), funnels)


def test_the_supervisor_runs_on_the_margins_measured_for_its_sensors() -> None:
    default = FunnelSupervisor()
    noisy = FunnelSupervisor(sensors=default_sensors(10.0))
    for name in GRASP_FUNNELS:
        assert (
            default.margin[name]
            == default.funnels[GRASP_FUNNELS.index(name)].evidence["margin"]
        )
    # ten times the noise: the pose and the free force margins grow with it
    for name in ("preshape", "approach"):
        assert (
            noisy.margin[name]["rest_tension"]
            > 5 * default.margin[name]["rest_tension"]
        )
        assert noisy.margin[name]["force"] > default.margin[name]["force"]


HIGHER_REFERENCES = ObjectRanges(force_reference=(0.6, 1.2))


def test_other_objects_are_refused_with_the_command_that_measures_them() -> None:
    """The objects and their references are part of what evidence holds for."""
    with pytest.raises(MissingEvidence, match=r"--object-ranges FILE.*--store DIR"):
        grasp_funnels(object_ranges=HIGHER_REFERENCES)
    with pytest.raises(MissingEvidence, match="objects"):
        FunnelSupervisor(object_ranges=HIGHER_REFERENCES)


def test_the_runner_refuses_an_env_the_evidence_was_not_measured_for() -> None:
    """The stock supervisor on objects with higher references: refused, naming
    the command; run marked, verify() says the evidence does not hold, and with
    the env's references the stabilization's goal no longer fits its domain."""
    batch = make_env_batch("full", 2, object_ranges=HIGHER_REFERENCES)
    with pytest.raises(
        MissingEvidence, match=r"other objects than the env's.*--object-ranges"
    ):
        run_episodes(FunnelSupervisor(), batch, [0, 1])
    marked = FunnelSupervisor(off_evidence="mark")
    records = run_episodes(marked, batch, [0, 1])
    assert len(records) == 2
    assert not marked.evidence_holds
    assert "objects" in marked.not_holding
    report = marked.verify(samples=50)
    assert not report.evidence_holds
    assert not report.ok  # F_ref up to 1.2 N: the goal's force leaves the domain
    failing = {(r.source, r.destination) for r in report.failing}
    assert ("stabilize", "stabilize") in failing or ("hold", "stabilize") in failing
    assert "does not hold" in str(report) or "NOT verified" in str(report)
    with pytest.raises(ValueError, match="off_evidence must be one of"):
        FunnelSupervisor(off_evidence="ignore")


def test_the_outside_objects_run_with_their_evidence_marked_not_holding() -> None:
    from funnelgrasp.experiments.evaluate import make_controller

    supervisor = make_controller("supervisor", objects="outside")
    run_episodes(
        supervisor, make_env_batch("full", 1, object_ranges=OUTSIDE_RANGES), [0]
    )
    assert not supervisor.evidence_holds
    assert "sequential composition verified on evidence that does not hold" in str(
        supervisor.verify(samples=20)
    )


def test_controllers_of_ones_own_load_the_evidence_their_changed_funnels_a_proposal() -> (
    None
):
    """A plan whose stabilization presses otherwise: its funnel carries a
    proposal, the others their measurement."""

    class Pressing(GraspControllers):
        def stabilize_controller(self, obs):
            return ContactForceController(
                force_reference=1.2, force_time_constant=0.1, reference_rate=(0.25, 1.0)
            )

    supervisor = FunnelSupervisor(controllers=Pressing())
    kinds = [evidence_kind(e) for e in supervisor.evidence_of]
    assert kinds == ["montecarlo"] * 3 + ["proposal", "montecarlo"]


def test_a_funnel_whose_controller_changed_carries_a_proposal() -> None:
    funnels = grasp_funnels()
    faster = dataclasses.replace(
        funnels[1],
        make=lambda obs, estimate: GraspControllers(close_speed=1.0).close_controller(),
    )
    supervisor = FunnelSupervisor([funnels[0], faster, *funnels[2:]])
    assert evidence_kind(supervisor.evidence_of[1]) == "proposal"
    assert (
        "not the one its evidence was measured with" in supervisor.evidence_of[1]["why"]
    )
    assert supervisor.evidence_of[1]["margin"] == funnels[1].evidence["margin"]
    assert evidence_kind(supervisor.evidence_of[0]) == "montecarlo"
    relation = next(
        r for r in supervisor.verify(samples=20).relations if r.source == "approach"
    )
    assert relation.rests_on == "proposal"


def test_evidence_of_ones_own_is_found_first_and_the_package_is_not_written(
    tmp_path, monkeypatch
) -> None:
    """The lookup order: the folders named, $FUNNELGRASP_EVIDENCE, the package's."""
    record = json.loads((DATA_FOLDER / "grasp-noise-1.json").read_text())
    record["funnels"]["preshape"]["margin"]["speed"] = 0.123  # a telling number
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "grasp-noise-1.json").write_text(json.dumps(record))
    assert FunnelSupervisor(evidence=[mine]).margin["preshape"]["speed"] == 0.123
    monkeypatch.setenv("FUNNELGRASP_EVIDENCE", str(mine))
    assert FunnelSupervisor().margin["preshape"]["speed"] == 0.123
    monkeypatch.delenv("FUNNELGRASP_EVIDENCE")
    assert FunnelSupervisor().margin["preshape"]["speed"] != 0.123
