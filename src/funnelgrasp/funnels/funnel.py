"""A funnel: a controller, the domain it is known to work from, its goal, and the evidence.

A :class:`Funnel` is what the supervisor composes and what a user writes: a
controller factory, two :class:`~.estimate.Box` es over the supervisor's
estimate (:data:`~.estimate.FEATURES`) — the *domain* (the estimates from
which the controller reaches its goal) and the *goal* — and the *evidence*
for them. The evidence is data: for the grasp's funnels it is a measurement
stored with the package (:mod:`.evidence`: samples, seed, outcomes,
Clopper–Pearson bounds, the sensors and objects it holds for, the code
version); a box nobody has measured yet carries ``{"status": "proposal"}``.
Every evidence has a *kind* (:func:`evidence_kind`): ``"certificate"`` (a
proof, e.g. a sum-of-squares certificate from ``funnelgrasp certify``,
:func:`~.evidence.certificate_evidence`), ``"montecarlo"`` (simulated
starts, each run to its end: the grasp's stored measurements),
``"sampled"`` (a condition checked at sampled points, e.g. a sampled
Lyapunov level) or ``"proposal"`` (nothing yet).

Anything with the same attributes (``name``, ``domain``, ``goal``,
``evidence`` and ``controller(obs, estimator)``, :class:`FunnelLike`) composes
too. :func:`~.grasp.grasp_funnels` builds the grasp's five.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers.base import PIDController
from funnelgrasp.funnels.estimate import Box, GraspEstimator

__all__ = [
    "EVIDENCE_KINDS",
    "PROBE",
    "PROPOSAL",
    "Funnel",
    "FunnelLike",
    "controller_record",
    "evidence_kind",
]

Array = npt.NDArray[np.float64]
ControllerFactory = Callable[[Array, GraspEstimator], PIDController]

#: the evidence of a box written by hand and not measured (yet)
PROPOSAL: dict[str, Any] = {"status": "proposal", "kind": "proposal"}
#: what evidence can rest on, from proof to nothing
EVIDENCE_KINDS = ("certificate", "montecarlo", "sampled", "proposal")
#: an observation a funnel's controller is built from to read its law and
#: gains (``F_ref`` and ``s*`` set apart: they are references, not gains)
PROBE = np.zeros(16)
PROBE[3], PROBE[4] = 0.7, 0.004


def controller_record(funnel: Any) -> dict[str, Any] | None:
    """The law and gains of the controller ``funnel`` builds (``None``: it builds none from a probe).

    What evidence records of the controller it was measured with: a funnel
    whose controller changes (``dataclasses.replace(f, make=...)``) no longer
    matches its evidence.
    """
    try:
        controller = funnel.controller(PROBE.copy(), GraspEstimator())
    except (TypeError, ValueError, AttributeError, IndexError):
        return None
    describe = getattr(controller, "describe", None)
    record = describe() if callable(describe) else {"type": type(controller).__name__}
    settings = getattr(controller, "settings", None)
    if callable(settings):  # the header too: the bound, the filter, the estimator
        record = {
            **record,
            "settings": [float(v) if math.isfinite(v) else None for v in settings()],
        }
    return record


def evidence_kind(evidence: Any) -> str:
    """The kind of a funnel's evidence (:data:`EVIDENCE_KINDS`).

    ``evidence["kind"]`` where given; a record without one is a Monte-Carlo
    measurement if its status is ``"measured"`` (the layout stored before
    kinds were recorded), else a proposal.

    Raises:
        ValueError: If the recorded kind is not one of :data:`EVIDENCE_KINDS`.
    """
    if not isinstance(evidence, dict):
        return "proposal"
    kind = evidence.get("kind")
    if kind is None:
        return "montecarlo" if evidence.get("status") == "measured" else "proposal"
    if kind not in EVIDENCE_KINDS:
        raise ValueError(f"evidence kind must be one of {EVIDENCE_KINDS}, got {kind!r}")
    return kind


@runtime_checkable
class FunnelLike(Protocol):
    """What the supervisor needs of a funnel."""

    name: str
    domain: Box
    goal: Box
    evidence: dict[str, Any]

    def controller(self, obs: Array, estimator: GraspEstimator) -> PIDController:
        """A fresh controller for this funnel, built from the observation and the estimate."""
        ...


@dataclass
class Funnel:
    """A controller with its domain, its goal and their evidence.

    Attributes:
        name: Its name in the switch log.
        domain: Estimates from which it reaches its goal.
        goal: Where it takes them.
        make: ``make(obs, estimator) -> controller`` (tendon mode, sampled).
        evidence: How the domain and the goal were obtained (a copy of
            :data:`PROPOSAL` for boxes written by hand, the stored measurement
            for the grasp's funnels).
    """

    name: str
    domain: Box
    goal: Box
    make: ControllerFactory
    evidence: dict[str, Any] = field(default_factory=lambda: dict(PROPOSAL))

    def __post_init__(self) -> None:
        """Check the name and the boxes."""
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")
        for field_name in ("domain", "goal"):
            if not isinstance(getattr(self, field_name), Box):
                raise TypeError(
                    f"{field_name} must be a Box, got {type(getattr(self, field_name)).__name__}"
                )

    @property
    def measured(self) -> bool:
        """Whether the evidence is a measurement (not a proposal)."""
        return self.evidence.get("status") == "measured"

    @property
    def evidence_kind(self) -> str:
        """:func:`evidence_kind` of :attr:`evidence`."""
        return evidence_kind(self.evidence)

    def controller(self, obs: Array, estimator: GraspEstimator) -> PIDController:
        """``make(obs, estimator)``."""
        return self.make(obs, estimator)
