"""Write ``data/rollouts.npz``: vector-env rollouts recorded from the code of before.

Recorded from commit 687cf6a (before the resets of many envs were drawn
together, and before any later change to the step), on the project's usual
machine: for each task, a vector env of :data:`NUM_ENVS` fingers seeded with
:data:`SEED` (env ``i`` with ``SEED + i``) runs two workloads, uniformly random
tensions (short episodes, many resets) and slow ramps with jitter (touching,
pressing, sliding). ``test_recorded_rollouts.py`` checks that today's code
gives the same observations, rewards and ends, and joint angles within 1e-8
rad. The recording was made with

    mkdir -p /tmp/base && git archive 687cf6a src | tar -x -C /tmp/base
    PYTHONPATH=/tmp/base/src python tests/envs/recorded_rollouts.py

(from the repository's root); only a deliberate change of behaviour records
again, from the new code (``PYTHONPATH=src``).
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

import funnelgrasp  # noqa: F401  (registers the ids)
from funnelgrasp.tasks import TASKS

DATA = Path(__file__).resolve().parent / "data" / "rollouts.npz"
NUM_ENVS = 4
SEED = 100
#: [steps] short episodes, so that the rollouts cross many resets
MAX_EPISODE_STEPS = 100
#: steps of each workload
STEPS = {"random": 150, "ramp": 300}


def actions(workload: str, steps: int) -> np.ndarray:
    """The workload's tensions ``(steps, NUM_ENVS, 1)`` [N] (seeded)."""
    rng = np.random.default_rng(20261220)
    if workload == "random":
        return rng.uniform(0.0, 10.0, (steps, NUM_ENVS, 1)).astype(np.float32)
    ramp = np.linspace(0.5, 6.0, steps)[:, None] * rng.uniform(0.3, 1.0, (1, NUM_ENVS))
    jitter = rng.normal(0.0, 0.3, (steps, NUM_ENVS))
    return (ramp + jitter)[..., None].astype(np.float32)


def rollout(task: str, workload: str) -> dict[str, np.ndarray]:
    """One recorded rollout: the reset's and every step's outputs."""
    venv = gym.make_vec(
        "UnderactuatedFinger-v0",
        num_envs=NUM_ENVS,
        vectorization_mode="vector_entry_point",
        task=task,
        max_episode_steps=MAX_EPISODE_STEPS,
    )
    obs, info = venv.reset(seed=SEED)
    record = {"obs": [obs], "q": [info["q"]], "reward": [], "ended": []}
    for action in actions(workload, STEPS[workload]):
        obs, reward, terminated, truncated, info = venv.step(action)
        record["obs"].append(obs)
        record["q"].append(info["q"])
        record["reward"].append(reward)
        record["ended"].append(np.stack([terminated, truncated], axis=-1))
    venv.close()
    return {key: np.stack(values) for key, values in record.items()}


def record_all() -> dict[str, np.ndarray]:
    """Every task's rollouts, keyed ``task/workload/what``."""
    return {
        f"{task}/{workload}/{key}": value
        for task in TASKS
        for workload in STEPS
        for key, value in rollout(task, workload).items()
    }


def main() -> None:
    """Record the rollouts into :data:`DATA`."""
    np.savez_compressed(DATA, **record_all())


if __name__ == "__main__":
    main()
