"""Closed-loop simulation: a sampled controller with zero-order hold on the plant.

The controller sees only measurements (noisy joint angles and the force
sensor's reading), at its own rate ``control_dt``; its output is held while the
plant integrates in RK4 substeps of at most ``dt``.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from funnelgrasp.checks import check_positive
from funnelgrasp.plant import kernel
from funnelgrasp.plant.sensors import (
    ForceSensor,
    MeasurementNoise,
    NoiseStream,
    compile_sensors,
    read_batch,
    stream_arrays,
)
from funnelgrasp.plant.system import FingerPlant, pack_plants
from funnelgrasp.sim.integrators import DEFAULT_PHYSICS_DT, as_state_batch, rk4_step
from funnelgrasp.sim.result import SimulationResult

__all__ = [
    "ACTION_MODES",
    "Controller",
    "Measurement",
    "OpenLoopController",
    "action_rows",
    "actions_to_inputs",
    "simulate",
]

Array = npt.NDArray[np.float64]

#: The two ways a controller can drive the finger (docs/design.md, section 3).
ACTION_MODES = ("tendon", "joint_torque")


class Measurement(NamedTuple):
    """What a controller may read at a sampling instant.

    Attributes:
        q: Measured joint angles ``(N, 2)`` [rad].
        contact_force: The fingertip force sensor's reading ``(N,)`` [N].
    """

    q: Array
    contact_force: Array


@runtime_checkable
class Controller(Protocol):
    """A sampled controller, batched over a leading axis of ``N`` fingers.

    ``action_mode`` is ``"tendon"`` (``update`` returns tensions ``(N,)`` [N]) or
    ``"joint_torque"`` (torques ``(N, 2)`` [N·m]). A controller may also define
    ``internals() -> dict[str, ndarray]``, recorded at every sample.
    """

    action_mode: str

    def reset(self, t: float, measurement: Measurement) -> None:
        """Initialise the internal state from the first measurement."""
        ...

    def update(self, t: float, measurement: Measurement) -> npt.ArrayLike:
        """Return the action to hold until the next sample."""
        ...


class OpenLoopController:
    """Plays a fixed action signal: ``action(t)`` or a constant.

    Args:
        action: A callable of time [s] or a constant, in ``action_mode`` units.
        action_mode: ``"tendon"`` or ``"joint_torque"``.

    Example:
        >>> step = OpenLoopController(lambda t: 2.0 if t >= 0.1 else 0.0)
    """

    def __init__(
        self,
        action: Callable[[float], npt.ArrayLike] | npt.ArrayLike,
        action_mode: str = "tendon",
    ) -> None:
        """Store the signal."""
        if action_mode not in ACTION_MODES:
            raise ValueError(
                f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}"
            )
        self.action_mode = action_mode
        self._action = action

    def reset(self, t: float, measurement: Measurement) -> None:
        """Nothing to reset."""

    def update(self, t: float, measurement: Measurement) -> npt.ArrayLike:
        """The signal's value at ``t``."""
        return self._action(t) if callable(self._action) else self._action


def action_rows(action: npt.ArrayLike, action_mode: str, n: int) -> Array:
    """A controller action as one row per run: ``(n, 1)`` tensions or ``(n, 2)`` torques.

    Raises:
        ValueError: On a wrong shape or an unknown ``action_mode``.
    """
    action = np.asarray(action, dtype=np.float64)
    if action_mode == "tendon":
        if action.size not in (1, n):
            raise ValueError(
                f"a tendon action must have shape () or ({n},) [N], got {action.shape!r}"
            )
        return np.broadcast_to(action.reshape(-1, 1), (n, 1)).copy()
    if action_mode == "joint_torque":
        if action.shape not in ((2,), (n, 2)):
            raise ValueError(
                f"a joint_torque action must have shape (2,) or ({n}, 2) [N·m], got "
                f"{action.shape!r}"
            )
        return np.broadcast_to(action, (n, 2)).copy()
    raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}")


def actions_to_inputs(rows: Array, action_mode: str) -> Array:
    """Map action rows (from :func:`action_rows`) to kernel inputs ``(n, 5)``.

    A tendon only pulls: negative tensions are clipped to zero, and the applied
    input is what gets recorded.

    Raises:
        ValueError: On a NaN or infinite action.
    """
    if not np.all(np.isfinite(rows)):
        raise ValueError(f"action must be finite [N or N·m], got {rows!r}")
    u = np.zeros((rows.shape[0], kernel.N_INPUTS))
    if action_mode == "tendon":
        u[:, 0] = np.maximum(rows[:, 0], 0.0)
    else:
        u[:, 1:3] = rows
    return u


