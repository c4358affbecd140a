"""A trained SB3 agent as a funnel: a learned controller with a domain, a goal and evidence.

:class:`LearnedController` runs an :class:`~funnelgrasp.rl.SB3Policy` where the
supervisor runs a designed controller: it reads the env's observation,
acts with the agent's tension, and keeps a Nicosia–Tomei observer beside it so
that the supervisor's estimate (its speed) is formed as for every other funnel.
It is entered bumplessly: an agent that commands tension *rates* starts from
the tension the previous controller held.

:func:`learned_funnel` pairs it with a domain and a goal; its evidence is
measured like the designed funnels' (``funnelgrasp funnels --learned MODEL``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers.base import Feedback, PIDController
from funnelgrasp.controllers.estimators import measured_contact_torque
from funnelgrasp.funnels import (
    GRASP_FUNNELS,
    PROPOSAL,
    Box,
    Funnel,
    MissingEvidence,
    grasp_funnels,
    proposed_funnels,
)
from funnelgrasp.funnels.evidence import (
    EVIDENCE_FORMAT,
    fingerprint,
    sensor_record,
)
from funnelgrasp.plant.sensors import default_sensors
from funnelgrasp.sim.closed_loop import Measurement

__all__ = [
    "LEARNED_NAME",
    "LEARNED_ROLE",
    "LearnedController",
    "file_hash",
    "learned_chain",
    "learned_evidence_path",
    "learned_funnel",
    "load_learned_chain",
]

Array = npt.NDArray[np.float64]


class LearnedController(PIDController):
    """An SB3 agent acting in the supervisor's place of a controller (tendon mode).

    Args:
        policy: The agent (:class:`~funnelgrasp.rl.SB3Policy`), trained in
            tendon mode on the env's observation.
        observation: The observation at the handover (the first the agent sees).
        params: The finger (the observer's model); the default finger if ``None``.
    """

    def __init__(
        self, policy: Any, observation: npt.ArrayLike, params: Any = None
    ) -> None:
        """Keep the agent; the observer is the default one for ``params``."""
        super().__init__(params, "observer", "tendon", None, 1.0)
        self.policy = policy
        self.observation = np.asarray(observation, dtype=np.float32)
        self._first = True
        self._handover_tension: float | None = None

    def _start(self, t: float, measurement: Measurement) -> None:
        self._first = True

    def observe(self, observation: npt.ArrayLike) -> None:
        """The env's observation at this sample (the supervisor passes it before :meth:`update`)."""
        self.observation = np.asarray(observation, dtype=np.float32)

    def take_over(self, previous: PIDController, measurement: Measurement) -> None:
        """Start from ``previous``'s velocity estimate and tension (a rate agent's too)."""
        super().take_over(previous, measurement)
        self.torque = previous.torque.copy()
        self._handover_tension = (
            float(previous.tendon.unclipped_tension(previous.torque)[0])
            if previous.tendon is not None
            else None
        )

    def feedback(self, t: float, measurement: Measurement, velocity: Array) -> Feedback:
        """Not used: :meth:`update` asks the agent instead of a feedback law.

        The base class's update (spring compensation + feedback + integrator)
        does not apply to an agent's tension; this keeps the abstract method
        from being called by mistake.
        """
        raise NotImplementedError("a learned controller has no feedback law")

    def update(self, t: float, measurement: Measurement) -> Array:
        """The agent's tension ``(1,)`` [N]; the observer integrates what acted."""
        q = np.atleast_2d(measurement.q)
        self.estimator.update(t, q, self.torque + self.contact_torque)
        self.contact_torque = measured_contact_torque(
            self.model, q, np.ravel(measurement.contact_force)
        )
        if self._first:  # decide now, from the handover's tension
            self.policy.start(self._handover_tension)
            self._first = False
        action, _ = self.policy.predict(self.observation)
        tension = np.asarray(action, dtype=np.float64).reshape(1)
        self.torque = self.tendon.torque(tension)
        self._t = t
        return tension


def learned_funnel(
    policy: Any, name: str, domain: Box, goal: Box, evidence: dict | None = None
) -> Funnel:
    """A funnel whose controller is the agent ``policy`` (a proposal until measured)."""
    return Funnel(
        name,
        domain,
        goal,
        make=lambda obs, estimator: LearnedController(policy, obs),
        evidence=dict(PROPOSAL) if evidence is None else evidence,
    )


#: the role a learned funnel takes in the grasp's chain, and its name there
LEARNED_ROLE, LEARNED_NAME = "approach", "learned-approach"


def learned_evidence_path(model: str | Path, noise_scale: float) -> Path:
    """Where a learned funnel's evidence is stored: beside its model."""
    model = Path(model)
    folder = model if model.is_dir() else model.parent
    stem = "model" if model.is_dir() else model.stem
    return folder / f"funnel-{stem}-noise-{noise_scale:g}.json"


def file_hash(model: str | Path) -> str:
    """SHA-256 of the agent's model file (the folder's ``model.zip`` for a folder)."""
    import hashlib

    path = Path(model)
    path = path / "model.zip" if path.is_dir() else path
    return hashlib.sha256(path.read_bytes()).hexdigest()


def learned_chain(
    model: str | Path, noise_scale: float = 1.0, evidence: dict[str, Any] | None = None
) -> list[Funnel]:
    """The grasp's stored chain with an SB3 approach agent in the approach's place.

    The agent's funnel has the approach's domain and goal; its evidence is
    ``evidence`` (a measurement) or, unmeasured, a proposal with the
    approach's margins.
    """
    from funnelgrasp.rl.policy import SB3Policy

    funnels = grasp_funnels(sensors=default_sensors(noise_scale))
    index = GRASP_FUNNELS.index(LEARNED_ROLE)
    designed = funnels[index]
    policy = SB3Policy.load(model)
    if evidence is None:
        evidence = {**PROPOSAL, "margin": designed.evidence["margin"]}
    funnels[index] = learned_funnel(
        policy, LEARNED_NAME, designed.domain, designed.goal, evidence
    )
    return funnels


def load_learned_chain(model: str | Path, noise_scale: float = 1.0) -> list[Funnel]:
    """:func:`learned_chain` with the stored measurement of the agent's funnel.

    Raises:
        MissingEvidence: If the agent was not measured for these sensors, or
            was measured on another chain (the message names the command).
    """
    path = learned_evidence_path(model, noise_scale)
    command = (
        f"funnelgrasp funnels --learned {model} --noise-scale {noise_scale:g} --store"
    )
    if not path.exists():
        raise MissingEvidence(
            f"the learned funnel {model} has no evidence for noise x{noise_scale:g} "
            f"({path.name}); measure it with `{command}`"
        )
    record = json.loads(path.read_text())
    checks = {
        "its layout": (record.get("format"), EVIDENCE_FORMAT),
        "the sensors": (
            record.get("sensors"),
            sensor_record(default_sensors(noise_scale)),
        ),
        "the agent": (record.get("model_sha256"), file_hash(model)),
        "the designed funnels and controllers": (
            record.get("fingerprint"),
            fingerprint(proposed_funnels()),
        ),
    }
    for what, (stored, wanted) in checks.items():
        if stored != wanted:
            raise MissingEvidence(
                f"{path.name} does not match the code in {what}: measure it again "
                f"with `{command}`"
            )
    return learned_chain(model, noise_scale, record["funnels"][LEARNED_NAME])
