"""The grasp's funnels: preshape, approach, hold, stabilize, manipulate.

In order (each one's goal lies inside the next one's domain with the runtime
margins; ``FunnelSupervisor.verify`` checks it):

1. ``preshape``: the GAC to the rest pose of 0.8 N, fast; the root of the
   chain (its domain is every free state the finger can be in, so it is where
   control falls back to when nothing else applies).
2. ``approach``: the GAC from the preshape pose through the poses where
   objects can be touched, at a speed whose impact the contact law bounds.
   Its goal is a light contact.
3. ``hold``: the contact-force controller on a light contact
   (``GraspControllers.hold_force``) until the task confirms the touch; a task
   without a force reference (``approach``) ends here.
4. ``stabilize``: the contact-force controller on ``F_ref``; its goal is the
   force held and the task moved on to manipulation.
5. ``manipulate``: the manipulation controller to ``s*`` with the force band.

The boxes below are proposals, written from the controllers' design;
:func:`grasp_funnels` pairs them with the measurement stored for the
configured sensors (:mod:`.evidence`), and refuses when none holds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from funnelgrasp.controllers.grasp import GraspControllers
from funnelgrasp.funnels.estimate import Box
from funnelgrasp.funnels.evidence import (
    MissingEvidence,
    Sensors,
    Setting,
    load_evidence,
)
from funnelgrasp.funnels.funnel import Funnel
from funnelgrasp.tasks import ObjectRanges, TaskLimits

__all__ = [
    "GRASP_FUNNELS",
    "MissingEvidence",
    "grasp_funnels",
    "proposed_funnels",
]


# The boxes are proposals written from the controllers' design, with room for
# the runtime margins of both stored sensor settings (the default sensors and
# ten times their noise: ``funnelgrasp funnels`` measures the margins, and
# ``FunnelSupervisor.verify`` checks every handover with them). Where a feature's
# estimate carries a large error while a funnel runs (the observer's speed in
# contact, biased by the contact torque it does not know; the filtered force's
# lag at an impact), that funnel's domain bounds it loosely or not at all.


def _preshape_funnel(plan: GraspControllers, limits: TaskLimits) -> Funnel:
    return Funnel(
        "preshape",
        # any state not rushing at the object and not pressing hard: the fast
        # move opens or closes to a pose no drawn object can touch, so the root
        # catches what lost contact (measured: starts at 7–9 rad/s toward the
        # object hit it within 20 ms)
        domain=Box({"force": (-math.inf, 0.5), "speed": (0.0, 5.0)}),
        goal=Box(
            {
                "force": (-math.inf, limits.touch_force - 0.04),
                "rest_tension": (
                    plan.preshape_tension - 0.1,
                    plan.preshape_tension + 0.1,
                ),
                "off_path": (0.0, 0.05),
                "speed": (0.0, 0.3),
            }
        ),
        make=lambda obs, est: plan.preshape_controller(),
    )


def _approach_funnel(plan: GraspControllers, limits: TaskLimits) -> Funnel:
    # past the last touch pose of the drawn objects a free finger has missed its
    # object: the close would press on nothing (measured: it times out there)
    last_touch = ObjectRanges().touch_tension[1] + 0.1
    return Funnel(
        "approach",
        # past the preshape pose and not rushing: the close reaches the object at
        # its designed speed; it may run into light contact so that the
        # handover has room
        domain=Box(
            {
                "force": (-math.inf, 0.75),
                "rest_tension": (plan.preshape_tension - 0.2, last_touch),
                "off_path": (0.0, 0.1),
                "speed": (0.0, 2.0),
            }
        ),
        goal=Box(
            {
                # a light contact: what the hold's entry takes
                "force": (0.31, 0.6),
                "rest_tension": (plan.preshape_tension - 0.15, last_touch - 0.05),
                "off_path": (0.0, 0.08),
                "speed": (0.0, 0.8),
            }
        ),
        make=lambda obs, est: plan.close_controller(obs),
    )


def _hold_funnel(plan: GraspControllers, limits: TaskLimits) -> Funnel:
    return Funnel(
        "hold",
        # in contact below the impact bound, not rushing: the force controller
        # settles on the light contact, whatever the task's reference
        domain=Box(
            {
                "force": (limits.touch_force - 0.015, 0.9),
                "speed": (0.0, 3.0),
            }
        ),
        # the light contact held, and the task says the touch is confirmed
        # (a task without a force reference ends here, with the touch held)
        goal=Box(
            {
                "force": (plan.hold_force - 0.08, plan.hold_force + 0.08),
                "speed": (0.0, 0.3),
                "touch_confirmed": (1.0, 1.0),
            }
        ),
        make=lambda obs, est: plan.hold_controller(obs),
    )


def _stabilize_funnel(plan: GraspControllers, limits: TaskLimits) -> Funnel:
    return Funnel(
        "stabilize",
        # not pressing hard, not far over F_ref (the reference is let down from
        # the force it starts at), not rushing (a loose bound: in contact the
        # observer's speed is biased by the contact torque it does not know, by
        # over a rad/s), and the touch confirmed; no lower force bound: a
        # contact the estimate cannot tell from the sensor's noise is pressed
        # back on, not left
        domain=Box(
            {
                "force": (-math.inf, 0.75),
                "force_error": (-math.inf, 0.5),
                "speed": (0.0, 5.0),
                "touch_confirmed": (1.0, 1.0),
            }
        ),
        # the force held, and the task says so by asking for the manipulation
        goal=Box(
            {
                "force_error": (-0.03, 0.03),
                "speed": (0.0, 0.3),
                "manipulating": (1.0, 1.0),
                "touch_confirmed": (1.0, 1.0),
            }
        ),
        make=lambda obs, est: plan.stabilize_controller(obs),
    )


def _manipulate_funnel(plan: GraspControllers, limits: TaskLimits) -> Funnel:
    low, high = limits.force_band
    tolerance = limits.position_tolerance
    return Funnel(
        "manipulate",
        # the task asks for manipulation and the force is under the band's top;
        # no speed bound: while the manipulation runs, the observer's estimate
        # in the sliding contact is off by several rad/s (its measured margin),
        # so a bound would say nothing of the true speed (the measurement draws
        # starts up to 10 rad/s and counts the failures); no lower force bound:
        # the task itself ends a contact lost for long
        domain=Box(
            {
                "force": (-math.inf, high - 0.1),
                "manipulating": (1.0, 1.0),
            }
        ),
        goal=Box(
            {
                # the task's own goal: s within its tolerance of s*
                "travel_error": (-tolerance, tolerance),
                "force": (low + 0.05, high - 0.3),
                "speed": (0.0, 0.3),
                "manipulating": (1.0, 1.0),
            }
        ),
        make=lambda obs, est: plan.manipulate_controller(obs, est.touch_point),
    )


_PROPOSALS = (
    _preshape_funnel,
    _approach_funnel,
    _hold_funnel,
    _stabilize_funnel,
    _manipulate_funnel,
)
#: the grasp's funnels, in order
GRASP_FUNNELS = ("preshape", "approach", "hold", "stabilize", "manipulate")


def proposed_funnels(
    controllers: GraspControllers | None = None, limits: TaskLimits | None = None
) -> list[Funnel]:
    """The grasp's funnels with the boxes as written here, labelled proposals.

    What :func:`grasp_funnels` checks the stored evidence against, and what
    ``funnelgrasp funnels`` measures.
    """
    plan = controllers or GraspControllers()
    limits = limits or TaskLimits()
    return [build(plan, limits) for build in _PROPOSALS]


def grasp_funnels(
    controllers: GraspControllers | None = None,
    limits: TaskLimits | None = None,
    sensors: Sensors | None = None,
    object_ranges: ObjectRanges | None = None,
    evidence: Sequence[str | Path] | None = None,
) -> list[Funnel]:
    """The grasp's funnels with their stored evidence: preshape, approach, hold, stabilize, manipulate.

    Args:
        controllers: The grasp's controllers (their preshape pose, closing speed).
        limits: The task's thresholds (touch force, force band).
        sensors: ``(joint noise, force sensor)`` the evidence must hold for;
            :func:`~funnelgrasp.plant.sensors.default_sensors` if ``None``.
        object_ranges: The objects (and references) it must hold for; the
            env's defaults if ``None``.
        evidence: Folders to look in first (:func:`~.evidence.evidence_folders`).

    Raises:
        MissingEvidence: If no stored measurement holds for these sensors and
            objects, or the stored one was measured on other boxes,
            controllers, limits, finger or step (the message names what and the
            command that measures it).
    """
    setting = Setting(
        sensors,
        object_ranges,
        limits or TaskLimits(),
        controllers or GraspControllers(),
    )
    funnels = proposed_funnels(controllers, limits)
    record = load_evidence(setting, funnels, evidence)
    source = {key: record[key] for key in _SOURCE}
    for funnel in funnels:
        funnel.evidence = {
            **record["funnels"][funnel.name],
            "kind": "montecarlo",  # sampled starts, each simulated to its end
            "source": source,
        }
    return funnels


#: what each funnel's evidence says of the measurement it comes from
_SOURCE = (
    "command",
    "code_version",
    "fingerprint",
    "noise_scale",
    "sensors",
    "objects",
    "setting",
)
