"""What a controller may read: noisy joint encoders and a fingertip force sensor.

The plant's true contact force is never handed to a controller; it goes
through :class:`ForceSensor`, and the joint angles through a
:class:`MeasurementNoise` model. All randomness comes from the
``numpy.random.Generator`` the caller passes (the env's ``np_random``), so runs
are reproducible from their seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from funnelgrasp.plant.params import check_finite, check_nonnegative, check_positive

__all__ = [
    "CompositeNoise",
    "ForceSensor",
    "GaussianNoise",
    "MeasurementNoise",
    "QuantisationNoise",
    "SinusoidalNoise",
]

Array = npt.NDArray[np.float64]


class MeasurementNoise(Protocol):
    """Turns the true joint angles into what the encoders report."""

    def apply(self, t: float, q: Array, rng: np.random.Generator) -> Array:
        """Measured angles [rad] at time ``t`` [s] for true angles ``q`` [rad]."""
        ...


@dataclass(frozen=True)
class GaussianNoise:
    """White Gaussian noise of standard deviation ``std`` [rad] on each joint."""

    std: float = 1e-3

    def __post_init__(self) -> None:
        """Validate ``std``."""
        object.__setattr__(self, "std", check_nonnegative("std", self.std, "rad"))

    def apply(self, t: float, q: Array, rng: np.random.Generator) -> Array:
        """``q + N(0, std²)``."""
        return q + self.std * rng.standard_normal(np.shape(q))


@dataclass(frozen=True)
class SinusoidalNoise:
    """The paper's high-frequency disturbance ``amplitude · sin(frequency · t + phase)``.

    Fig. 2 uses 5000 rad/s on both joints. Sampled at 1 kHz it aliases
    (DESIGN §3.5): state the control rate with every result that uses it.
    """

    amplitude: float = 0.01
    frequency: float = 5000.0
    phase: float = 0.0

    def __post_init__(self) -> None:
        """Validate the fields."""
        object.__setattr__(
            self, "amplitude", check_nonnegative("amplitude", self.amplitude, "rad")
        )
        object.__setattr__(
            self, "frequency", check_finite("frequency", self.frequency, "rad/s")
        )
        object.__setattr__(self, "phase", check_finite("phase", self.phase, "rad"))

    def apply(self, t: float, q: Array, rng: np.random.Generator) -> Array:
        """``q + amplitude · sin(frequency · t + phase)`` on every joint."""
        return q + self.amplitude * math.sin(self.frequency * t + self.phase)


@dataclass(frozen=True)
class QuantisationNoise:
    """An incremental encoder: angles rounded to multiples of ``resolution`` [rad]."""

    resolution: float = 2 * math.pi / 4096

    def __post_init__(self) -> None:
        """Validate ``resolution``."""
        object.__setattr__(
            self, "resolution", check_positive("resolution", self.resolution, "rad")
        )

    def apply(self, t: float, q: Array, rng: np.random.Generator) -> Array:
        """``q`` rounded to the encoder's grid."""
        return np.round(np.asarray(q) / self.resolution) * self.resolution


@dataclass(frozen=True)
class CompositeNoise:
    """Several noise models applied in order (put quantisation last)."""

    parts: tuple[MeasurementNoise, ...]

    def apply(self, t: float, q: Array, rng: np.random.Generator) -> Array:
        """Apply each part in turn."""
        for part in self.parts:
            q = part.apply(t, q, rng)
        return q


@dataclass(frozen=True)
class ForceSensor:
    """The fingertip force sensor: reads the distal link's normal contact force.

    ``measured = clip(quantise(true + bias + N(0, noise_std²)), -max_force, max_force)``.
    With the defaults it reads the true force exactly.

    Attributes:
        noise_std: Standard deviation of white noise [N].
        bias: Constant offset [N].
        resolution: Quantisation step [N]; 0 for none.
        max_force: Saturation [N].
    """

    noise_std: float = 0.0
    bias: float = 0.0
    resolution: float = 0.0
    max_force: float = 50.0

    def __post_init__(self) -> None:
        """Validate the fields."""
        object.__setattr__(
            self, "noise_std", check_nonnegative("noise_std", self.noise_std, "N")
        )
        object.__setattr__(self, "bias", check_finite("bias", self.bias, "N"))
        object.__setattr__(
            self, "resolution", check_nonnegative("resolution", self.resolution, "N")
        )
        object.__setattr__(
            self, "max_force", check_positive("max_force", self.max_force, "N")
        )

    def measure(self, contact_force: npt.ArrayLike, rng: np.random.Generator) -> Array:
        """Sensor reading [N] for the true normal contact force [N]."""
        force = np.asarray(contact_force, dtype=np.float64) + self.bias
        if self.noise_std > 0.0:
            force = force + self.noise_std * rng.standard_normal(force.shape)
        if self.resolution > 0.0:
            force = np.round(force / self.resolution) * self.resolution
        return np.clip(force, -self.max_force, self.max_force)
