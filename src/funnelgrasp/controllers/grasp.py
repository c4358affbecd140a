"""The controllers of a grasp in tendon mode, built from what the task and the contact law allow.

:class:`GraspControllers` builds them: a fast *preshape* to a pose the drawn
objects cannot be touching, a *close* through the poses where they can at a
speed whose impact the contact law bounds (:mod:`.impact`), the contact-force
controller on a light contact (*hold*) and on ``F_ref`` (*stabilize*), and the
manipulation controller. The funnels and the switching baselines run these same
controllers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers.approach import GraspApproachController
from funnelgrasp.controllers.base import PIDController
from funnelgrasp.controllers.force import ContactForceController
from funnelgrasp.controllers.impact import close_speed
from funnelgrasp.controllers.manipulation import ManipulationController
from funnelgrasp.plant import FingerModel, FingerParams
from funnelgrasp.tasks import (
    OBS_FORCE_REFERENCE,
    OBS_TARGET,
    OUTSIDE_RANGES,
    ObjectRanges,
)

__all__ = ["GraspControllers"]

Array = npt.NDArray[np.float64]


@dataclass
class GraspControllers:
    """The controllers of a grasp (tendon mode).

    The drawn objects touch the fingertip on its closing path at a tension in
    ``ObjectRanges.touch_tension`` (1–2 N); the rest poses below
    ``preshape_tension`` cannot touch them, so the finger goes there fast and
    closes from there to the rest pose of ``close_tension`` at ``close_speed``:
    the impact at first touch grows with the closing speed, and the contact
    law gives the speed that keeps it under ``impact_budget`` on the stiffest
    object the close is designed for.

    Attributes:
        params: The finger (known to the controllers).
        preshape_tension: Rest pose of the preshape [N of tension].
        preshape_time: Length of the preshape move [s].
        close_tension: Rest pose the close aims at [N of tension].
        impact_budget: The largest impact force the close may cause on the
            stiffest object it is designed for (:data:`OUTSIDE_RANGES`'s) [N]:
            a share of the task's 1 N impact bound, the rest left for the
            push before the force controller takes over and its overshoot.
        close_speed: The close's constant speed along the tendon's path
            [rad/s]; if ``None``, the fastest whose impact stays under
            ``impact_budget`` (:func:`~funnelgrasp.controllers.impact.close_speed`).
        manipulation_time: Length of the manipulation's move to ``s*`` [s].
        force_time_constant: The force controller's filter on the measured
            force [s]: at ten times the noise the raw force misses the
            stabilize task's tolerance and the filtered one meets it
            (``test_a_force_filter_holds_the_force_at_ten_times_the_noise``).
            The manipulation's band guard has its own (``guard_time_constant``).
        hold_force: The light contact held from the touch until the task
            confirms it, and for good where the task gives no force reference
            (``approach``) [N]: between the touch threshold and the task's
            impact bound, with room for the force controller's overshoot on
            either side, and inside the stabilization's domain for every
            ``F_ref`` of the tasks.
        guard_time_constant: The manipulation's filter on the force its band
            guard reads [s]: short, because a guard that sees the force leave
            the band late loses the contact (0.1 s did), but not raw, because
            the guard acts on one side of the band only, so it rectifies the
            sensor's noise into a push (at ten times the noise the raw force
            crosses the band's floor on noise and the object is held short
            of ``s*``).
        guard_margin: How far inside the task's force band the guard acts
            [N]: the force controlled near the guard's floor wanders below it
            by the sensor's noise through the loop, and must not leave the band.
        force_rate: How fast the stabilization's reference moves from the
            force it starts at to ``F_ref``, ``(raising, lowering)`` [N/s],
            ``None`` for a step: a hard press is let off slowly (stepped down,
            the tension drops to nothing, the fingertip leaves the object and
            comes back fast: the hold's domain measurement hit 5 N that way),
            and a force is raised by a step: on a soft slide a high ``F_ref``
            carries the object towards where the fingertip slides off it (the
            tip follows its arc, the object its slide), and the task's dwell
            on ``F_ref`` is met sooner while the slide's damper still holds the
            object back (the full task's comparison, 200 objects from seed 0:
            195 succeeded with a 1 N/s ramp both ways, 197 with the step up).
        hold_rate: The same for the hold's reference to ``hold_force``: a ramp
            both ways, because the hold is entered where the approach's goal
            says a touch began, and at ten times the noise that estimate can
            be well under the true force (stepped up from there, the hold's
            overshoot broke the approach task's 1 N impact bound in 3 of 200
            episodes).
    """

    params: FingerParams = field(default_factory=FingerParams)
    preshape_tension: float = 0.8
    preshape_time: float = 0.4
    close_tension: float = 2.6
    impact_budget: float = 0.3
    close_speed: float | None = None
    manipulation_time: float = 0.5
    force_time_constant: float = 0.1
    hold_force: float = 0.25
    force_rate: tuple[float | None, float | None] = (None, 1.0)
    hold_rate: tuple[float | None, float | None] = (1.0, 1.0)
    guard_time_constant: float = 0.02
    guard_margin: float = 0.07

    def __post_init__(self) -> None:
        """Check the plan against the environment's touch tensions."""
        low = ObjectRanges().touch_tension[0]
        if not (0 <= self.preshape_tension < low):
            raise ValueError(
                f"preshape_tension must be in [0, {low}) N (below the first touch), "
                f"got {self.preshape_tension!r}"
            )
        if not (self.close_tension > self.preshape_tension):
            raise ValueError(
                f"close_tension must exceed preshape_tension = {self.preshape_tension} N, "
                f"got {self.close_tension!r}"
            )
        for name, unit in (
            ("preshape_time", "s"),
            ("manipulation_time", "s"),
            ("hold_force", "N"),
            ("impact_budget", "N"),
            ("guard_time_constant", "s"),
            ("guard_margin", "N"),
        ):
            if not (getattr(self, name) > 0):
                raise ValueError(
                    f"{name} must be positive [{unit}], got {getattr(self, name)!r}"
                )
        for name in ("force_rate", "hold_rate"):  # refused now, not mid-episode
            try:
                ContactForceController(reference_rate=getattr(self, name))
            except ValueError as error:
                raise ValueError(f"{name}: {error}") from None
        self.model = FingerModel(self.params)
        if self.close_speed is None:
            self.close_speed = close_speed(
                self.model, self.impact_budget, OUTSIDE_RANGES
            )
        elif not (self.close_speed > 0):
            raise ValueError(
                f"close_speed must be positive [rad/s], got {self.close_speed!r}"
            )

    #: the controllers :meth:`build` builds, by name
    NAMES = ("preshape", "close", "hold", "stabilize", "manipulate")

    def build(
        self, name: str, obs: Array, touch_point: Array | None = None
    ) -> PIDController:
        """A fresh controller ``name`` (one of :attr:`NAMES`) for observation ``obs``.

        Args:
            name: Which controller.
            obs: The observation it starts at (``F_ref``, ``s*``).
            touch_point: For ``manipulate``: where the fingertip touched [m].

        Raises:
            ValueError: For another name.
        """
        if name == "preshape":
            return self.preshape_controller()
        if name == "close":
            return self.close_controller(obs)
        if name == "stabilize":
            return self.stabilize_controller(obs)
        if name == "hold":
            return self.hold_controller(obs)
        if name == "manipulate":
            return self.manipulate_controller(obs, touch_point)
        raise ValueError(f"controller name must be one of {self.NAMES}, got {name!r}")

    def preshape_controller(self) -> PIDController:
        """GAC to the preshape pose."""
        return GraspApproachController(
            self.params,
            self.model.static_equilibrium(self.preshape_tension),
            duration=self.preshape_time,
            action_mode="tendon",
        )

    def close_controller(self, obs: Array | None = None) -> PIDController:
        """GAC from where the finger is to the closed pose, at ``close_speed``.

        The reference ramps along a straight line at a constant speed, so the
        closing speed at the touch, and with it the impact, does not depend on
        where the close begins or where the object is.
        """
        return GraspApproachController(
            self.params,
            self.model.static_equilibrium(self.close_tension),
            speed=self.close_speed,
            action_mode="tendon",
        )

    def stabilize_controller(self, obs: Array) -> PIDController:
        """The contact-force controller on the observed ``F_ref``."""
        return self._force_controller(float(obs[OBS_FORCE_REFERENCE]), self.force_rate)

    def hold_controller(self, obs: Array | None = None) -> PIDController:
        """The contact-force controller on the light contact ``hold_force``."""
        return self._force_controller(self.hold_force, self.hold_rate)

    def _force_controller(
        self,
        reference: float,
        rate: tuple[float | None, float | None],
    ) -> PIDController:
        """The grasp's contact-force controller on ``reference`` [N], filtered, at ``rate``."""
        return ContactForceController(
            self.params,
            force_reference=reference,
            action_mode="tendon",
            force_time_constant=self.force_time_constant,
            reference_rate=rate,
        )

    def manipulate_controller(
        self, obs: Array, touch_point: Array | None
    ) -> PIDController:
        """The manipulation controller on the observed ``s*`` from ``touch_point`` [m]."""
        return ManipulationController(
            self.params,
            target=float(obs[OBS_TARGET]),
            touch_point=touch_point,
            move_time=self.manipulation_time,
            force_time_constant=self.guard_time_constant,
            band_margin=self.guard_margin,
        )
