"""The grasp funnels' evidence as data: measured domains, goals and margins, bound to what they hold for.

``funnelgrasp funnels --noise-scale S [--object-ranges FILE] --store DIR``
measures the grasp's funnels in one :class:`Setting` (the sensors, the
objects and their references, the limits, the controllers, the finger and the
step) and writes one JSON file into ``DIR``:

- ``setting``: the setting it was measured in, as plain data (``sensors``
  and ``objects`` also at the top, for the lookup);
- ``fingerprint``: a hash of the funnels' proposed boxes, the setting and each
  funnel's controller (its law and gains, :func:`~.funnel.controller_record`),
  and ``fingerprint_boxes`` of the boxes and the setting alone:
  :func:`load_evidence` refuses a file whose boxes or setting are not the
  code's, naming what changed; a funnel whose controller is not the one
  measured (its ``controller`` record) carries a proposal in the supervisor;
- ``estimate_errors``, ``margin_quantile``, ``settle``: the estimate's error
  while each funnel ran (quantiles per feature) and how the margins follow
  from it;
- ``verify``: the composition's relations with the measured margins;
- ``funnels``: per funnel, ``{"status": "measured", "domain", "goal",
  "margin", "controller", "samples", "reached", "lower_bound", "outcomes",
  "seed", "starts", ...}``;
- ``command``, ``config``, ``code_version``, ``seconds``: how and with what it
  was made.

Where the evidence is looked for, in this order (:func:`evidence_folders`):
the folders a caller names (``grasp_funnels(evidence=...)``,
``FunnelSupervisor(evidence=...)``), then those in ``$FUNNELGRASP_EVIDENCE``
(separated by ``os.pathsep``), then the package's own (the default sensors and
ten times their noise, on the default objects). The command writes only into
the folder it is given.

Nothing here measures: the measurement runs environments, which live above
this layer (:mod:`funnelgrasp.experiments.funnels`). What this module does is
find the file that holds for a setting and check it still matches the code, so
that a supervisor never runs on another setting's margins in silence.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from funnelgrasp.controllers.grasp import GraspControllers
from funnelgrasp.funnels.funnel import controller_record
from funnelgrasp.plant.sensors import (
    ForceSensor,
    MeasurementNoise,
    default_sensors,
    noise_to_data,
)
from funnelgrasp.results import write_text
from funnelgrasp.sim import DEFAULT_PHYSICS_DT
from funnelgrasp.tasks import CONTROL_DT, ObjectRanges, TaskLimits

__all__ = [
    "DATA_FOLDER",
    "ENV_VAR",
    "EVIDENCE_FORMAT",
    "MissingEvidence",
    "Sensors",
    "Setting",
    "certificate_evidence",
    "default_scale",
    "differences",
    "evidence_files",
    "evidence_folders",
    "fingerprint",
    "load_evidence",
    "measure_command",
    "sensor_record",
    "store_evidence",
]

#: where the package's own measurements live (package data; read, never written)
DATA_FOLDER = Path(__file__).with_name("data")
#: folders of evidence of one's own, looked in before the package's
ENV_VAR = "FUNNELGRASP_EVIDENCE"
#: the layout version of the files
EVIDENCE_FORMAT = 2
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


@dataclass(frozen=True)
class Setting:
    """What evidence is measured in, and holds for: the sensors, the objects, the rest of the env.

    Attributes:
        sensors: ``(joint noise, force sensor)``; the default sensors if ``None``.
        objects: The object ranges (their references, ``F_ref`` and ``s*``,
            included); the env's defaults if ``None``.
        limits: The task's thresholds.
        controllers: The grasp's controllers (the finger they know is the plant's).
        control_dt: The control period [s].
        physics_dt: The physics' step [s].
    """

    sensors: Sensors | None = None
    objects: ObjectRanges | None = None
    limits: TaskLimits = field(default_factory=TaskLimits)
    controllers: GraspControllers = field(default_factory=GraspControllers)
    control_dt: float = CONTROL_DT
    physics_dt: float = DEFAULT_PHYSICS_DT

    @property
    def object_ranges(self) -> ObjectRanges:
        """The objects (the defaults for ``None``)."""
        return ObjectRanges() if self.objects is None else self.objects

    def record(self) -> dict[str, Any]:
        """As plain data, part by part (what a file stores and the lookup compares)."""
        return {
            "sensors": sensor_record(self.sensors),
            "objects": self.object_ranges.to_dict(),
            "limits": self.limits.to_dict(),
            "controllers": _plain(self.controllers),
            "plant": _plain(self.controllers.params),
            "step": {"control_dt": self.control_dt, "physics_dt": self.physics_dt},
        }

    @classmethod
    def of_env(
        cls, config: Any, controllers: GraspControllers | None = None
    ) -> Setting:
        """The setting of an env's configuration (``FingerEnvConfig``), the controllers given."""
        return cls(
            (config.joint_noise, config.force_sensor),
            config.object_ranges,
            config.limits,
            controllers or GraspControllers(),
            config.control_dt,
            config.physics_dt,
        )


#: the parts of a setting a file's record is compared on, in the order reported
PARTS = ("sensors", "objects", "limits", "controllers", "plant", "step")


