"""Hybrid controllers over the grasp's funnels, and the simpler baselines.

- :mod:`.policy`: :class:`SwitchingPolicy` (one sampled controller at a time,
  a switch log, SB3's ``predict``).
- :mod:`.baselines`: :class:`EventSwitching`, :class:`TimedSwitching` and
  :class:`ApproachOnly`.
- :mod:`.supervisor`: :class:`FunnelSupervisor` (``verify``, the run-time rules).

The funnels it composes (:class:`~funnelgrasp.funnels.Funnel`, the boxes,
the estimate, the grasp's funnels and their evidence) are in
:mod:`funnelgrasp.funnels`; the controllers they run are
:class:`~funnelgrasp.controllers.GraspControllers`.
"""

from funnelgrasp.supervisors.baselines import (
    ApproachOnly,
    EventSwitching,
    TimedSwitching,
)
from funnelgrasp.supervisors.policy import Switch, SwitchingPolicy
from funnelgrasp.supervisors.supervisor import FunnelSupervisor, VerifyReport

__all__ = [
    "ApproachOnly",
    "EventSwitching",
    "FunnelSupervisor",
    "Switch",
    "SwitchingPolicy",
    "TimedSwitching",
    "VerifyReport",
]
