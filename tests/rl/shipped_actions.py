"""Write ``data/shipped_actions.json``: the shipped agents' actions on fixed observations.

It was run once, before the shipped agents' SB3 pickles (``*vecnormalize.pkl``)
were converted to JSON and removed from ``policies/`` (they are in the git
history): each agent normalised the same fixed observations with its pickled
``VecNormalize`` and acted deterministically. ``test_normalization.py``
checks that the converted JSON statistics give the same normalised
observations, bit for bit, and the same actions.

    PYTHONPATH=src python tests/rl/shipped_actions.py
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
POLICIES = ROOT / "policies"
DATA = Path(__file__).resolve().parent / "data" / "shipped_actions.json"
AGENTS = [
    f"{algo}-{task}/{stem}"
    for algo in ("ppo", "sac")
    for task in ("approach", "full")
    for stem in ("best_model", "model")
]


def observations(low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """32 observations inside the bounds, 8 beyond them (where clipping acts)."""
    rng = np.random.default_rng(20261218)
    inside = rng.uniform(low, high, (32, low.size))
    span = high - low
    beyond = rng.uniform(low - 3 * span, high + 3 * span, (8, low.size))
    return np.vstack([inside, beyond]).astype(np.float32)


def main() -> None:
    """Record each agent's normalised observations and actions from its pickle."""
    from stable_baselines3 import PPO, SAC

    record = {}
    for agent in AGENTS:
        folder, stem = agent.split("/")
        algo = {"ppo": PPO, "sac": SAC}[folder.split("-")[0]]
        model = algo.load(POLICIES / folder / f"{stem}.zip", device="cpu")
        pickled = POLICIES / folder / f"{stem.replace('model', 'vecnormalize')}.pkl"
        with pickled.open("rb") as file:
            venv = pickle.load(file)
        obs = observations(
            venv.observation_space.low.astype(np.float64),
            venv.observation_space.high.astype(np.float64),
        )
        normalized = venv.normalize_obs(obs)
        actions, _ = model.predict(normalized, deterministic=True)
        record[agent] = {
            "observations": obs.tolist(),
            "normalized": normalized.tolist(),
            "actions": actions.tolist(),
        }
    DATA.write_text(json.dumps(record) + "\n")


if __name__ == "__main__":
    main()
