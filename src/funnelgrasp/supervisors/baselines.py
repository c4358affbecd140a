"""Simpler switching baselines: what the funnels must beat.

- :class:`TimedSwitching`: the grasp's controllers on a fixed timetable, blind
  to contact (what a designer without events or domains would do).
- :class:`ApproachOnly`: the approach controller alone (preshape, then close):
  no force control, no manipulation.
- :class:`EventSwitching`: the grasp's controllers switched on events (the
  first measured touch, the task's phase): a plain state machine, the strong
  simple baseline. What the funnels add to it is their domains: knowing when a
  controller no longer applies (a push, a slip) and where to fall back.
"""

from __future__ import annotations

import math

import numpy as np

from funnelgrasp.controllers.grasp import GraspControllers
from funnelgrasp.supervisors import rules
from funnelgrasp.supervisors.policy import SwitchingPolicy
from funnelgrasp.tasks import ObjectRanges

__all__ = ["ApproachOnly", "EventSwitching", "TimedSwitching"]


class ApproachOnly(SwitchingPolicy):
    """Preshape, then close; nothing else."""

    reads_estimate = False

    def rule(self) -> rules.Rule:
        """The timetable with no switch after the close."""
        return rules.Rule(
            "approach-only",
            rules.timetable_decide,
            np.array([self.controllers.preshape_time, math.inf, math.inf]),
            self.choices(),
        )


class TimedSwitching(SwitchingPolicy):
    """The grasp's controllers on a fixed timetable.

    Preshape from 0, close from ``preshape_time``, stabilize from
    ``stabilize_at``, manipulate from ``manipulate_at`` (seconds into the
    episode), whatever the measurements say. The manipulation controller
    counts the fingertip where the stabilization began as the touch point.

    Args:
        controllers: The grasp's controllers.
        control_dt: The environment's control period [s].
        stabilize_at: When force control starts [s]; if ``None``, when the
            close's reference has reached the last touch pose of the drawn
            objects (``ObjectRanges.touch_tension``'s top) plus 0.05 s.
        manipulate_at: When manipulation starts [s]; if ``None``, 1.2 s after
            ``stabilize_at``.
    """

    reads_estimate = False

    def __init__(
        self,
        controllers: GraspControllers | None = None,
        control_dt: float = 1e-3,
        stabilize_at: float | None = None,
        manipulate_at: float | None = None,
    ) -> None:
        """Check the timetable's order."""
        super().__init__(controllers, control_dt)
        if stabilize_at is None:
            plan = self.controllers
            model = plan.model
            path = np.linalg.norm(
                model.static_equilibrium(ObjectRanges().touch_tension[1])
                - model.static_equilibrium(plan.preshape_tension)
            )
            stabilize_at = plan.preshape_time + float(path) / plan.close_speed + 0.05
        if manipulate_at is None:
            manipulate_at = stabilize_at + 1.2
        if not (self.controllers.preshape_time < stabilize_at < manipulate_at):
            raise ValueError(
                "the timetable must satisfy preshape_time < stabilize_at < manipulate_at "
                f"[s], got {self.controllers.preshape_time}, {stabilize_at!r}, "
                f"{manipulate_at!r}"
            )
        self.stabilize_at = float(stabilize_at)
        self.manipulate_at = float(manipulate_at)

    def rule(self) -> rules.Rule:
        """The timetable."""
        return rules.Rule(
            "timetable",
            rules.timetable_decide,
            np.array(
                [self.controllers.preshape_time, self.stabilize_at, self.manipulate_at]
            ),
            self.choices(),
        )


class EventSwitching(SwitchingPolicy):
    """The grasp's controllers switched on events, bumpless, never back.

    Preshape from 0, close from ``preshape_time``; at the first measured touch
    (the supervisor's filtered force above ``touch_threshold``) the force
    controller on a light contact (``hold``); when the task confirms the touch
    (its stabilize phase), the force controller on ``F_ref``; when the task's
    phase asks for manipulation, the manipulation controller, its travel
    measured from where the touch began (the supervisor's
    :meth:`~.estimate.GraspEstimator.confirm_touch`). The switches are the
    supervisor's own (bumpless); what it lacks are the domains: it never
    falls back.

    Args:
        controllers: The grasp's controllers.
        control_dt: The environment's control period [s].
        touch_threshold: Filtered measured force that counts as the touch [N].
    """

    def __init__(
        self,
        controllers: GraspControllers | None = None,
        control_dt: float = 1e-3,
        touch_threshold: float = 0.1,
    ) -> None:
        """Check the threshold."""
        super().__init__(controllers, control_dt)
        if not (touch_threshold >= 0 and math.isfinite(touch_threshold)):
            raise ValueError(
                "touch_threshold must be non-negative and finite [N], "
                f"got {touch_threshold!r}"
            )
        self.touch_threshold = float(touch_threshold)

    def rule(self) -> rules.Rule:
        """The events."""
        return rules.Rule(
            "events",
            rules.event_decide,
            np.array([self.controllers.preshape_time, self.touch_threshold]),
            self.choices(),
        )
