"""The grasp funnels' stored evidence: it is data, it matches the code, it follows the sensors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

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
    evidence_files,
    fingerprint,
    measure_command,
    sensor_record,
)
from funnelgrasp.plant.sensors import default_sensors
from funnelgrasp.supervisors import FunnelSupervisor

STORED = [json.loads(path.read_text()) for path in evidence_files()]


def test_both_sensor_settings_are_stored() -> None:
    assert sorted(r["noise_scale"] for r in STORED) == [1.0, 10.0]


@pytest.mark.parametrize("record", STORED, ids=lambda r: f"noise{r['noise_scale']:g}")
def test_the_stored_evidence_matches_the_code(record) -> None:
    """Fails when a box, a controller or a limit changed since the measurement:
    ``funnelgrasp funnels --noise-scale S --store`` measures it again."""
    sensors = default_sensors(record["noise_scale"])
    assert record["sensors"] == sensor_record(sensors)
    assert record["fingerprint"] == fingerprint(proposed_funnels())
    assert load_evidence(sensors, proposed_funnels()) == record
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
        MissingEvidence, match=r"funnelgrasp funnels --noise-scale 3 --store"
    ):
        grasp_funnels(sensors=sensors)
    with pytest.raises(MissingEvidence, match="does not reuse another setting"):
        FunnelSupervisor(sensors=sensors)
    assert measure_command(default_sensors(10.0)).endswith("--noise-scale 10 --store")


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
