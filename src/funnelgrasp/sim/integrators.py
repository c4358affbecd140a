"""Fixed-step batched RK4 on the compiled kernel, and an adaptive reference path.

``rk4_step`` is the hot path; ``integrate`` records open-loop trajectories on a
time grid; ``reference_solution`` integrates one plant with
``scipy.integrate.solve_ivp`` on the independent numpy model for accuracy
checks.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from scipy.integrate import solve_ivp

from funnelgrasp.checks import check_positive
from funnelgrasp.plant import kernel
from funnelgrasp.plant.model import FingerModel
from funnelgrasp.plant.system import FingerPlant, contact_state, pack_plants

__all__ = [
    "DEFAULT_PHYSICS_DT",
    "PiecewiseConstantInput",
    "Trajectory",
    "as_state_batch",
    "integrate",
    "reference_rhs",
    "reference_solution",
    "rk4_step",
]

Array = npt.NDArray[np.float64]

#: [s] default physics step. At Table II values the stiffest mode is about
#: 114 rad/s and the fastest damping rate about 400 1/s; at 1e-4 s RK4 stays
#: within about 2e-9 rad of an rtol-1e-12 solution over 0.5 s and the energy
#: drifts by less than 1e-8 over 1 s (tests/sim/test_accuracy.py).
DEFAULT_PHYSICS_DT = 1e-4


def as_state_batch(x0: npt.ArrayLike) -> tuple[Array, bool]:
    """Turn a finger state ``(..., 4)`` or full state ``(..., 6)`` into ``(N, 6)``.

    Returns:
        The batch and whether the input had a batch axis.

    Raises:
        ValueError: On a wrong shape or non-finite values.
    """
    x0 = np.asarray(x0, dtype=np.float64)
    if x0.ndim not in (1, 2) or x0.shape[-1] not in (4, kernel.N_STATES):
        raise ValueError(
            "x0 must have shape (4,), (6,), (N, 4) or (N, 6): [q_p, q_d, qdot_p, "
            f"qdot_d(, s, sdot)] in [rad, rad/s, m, m/s], got shape {x0.shape!r}"
        )
    if not np.all(np.isfinite(x0)):
        raise ValueError(f"x0 must be finite [rad, rad/s], got {x0!r}")
    batched = x0.ndim == 2
    x0 = np.atleast_2d(x0)
    if x0.shape[1] == 4:
        x0 = np.concatenate([x0, np.zeros((x0.shape[0], 2))], axis=1)
    return np.ascontiguousarray(x0), batched


def rk4_step(
    x: Array,
    u: Array,
    p: Array,
    t: float = 0.0,
    dt: float = DEFAULT_PHYSICS_DT,
    n_steps: int = 1,
    status: npt.NDArray[np.int8] | None = None,
    out: Array | None = None,
) -> tuple[Array, npt.NDArray[np.int8]]:
    """Advance a batch ``n_steps`` RK4 steps with the input held.

    Args:
        x: States ``(N, 6)``, C-contiguous float64.
        u: Inputs ``(N, 5)`` or ``(1, 5)`` (shared).
        p: Parameter rows ``(N, P)`` or ``(1, P)`` (shared).
        t: Time at the start [s] (time-varying disturbances use it).
        dt: Step [s].
        n_steps: Number of steps.
        status: Per-sample status, updated in place; samples already flagged
            ``STATUS_DIVERGED`` are not advanced. A fresh one if ``None``.
        out: Where to write the new states (may be ``x`` itself).

    Returns:
        ``(out, status)``.

    Raises:
        ValueError: On a bad ``dt`` or arrays whose rows do not match.
    """
    check_positive("dt", dt, "s")
    if status is None:
        status = np.zeros(x.shape[0], dtype=np.int8)
    if out is None:
        out = np.empty_like(x)
    step = (
        kernel.rk4_parallel
        if x.shape[0] >= kernel.PARALLEL_THRESHOLD
        else kernel.rk4_serial
    )
    step(x, u, p, t, dt, n_steps, out, status)
    return out, status


@dataclass(frozen=True)
class PiecewiseConstantInput:
    """Plant input ``u(t) = values[k]`` for ``times[k] <= t < times[k+1]``.

    Attributes:
        times: Increasing switch times [s]; ``times[0]`` is the start.
        values: Inputs ``(K, 5)`` or ``(K, N, 5)``: ``[F_a, τ_p, τ_d, F_x, F_y]``
            in [N, N·m, N·m, N, N].
    """

    times: Array
    values: Array

    def __post_init__(self) -> None:
        """Validate shapes and ordering."""
        times = np.atleast_1d(np.asarray(self.times, dtype=np.float64))
        values = np.asarray(self.values, dtype=np.float64)
        if values.ndim == 1:
            values = values[None, :]
        if values.shape[0] != times.shape[0] or values.shape[-1] != kernel.N_INPUTS:
            raise ValueError(
                f"values must have shape ({times.shape[0]}, {kernel.N_INPUTS}) or "
                f"({times.shape[0]}, N, {kernel.N_INPUTS}), got {values.shape!r}"
            )
        if np.any(np.diff(times) <= 0) or not np.all(np.isfinite(times)):
            raise ValueError(f"times must be finite and increasing [s], got {times!r}")
        if not np.all(np.isfinite(values)):
            raise ValueError(f"values must be finite [N, N·m], got {values!r}")
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "values", values)

    @classmethod
    def constant(cls, value: npt.ArrayLike) -> PiecewiseConstantInput:
        """A constant input from ``t = 0`` on."""
        return cls(np.array([0.0]), np.asarray(value, dtype=np.float64)[None])

    def at(self, t: float) -> Array:
        """The input held at time ``t`` [s], ``(5,)`` or ``(N, 5)``."""
        index = max(int(np.searchsorted(self.times, t, side="right")) - 1, 0)
        return self.values[index]


def check_timepts(timepts: npt.ArrayLike) -> Array:
    """``timepts`` as a 1-D float array, finite and strictly increasing.

    Raises:
        ValueError: Otherwise, naming the argument.
    """
    times = np.asarray(timepts, dtype=np.float64)
    if times.ndim != 1 or times.size < 2:
        raise ValueError(
            f"timepts must be 1-D with at least 2 times [s], got shape {times.shape!r}"
        )
    if not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0.0):
        raise ValueError(
            f"timepts must be finite and strictly increasing [s], got {times!r}"
        )
    return times


def _grid_with_breakpoints(
    timepts: Array,
    inputs: PiecewiseConstantInput,
    plants: FingerPlant | Sequence[FingerPlant],
) -> Array:
    """The time grid plus every input switch and disturbance onset inside it."""
    plant_list = [plants] if isinstance(plants, FingerPlant) else list(plants)
    onsets = [pl.disturbance.start for pl in plant_list if pl.disturbance is not None]
    switches = np.concatenate([inputs.times, onsets])
    inner = switches[(switches > timepts[0]) & (switches < timepts[-1])]
    return np.union1d(timepts, inner)


class Trajectory(NamedTuple):
    """What :func:`integrate` records.

    Attributes:
        states: States at the recorded times, ``(T, N, 6)`` (``(T, 6)`` for an
            unbatched start).
        status: Each sample's final ``kernel.STATUS_*`` code ``(N,)``.
    """

    states: Array
    status: npt.NDArray[np.int8]

    @property
    def diverged(self) -> npt.NDArray[np.bool_]:
        """Which samples left the kernel's bounds (their states are not to be trusted)."""
        return self.status != kernel.STATUS_OK


