"""The grasp funnels' evidence as data: measured domains, goals and margins, stored with the package.

``funnelgrasp funnels --noise-scale S --store`` measures the grasp's funnels
for a sensor setting and writes one JSON file into ``funnelgrasp/funnels/data/``:

- ``sensors``: the joint noise and the force sensor it holds for (plain data);
- ``objects``, ``limits``, ``controllers``: the configuration it was measured in;
- ``fingerprint``: a hash of the funnels' proposed boxes, the controllers and
  the limits (numbers to 9 significant digits); :func:`load_evidence` refuses
  a file whose fingerprint is not the code's (the boxes or the controllers
  changed since it was measured);
- ``estimate_errors``, ``margin_quantile``, ``settle``: the estimate's error
  while each funnel ran (quantiles per feature) and how the margins follow
  from it;
- ``verify``: the composition's relations with the measured margins;
- ``funnels``: per funnel, ``{"status": "measured", "domain", "goal",
  "margin", "samples", "reached", "lower_bound", "outcomes", "seed", "starts",
  ...}``;
- ``command``, ``config``, ``code_version``, ``seconds``: how and with what it
  was made.

Nothing here measures: the measurement runs environments, which live above
this layer (:mod:`funnelgrasp.experiments.funnels`). What this module does is
find the file that holds for a sensor setting and check it still matches the
code, so that a supervisor never runs on another setting's margins in silence.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from funnelgrasp.controllers.grasp import GraspControllers
from funnelgrasp.plant.sensors import (
    ForceSensor,
    MeasurementNoise,
    default_sensors,
    noise_to_data,
)
from funnelgrasp.results import write_text
from funnelgrasp.tasks import TaskLimits

__all__ = [
    "DATA_FOLDER",
    "EVIDENCE_FORMAT",
    "MissingEvidence",
    "Sensors",
    "certificate_evidence",
    "default_scale",
    "evidence_files",
    "fingerprint",
    "load_evidence",
    "measure_command",
    "sensor_record",
    "store_evidence",
]

#: where the stored measurements live (package data)
DATA_FOLDER = Path(__file__).with_name("data")
#: the layout version of the files
EVIDENCE_FORMAT = 1
#: ``(joint noise, force sensor)``, as :func:`~funnelgrasp.plant.sensors.default_sensors` gives them
Sensors = tuple[MeasurementNoise | None, ForceSensor]


class MissingEvidence(ValueError):
    """No stored measurement holds for the funnels, their configuration or the sensors."""


def _rounded(value: Any) -> Any:
    """Plain data with every float to 9 significant digits.

    A hash of it survives the last bits a platform's libm or LAPACK may differ in.
    """
    if isinstance(value, float):
        return float(f"{value:.9g}")
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_rounded(v) for v in value]
    return value


def _plain(value: Any) -> Any:
    """JSON-ready: dataclasses, arrays, tuples and numpy scalars as plain data."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {
            f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)
        }
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def sensor_record(sensors: Sensors | None = None) -> dict[str, Any]:
    """The sensors as plain data (what a stored file says it holds for)."""
    joints, force_sensor = default_sensors() if sensors is None else sensors
    return {"joints": noise_to_data(joints), "force_sensor": _plain(force_sensor)}


def default_scale(sensors: Sensors | None) -> float | None:
    """The ``s`` with ``default_sensors(s) == sensors``, or ``None`` if there is none."""
    if sensors is None:
        return 1.0
    force_sensor = sensors[1]
    scale = round(force_sensor.noise_std / default_sensors()[1].noise_std, 6)
    if sensor_record(default_sensors(scale)) == sensor_record(sensors):
        return float(scale)
    return None


def measure_command(sensors: Sensors | None) -> str:
    """The command that measures the evidence for ``sensors``."""
    scale = default_scale(sensors)
    if scale is None:
        return (
            "no command: funnelgrasp funnels measures the default sensors with "
            "their noise scaled (--noise-scale S), not other sensor models"
        )
    return f"funnelgrasp funnels --noise-scale {scale:g} --store"


