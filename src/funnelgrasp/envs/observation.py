"""Observation noise for the environments, drawn from per-episode counter streams.

Each episode draws a 64-bit key from its env's ``np_random`` at reset; the
noise at step ``k`` is a pure function of ``(key, k)`` (SplitMix64 hashing and
Box–Muller), computed in one compiled loop over the batch. A vector env of N
fingers therefore draws exactly what N single envs with the same seeds draw,
without a Python loop over N generators.

The noise is configured with the classes of :mod:`funnelgrasp.plant.sensors`
(``GaussianNoise``, ``SinusoidalNoise``, ``QuantisationNoise``,
``CompositeNoise``, ``ForceSensor``); additive parts are summed and
quantisation is applied last, whatever the order given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import numpy.typing as npt

from funnelgrasp.plant.params import check_nonnegative
from funnelgrasp.plant.sensors import (
    CompositeNoise,
    ForceSensor,
    GaussianNoise,
    MeasurementNoise,
    QuantisationNoise,
    SinusoidalNoise,
)

__all__ = ["NoiseConfig", "compile_noise", "default_noise"]

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_TO_UNIT = 1.0 / 9007199254740992.0  # 2**-53


@dataclass(frozen=True)
class NoiseConfig:
    """Compiled noise parameters (see :func:`compile_noise`).

    Attributes:
        joint_std: Gaussian standard deviation on each joint [rad].
        sine_amplitude: Sinusoid amplitude [rad].
        sine_frequency: Sinusoid angular frequency [rad/s]; its phase is drawn
            per episode.
        joint_resolution: Encoder quantisation step [rad]; 0 for none.
        force_std: Force-sensor Gaussian standard deviation [N].
        force_bias: Force-sensor bias [N].
        force_resolution: Force-sensor quantisation [N]; 0 for none.
        force_max: Force-sensor saturation [N].
    """

    joint_std: float = 0.0
    sine_amplitude: float = 0.0
    sine_frequency: float = 0.0
    joint_resolution: float = 0.0
    force_std: float = 0.0
    force_bias: float = 0.0
    force_resolution: float = 0.0
    force_max: float = 50.0

    def as_array(self) -> npt.NDArray[np.float64]:
        """The kernel's parameter vector."""
        return np.array(
            [
                self.joint_std,
                self.sine_amplitude,
                self.sine_frequency,
                self.joint_resolution,
                self.force_std,
                self.force_bias,
                self.force_resolution,
                self.force_max,
            ]
        )


def default_noise(scale: float = 1.0) -> tuple[MeasurementNoise, ForceSensor]:
    """The default sensors: a 12-bit encoder with 0.5 mrad of jitter, a 10 mN force sensor.

    Args:
        scale: Multiplies the jitter and the force noise (the encoder's and the
            force sensor's resolutions stay): 10 is the "ten times the noise"
            of the evaluations.
    """
    scale = check_nonnegative("scale", scale, "-")
    joints = CompositeNoise(
        (GaussianNoise(std=5e-4 * scale), QuantisationNoise(2 * math.pi / 4096))
    )
    return joints, ForceSensor(noise_std=0.01 * scale, resolution=1e-3, max_force=20.0)


