"""Pushes: short disturbance forces on the finger during chosen phases of the task.

:class:`Pushes` wraps a single ``UnderactuatedFinger-v0`` env. Each time the
task enters one of ``phases``, a push is drawn: a force on the distal link
(perpendicular to it at its tip, positive in flexion) of magnitude in
``magnitude`` and random sign, starting ``delay`` seconds into the phase, for
``duration`` seconds. The controller is not told; ``info["push"]`` says what
acts now [N]. The pushes come from the wrapper's own generator, seeded from
the reset's seed, so a pushed evaluation meets the same objects and noise as
an unpushed one with the same seeds.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from funnelgrasp.checks import check_interval, check_positive
from funnelgrasp.tasks import PHASES

__all__ = ["PushConfig", "PushSchedule", "Pushes"]

#: second word of the pushes' seed: not the env's stream
_PUSH_STREAM = 0x9057


@dataclass(frozen=True)
class PushConfig:
    """What pushes an episode gets.

    Attributes:
        phases: The phases that get one push each (of :data:`PHASES`).
        magnitude: ``(low, high)`` of the push's force on the distal link [N].
        delay: ``(low, high)`` of its start after the phase begins [s].
        duration: How long it lasts [s].
    """

    phases: tuple[str, ...] = ("stabilize", "manipulate")
    magnitude: tuple[float, float] = (0.2, 0.5)
    delay: tuple[float, float] = (0.05, 0.3)
    duration: float = 0.05

    def __post_init__(self) -> None:
        """Validate."""
        for phase in self.phases:
            if phase not in PHASES:
                raise ValueError(f"phases must be some of {PHASES}, got {phase!r}")
        for name, unit in (("magnitude", "N"), ("delay", "s")):
            check_interval(name, getattr(self, name), unit, floor=0.0)
        check_positive("duration", self.duration, "s")

    def as_dict(self) -> dict[str, Any]:
        """For the JSON records."""
        return asdict(self)


class PushSchedule:
    """One episode's pushes: drawn as its phases begin, and the force of each step.

    What :class:`Pushes` does to one env, apart from the env: the batched
    runner (:mod:`funnelgrasp.runner.episodes`) keeps one per episode.

    Args:
        config: The pushes.
        control_dt: The env's control period [s].
    """

    def __init__(self, config: PushConfig, control_dt: float) -> None:
        """No episode yet: :meth:`reset` starts one."""
        self.config = config
        self.control_dt = float(control_dt)
        self._rng = np.random.default_rng(_PUSH_STREAM)
        self._phase = ""
        self._window: tuple[int, int] | None = None  # [first, last) step
        self._force = 0.0
        self.applied = 0.0  # the force the env's plant holds now
        self.pushes: list[dict[str, float | str]] = []

    def reset(self, seed: int | None, phase: str) -> None:
        """A new episode starting in ``phase``; a seed also seeds the pushes."""
        if seed is not None:
            self._rng = np.random.default_rng([seed, _PUSH_STREAM])
        self._phase = phase
        self._window = None
        self.applied = 0.0  # the reset repacked the plant without a push
        self.pushes = []
        self._enter(phase, 0.0)

    def _enter(self, phase: str, now: float) -> None:
        """Draw the push of a phase just begun."""
        if phase not in self.config.phases:
            return
        dt = self.control_dt
        start = now + self._rng.uniform(*self.config.delay)
        first = round(start / dt)  # whole steps: no rounding at the window's ends
        self._window = (first, first + max(1, round(self.config.duration / dt)))
        sign = 1.0 if self._rng.random() < 0.5 else -1.0
        self._force = sign * self._rng.uniform(*self.config.magnitude)
        self.pushes.append({"phase": phase, "start": start, "force": self._force})

    @property
    def window(self) -> tuple[int, int, float] | None:
        """The current phase's push: its steps ``[first, last)`` and force [N] (``None``: none)."""
        if self._window is None:
            return None
        return (*self._window, self._force)

    def force_at(self, step: int) -> float:
        """The push [N] that acts during the episode's step ``step`` (0 outside a window)."""
        if self._window is not None and self._window[0] <= step < self._window[1]:
            return self._force
        return 0.0

    def after_step(self, phase: str, time: float) -> None:
        """The step ended in ``phase`` at ``time`` [s]: a phase begun draws its push."""
        if phase != self._phase:
            self._phase = phase
            self._window = None
            self._enter(phase, time)


class Pushes(gym.Wrapper):
    """Push the finger once in each of the configured phases.

    Args:
        env: A single ``UnderactuatedFinger-v0`` env (wrappers allowed).
        config: The pushes; :class:`PushConfig` defaults if ``None``.
    """

    def __init__(self, env: gym.Env, config: PushConfig | None = None) -> None:
        """Wrap; pushes start at the next reset."""
        super().__init__(env)
        self.config = config or PushConfig()
        self.schedule = PushSchedule(
            self.config, float(self.env.unwrapped.batch.control_dt)
        )

    @property
    def pushes(self) -> list[dict[str, float | str]]:
        """The pushes of the current episode: phase, start [s] and force [N]."""
        return self.schedule.pushes

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset the env; a seed also seeds the pushes."""
        obs, info = self.env.reset(seed=seed, options=options)
        self.schedule.reset(seed, info.get("phase", ""))
        info["push"] = 0.0
        return obs, info

    def step(self, action: Any):
        """Step with the push that acts during this step."""
        batch = self.env.unwrapped.batch
        force = self.schedule.force_at(batch.steps_of(0))
        if force != self.schedule.applied:
            batch.push(0, (0.0, force))
            self.schedule.applied = force
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["push"] = force
        self.schedule.after_step(info["phase"], float(info["time"]))
        return obs, reward, terminated, truncated, info
