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

from funnelgrasp.controllers import kernel
from funnelgrasp.controllers.base import PIDController
from funnelgrasp.controllers.estimators import OBSERVER_DT
from funnelgrasp.controllers.kernel import register_law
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
    Setting,
    fingerprint,
    sensor_record,
)
from funnelgrasp.plant.sensors import default_sensors
from funnelgrasp.sim.closed_loop import Measurement

__all__ = [
    "LEARNED_LAW",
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


def _no_law(*args: Any) -> tuple[float, float, float, float]:
    """An agent's "law": never called (its tension comes from the agent)."""
    raise NotImplementedError("a learned controller has no feedback law")


def _no_start(*args: Any) -> None:
    """An agent's start: nothing to keep (the agent's own rows start it)."""


#: an agent in a controller's place: the passes keep its observer and its
#: contact torque; its tension is the agent's (external)
LEARNED_LAW = register_law("learned", _no_law, _no_start, gains=(), external=True)


class LearnedController(PIDController):
    """An SB3 agent acting in the supervisor's place of a controller (tendon mode).

    Args:
        policy: The agent (:class:`~funnelgrasp.rl.SB3Policy`), trained in
            tendon mode on the env's observation.
        observation: The observation at the handover (the first the agent sees).
        params: The finger (the observer's model); the default finger if ``None``.
    """

    law = LEARNED_LAW

    def __init__(
        self, policy: Any, observation: npt.ArrayLike, params: Any = None
    ) -> None:
        """Keep the agent; the observer is the default one for ``params``."""
        super().__init__(params, "observer", "tendon", None, 1.0)
        self.policy = policy
        self.observation = np.asarray(observation, dtype=np.float32)
        self._agent = policy.runtime(1)

    def law_gains(self) -> dict[str, float]:
        """None: the agent is its own law."""
        return {}

    def external_rows(self, n: int) -> Any:
        """The agent's run-time rows (:meth:`~funnelgrasp.rl.policy.SB3Policy.runtime`)."""
        return self.policy.runtime(n)

    def external_key(self) -> Any:
        """Rows of one agent share its rows."""
        return self.policy

    def observe(self, observation: npt.ArrayLike) -> None:
        """The env's observation at this sample (the supervisor passes it before :meth:`update`)."""
        self.observation = np.asarray(observation, dtype=np.float32)

    def reset(self, t: float, measurement: Measurement) -> None:
        """Start the observer; the agent decides at its first sample."""
        super().reset(t, measurement)
        self._agent.start(np.zeros(1, dtype=np.intp), np.array([np.nan]))

    def take_over(self, previous: PIDController, measurement: Measurement) -> None:
        """Start from ``previous``'s velocity estimate and tension (a rate agent's too)."""
        super().take_over(previous, measurement)
        self.rows.torque[:] = previous.torque
        held = np.nan
        if previous.tendon is not None:
            torque = previous.torque[0]
            held = float(kernel.tendon_tension(torque[0], torque[1], self.rows.model))
        self._agent.start(np.zeros(1, dtype=np.intp), np.array([held]))

    def update(self, t: float, measurement: Measurement) -> Array:
        """The agent's tension ``(1,)`` [N]; the observer integrates what acted."""
        times, q, force = self._arrays(t, measurement)
        rows = self.rows
        kernel.advance_rows(
            np.zeros(1, dtype=np.intp), times, q, force, rows.settings,
            rows.estimate, rows.last_q, rows.last_t, rows.torque,
            rows.contact_torque, rows.force, rows.plant, rows.model, OBSERVER_DT,
            np.empty(1),
        )  # fmt: skip
        tension = self._agent.act(
            np.zeros(1, dtype=np.intp), self.observation.reshape(1, -1)
        )
        rows.torque[0, 0] = tension[0] * rows.model[kernel.M_TENDON_P]
        rows.torque[0, 1] = tension[0] * rows.model[kernel.M_TENDON_D]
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
        f"funnelgrasp funnels --learned {model} --noise-scale {noise_scale:g} "
        "--store DIR (stored beside the model)"
    )
    setting = Setting(default_sensors(noise_scale))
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
        "the designed funnels, their controllers and the setting": (
            record.get("fingerprint"),
            fingerprint(proposed_funnels(), setting),
        ),
    }
    for what, (stored, wanted) in checks.items():
        if stored != wanted:
            raise MissingEvidence(
                f"{path.name} does not match the code in {what}: measure it again "
                f"with `{command}`"
            )
    return learned_chain(model, noise_scale, record["funnels"][LEARNED_NAME])