def _describe(obj: Any) -> Any:
    """A JSON-ready description of a (possibly nested) dataclass configuration."""
    if obj is None or isinstance(obj, float | int | str | bool):
        return obj
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        fields = {
            f.name: _describe(getattr(obj, f.name)) for f in dataclasses.fields(obj)
        }
        return {"type": type(obj).__name__, **fields}
    if isinstance(obj, tuple | list):
        return [_describe(v) for v in obj]
    return repr(obj)


def _onsets(plants: FingerPlant | Sequence[FingerPlant]) -> Array:
    plant_list = [plants] if isinstance(plants, FingerPlant) else list(plants)
    starts = [pl.disturbance.start for pl in plant_list if pl.disturbance is not None]
    return np.unique(np.asarray(starts, dtype=np.float64))


def _record_internals(
    controller: Controller,
    diverged: npt.NDArray[np.bool_],
    internals: dict[str, list[Array]],
) -> None:
    """Append the controller's internals, NaN for runs that have diverged."""
    n = diverged.shape[0]
    for name, value in controller.internals().items():  # type: ignore[attr-defined]
        value = np.array(value, dtype=np.float64)
        if value.ndim == 0 or value.shape[0] != n:
            raise ValueError(
                f"controller internal {name!r} must have a leading axis of {n} "
                f"(one entry per run), got shape {value.shape!r}"
            )
        value[diverged] = np.nan
        internals.setdefault(name, []).append(value)


def _message(divergence_time: Array, duration: float, stopped_at: float | None) -> str:
    """What happened, in words."""
    n = divergence_time.shape[0]
    count = int(np.isfinite(divergence_time).sum())
    if count == 0:
        return f"completed {n} run(s) of {duration:.6g} s"
    message = (
        f"{count} of {n} runs diverged (first in the control period ending at "
        f"t = {np.nanmin(divergence_time):.6g} s); their records are NaN from then on"
    )
    if stopped_at is not None:
        message += f"; stopped at t = {stopped_at:.6g} s as every run had diverged"
    return message


def _stream_arrays(
    streams: Sequence[NoiseStream] | None, seed: int | None, n: int
) -> tuple[npt.NDArray[np.uint64], Array]:
    """The runs' noise keys and phases: the given streams, or ``n`` drawn from ``seed``."""
    if streams is None:
        rng = np.random.default_rng(seed)
        streams = [NoiseStream.draw(rng) for _ in range(n)]
    elif len(streams) != n:
        raise ValueError(
            f"noise_streams must hold one stream per run ({n}), got {len(streams)}"
        )
    return stream_arrays(streams)


def _plant_list(plants: FingerPlant | Sequence[FingerPlant]) -> list[dict[str, Any]]:
    """Each plant's description, for the record's configuration."""
    listed = [plants] if isinstance(plants, FingerPlant) else list(plants)
    return [plant.to_dict() for plant in listed]


def _batch(
    plants: FingerPlant | Sequence[FingerPlant], x0: npt.ArrayLike
) -> tuple[Array, bool, Array]:
    """``(states (N, 6), whether x0 was a batch, packed plant parameters)``, checked."""
    x, batched = as_state_batch(x0)
    p = pack_plants(plants)
    if p.shape[0] not in (1, x.shape[0]):
        raise ValueError(
            f"plants must be one plant or {x.shape[0]} plants, got {p.shape[0]}"
        )
    return x, batched, p


def _sample_count(duration: float, control_dt: float) -> int:
    """``duration / control_dt``, refused unless a positive whole number."""
    n_samples = round(duration / control_dt)
    if n_samples < 1 or abs(n_samples * control_dt - duration) > 1e-9 * max(
        duration, 1.0
    ):
        raise ValueError(
            f"duration must be a positive whole multiple of control_dt = {control_dt!r} s, "
            f"got {duration!r} s"
        )
    return n_samples


def _integrate_period(
    x: Array,
    u: Array,
    p: Array,
    t: float,
    control_dt: float,
    dt: float,
    onsets: Array,
    status: npt.NDArray[np.int64],
) -> None:
    """Advance ``x`` in place over one control period, split at any disturbance onset."""
    edges = np.concatenate(
        [[t], onsets[(onsets > t) & (onsets < t + control_dt)], [t + control_dt]]
    )
    for start, stop in itertools.pairwise(edges):
        pieces = math.ceil((stop - start) / dt - 1e-9)
        rk4_step(x, u, p, start, (stop - start) / pieces, pieces, status, x)


