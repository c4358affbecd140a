"""Closed-loop analyses: domains of attraction of Theorem 1's loop and the stabilization loop, evidence for funnels.

- :mod:`.closed_loop`: Theorem 1's closed loop (plant + GAC + observer) as one
  compiled batched kernel, with its equilibrium, linearisation and state map.
- :mod:`.lyapunov`: the linearisation's quadratic Lyapunov function and the
  paper's ``V = zᵀ B(y) z``, with sampled levels (evidence, not proofs).
- :mod:`.montecarlo`: shells, bisection and confidence.
- :mod:`.theorem1`: ``M_max``, ``M_min``, ``α_c``, conditions (21)–(23) and
  :func:`tune_for_domain`.
- :mod:`.stabilization`: the Grasp Stabilization loop (plant on an object +
  contact-force controller in tendon mode + observer) in the same kernel.
- :mod:`.analysis`: :class:`LoopAnalysis`, one closed loop's domain of
  attraction analysed (goal set, sampled Lyapunov level, Monte-Carlo radii),
  built by :func:`approach_analysis` and :func:`stabilization_analysis`.
"""

from funnelgrasp.funnels.analysis import (
    DomainEstimate,
    LoopAnalysis,
    approach_analysis,
    stabilization_analysis,
)
from funnelgrasp.funnels.closed_loop import (
    N_CLOSED_LOOP,
    STATE_NAMES,
    BatchedLoop,
    ClosedLoop,
)
from funnelgrasp.funnels.lyapunov import (
    LevelEstimate,
    Scaling,
    paper_lyapunov,
    quadratic_lyapunov,
    sampled_level,
)
from funnelgrasp.funnels.montecarlo import (
    MonteCarloEstimate,
    confidence_bound,
    failing_points,
    montecarlo_radius,
    shell_points,
    terminal_set,
)
from funnelgrasp.funnels.stabilization import StabilizationLoop
from funnelgrasp.funnels.theorem1 import (
    TuningResult,
    gain_conditions,
    region_bounds,
    tune_for_domain,
)

__all__ = [
    "N_CLOSED_LOOP",
    "STATE_NAMES",
    "BatchedLoop",
    "ClosedLoop",
    "DomainEstimate",
    "LevelEstimate",
    "LoopAnalysis",
    "MonteCarloEstimate",
    "Scaling",
    "StabilizationLoop",
    "TuningResult",
    "approach_analysis",
    "confidence_bound",
    "failing_points",
    "gain_conditions",
    "montecarlo_radius",
    "paper_lyapunov",
    "quadratic_lyapunov",
    "region_bounds",
    "sampled_level",
    "shell_points",
    "stabilization_analysis",
    "terminal_set",
    "tune_for_domain",
]
