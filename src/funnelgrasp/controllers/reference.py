"""Smooth references for the approach: minimum-jerk moves between poses."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["MinimumJerkReference"]

Array = npt.NDArray[np.float64]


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
        s = tau**3 * (10 - 15 * tau + 6 * tau**2)
        ds = 30 * tau**2 * (1 - tau) ** 2 / self.duration if inside else 0.0
        dds = 60 * tau * (1 - tau) * (1 - 2 * tau) / self.duration**2 if inside else 0.0
        return s, ds, dds

    def __call__(self, t: float) -> tuple[Array, Array, Array]:
        """Position [rad], velocity [rad/s] and acceleration [rad/s²] at time ``t`` [s]."""
        s, ds, dds = self._phase(t)
        delta = np.asarray(self.goal) - np.asarray(self.start)
        return np.asarray(self.start) + s * delta, ds * delta, dds * delta
