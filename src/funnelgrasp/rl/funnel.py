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

from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers.base import Feedback, PIDController
from funnelgrasp.controllers.estimators import measured_contact_torque
from funnelgrasp.funnels import PROPOSAL, Box, Funnel
from funnelgrasp.sim.closed_loop import Measurement

__all__ = ["LearnedController", "learned_funnel"]

Array = npt.NDArray[np.float64]


class LearnedController(PIDController):
    """An SB3 agent acting in the supervisor's place of a controller (tendon mode).

    Args:
        policy: The agent (:class:`~funnelgrasp.rl.SB3Policy`), trained in
            tendon mode on the env's observation.
        observation: The observation at the handover (the first the agent sees).
    """

    def __init__(self, policy: Any, observation: npt.ArrayLike) -> None:
        """Keep the agent; the observer is the default one."""
        super().__init__(None, "observer", "tendon", None, 1.0)
        self.policy = policy
        self.observation = np.asarray(observation, dtype=np.float32)
        self._first = True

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
        """Not used: the agent acts (:meth:`update`)."""
        raise NotImplementedError("a learned controller has no feedback law")

    def update(self, t: float, measurement: Measurement) -> Array:
        """The agent's tension ``(1,)`` [N]; the observer integrates what acted."""
        q = np.atleast_2d(measurement.q)
        self.estimator.update(t, q, self.torque + self.contact_torque)
        self.contact_torque = measured_contact_torque(
            self.model, q, np.ravel(measurement.contact_force)
        )
        start = self._first
        if start:
            self.policy.predict(self.observation, episode_start=True)
            held = getattr(self, "_handover_tension", None)
            if self.policy.rate is not None and held is not None:
                self.policy.rate.tension[:] = np.clip(
                    held, self.policy.rate.low, self.policy.rate.high
                )
            self.policy._held = None  # decide now, from the handover's tension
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
