"""Sampled controllers as policies: SB3's ``predict``, a switch log, and the grasp's controllers.

:class:`SwitchingPolicy` is what every hybrid controller here shares: it reads
the environment's observation (measured ``q``, measured fingertip force,
``F_ref``, ``s*``), keeps the time, runs one sampled controller
(:mod:`funnelgrasp.controllers`) at a time, logs every switch with its time,
from, to and reason, and offers Stable-Baselines3's
``predict(obs, state, episode_start, deterministic)`` so that it is evaluated
exactly like a policy. Subclasses say when to switch (:meth:`_choose`).

:class:`GraspControllers` builds the controllers of a grasp in tendon mode: a
fast *preshape* to a pose the drawn objects cannot be touching, a slow
*close* through the poses where they can, the contact-force controller and the
manipulation controller.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers import (
    ContactForceController,
    GraspApproachController,
    ManipulationController,
)
from funnelgrasp.controllers.actuation import TendonActuation
from funnelgrasp.controllers.base import PIDController
from funnelgrasp.plant import FingerModel, FingerParams
from funnelgrasp.sim.closed_loop import Measurement
from funnelgrasp.tasks import (
    OBS_FORCE,
    OBS_FORCE_REFERENCE,
    OBS_Q,
    OBS_TARGET,
    ObjectRanges,
)

__all__ = ["GraspControllers", "Switch", "SwitchingPolicy"]

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Switch:
    """One switch: at ``time`` [s] from controller ``source`` to ``destination``, and why."""

    time: float
    source: str
    destination: str
    reason: str


@dataclass
class GraspControllers:
    """The controllers of a grasp (tendon mode), built from what was measured.

    The drawn objects touch the fingertip on its closing path at a tension in
    ``ObjectRanges.touch_tension`` (1–2 N); the rest poses below
    ``preshape_tension`` cannot touch them, so the finger goes there fast and
    closes slowly from there to the rest pose of ``close_tension``: the impact
    at first touch grows with the closing speed.

    Attributes:
        params: The finger (known to the controllers).
        preshape_tension: Rest pose of the preshape [N of tension].
        preshape_time: Length of the preshape move [s].
        close_tension: Rest pose the close aims at [N of tension].
        close_time: Length of the close move [s].
        manipulation_time: Length of the manipulation's move to ``s*`` [s].
        force_time_constant: The force controller's filter on the measured
            force [s]: at ten times the noise the raw force misses the
            stabilize task's tolerance and the filtered one meets it
            (``test_a_force_filter_holds_the_force_at_ten_times_the_noise``).
            The manipulation's band guard reads the raw force (docs/manipulation.md).
    """

    params: FingerParams = field(default_factory=FingerParams)
    preshape_tension: float = 0.8
    preshape_time: float = 0.4
    close_tension: float = 2.6
    close_time: float = 1.6
    manipulation_time: float = 0.5
    force_time_constant: float = 0.1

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
        for name in ("preshape_time", "close_time", "manipulation_time"):
            if not (getattr(self, name) > 0):
                raise ValueError(
                    f"{name} must be positive [s], got {getattr(self, name)!r}"
                )
        self.model = FingerModel(self.params)

    def preshape_controller(self) -> PIDController:
        """GAC to the preshape pose."""
        return GraspApproachController(
            self.params,
            self.model.static_equilibrium(self.preshape_tension),
            duration=self.preshape_time,
            action_mode="tendon",
        )

    def close_controller(self, obs: Array | None = None) -> PIDController:
        """GAC from where the finger is to the closed pose, slowly.

        From the preshape pose the move takes ``close_time``; from elsewhere
        (observation ``obs``) its length scales with the tension still to
        close, so the closing speed, and with it the impact at the touch, does
        not depend on where the close begins (at least a tenth of ``close_time``).
        """
        duration = self.close_time
        if obs is not None:
            rest_tension = float(TendonActuation(self.params).rest_tension(obs[OBS_Q]))
            share = (self.close_tension - rest_tension) / (
                self.close_tension - self.preshape_tension
            )
            duration = self.close_time * min(max(share, 0.1), 2.0)
        return GraspApproachController(
            self.params,
            self.model.static_equilibrium(self.close_tension),
            duration=duration,
            action_mode="tendon",
        )

    def stabilize_controller(self, obs: Array) -> PIDController:
        """The contact-force controller on the observed ``F_ref``."""
        return ContactForceController(
            self.params,
            force_reference=float(obs[OBS_FORCE_REFERENCE]),
            action_mode="tendon",
            force_time_constant=self.force_time_constant,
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
        )


class SwitchingPolicy(abc.ABC):
    """One sampled controller at a time, switched by :meth:`_choose`, with SB3's ``predict``.

    Args:
        controllers: The grasp's controllers.
        control_dt: The environment's control period [s].
    """

    def __init__(
        self, controllers: GraspControllers | None = None, control_dt: float = 1e-3
    ) -> None:
        """Start without an episode (the first ``predict`` begins one)."""
        if not (control_dt > 0):
            raise ValueError(f"control_dt must be positive [s], got {control_dt!r}")
        self.controllers = controllers or GraspControllers()
        self.control_dt = float(control_dt)
        self.switches: list[Switch] = []
        self.active = ""
        self.controller: PIDController | None = None
        self.time = 0.0
        self.touch_point: Array | None = None
        self._started = False
        self._steps = 0  # time is steps × control_dt: no drift from summing

    # -- hooks ------------------------------------------------------------------
    @abc.abstractmethod
    def _choose(self, obs: Array, measurement: Measurement) -> tuple[str, str] | None:
        """``(controller name, reason)`` to switch to now, or ``None`` to keep the active one."""

    def build(self, name: str, obs: Array) -> PIDController:
        """A fresh controller ``name`` (preshape, close, stabilize, manipulate) for ``obs``.

        Raises:
            ValueError: For another name.
        """
        plan = self.controllers
        if name == "preshape":
            return plan.preshape_controller()
        if name == "close":
            return plan.close_controller(obs)
        if name == "stabilize":
            return plan.stabilize_controller(obs)
        if name == "manipulate":
            return plan.manipulate_controller(obs, self.touch_point)
        raise ValueError(
            "controller name must be 'preshape', 'close', 'stabilize' or 'manipulate', "
            f"got {name!r}"
        )

    # -- the policy -------------------------------------------------------------
    def reset(self) -> None:
        """Forget the episode: the next ``predict`` starts a new one."""
        self._started = False

    def switch(
        self, name: str, reason: str, obs: Array, measurement: Measurement
    ) -> None:
        """Start controller ``name`` now, bumpless, and log it.

        Every switch is bumpless (:meth:`PIDController.take_over`): the new
        controller starts from the previous one's velocity estimate and
        tension. Without it the handover from the force controller to the
        manipulation drops the several newtons the force integrator held in
        one sample, and a fall back from a contact controller drops the
        contact; the approach controllers are stiff enough (``K_cp``) that a
        carried tension offsets their pose by hundredths of a radian.
        """
        self.switches.append(Switch(self.time, self.active, name, reason))
        self.active = name
        previous = self.controller
        self.controller = self.build(name, obs)
        self.controller.reset(self.time, measurement)
        if previous is not None:
            self.controller.take_over(previous, measurement)

    def predict(
        self,
        observation: npt.ArrayLike,
        state: Any = None,
        episode_start: npt.ArrayLike | None = None,
        deterministic: bool = True,
    ) -> tuple[npt.NDArray[np.float32], Any]:
        """The tension for one observation ``(8,)``, SB3's ``predict`` signature.

        ``episode_start`` true (or the first call after :meth:`reset`) begins
        an episode: time 0, an empty switch log. ``state`` is passed through;
        ``deterministic`` is ignored (the controllers are deterministic).

        Returns:
            ``(action (1,) float32 [N], state)``.
        """
        obs = np.asarray(observation, dtype=np.float64)
        if obs.ndim != 1 or obs.shape[0] < 5:
            raise ValueError(
                f"observation must be one env's observation (8,) or (10,), got {obs.shape}"
            )
        if episode_start is not None and bool(np.any(episode_start)):
            self._started = False
        measurement = Measurement(obs[None, OBS_Q].copy(), np.array([obs[OBS_FORCE]]))
        if not self._started:
            self._started = True
            self._steps = 0
            self.time = 0.0
            self.switches = []
            self.active = ""
            self.controller = None  # nothing carries over from the last episode
            self.touch_point = None
        else:
            self._steps += 1
            self.time = self._steps * self.control_dt
        choice = self._choose(obs, measurement)
        if choice is not None:
            self.switch(*choice, obs, measurement)
        assert self.controller is not None, (
            "_choose must pick a controller at the start"
        )
        action = np.asarray(self.controller.update(self.time, measurement), np.float32)
        return action.reshape(1), state

    def switch_log(self) -> list[dict[str, float | str]]:
        """The switches of the current episode as JSON-ready dicts."""
        return [vars(s).copy() for s in self.switches]
