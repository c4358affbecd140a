"""Stable-Baselines3 baselines on the same environment (needs the ``rl`` extra).

- :mod:`.train`: :func:`train` (PPO, SAC) from the YAML hyperparameters in
  ``hyperparams/`` (RL Zoo's layout), saving the model, its observation
  normalisation, the resolved configuration and the learning curve.
- :mod:`.rate`: the agent's own timing and action: an action repeat over the
  env's 1 ms step and a tension-rate integrator, as VecEnv wrappers.
- :mod:`.policy`: :class:`SB3Policy`, a trained agent acting on the single env in
  physical units, with the same repeat and integrator (what the evaluation runs).
"""

from funnelgrasp.rl.policy import SB3Policy
from funnelgrasp.rl.train import (
    ALGOS,
    TrainConfig,
    load_hyperparams,
    make_vec_env,
    train,
)

__all__ = [
    "ALGOS",
    "SB3Policy",
    "TrainConfig",
    "load_hyperparams",
    "make_vec_env",
    "train",
]
