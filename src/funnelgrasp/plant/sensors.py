"""What a controller may read: noisy joint encoders and a fingertip force sensor.

The plant's true contact force is never handed to a controller; it goes
through a :class:`ForceSensor`, and the joint angles through a measurement
noise model (:class:`GaussianNoise`, :class:`SinusoidalNoise`,
:class:`QuantisationNoise`, or a :class:`CompositeNoise` of them, applied in
its order).

There is one implementation of the readings. The models are parameter
objects; :func:`compile_sensors` flattens a joint-noise model and a force
sensor into one parameter vector, and the compiled :func:`read_one` turns true
angles and force into readings. Both :func:`funnelgrasp.sim.simulate` and the
environments call it, so the same models and the same :class:`NoiseStream`
give the same readings in both.

Randomness is counter-based: a run (an env episode, a run of ``simulate``)
draws a :class:`NoiseStream` (a 64-bit key and a phase) from its generator once,
and the noise at sample ``k`` is a pure function of ``(key, k)`` (SplitMix64
hashing and Box–Muller). A batch of N runs therefore draws exactly what N
single runs with the same streams draw, without a Python loop over N
generators.

Adding a noise model: a frozen dataclass here, its entry in :data:`NOISE_KINDS`
(its name in plain data), a stage kind (``STAGE_*``), its stage in
:func:`_stages` and its branch in :func:`read_one`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple, TypeAlias

import numba
import numpy as np
import numpy.typing as npt

from funnelgrasp.checks import check_finite, check_nonnegative, check_positive

__all__ = [
    "ENCODER_RESOLUTION",
    "MAX_NOISE_STAGES",
    "NOISE_KINDS",
    "NOISE_MODELS",
    "N_SENSOR_CONFIG",
    "STAGE_END",
    "STAGE_GAUSSIAN",
    "STAGE_QUANTISE",
    "STAGE_SINE",
    "CompositeNoise",
    "ForceSensor",
    "GaussianNoise",
    "MeasurementNoise",
    "NoiseStream",
    "QuantisationNoise",
    "SinusoidalNoise",
    "compile_sensors",
    "default_sensors",
    "noise_from_data",
    "noise_to_data",
    "read_batch",
    "read_one",
    "read_sensors",
    "stream_arrays",
]

Array = npt.NDArray[np.float64]

#: the most stages (parts) one joint-noise model may have
MAX_NOISE_STAGES = 8
#: stage kinds in the compiled vector (0 ends the list)
STAGE_END, STAGE_GAUSSIAN, STAGE_SINE, STAGE_QUANTISE = 0.0, 1.0, 2.0, 3.0
#: compiled layout: the force sensor's four numbers, then four per joint stage
(F_STD, F_BIAS, F_RESOLUTION, F_MAX) = range(4)
STAGE_WIDTH = 4
N_SENSOR_CONFIG = 4 + STAGE_WIDTH * MAX_NOISE_STAGES
#: [rad] the default encoder's resolution: 12 bits per turn
ENCODER_RESOLUTION = 2 * math.pi / 4096

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_TO_UNIT = 1.0 / 9007199254740992.0  # 2**-53
_TWO_PI = 2 * math.pi


@dataclass(frozen=True)
class GaussianNoise:
    """White Gaussian noise of standard deviation ``std`` [rad] on each joint."""

    std: float = 1e-3

    def __post_init__(self) -> None:
        """Validate ``std``."""
        object.__setattr__(self, "std", check_nonnegative("std", self.std, "rad"))


@dataclass(frozen=True)
class SinusoidalNoise:
    """The paper's high-frequency disturbance ``amplitude · sin(frequency · t + phase)``.

    Fig. 2 uses 5000 rad/s on both joints. Sampled at 1 kHz it aliases:
    state the control rate with every result that uses it.

    Attributes:
        amplitude: [rad].
        frequency: Angular frequency [rad/s].
        phase: [rad]; ``None`` draws it uniformly per run (each env episode,
            each run of ``simulate``) from the run's :class:`NoiseStream`.
    """

    amplitude: float = 0.01
    frequency: float = 5000.0
    phase: float | None = 0.0

    def __post_init__(self) -> None:
        """Validate the fields."""
        object.__setattr__(
            self, "amplitude", check_nonnegative("amplitude", self.amplitude, "rad")
        )
        object.__setattr__(
            self, "frequency", check_finite("frequency", self.frequency, "rad/s")
        )
        if self.phase is not None:
            object.__setattr__(self, "phase", check_finite("phase", self.phase, "rad"))


@dataclass(frozen=True)
class QuantisationNoise:
    """An incremental encoder: angles rounded to multiples of ``resolution`` [rad]."""

    resolution: float = ENCODER_RESOLUTION

    def __post_init__(self) -> None:
        """Validate ``resolution``."""
        object.__setattr__(
            self, "resolution", check_positive("resolution", self.resolution, "rad")
        )


@dataclass(frozen=True)
class CompositeNoise:
    """Several noise models applied in order (an encoder's quantisation goes last).

    Raises:
        TypeError: If a part is not a noise model.
        ValueError: If the parts, flattened, are more than :data:`MAX_NOISE_STAGES`.
    """

    parts: tuple[MeasurementNoise, ...]

    def __post_init__(self) -> None:
        """Check the parts."""
        object.__setattr__(self, "parts", tuple(self.parts))
        for k, part in enumerate(self.parts):
            if not isinstance(part, NOISE_MODELS):
                raise TypeError(
                    f"parts[{k}] must be GaussianNoise, SinusoidalNoise, "
                    f"QuantisationNoise or CompositeNoise, got {type(part).__name__}"
                )
        stages = len(_stages(self))
        if stages > MAX_NOISE_STAGES:
            raise ValueError(
                f"parts must hold at most {MAX_NOISE_STAGES} noise models (flattened), "
                f"got {stages}"
            )


#: a joint-angle measurement-noise model
MeasurementNoise: TypeAlias = (
    GaussianNoise | SinusoidalNoise | QuantisationNoise | CompositeNoise
)
#: the noise models by the ``kind`` their plain-data form names them with
NOISE_KINDS: dict[str, type] = {
    "gaussian": GaussianNoise,
    "sinusoid": SinusoidalNoise,
    "quantisation": QuantisationNoise,
    "composite": CompositeNoise,
}
#: the noise model classes (what ``isinstance`` checks take)
NOISE_MODELS = tuple(NOISE_KINDS.values())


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


class NoiseStream(NamedTuple):
    """The random stream of one run's readings.

    Attributes:
        key: 64-bit key of the counter-based generator.
        phase: The run's sinusoid phase [rad] (for a ``SinusoidalNoise`` whose
            ``phase`` is ``None``).
    """

    key: int
    phase: float

    @classmethod
    def draw(cls, rng: np.random.Generator) -> NoiseStream:
        """A stream drawn from ``rng``: the key, then the phase (two draws, in this order)."""
        key = int(rng.integers(0, 2**63 - 1))
        # uniform(0, 2π) is 0 + 2π · random() in numpy: the same number, without
        # the bounds' checks that cost more than the draw (once per env reset)
        return cls(key, _TWO_PI * rng.random())


def default_sensors(scale: float = 1.0) -> tuple[CompositeNoise, ForceSensor]:
    """The default sensors: a 12-bit encoder with 0.5 mrad of jitter, a 10 mN force sensor.

    Args:
        scale: Multiplies the jitter and the force noise (the encoder's and the
            force sensor's resolutions stay): 10 is the "ten times the noise"
            of the evaluations [-].
    """
    scale = check_nonnegative("scale", scale, "-")
    joints = CompositeNoise(
        (GaussianNoise(std=5e-4 * scale), QuantisationNoise(ENCODER_RESOLUTION))
    )
    return joints, ForceSensor(noise_std=0.01 * scale, resolution=1e-3, max_force=20.0)


def _stages(noise: MeasurementNoise | None) -> list[tuple[float, float, float, float]]:
    """The noise model as ``(kind, a, b, c)`` stages, composites flattened in order."""
    if noise is None:
        return []
    if isinstance(noise, CompositeNoise):
        return [stage for part in noise.parts for stage in _stages(part)]
    if isinstance(noise, GaussianNoise):
        return [(STAGE_GAUSSIAN, noise.std, 0.0, 0.0)]
    if isinstance(noise, SinusoidalNoise):
        phase = math.nan if noise.phase is None else noise.phase  # NaN: the stream's
        return [(STAGE_SINE, noise.amplitude, noise.frequency, phase)]
    if isinstance(noise, QuantisationNoise):
        return [(STAGE_QUANTISE, noise.resolution, 0.0, 0.0)]
    raise TypeError(
        "observation noise must be None, GaussianNoise, SinusoidalNoise, "
        f"QuantisationNoise or CompositeNoise, got {type(noise).__name__}"
    )


def compile_sensors(
    joint_noise: MeasurementNoise | None, force_sensor: ForceSensor | None
) -> Array:
    """The parameter vector ``(N_SENSOR_CONFIG,)`` that :func:`read_one` reads.

    Args:
        joint_noise: The joint-angle noise model; exact angles if ``None``.
        force_sensor: The force sensor; an exact one (no noise, no saturation)
            if ``None``.

    Raises:
        TypeError: For something that is not a noise model or a force sensor.
        ValueError: For more than :data:`MAX_NOISE_STAGES` stages.
    """
    stages = _stages(joint_noise)
    if len(stages) > MAX_NOISE_STAGES:
        raise ValueError(
            f"observation noise must have at most {MAX_NOISE_STAGES} parts, got {len(stages)}"
        )
    config = np.zeros(N_SENSOR_CONFIG)
    if force_sensor is None:
        config[F_MAX] = math.inf
    elif isinstance(force_sensor, ForceSensor):
        config[[F_STD, F_BIAS, F_RESOLUTION, F_MAX]] = (
            force_sensor.noise_std,
            force_sensor.bias,
            force_sensor.resolution,
            force_sensor.max_force,
        )
    else:
        raise TypeError(
            f"force_sensor must be a ForceSensor, got {type(force_sensor).__name__}"
        )
    for k, stage in enumerate(stages):
        config[4 + STAGE_WIDTH * k : 4 + STAGE_WIDTH * (k + 1)] = stage
    return config


# ------------------------------------------------------------- the readings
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
def _quantise(value, step):
    # to the nearest step (floor(v + ½) is cheaper than np.round)
    return math.floor(value / step + 0.5) * step


@numba.njit(cache=True, inline="always")
def read_one(q_p, q_d, force, t, key, counter, stream_phase, config, offset=0):
    """Readings ``(q_p, q_d, force)`` of one run at sample ``counter`` of its stream.

    Args:
        q_p: True proximal angle [rad].
        q_d: True distal angle [rad].
        force: True fingertip normal force [N].
        t: Time in the run [s].
        key: The run's stream key (uint64).
        counter: The sample counter (the stream position).
        stream_phase: The run's sinusoid phase [rad].
        config: An array holding :func:`compile_sensors`'s vector from
            ``offset`` on (read in place: slicing a shared array in a threaded
            loop costs reference counting on every call).
        offset: Where the sensor parameters start in ``config``.
    """
    measured_p, measured_d = q_p, q_d
    gaussians = 0
    for stage in range(MAX_NOISE_STAGES):
        base = offset + 4 + STAGE_WIDTH * stage
        kind = config[base]
        if kind == STAGE_END:
            break
        a = config[base + 1]
        if kind == STAGE_GAUSSIAN:
            # the first Gaussian draws from the key itself, later ones from keys
            # hashed from it: independent normals per part
            stream = key if gaussians == 0 else _splitmix(key + np.uint64(gaussians))
            n0, n1 = _normal_pair(stream, 2 * counter)
            measured_p = measured_p + a * n0
            measured_d = measured_d + a * n1
            gaussians += 1
        elif kind == STAGE_SINE:
            phase = config[base + 3]
            if phase != phase:  # NaN: the run's own phase
                phase = stream_phase
            wave = a * math.sin(config[base + 2] * t + phase)
            measured_p = measured_p + wave
            measured_d = measured_d + wave
        else:
            measured_p = _quantise(measured_p, a)
            measured_d = _quantise(measured_d, a)
    noise = _normal(key, 2 * counter + 1)
    reading = force + config[offset + F_BIAS] + config[offset + F_STD] * noise
    if config[offset + F_RESOLUTION] > 0.0:
        reading = _quantise(reading, config[offset + F_RESOLUTION])
    limit = config[offset + F_MAX]
    return measured_p, measured_d, min(max(reading, -limit), limit)


@numba.njit(cache=True)
def read_batch(q, force, t, keys, phases, counter, config, q_out, force_out):
    """:func:`read_one` for every row: ``q`` ``(N, 2)``, ``force`` ``(N,)`` into the outputs."""
    for i in range(q.shape[0]):
        q_out[i, 0], q_out[i, 1], force_out[i] = read_one(
            q[i, 0], q[i, 1], force[i], t, keys[i], counter, phases[i], config
        )


def stream_arrays(
    streams: Sequence[NoiseStream],
) -> tuple[npt.NDArray[np.uint64], Array]:
    """The streams' keys ``(N,)`` (uint64) and phases ``(N,)`` [rad], as the kernel reads them."""
    keys = np.array([stream.key for stream in streams], dtype=np.uint64)
    return keys, np.array([stream.phase for stream in streams], dtype=np.float64)


def read_sensors(
    config: Array,
    streams: Sequence[NoiseStream],
    counter: int,
    t: float,
    q: npt.ArrayLike,
    force: npt.ArrayLike,
) -> tuple[Array, Array]:
    """Readings of ``N`` runs at sample ``counter`` (time ``t`` [s]), one stream each.

    Args:
        config: :func:`compile_sensors`'s vector.
        streams: One :class:`NoiseStream` per run.
        counter: The sample index (0 at a run's start).
        t: Time in the runs [s].
        q: True angles ``(N, 2)`` [rad].
        force: True fingertip forces ``(N,)`` [N].

    Returns:
        ``(measured angles (N, 2) [rad], force readings (N,) [N])``.
    """
    q = np.ascontiguousarray(np.atleast_2d(q), dtype=np.float64)
    force = np.ascontiguousarray(np.atleast_1d(force), dtype=np.float64)
    keys, phases = stream_arrays(streams)
    if not (q.shape[0] == force.shape[0] == keys.shape[0]):
        raise ValueError(
            f"q, force and streams must have one entry per run, got {q.shape[0]}, "
            f"{force.shape[0]} and {keys.shape[0]}"
        )
    q_out = np.empty_like(q)
    force_out = np.empty_like(force)
    read_batch(q, force, float(t), keys, phases, int(counter), config, q_out, force_out)
    return q_out, force_out


# ------------------------------------------------------------ as plain data


def noise_to_data(noise: MeasurementNoise | None) -> dict[str, Any] | None:
    """A noise model as plain data (JSON, YAML): ``{"kind": ..., <fields>}``."""
    if noise is None:
        return None
    kind = next(name for name, cls in NOISE_KINDS.items() if isinstance(noise, cls))
    if isinstance(noise, CompositeNoise):
        return {"kind": kind, "parts": [noise_to_data(part) for part in noise.parts]}
    return {"kind": kind, **dataclasses.asdict(noise)}


def noise_from_data(data: Mapping[str, Any], name: str = "noise") -> MeasurementNoise:
    """The noise model :func:`noise_to_data` wrote.

    Args:
        data: ``{"kind": "gaussian" | "sinusoid" | "quantisation" | "composite", ...}``
            with the model's fields (``parts`` for a composite).
        name: The argument's name, for the messages.

    Raises:
        TypeError: On a missing or unknown kind, or an unknown field.
        ValueError: On a field out of range.
    """
    if not isinstance(data, Mapping):
        raise TypeError(
            f"{name} must be a mapping with a 'kind', got {type(data).__name__}"
        )
    fields = dict(data)
    kind = fields.pop("kind", None)
    if kind not in NOISE_KINDS:
        raise TypeError(
            f"{name} must name its 'kind', one of {tuple(NOISE_KINDS)}, got {kind!r}"
        )
    cls = NOISE_KINDS[kind]
    allowed = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(fields) - allowed)
    if unknown:
        raise TypeError(
            f"{name}: unrecognized field {unknown[0]!r} for kind {kind!r}; "
            f"expected some of {sorted(allowed)}"
        )
    if cls is CompositeNoise:
        parts = fields.get("parts", ())
        if not isinstance(parts, list | tuple):
            raise TypeError(
                f"{name}.parts must be a list of noise models, got {type(parts).__name__}"
            )
        return CompositeNoise(
            tuple(
                noise_from_data(part, f"{name}.parts[{k}]")
                for k, part in enumerate(parts)
            )
        )
    try:
        return cls(**fields)
    except ValueError as error:
        raise ValueError(f"{name}: {error}") from None
