"""Simulation: batched fixed-step RK4, adaptive reference runs, closed loop."""

from funnelgrasp.sim.closed_loop import (
    ACTION_MODES,
    Controller,
    Measurement,
    OpenLoopController,
    simulate,
)
from funnelgrasp.sim.integrators import (
    DEFAULT_PHYSICS_DT,
    PiecewiseConstantInput,
    Trajectory,
    as_state_batch,
    integrate,
    reference_rhs,
    reference_solution,
    rk4_step,
)
from funnelgrasp.sim.result import SimulationResult

__all__ = [
    "ACTION_MODES",
    "DEFAULT_PHYSICS_DT",
    "Controller",
    "Measurement",
    "OpenLoopController",
    "PiecewiseConstantInput",
    "SimulationResult",
    "Trajectory",
    "as_state_batch",
    "integrate",
    "reference_rhs",
    "reference_solution",
    "rk4_step",
    "simulate",
]
