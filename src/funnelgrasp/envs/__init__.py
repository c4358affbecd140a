"""Gymnasium environments: the single env, its native vector env, SB3's VecEnv.

The tasks' definitions (:data:`TASKS`, :class:`ObjectRanges`, :class:`TaskLimits`)
live in :mod:`funnelgrasp.tasks` and are re-exported here for convenience.
"""

from funnelgrasp.envs.config import NOISE_PRESETS, FingerEnvConfig, RewardWeights
from funnelgrasp.envs.core import REWARD_TERMS, TERMINATION_REASONS, FingerBatch
from funnelgrasp.envs.finger import UnderactuatedFingerEnv
from funnelgrasp.envs.vector import UnderactuatedFingerVectorEnv
from funnelgrasp.tasks import (
    CONTROL_DT,
    MAX_EPISODE_STEPS,
    OBSERVATION_NAMES,
    PHASES,
    TASKS,
    ObjectRanges,
    TaskLimits,
)

__all__ = [
    "CONTROL_DT",
    "MAX_EPISODE_STEPS",
    "NOISE_PRESETS",
    "OBSERVATION_NAMES",
    "PHASES",
    "REWARD_TERMS",
    "TASKS",
    "TERMINATION_REASONS",
    "FingerBatch",
    "FingerEnvConfig",
    "ObjectRanges",
    "RewardWeights",
    "TaskLimits",
    "UnderactuatedFingerEnv",
    "UnderactuatedFingerVectorEnv",
]
