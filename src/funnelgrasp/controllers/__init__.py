"""The paper's controllers and velocity estimators, batched and measurement-only."""

from funnelgrasp.controllers.actuation import ACTION_BOUNDS, TendonActuation
from funnelgrasp.controllers.approach import FIG2_TARGET, GraspApproachController
from funnelgrasp.controllers.estimators import (
    NonlinearObserver,
    NumericalDifferentiator,
    measured_contact_torque,
)
from funnelgrasp.controllers.force import ContactForceController
from funnelgrasp.controllers.grasp import GraspControllers
from funnelgrasp.controllers.manipulation import ManipulationController
from funnelgrasp.controllers.reference import MinimumJerkReference, RampReference

__all__ = [
    "ACTION_BOUNDS",
    "FIG2_TARGET",
    "ContactForceController",
    "GraspApproachController",
    "GraspControllers",
    "ManipulationController",
    "MinimumJerkReference",
    "NonlinearObserver",
    "NumericalDifferentiator",
    "RampReference",
    "TendonActuation",
    "measured_contact_torque",
]
