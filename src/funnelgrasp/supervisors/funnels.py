"""The grasp's funnels as the supervisor runs them: a controller, its domain and its goal.

A :class:`GraspFunnel` pairs a sampled controller with two :class:`~.estimate.Box`
es over the supervisor's estimate (:data:`~.estimate.FEATURES`): the *domain*
(the estimates from which the controller is known to reach its goal) and the
*goal*. Anything with the same attributes (``name``, ``domain``, ``goal``,
``evidence`` and ``controller(obs, estimator)``) can be composed by the
:class:`~.supervisor.FunnelSupervisor`; :class:`GraspFunnel` with a factory
function is the short way to write one.

:func:`grasp_funnels` builds the four funnels of the full grasp, in order:

1. ``preshape``: the GAC to the rest pose of 0.8 N, fast; the root of the
   chain (its domain is every free state the finger can be in, so it is where
   control falls back to when nothing else applies).
2. ``approach``: the slow GAC from the preshape pose through the poses where
   objects can be touched. Its goal is a light contact: the measured force
   is the Approach → Stabilization event.
3. ``stabilize``: the contact-force controller on ``F_ref``; its goal is the
   force held and the task moved on to manipulation.
4. ``manipulate``: the manipulation controller to ``s*`` with the force band.

The boxes are written so that each goal lies inside the next domain with the
supervisor's default margins (``FunnelSupervisor.verify`` checks it); how
the domains were obtained is in each funnel's ``evidence``
(docs/supervisor.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers.base import PIDController
from funnelgrasp.supervisors.estimate import Box, GraspEstimator
from funnelgrasp.supervisors.policy import GraspControllers
from funnelgrasp.tasks import ObjectRanges, TaskLimits

__all__ = ["FunnelLike", "GraspFunnel", "grasp_funnels"]

Array = npt.NDArray[np.float64]
ControllerFactory = Callable[[Array, GraspEstimator], PIDController]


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
class GraspFunnel:
    """A funnel made of a controller factory, a domain and a goal.

    Attributes:
        name: Its name in the switch log.
        domain: Estimates from which it reaches its goal.
        goal: Where it takes them.
        make: ``make(obs, estimator) -> controller`` (tendon mode, sampled).
        evidence: How the domain was obtained (for the records).
    """

    name: str
    domain: Box
    goal: Box
    make: ControllerFactory
    evidence: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        """Check the name and the boxes."""
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")
        for field_name in ("domain", "goal"):
            if not isinstance(getattr(self, field_name), Box):
                raise TypeError(
                    f"{field_name} must be a Box, got {type(getattr(self, field_name)).__name__}"
                )

    def controller(self, obs: Array, estimator: GraspEstimator) -> PIDController:
        """``make(obs, estimator)``."""
        return self.make(obs, estimator)


#: how the boxes below were obtained (the records name it)
_EVIDENCE = {"kind": "montecarlo", "measured_by": "funnelgrasp funnels"}


def _preshape_funnel(plan: GraspControllers, limits: TaskLimits) -> GraspFunnel:
    touch = limits.touch_force
    return GraspFunnel(
        "preshape",
        # any free state not rushing at the object: the fast move opens or closes
        # to a pose no drawn object can touch, so the root catches what lost contact
        # (measured: starts at 7–9 rad/s toward the object hit it within 20 ms)
        domain=Box({"force": (-math.inf, touch), "speed": (0.0, 5.0)}),
        goal=Box(
            {
                "force": (-math.inf, touch - 0.04),
                "rest_tension": (
                    plan.preshape_tension - 0.1,
                    plan.preshape_tension + 0.1,
                ),
                "off_path": (0.0, 0.05),
                "speed": (0.0, 0.3),
            }
        ),
        make=lambda obs, est: plan.preshape_controller(),
        evidence=dict(_EVIDENCE),
    )


def _approach_funnel(plan: GraspControllers, limits: TaskLimits) -> GraspFunnel:
    # past the last touch pose of the drawn objects a free finger has missed its
    # object: the close would press on nothing (measured: it times out there)
    last_touch = ObjectRanges().touch_tension[1] + 0.1
    return GraspFunnel(
        "approach",
        # slow and past the preshape pose: the close reaches the object slowly;
        # it may run into light contact (it is slow) so that the handover has room
        domain=Box(
            {
                "force": (-math.inf, 0.7),
                "rest_tension": (plan.preshape_tension - 0.2, last_touch),
                "off_path": (0.0, 0.1),
                "speed": (0.0, 1.5),
            }
        ),
        goal=Box(
            {
                # a light contact: what the stabilization's entry takes
                "force": (limits.touch_force + 0.08, 0.63),
                "force_error": (-math.inf, 0.23),
                "rest_tension": (plan.preshape_tension - 0.15, last_touch - 0.05),
                "off_path": (0.0, 0.09),
                "speed": (0.0, 0.8),
            }
        ),
        make=lambda obs, est: plan.close_controller(obs),
        evidence=dict(_EVIDENCE),
    )


def _stabilize_funnel(plan: GraspControllers, limits: TaskLimits) -> GraspFunnel:
    return GraspFunnel(
        "stabilize",
        # measured: starts pressing harder than 0.7 N, more than 0.33 N over F_ref,
        # or moving faster than 3.7 rad/s overshoot to the safety limit
        domain=Box(
            {
                "force": (limits.touch_force - 0.015, 0.7),
                "force_error": (-math.inf, 0.3),
                "speed": (0.0, 3.0),
            }
        ),
        # the force held, and the task says so by asking for the manipulation
        goal=Box(
            {
                "force_error": (-0.03, 0.03),
                "speed": (0.0, 0.3),
                "manipulating": (1.0, 1.0),
            }
        ),
        make=lambda obs, est: plan.stabilize_controller(obs),
        evidence=dict(_EVIDENCE),
    )


def _manipulate_funnel(plan: GraspControllers, limits: TaskLimits) -> GraspFunnel:
    low, high = limits.force_band
    tolerance = limits.position_tolerance
    return GraspFunnel(
        "manipulate",
        domain=Box(
            {
                "force": (low - 0.045, high - 0.1),
                "speed": (0.0, 4.0),
                "manipulating": (1.0, 1.0),
            }
        ),
        goal=Box(
            {
                # the task's own goal: s within its tolerance of s*
                "travel_error": (-tolerance, tolerance),
                "force": (low + 0.05, high - 0.2),
                "speed": (0.0, 0.3),
                "manipulating": (1.0, 1.0),
            }
        ),
        make=lambda obs, est: plan.manipulate_controller(obs, est.touch_point),
        evidence=dict(_EVIDENCE),
    )


def grasp_funnels(
    controllers: GraspControllers | None = None, limits: TaskLimits | None = None
) -> list[GraspFunnel]:
    """The four funnels of the full grasp: preshape, approach, stabilize, manipulate.

    Args:
        controllers: The grasp's controllers (their preshape pose, closing speed).
        limits: The task's thresholds (touch force, force band).
    """
    plan = controllers or GraspControllers()
    limits = limits or TaskLimits()
    builders = (
        _preshape_funnel,
        _approach_funnel,
        _stabilize_funnel,
        _manipulate_funnel,
    )
    return [build(plan, limits) for build in builders]
