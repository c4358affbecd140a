"""The paper's controllers and velocity estimators, batched and measurement-only."""

from funnelgrasp.controllers.actuation import ACTION_BOUNDS, TendonActuation
from funnelgrasp.controllers.approach import FIG2_TARGET, GraspApproachController
from funnelgrasp.controllers.estimators import (
    NonlinearObserver,
    NumericalDifferentiator,
    measured_contact_torque,
)
from funnelgrasp.controllers.force import ContactForceController
from funnelgrasp.controllers.manipulation import ManipulationController
from funnelgrasp.controllers.reference import MinimumJerkReference

__all__ = [
    "ACTION_BOUNDS",
    "FIG2_TARGET",
    "ContactForceController",
    "GraspApproachController",
    "ManipulationController",
    "MinimumJerkReference",
    "NonlinearObserver",
    "NumericalDifferentiator",
    "TendonActuation",
    "measured_contact_torque",
]
