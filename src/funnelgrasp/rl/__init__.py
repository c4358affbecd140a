"""Stable-Baselines3 baselines on the same environment (needs the ``rl`` extra).

- :mod:`.train`: :func:`train` (PPO, SAC) from the YAML hyperparameters in
  ``hyperparams/`` (RL Zoo's layout), saving the model, its observation
  normalisation, the resolved configuration and the learning curve; and
  sweeps of such runs.
- :mod:`.hyperparameters`: RL Zoo's hyperparameter files, read and
  overridden, and the VecEnv wrappers an entry may list.
- :mod:`.config`: :class:`TrainConfig`, the run's options, and the entry
  resolved against them (what ``config.yaml`` records).
- :mod:`.runs`: a run's folder: its files, the checks before a run, the
  checkpoints to resume from, the atomic writes.
- :mod:`.session`: a run as it learns: its best agent, checkpoints and
  learning curve, the SB3 callbacks that write them, Ctrl-C.
- :mod:`.rate`: the agent's own timing and action: an action repeat over the
  env's 1 ms step and a tension-rate integrator, as VecEnv wrappers.
- :mod:`.policy`: :class:`SB3Policy`, a trained agent acting on the single env in
  physical units, with the same repeat and integrator (what the evaluation runs).
- :mod:`.normalization`: the observation statistics as plain JSON, to and from
  SB3's ``VecNormalize`` (no pickle is loaded but an older run's, with a warning).

:class:`SB3Policy` is imported on first use, so that reading a configuration
(:class:`TrainConfig`) does not import Stable-Baselines3 and torch.
"""

from __future__ import annotations

import importlib
from typing import Any

from funnelgrasp.rl.config import TrainConfig
from funnelgrasp.rl.hyperparameters import ALGOS, load_hyperparams
from funnelgrasp.rl.train import make_vec_env, train

__all__ = [
    "ALGOS",
    "SB3Policy",
    "TrainConfig",
    "load_hyperparams",
    "make_vec_env",
    "train",
]

_LAZY = {"SB3Policy": "funnelgrasp.rl.policy"}


def __getattr__(name: str) -> Any:
    """Import a public name from its module on first use (PEP 562)."""
    if name not in _LAZY:
        raise AttributeError(f"module 'funnelgrasp.rl' has no attribute {name!r}")
    value = getattr(importlib.import_module(_LAZY[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    """The public names."""
    return sorted(__all__)