class _Record:
    """The arrays a simulation fills, one row per sampling instant ``t_0 … t_K``."""

    def __init__(self, n_samples: int, n: int, control_dt: float) -> None:
        rows = n_samples + 1
        self.n_samples, self.control_dt = n_samples, control_dt
        self.time = np.arange(rows) * control_dt
        self.states = np.full((rows, n, kernel.N_STATES), np.nan)
        self.inputs = np.full((rows, n, kernel.N_INPUTS), np.nan)
        self.measured_q = np.full((rows, n, 2), np.nan)
        self.forces = np.full((rows, n, 3), np.nan)  # true tip, true proximal, sensor
        self.actions: list[Array] = []
        self.internals: dict[str, list[Array]] = {}
        self.last = n_samples  # the last row recorded
        self.diverged = np.zeros(n, dtype=bool)
        self.divergence_time = np.full(n, np.nan)

    def sample(
        self, k: int, x: Array, contact: Array, measured: tuple[Array, Array]
    ) -> None:
        """The state, the readings and the true forces at instant ``k`` (live runs)."""
        live = ~self.diverged
        self.states[k, live] = x[live]
        self.measured_q[k, live] = measured[0][live]
        true = [contact[:, kernel.C_FINGERTIP_FORCE], contact[:, kernel.C_NORMAL]]
        self.forces[k, live] = np.stack([*true, measured[1]], axis=-1)[live]

    def action(self, k: int, rows: Array, u: Array) -> None:
        """The action held from instant ``k`` and the plant input it makes."""
        live = ~self.diverged
        self.inputs[k, live] = u[live]
        self.actions.append(np.where(live[:, None], rows, np.nan))

    def divergence(self, k: int, status: npt.NDArray[np.int64], end: float) -> bool:
        """Flag the runs that diverged in period ``k`` (ending at ``end`` [s]); all gone?"""
        newly = (status != kernel.STATUS_OK) & ~self.diverged
        self.divergence_time[newly] = end
        self.diverged |= newly
        if self.diverged.all():
            self.last = k + 1
            self.states[self.last] = np.nan  # the runs ended inside the period
            return True
        return False

    def result(
        self, batched: bool, duration: float, config: dict[str, Any]
    ) -> SimulationResult:
        """The :class:`SimulationResult` of the rows recorded."""
        last = self.last
        keep = slice(0, last + 1)

        def finish(values: list[Array]) -> Array:
            """Stack per-sample records and add the NaN row of the final instant."""
            stacked = np.stack(values)
            tail = np.full((last + 1 - stacked.shape[0], *stacked.shape[1:]), np.nan)
            return np.concatenate([stacked, tail])

        def squeeze(array: Array) -> Array:
            return array if batched else array[:, 0]

        stopped = self.time[last] if last < self.n_samples else None
        return SimulationResult(
            time=self.time[keep],
            states=squeeze(self.states[keep]),
            inputs=squeeze(self.inputs[keep]),
            actions=squeeze(finish(self.actions)),
            measured_q=squeeze(self.measured_q[keep]),
            contact_force=squeeze(self.forces[keep, :, 0]),
            proximal_contact_force=squeeze(self.forces[keep, :, 1]),
            measured_contact_force=squeeze(self.forces[keep, :, 2]),
            diverged=self.diverged if batched else self.diverged[0],
            divergence_time=(
                self.divergence_time if batched else self.divergence_time[0]
            ),
            success=not self.diverged.any(),
            message=_message(self.divergence_time, duration, stopped),
            internals={
                name: squeeze(finish(values)) for name, values in self.internals.items()
            },
            config=config,
        )


