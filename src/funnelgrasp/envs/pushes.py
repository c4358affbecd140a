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

__all__ = ["PushConfig", "Pushes"]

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
        self._rng = np.random.default_rng(_PUSH_STREAM)
        self._phase = ""
        self._window: tuple[int, int] | None = None  # [first, last) step
        self._force = 0.0
        self._applied = 0.0  # the force the env's plant holds now
        self.pushes: list[dict[str, float | str]] = []

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset the env; a seed also seeds the pushes."""
        if seed is not None:
            self._rng = np.random.default_rng([seed, _PUSH_STREAM])
        obs, info = self.env.reset(seed=seed, options=options)
        self._phase = info.get("phase", "")
        self._window = None
        self._applied = 0.0  # the reset repacked the plant without a push
        self.pushes = []
        self._enter(self._phase, 0.0)
        info["push"] = 0.0
        return obs, info

    def _enter(self, phase: str, now: float) -> None:
        """Draw the push of a phase just begun."""
        if phase not in self.config.phases:
            return
        dt = float(self.env.unwrapped.batch.control_dt)
        start = now + self._rng.uniform(*self.config.delay)
        first = round(start / dt)  # whole steps: no rounding at the window's ends
        self._window = (first, first + max(1, round(self.config.duration / dt)))
        sign = 1.0 if self._rng.random() < 0.5 else -1.0
        self._force = sign * self._rng.uniform(*self.config.magnitude)
        self.pushes.append({"phase": phase, "start": start, "force": self._force})

    def step(self, action: Any):
        """Step with the push that acts during this step."""
        batch = self.env.unwrapped.batch
        step = batch.steps_of(0)
        force = 0.0
        if self._window is not None and self._window[0] <= step < self._window[1]:
            force = self._force
        if force != self._applied:
            batch.push(0, (0.0, force))
            self._applied = force
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["push"] = force
        if info["phase"] != self._phase:
            self._phase = info["phase"]
            self._window = None
            self._enter(self._phase, float(info["time"]))
        return obs, reward, terminated, truncated, info