def fingerprint(
    funnels: Sequence[Any],
    controllers: GraspControllers | None = None,
    limits: TaskLimits | None = None,
) -> str:
    """A hash of the funnels' boxes, the controllers and the limits (what evidence is about)."""
    content = {
        "funnels": {
            f.name: {"domain": f.domain.as_dict(), "goal": f.goal.as_dict()}
            for f in funnels
        },
        "controllers": _plain(controllers or GraspControllers()),
        "limits": (limits or TaskLimits()).to_dict(),
    }
    text = json.dumps(_rounded(_plain(content)), sort_keys=True, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def evidence_files(folder: Path | None = None) -> list[Path]:
    """The stored measurements, by name."""
    return sorted((folder or DATA_FOLDER).glob("grasp-*.json"))


def load_evidence(
    sensors: Sensors | None,
    funnels: Sequence[Any],
    controllers: GraspControllers | None = None,
    limits: TaskLimits | None = None,
    folder: Path | None = None,
) -> dict[str, Any]:
    """The stored measurement that holds for ``sensors`` and matches ``funnels``.

    Raises:
        MissingEvidence: If none was measured for these sensors, or the one
            that was no longer matches the funnels' boxes, the controllers or
            the limits; the message names the command that measures it.
    """
    wanted = sensor_record(sensors)
    command = measure_command(sensors)
    for path in evidence_files(folder):
        record = json.loads(path.read_text())
        if record.get("sensors") != wanted:
            continue
        if record.get("format") != EVIDENCE_FORMAT:
            raise MissingEvidence(
                f"{path.name} is in format {record.get('format')!r}, not "
                f"{EVIDENCE_FORMAT}: measure it again with `{command}`"
            )
        if record.get("fingerprint") != fingerprint(funnels, controllers, limits):
            raise MissingEvidence(
                f"{path.name} was measured on other funnel boxes, controllers or "
                f"limits than these (the command measures the code's defaults, "
                f"GraspControllers() and TaskLimits(): change those, then measure "
                f"again with `{command}`)"
            )
        missing = [f.name for f in funnels if f.name not in record["funnels"]]
        if missing:
            raise MissingEvidence(
                f"{path.name} holds no measurement of {missing}: `{command}`"
            )
        return record
    raise MissingEvidence(
        f"no stored funnel evidence holds for these sensors ({wanted}); the "
        f"supervisor does not reuse another setting's margins: measure it with "
        f"`{command}`"
    )


def store_evidence(
    record: Mapping[str, Any], label: str, folder: Path | None = None
) -> Path:
    """Write ``record`` as ``grasp-<label>.json`` into the data folder; its path."""
    folder = folder or DATA_FOLDER
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"grasp-{label}.json"
    write_text(path, json.dumps(_plain(record), indent=1, allow_nan=False) + "\n")
    return path


def certificate_evidence(
    record: Mapping[str, Any], source: str, claim: str
) -> dict[str, Any]:
    """A funnel's evidence of kind ``"certificate"`` from a certificate's record.

    ``record`` is one ``"certificate"`` entry of ``certify.json``
    (:meth:`~funnelgrasp.funnels.certificate.ApproachCertificate.as_dict`);
    ``source`` says where it came from (the command and file). The evidence
    keeps what a reader needs to judge the proof: the degrees, the solver,
    the tolerances of the check and every corner's verification residuals.

    A certificate proves a set of *its* loop's states. Nothing here checks
    that the funnel runs that loop or that the funnel's domain lies inside
    the certified set: ``claim`` states why it does, and is recorded with the
    evidence. None of the package's own funnels can make that claim: its
    certificates are of Theorem 1's continuous-time loop, which no
    supervisor funnel runs.

    Raises:
        ValueError: If ``record`` is not a certificate that holds.
    """
    if not isinstance(claim, str) or not claim.strip():
        raise ValueError(
            "claim must say why the funnel's domain lies inside the certified set "
            f"of the funnel's own loop, got {claim!r}"
        )
    if record.get("kind") != "certificate" or not record.get("holds"):
        raise ValueError(
            "record must be a certificate that holds (kind 'certificate', holds "
            f"True), got kind={record.get('kind')!r}, holds={record.get('holds')!r}"
        )
    return {
        "status": "certified",
        "kind": "certificate",
        "rho": record["rho"],
        "P": record["P"],
        "ball_radius": record["ball_radius"],
        "degree": record["degree"],
        "solver": record["solver"],
        "tolerances": record["tolerances"],
        "verification": [corner["check"] for corner in record["corners"]],
        "covers": record["covers"],
        "loop": record["loop"],
        "source": source,
        "claim": claim,
    }