def _run(
    controller: Controller,
    record: _Record,
    x: Array,
    p: Array,
    sensors: tuple[Array, npt.NDArray[np.uint64], Array],
    onsets: Array,
    dt: float,
    progress: Callable[[int], None] | None = None,
) -> None:
    """The sampling loop: read the sensors, ask the controller, hold, integrate; record.

    Args:
        controller: The controller.
        record: Where the samples go (its ``n_samples`` and time grid rule).
        x: The runs' states ``(N, 6)``, advanced in place.
        p: Packed plant parameters.
        sensors: ``(compiled sensors, noise keys, noise phases)``.
        onsets: Disturbance onsets [s] the periods are split at.
        dt: Largest RK4 substep [s].
        progress: Called with the periods done since its last call, every
            hundredth of the run and at its end (a run that diverges stops
            being counted where it stops).
    """
    n, mode = x.shape[0], controller.action_mode
    every, reported = max(1, record.n_samples // 100), 0
    control_dt = record.control_dt
    sensor_config, keys, phases = sensors
    has_internals = callable(getattr(controller, "internals", None))
    status = kernel.empty_status(n)
    contact = np.empty((n, kernel.N_CONTACT_OUTPUTS))
    for k in range(record.n_samples + 1):
        t = k * control_dt
        kernel.contact_batch(x, p, contact)
        measured = (np.empty((n, 2)), np.empty(n))
        read_batch(
            np.ascontiguousarray(x[:, :2]),
            contact[:, kernel.C_FINGERTIP_FORCE].copy(),
            t,
            keys,
            phases,
            k,
            sensor_config,
            *measured,
        )
        record.sample(k, x, contact, measured)
        if progress is not None and (k % every == 0 or k == record.n_samples):
            progress(k - reported)
            reported = k
        if k == record.n_samples:
            return
        measurement = Measurement(*measured)
        if k == 0:
            controller.reset(t, measurement)
        rows = action_rows(controller.update(t, measurement), mode, n)
        rows[record.diverged] = 0.0  # a diverged run's controller is not listened to
        u = actions_to_inputs(rows, mode)
        record.action(k, rows, u)
        if has_internals:
            _record_internals(controller, record.diverged, record.internals)
        _integrate_period(x, u, p, t, control_dt, dt, onsets, status)
        if record.divergence(k, status, t + control_dt):
            return


def simulate(
    plants: FingerPlant | Sequence[FingerPlant],
    controller: Controller,
    x0: npt.ArrayLike,
    duration: float,
    control_dt: float = 1e-3,
    dt: float = DEFAULT_PHYSICS_DT,
    noise: MeasurementNoise | None = None,
    sensor: ForceSensor | None = None,
    seed: int | None = None,
    noise_streams: Sequence[NoiseStream] | None = None,
    progress: Callable[[int], None] | None = None,
) -> SimulationResult:
    """Simulate a sampled controller on one plant or a batch.

    The controller is sampled at ``t_k = k · control_dt`` for ``k = 0 … K − 1``
    (``K = duration / control_dt``); its action is held until ``t_{k+1}``. The
    state is recorded at ``t_0 … t_K``, so the last row of the inputs, actions
    and internals is NaN: nothing is applied after the end.

    Args:
        plants: One plant shared by every run, or one per run.
        controller: The controller (see :class:`Controller`). Its
            ``internals()`` values must have a leading axis of one entry per run.
        x0: Initial states ``(4,)``/``(6,)`` or ``(N, 4)``/``(N, 6)``.
        duration: Simulated time [s], a whole multiple of ``control_dt``.
        control_dt: Controller sampling period [s]; the action is held between.
        dt: Largest physics step [s]; each period is split into equal RK4
            substeps no longer than ``dt``, and also at disturbance onsets.
        noise: Joint-angle measurement noise; exact angles if ``None``.
        sensor: The fingertip force sensor; exact force if ``None``.
        seed: Seed of the generator that draws each run's noise stream
            (:meth:`NoiseStream.draw`, run by run).
        noise_streams: One noise stream per run instead (to replay an env
            episode's readings: ``FingerBatch.noise_stream``).
        progress: Called with the control periods done since its last call,
            every hundredth of the run (a progress bar's ``update``).

    Returns:
        The record. A run that diverges is stopped and flagged, and the
        simulation stops early when every run has diverged.

    Raises:
        ValueError: On a bad argument (named in the message) or a non-finite
            action.
    """
    duration = check_positive("duration", duration, "s")
    control_dt = check_positive("control_dt", control_dt, "s")
    dt = check_positive("dt", dt, "s")
    n_samples = _sample_count(duration, control_dt)
    mode = controller.action_mode
    if mode not in ACTION_MODES:
        raise ValueError(
            f"controller.action_mode must be one of {ACTION_MODES}, got {mode!r}"
        )
    x, batched, p = _batch(plants, x0)
    n = x.shape[0]
    record = _Record(n_samples, n, control_dt)
    streams = _stream_arrays(noise_streams, seed, n)
    sensors = (compile_sensors(noise, sensor), *streams)
    _run(controller, record, x, p, sensors, _onsets(plants), dt, progress)
    config = {
        "plants": _plant_list(plants),
        "x0": np.asarray(x0, dtype=np.float64).tolist(),
        "duration": duration,
        "control_dt": control_dt,
        "dt": dt,
        "action_mode": mode,
        "controller": type(controller).__name__,
        "noise": _describe(noise),
        "sensor": _describe(sensor),
        "seed": seed,
        "noise_streams": None if noise_streams is None else [*map(list, noise_streams)],
    }
    return record.result(batched, duration, config)