def integrate(
    plants: FingerPlant | Sequence[FingerPlant],
    x0: npt.ArrayLike,
    timepts: npt.ArrayLike,
    inputs: PiecewiseConstantInput | None = None,
    dt: float = DEFAULT_PHYSICS_DT,
) -> Trajectory:
    """Open-loop RK4 from ``x0``, recorded at ``timepts``.

    Each interval of the grid (``timepts`` plus the input's switch times and
    the disturbances' onsets) is split into whole steps no longer than ``dt``,
    so every discontinuity falls on a step boundary and RK4 keeps its order.

    Returns:
        The states at ``timepts`` and each sample's final status.
    """
    x, batched = as_state_batch(x0)
    p = pack_plants(plants)
    if p.shape[0] not in (1, x.shape[0]):
        raise ValueError(
            f"plants must be one plant or {x.shape[0]} plants, got {p.shape[0]}"
        )
    timepts = check_timepts(timepts)
    check_positive("dt", dt, "s")
    inputs = (
        inputs if inputs is not None else PiecewiseConstantInput.constant(np.zeros(5))
    )
    grid = _grid_with_breakpoints(timepts, inputs, plants)
    record = np.isin(grid, timepts)
    states = np.empty((len(timepts), *x.shape))
    states[0] = x
    status = np.zeros(x.shape[0], dtype=np.int8)
    k = 1
    for start, stop, keep in zip(grid[:-1], grid[1:], record[1:], strict=True):
        n_steps = max(1, math.ceil((stop - start) / dt - 1e-9))
        u = np.ascontiguousarray(np.atleast_2d(inputs.at(start)))
        x, status = rk4_step(
            x, u, p, start, (stop - start) / n_steps, n_steps, status, x
        )
        if keep:
            states[k] = x
            k += 1
    return Trajectory(states if batched else states[:, 0], status)


