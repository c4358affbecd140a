"""Hybrid controllers over the grasp's funnels, and the simpler baselines (DESIGN §5).

- :mod:`.policy`: :class:`SwitchingPolicy` (one sampled controller at a time,
  a switch log, SB3's ``predict``) and :class:`GraspControllers`.
- :mod:`.baselines`: :class:`TimedSwitching` and :class:`ApproachOnly`.
"""

from funnelgrasp.supervisors.baselines import ApproachOnly, TimedSwitching
from funnelgrasp.supervisors.policy import GraspControllers, Switch, SwitchingPolicy

__all__ = [
    "ApproachOnly",
    "GraspControllers",
    "Switch",
    "SwitchingPolicy",
    "TimedSwitching",
]