def differences(stored: Mapping[str, Any], wanted: Mapping[str, Any]) -> list[str]:
    """The parts of two settings' records that differ (:data:`PARTS`' order)."""
    return [
        part
        for part in PARTS
        if _rounded(stored.get(part)) != _rounded(wanted.get(part))
    ]


def default_scale(sensors: Sensors | None) -> float | None:
    """The ``s`` with ``default_sensors(s) == sensors``, or ``None`` if there is none."""
    if sensors is None:
        return 1.0
    force_sensor = sensors[1]
    scale = round(force_sensor.noise_std / default_sensors()[1].noise_std, 6)
    if sensor_record(default_sensors(scale)) == sensor_record(sensors):
        return float(scale)
    return None


def measure_command(setting: Setting | Sensors | None) -> str:
    """The command that measures the evidence for ``setting`` (or for these sensors)."""
    if not isinstance(setting, Setting):
        setting = Setting(setting)
    scale = default_scale(setting.sensors)
    if scale is None:
        return (
            "no command: funnelgrasp funnels measures the default sensors with "
            "their noise scaled (--noise-scale S), not other sensor models"
        )
    objects = (
        ""
        if setting.object_ranges == ObjectRanges()
        else " --object-ranges FILE (a JSON of these ObjectRanges' fields)"
    )
    return f"funnelgrasp funnels --noise-scale {scale:g}{objects} --store DIR"


def fingerprint(
    funnels: Sequence[Any], setting: Setting | None = None, controllers: bool = True
) -> str:
    """A hash of the funnels' boxes and controllers and the setting (what evidence is about).

    ``controllers=False``: of the boxes and the setting alone (a file whose
    boxes and setting still hold, measured with other controllers for some
    funnels: those funnels carry a proposal, the others their measurement).
    """
    setting = setting or Setting()
    content = {
        "funnels": {
            f.name: {
                "domain": f.domain.as_dict(),
                "goal": f.goal.as_dict(),
                **({"controller": controller_record(f)} if controllers else {}),
            }
            for f in funnels
        },
        "setting": setting.record(),
    }
    text = json.dumps(_rounded(_plain(content)), sort_keys=True, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def evidence_folders(folders: Sequence[str | Path] | None = None) -> list[Path]:
    """Where evidence is looked for, in order: ``folders``, ``$FUNNELGRASP_EVIDENCE``, the package's."""
    named = [Path(f) for f in (folders or ())]
    extra = [Path(f) for f in os.environ.get(ENV_VAR, "").split(os.pathsep) if f]
    return [*named, *extra, DATA_FOLDER]


def evidence_files(folders: Sequence[str | Path] | None = None) -> list[Path]:
    """The stored measurements in the lookup order (each folder's by name)."""
    files: list[Path] = []
    for folder in evidence_folders(folders):
        files += sorted(folder.glob("grasp-*.json")) if folder.is_dir() else []
    return files


def load_evidence(
    setting: Setting | Sensors | None,
    funnels: Sequence[Any],
    folders: Sequence[str | Path] | None = None,
) -> dict[str, Any]:
    """The first stored measurement (:func:`evidence_folders`' order) that holds for ``setting`` and ``funnels``.

    Raises:
        MissingEvidence: If none was measured for these sensors and objects,
            or the one that was no longer matches the funnels' boxes, their
            controllers or the rest of the setting; the message names what
            differs and the command that measures it.
    """
    if not isinstance(setting, Setting):
        setting = Setting(setting)
    wanted = setting.record()
    command = measure_command(setting)
    for path in evidence_files(folders):
        record = json.loads(path.read_text())
        # an earlier layout has no setting: its sensors and objects at the top
        stored = record.get("setting") or {
            "sensors": record.get("sensors"),
            "objects": record.get("objects"),
        }
        if {"sensors", "objects"} & set(differences(stored, wanted)):
            continue  # other sensors or other objects: another file's
        if record.get("format") != EVIDENCE_FORMAT:
            raise MissingEvidence(
                f"{path} is in format {record.get('format')!r}, not "
                f"{EVIDENCE_FORMAT}: measure it again with `{command}`"
            )
        changed = differences(stored, wanted)
        if changed:
            raise MissingEvidence(
                f"{path.name} was measured with other {', '.join(changed)} than "
                f"these: measure it again with `{command}`"
            )
        boxes = fingerprint(funnels, setting, controllers=False)
        if record.get("fingerprint") != fingerprint(funnels, setting) and (
            record.get("fingerprint_boxes") != boxes
        ):
            raise MissingEvidence(
                f"{path.name} was measured on other funnel boxes than these: "
                f"measure it again with `{command}`"
            )
        missing = [f.name for f in funnels if f.name not in record["funnels"]]
        if missing:
            raise MissingEvidence(
                f"{path.name} holds no measurement of {missing}: `{command}`"
            )
        return record
    raise MissingEvidence(
        f"no stored funnel evidence holds for these sensors and objects (looked in "
        f"{', '.join(str(f) for f in evidence_folders(folders))}); the supervisor does "
        f"not reuse another setting's margins: measure it with `{command}` and "
        f"name DIR (evidence=DIR, or ${ENV_VAR})"
    )


def store_evidence(record: Mapping[str, Any], label: str, folder: str | Path) -> Path:
    """Write ``record`` as ``grasp-<label>.json`` into ``folder``; its path."""
    folder = Path(folder)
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