def reference_rhs(
    t: float,
    x: Array,
    u: Array,
    plant: FingerPlant,
    model: FingerModel | None = None,
    row: Array | None = None,
) -> Array:
    """``ẋ`` of one plant from the numpy model (independent of the RK4 kernel).

    The rigid body, tendon, fingertip force and disturbance use
    :class:`~funnelgrasp.plant.model.FingerModel`; the contact forces come from
    the kernel's contact law (the contact law has one implementation).
    ``model`` and ``row`` (``plant.model`` and ``plant.pack()``) may be passed
    to save rebuilding them on every call.
    """
    model = plant.model if model is None else model
    q, qdot = x[:2], x[2:4]
    tau = model.tendon_torque(u[0]) + u[1:3] + model.fingertip_jacobian(q).T @ u[3:5]
    if plant.disturbance is not None:
        dist = plant.disturbance
        jacobian = model.disturbance_jacobian(q, dist.b_p, dist.b_d)
        tau = tau + jacobian.T @ dist.force(t)
    object_accel = 0.0
    if plant.obj is not None:
        contact = contact_state(plant if row is None else row, x)
        for link in (0, 1):
            jacobian = model.link_point_jacobian(q, link, contact.distance[0, link])
            tau = tau + jacobian.T @ contact.force[0, link]
            # the friction moment turns the link: it acts on every joint up to it
            tau = tau + contact.moment[0, link] * np.array([1.0, float(link)])
        fx_p, fy_p = contact.force[0, 0]
        fx_d, fy_d = contact.force[0, 1]
        obj = plant.obj
        if obj.movable:
            push = -np.dot([fx_p + fx_d, fy_p + fy_d], obj.slide_direction)
            object_accel = (
                push - obj.slide_stiffness * x[4] - obj.slide_damping * x[5]
            ) / obj.mass
    qdd = model.forward_dynamics(q, qdot, tau)
    return np.array([qdot[0], qdot[1], qdd[0], qdd[1], x[5], object_accel])


def reference_solution(
    plant: FingerPlant,
    x0: npt.ArrayLike,
    timepts: npt.ArrayLike,
    inputs: PiecewiseConstantInput | None = None,
    rtol: float = 1e-12,
    atol: float = 1e-13,
    method: str = "DOP853",
) -> Array:
    """High-accuracy adaptive solution for one plant, restarted at input switches.

    Returns:
        States at ``timepts``, ``(T, 6)``.

    Raises:
        RuntimeError: If ``solve_ivp`` fails.
    """
    x, batched = as_state_batch(x0)
    if batched:
        raise ValueError(
            f"x0 must be a single state for the reference, got {x.shape!r}"
        )
    timepts = check_timepts(timepts)
    inputs = (
        inputs if inputs is not None else PiecewiseConstantInput.constant(np.zeros(5))
    )
    model, row = plant.model, plant.pack()
    edges = _grid_with_breakpoints(timepts[[0, -1]], inputs, plant)
    states = np.empty((len(timepts), kernel.N_STATES))
    state = x[0]
    for start, stop in itertools.pairwise(edges):
        u = inputs.at(start)
        inside = (timepts >= start) & (timepts <= stop)
        t_eval = np.union1d(timepts[inside], [stop])
        sol = solve_ivp(
            reference_rhs,
            (start, stop),
            state,
            method=method,
            rtol=rtol,
            atol=atol,
            t_eval=t_eval,
            args=(u, plant, model, row),
        )
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed on [{start}, {stop}]: {sol.message}")
        states[inside] = sol.y.T[np.isin(t_eval, timepts[inside])]
        state = sol.y[:, -1]
    return states
