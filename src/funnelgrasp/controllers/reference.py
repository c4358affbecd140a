"""References for the approach: minimum-jerk moves between poses, and constant-speed ramps."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers import kernel

__all__ = ["MinimumJerkReference", "RampReference", "minimum_jerk_share"]

Array = npt.NDArray[np.float64]


def minimum_jerk_share(elapsed: float, duration: float) -> float:
    """``s(τ) = 10τ³ − 15τ⁴ + 6τ⁵`` at ``τ = elapsed / duration`` clipped to [0, 1].

    The controllers' own (:func:`~.kernel.minimum_jerk_share`), for one time.
    """
    return float(kernel.minimum_jerk_share(float(elapsed), float(duration)))


@dataclass(frozen=True)
class MinimumJerkReference:
    """A minimum-jerk move from ``start`` to ``goal`` over ``duration``, then a hold.

    ``q(t) = start + (goal − start) s(τ)``, ``s = 10τ³ − 15τ⁴ + 6τ⁵``,
    ``τ = (t − t0) / duration`` clipped to [0, 1]: zero velocity and
    acceleration at both ends.

    Attributes:
        start: Start pose ``(..., 2)`` [rad].
        goal: Goal pose ``(..., 2)`` [rad].
        duration: Length of the move [s].
        t0: When the move starts [s].
    """

    start: Array
    goal: Array
    duration: float
    t0: float = 0.0

    def __post_init__(self) -> None:
        """Validate the duration."""
        if not (np.isfinite(self.duration) and self.duration > 0):
            raise ValueError(
                f"duration must be positive and finite [s], got {self.duration!r}"
            )

    def _phase(self, t: float) -> tuple[float, float, float]:
        tau = min(max((t - self.t0) / self.duration, 0.0), 1.0)
        inside = 0.0 < (t - self.t0) < self.duration
        s = minimum_jerk_share(t - self.t0, self.duration)
        ds = 30 * tau**2 * (1 - tau) ** 2 / self.duration if inside else 0.0
        dds = 60 * tau * (1 - tau) * (1 - 2 * tau) / self.duration**2 if inside else 0.0
        return s, ds, dds

    def __call__(self, t: float) -> tuple[Array, Array, Array]:
        """Position [rad], velocity [rad/s] and acceleration [rad/s²] at time ``t`` [s]."""
        s, ds, dds = self._phase(t)
        delta = np.asarray(self.goal) - np.asarray(self.start)
        return np.asarray(self.start) + s * delta, ds * delta, dds * delta


@dataclass(frozen=True)
class RampReference:
    """A straight move from ``start`` to ``goal`` at a constant ``speed``, then a hold.

    ``q(t) = start + (goal − start) min(1, speed (t − t0) / |goal − start|)``:
    the speed along the path never exceeds ``speed``, which is what bounds the
    impact of a close on an object whose place is unknown
    (:mod:`~funnelgrasp.controllers.impact`). The velocity jumps at both ends;
    the GAC acts on the position error only, so the jump is smoothed by the loop.

    Attributes:
        start: Start pose ``(..., 2)`` [rad].
        goal: Goal pose ``(..., 2)`` [rad].
        speed: Speed along the path [rad/s].
        t0: When the move starts [s] (or one per row of a batch, ``(N, 1)``).
    """

    start: Array
    goal: Array
    speed: float
    t0: float | Array = 0.0

    def __post_init__(self) -> None:
        """Validate the speed."""
        if not (np.isfinite(self.speed) and self.speed > 0):
            raise ValueError(
                f"speed must be positive and finite [rad/s], got {self.speed!r}"
            )

    @property
    def duration(self) -> float:
        """How long the move takes [s] (the longest of a batch)."""
        length = np.linalg.norm(np.asarray(self.goal) - np.asarray(self.start), axis=-1)
        return float(np.max(length)) / self.speed

    def __call__(self, t: float) -> tuple[Array, Array, Array]:
        """Position [rad], velocity [rad/s] and acceleration [rad/s²] at time ``t`` [s]."""
        delta = np.asarray(self.goal) - np.asarray(self.start)
        length = np.linalg.norm(delta, axis=-1, keepdims=True)
        # a start time per row of a batch works too
        travelled = self.speed * np.maximum(t - self.t0, 0.0)
        share = np.minimum(1.0, travelled / np.maximum(length, 1e-300))
        moving = (share < 1.0) & (t > self.t0)
        velocity = np.where(
            moving, delta / np.maximum(length, 1e-300) * self.speed, 0.0
        )
        return np.asarray(self.start) + share * delta, velocity, np.zeros_like(delta)
