"""Funnels: controllers that carry their domain, their goal and the evidence for both.

The funnel:

- :mod:`.funnel`: :class:`Funnel` (a controller factory, a domain, a goal,
  evidence) and :class:`FunnelLike`, what the supervisor composes.
- :mod:`.estimate`: the supervisor's estimate (:data:`FEATURES`),
  :class:`GraspEstimator` and the :class:`Box` es domains and goals are.
- :mod:`.grasp`: the grasp's five funnels (:func:`grasp_funnels`), their
  proposed boxes paired with the stored measurement.
- :mod:`.evidence`: the stored measurements (``funnels/data/``), found per
  sensor setting and checked against the code.

Closed-loop analyses (domains of attraction of Theorem 1's loop and the
stabilization loop in their own coordinates, evidence about the paper's claim):

- :mod:`.loop_kernel`: the analysed closed loops' compiled kernel (their rates
  and batched RK4, numba), one for every loop.
- :mod:`.closed_loop`: Theorem 1's closed loop (plant + GAC + observer) over
  that kernel, with its equilibrium, linearisation and state map.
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
- :mod:`.polynomial`: Theorem 1's loop written exactly as a polynomial with
  bounded parameters (:class:`PolynomialApproachLoop`, :class:`ParameterBox`).
- :mod:`.certificate`: sum-of-squares certificates of its domain, checked
  after the solve (needs Drake, the certify extra).
- :mod:`.lifted`: the stabilization loop written exactly as polynomial
  equations in its state and lifted quantities
  (:class:`LiftedStabilizationLoop`).
- :mod:`.stabilization_certificate`: its level program, counted, built and
  attempted under time and memory limits (needs Drake).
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
from funnelgrasp.funnels.estimate import (
    FEATURE_UNITS,
    FEATURES,
    Box,
    GraspEstimator,
)
from funnelgrasp.funnels.evidence import (
    MissingEvidence,
    certificate_evidence,
    load_evidence,
)
from funnelgrasp.funnels.funnel import (
    EVIDENCE_KINDS,
    PROPOSAL,
    Funnel,
    FunnelLike,
    evidence_kind,
)
from funnelgrasp.funnels.grasp import GRASP_FUNNELS, grasp_funnels, proposed_funnels
from funnelgrasp.funnels.lifted import LiftedStabilizationLoop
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
from funnelgrasp.funnels.polynomial import ParameterBox, PolynomialApproachLoop
from funnelgrasp.funnels.stabilization import StabilizationLoop
from funnelgrasp.funnels.theorem1 import (
    TuningResult,
    gain_conditions,
    region_bounds,
    tune_for_domain,
)

__all__ = [
    "EVIDENCE_KINDS",
    "FEATURES",
    "FEATURE_UNITS",
    "GRASP_FUNNELS",
    "N_CLOSED_LOOP",
    "PROPOSAL",
    "STATE_NAMES",
    "BatchedLoop",
    "Box",
    "ClosedLoop",
    "DomainEstimate",
    "Funnel",
    "FunnelLike",
    "GraspEstimator",
    "LevelEstimate",
    "LiftedStabilizationLoop",
    "LoopAnalysis",
    "MissingEvidence",
    "MonteCarloEstimate",
    "ParameterBox",
    "PolynomialApproachLoop",
    "Scaling",
    "StabilizationLoop",
    "TuningResult",
    "approach_analysis",
    "certificate_evidence",
    "confidence_bound",
    "evidence_kind",
    "failing_points",
    "gain_conditions",
    "grasp_funnels",
    "load_evidence",
    "montecarlo_radius",
    "paper_lyapunov",
    "proposed_funnels",
    "quadratic_lyapunov",
    "region_bounds",
    "sampled_level",
    "shell_points",
    "stabilization_analysis",
    "terminal_set",
    "tune_for_domain",
]
