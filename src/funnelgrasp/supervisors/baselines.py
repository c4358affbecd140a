"""Simpler switching baselines: what the funnels must beat.

- :class:`TimedSwitching`: the grasp's controllers on a fixed timetable, blind
  to contact (what a designer without events or domains would do).
- :class:`ApproachOnly`: the approach controller alone (preshape, then close):
  no force control, no manipulation.
"""

from __future__ import annotations

import numpy as np

from funnelgrasp.sim.closed_loop import Measurement
from funnelgrasp.supervisors.policy import GraspControllers, SwitchingPolicy

__all__ = ["ApproachOnly", "TimedSwitching"]


class ApproachOnly(SwitchingPolicy):
    """Preshape, then close; nothing else."""

    def _choose(
        self, obs: np.ndarray, measurement: Measurement
    ) -> tuple[str, str] | None:
        if self.active == "":
            return "preshape", "start"
        if self.active == "preshape" and self.time >= self.controllers.preshape_time:
            return "close", "timetable"
        return None


class TimedSwitching(ApproachOnly):
    """The grasp's controllers on a fixed timetable.

    Preshape from 0, close from ``preshape_time``, stabilize from
    ``stabilize_at``, manipulate from ``manipulate_at`` (seconds into the
    episode), whatever the measurements say. The manipulation controller
    counts the fingertip where the stabilization began as the touch point.

    Args:
        controllers: The grasp's controllers.
        control_dt: The environment's control period [s].
        stabilize_at: When force control starts [s]; after the close has
            reached the last touch pose of the drawn objects (2 N of tension:
            1.35 s into the episode with the default preshape and close).
        manipulate_at: When manipulation starts [s].
    """

    def __init__(
        self,
        controllers: GraspControllers | None = None,
        control_dt: float = 1e-3,
        stabilize_at: float = 1.4,
        manipulate_at: float = 2.6,
    ) -> None:
        """Check the timetable's order."""
        super().__init__(controllers, control_dt)
        if not (self.controllers.preshape_time < stabilize_at < manipulate_at):
            raise ValueError(
                "the timetable must satisfy preshape_time < stabilize_at < manipulate_at "
                f"[s], got {self.controllers.preshape_time}, {stabilize_at!r}, "
                f"{manipulate_at!r}"
            )
        self.stabilize_at = float(stabilize_at)
        self.manipulate_at = float(manipulate_at)

    def _choose(
        self, obs: np.ndarray, measurement: Measurement
    ) -> tuple[str, str] | None:
        approach = super()._choose(obs, measurement)  # preshape, then close
        if approach is not None:
            return approach
        if self.active == "close" and self.time >= self.stabilize_at:
            tip = self.controllers.model.fingertip_position(measurement.q)
            self.touch_point = tip[0]
            return "stabilize", "timetable"
        if self.active == "stabilize" and self.time >= self.manipulate_at:
            return "manipulate", "timetable"
        return None
