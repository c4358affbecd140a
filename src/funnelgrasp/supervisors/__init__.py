"""Hybrid controllers over the grasp's funnels, and the simpler baselines.

- :mod:`.policy`: :class:`SwitchingPolicy` (one sampled controller at a time,
  a switch log, SB3's ``predict``) and :class:`GraspControllers`.
- :mod:`.baselines`: :class:`TimedSwitching` and :class:`ApproachOnly`.
- :mod:`.estimate`: the supervisor's estimate (features) and :class:`Box`.
- :mod:`.funnels`: :class:`GraspFunnel` and :func:`grasp_funnels`.
- :mod:`.supervisor`: :class:`FunnelSupervisor` (``verify``, the run-time rules).
"""

from funnelgrasp.supervisors.baselines import ApproachOnly, TimedSwitching
from funnelgrasp.supervisors.estimate import Box, GraspEstimator
from funnelgrasp.supervisors.funnels import FunnelLike, GraspFunnel, grasp_funnels
from funnelgrasp.supervisors.policy import GraspControllers, Switch, SwitchingPolicy
from funnelgrasp.supervisors.supervisor import FunnelSupervisor, VerifyReport

__all__ = [
    "ApproachOnly",
    "Box",
    "FunnelLike",
    "FunnelSupervisor",
    "GraspControllers",
    "GraspEstimator",
    "GraspFunnel",
    "Switch",
    "SwitchingPolicy",
    "TimedSwitching",
    "VerifyReport",
    "grasp_funnels",
]
