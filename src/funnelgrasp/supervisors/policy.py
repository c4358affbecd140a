"""Sampled controllers as policies: SB3's ``predict`` and a switch log.

:class:`SwitchingPolicy` is what every hybrid controller here shares: it reads
the environment's observation (measured ``q``, measured fingertip force,
``F_ref``, ``s*``), keeps the time, runs one sampled controller
(:mod:`funnelgrasp.controllers`) at a time, logs every switch with its time,
from, to and reason, and offers Stable-Baselines3's
``predict(obs, state, episode_start, deterministic)`` so that it is evaluated
exactly like a policy. Subclasses say when to switch (:meth:`_choose`).

The controllers themselves are :class:`~funnelgrasp.controllers.grasp.GraspControllers`.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers.base import PIDController
from funnelgrasp.controllers.grasp import GraspControllers
from funnelgrasp.sim.closed_loop import Measurement
from funnelgrasp.tasks import OBS_FORCE, OBS_Q

__all__ = ["Switch", "SwitchingPolicy"]

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Switch:
    """One switch: at ``time`` [s] from controller ``source`` to ``destination``, and why."""

    time: float
    source: str
    destination: str
    reason: str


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
    def _choose(self, obs: Array, measurement: Measurement) -> tuple[str, str] | None:
        """``(controller name, reason)`` to switch to now, or ``None`` to keep the active one.

        The estimate first (:meth:`_estimate`), then the rule (:meth:`_decide`):
        the batched runner (:mod:`.batch`) forms the estimates of many episodes
        at once and asks :meth:`_decide` only of the episodes where a rule may fire.
        """
        return self._decide(self._estimate(obs), measurement)

    def _estimate(self, obs: Array) -> Array | None:
        """The estimate the rule reads at this sample (``None``: the rule reads none)."""
        del obs  # a timetable reads the clock only
        return None

    @abc.abstractmethod
    def _decide(
        self, estimate: Array | None, measurement: Measurement
    ) -> tuple[str, str] | None:
        """The switching rule: ``(controller name, reason)`` now, or ``None``."""

    def build(self, name: str, obs: Array) -> PIDController:
        """A fresh controller ``name`` (preshape, close, stabilize, hold, manipulate) for ``obs``.

        Raises:
            ValueError: For another name.
        """
        return self.controllers.build(name, obs, self.touch_point)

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
        if (
            self.controller is None
        ):  # a bug here, not the caller's: still checked under -O
            raise RuntimeError("_choose must pick a controller at the start")
        self.controller.observe(obs)
        action = np.asarray(self.controller.update(self.time, measurement), np.float32)
        return action.reshape(1), state

    def switch_log(self) -> list[dict[str, float | str]]:
        """The switches of the current episode as JSON-ready dicts."""
        return [vars(s).copy() for s in self.switches]
