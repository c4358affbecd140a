"""Gymnasium environments: the single env, its native vector env, SB3's VecEnv."""

from funnelgrasp.envs.core import (
    OBSERVATION_NAMES,
    REWARD_TERMS,
    TERMINATION_REASONS,
    FingerBatch,
    RewardWeights,
)
from funnelgrasp.envs.finger import UnderactuatedFingerEnv
from funnelgrasp.envs.tasks import PHASES, TASKS, ObjectRanges, TaskLimits

__all__ = [
    "OBSERVATION_NAMES",
    "PHASES",
    "REWARD_TERMS",
    "TASKS",
    "TERMINATION_REASONS",
    "FingerBatch",
    "ObjectRanges",
    "RewardWeights",
    "TaskLimits",
    "UnderactuatedFingerEnv",
]