def compile_noise(
    joint_noise: MeasurementNoise | None, force_sensor: ForceSensor | None
) -> NoiseConfig:
    """Flatten the noise models into a :class:`NoiseConfig`.

    Raises:
        TypeError: For a noise model the environments cannot compile.
        ValueError: For two sinusoids or two quantisers.
    """
    parts: list[MeasurementNoise] = []
    stack = [] if joint_noise is None else [joint_noise]
    while stack:
        item = stack.pop(0)
        if isinstance(item, CompositeNoise):
            stack[:0] = list(item.parts)
        else:
            parts.append(item)
    joint_var, sine, quantiser = 0.0, None, None
    for part in parts:
        if isinstance(part, GaussianNoise):
            joint_var += part.std**2
        elif isinstance(part, SinusoidalNoise):
            if sine is not None:
                raise ValueError(
                    "observation_noise may hold one SinusoidalNoise, got two"
                )
            sine = part
        elif isinstance(part, QuantisationNoise):
            if quantiser is not None:
                raise ValueError(
                    "observation_noise may hold one QuantisationNoise, got two"
                )
            quantiser = part
        else:
            raise TypeError(
                "observation_noise parts must be GaussianNoise, SinusoidalNoise, "
                f"QuantisationNoise or CompositeNoise, got {type(part).__name__}"
            )
    sensor = force_sensor if force_sensor is not None else ForceSensor()
    return NoiseConfig(
        joint_std=math.sqrt(joint_var),
        sine_amplitude=0.0 if sine is None else sine.amplitude,
        sine_frequency=0.0 if sine is None else sine.frequency,
        joint_resolution=0.0 if quantiser is None else quantiser.resolution,
        force_std=sensor.noise_std,
        force_bias=sensor.bias,
        force_resolution=sensor.resolution,
        force_max=sensor.max_force,
    )


@numba.njit(cache=True, inline="always")
def _splitmix(value):
    z = value + _GOLDEN
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


@numba.njit(cache=True, inline="always")
def _polar(key, counter):
    """Box–Muller's radius and angle from the stream ``key`` at ``counter``."""
    base = _splitmix(key ^ (np.uint64(counter) * _GOLDEN))
    u1 = (np.float64(_splitmix(base) >> np.uint64(11)) + 0.5) * _TO_UNIT
    u2 = (np.float64(_splitmix(base + np.uint64(1)) >> np.uint64(11)) + 0.5) * _TO_UNIT
    return math.sqrt(-2.0 * math.log(u1)), 2.0 * math.pi * u2


@numba.njit(cache=True, inline="always")
def _normal_pair(key, counter):
    """Two independent standard normals from the stream ``key`` at ``counter``."""
    radius, angle = _polar(key, counter)
    return radius * math.cos(angle), radius * math.sin(angle)


@numba.njit(cache=True, inline="always")
def _normal(key, counter):
    """The first of :func:`_normal_pair`'s two normals (one sine fewer)."""
    radius, angle = _polar(key, counter)
    return radius * math.cos(angle)


@numba.njit(cache=True, inline="always")
def observe_one(q_p, q_d, force, t, key, counter, sine_phase, noise, offset=0):
    """Noisy ``(q_p, q_d, force)`` of one env at step ``counter`` of its stream.

    Args:
        q_p: True proximal angle [rad].
        q_d: True distal angle [rad].
        force: True fingertip normal force [N].
        t: Time in the episode [s].
        key: The episode's stream key (uint64).
        counter: The step counter (the stream position).
        sine_phase: The episode's sinusoid phase [rad].
        noise: An array holding :meth:`NoiseConfig.as_array` from ``offset`` on
            (read in place: slicing a shared array in a threaded loop costs
            reference counting on every call).
        offset: Where the noise parameters start in ``noise``.
    """
    joint_std, sine_amp = noise[offset], noise[offset + 1]
    sine_freq, joint_res = noise[offset + 2], noise[offset + 3]
    force_std, force_bias = noise[offset + 4], noise[offset + 5]
    force_res, force_max = noise[offset + 6], noise[offset + 7]
    n0, n1 = _normal_pair(key, 2 * counter)
    n2 = _normal(key, 2 * counter + 1)
    wave = sine_amp * math.sin(sine_freq * t + sine_phase)
    measured_p = q_p + wave + joint_std * n0
    measured_d = q_d + wave + joint_std * n1
    if joint_res > 0.0:  # to the nearest step (floor(v + ½) is cheaper than np.round)
        measured_p = math.floor(measured_p / joint_res + 0.5) * joint_res
        measured_d = math.floor(measured_d / joint_res + 0.5) * joint_res
    reading = force + force_bias + force_std * n2
    if force_res > 0.0:
        reading = math.floor(reading / force_res + 0.5) * force_res
    return measured_p, measured_d, min(max(reading, -force_max), force_max)
