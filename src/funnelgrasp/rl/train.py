"""Train an SB3 agent on the batched finger: hyperparameters from YAML, saved with everything.

``funnelgrasp train --algo ppo --task full --timesteps N --seed S --out DIR``
reads ``hyperparams/<algo>.yml`` (RL Zoo's layout, one entry per
``UnderactuatedFinger-v0/<task>``), trains on the batched SB3 ``VecEnv``
(:class:`~funnelgrasp.envs.sb3.FingerSB3VecEnv`, actions rescaled to
``[-1, 1]``, the default sensors) under ``VecNormalize``, evaluates every
``eval_freq`` steps on environments seeded apart from the training ones,
checkpoints, and writes to ``DIR``:

- ``model.zip`` and ``vecnormalize.pkl`` (the observation statistics the
  policy needs at evaluation);
- ``config.yaml``: the resolved hyperparameters, the seed and the budget;
- ``evaluations.npz`` (SB3's) and ``learning_curve.json``: timesteps, mean and
  spread of the evaluation return, success rate;
- ``checkpoints/``; TensorBoard logs if asked.
"""

from __future__ import annotations

import copy
import json
import time
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from funnelgrasp.envs.observation import default_noise
from funnelgrasp.envs.tasks import TASKS

__all__ = ["ALGOS", "TrainConfig", "load_hyperparams", "make_vec_env", "train"]

ALGOS = ("ppo", "sac")
ENV_ID = "UnderactuatedFinger-v0"
#: seeds of the evaluation environments start this far from the training ones
EVAL_SEED_OFFSET = 1_000_000


def load_hyperparams(algo: str, task: str) -> dict[str, Any]:
    """The YAML entry ``UnderactuatedFinger-v0/<task>`` of ``hyperparams/<algo>.yml``.

    Raises:
        ValueError: For an unknown algorithm or a task without an entry.
    """
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    text = (
        resources.files("funnelgrasp.rl")
        .joinpath(f"hyperparams/{algo}.yml")
        .read_text()
    )
    entries = yaml.safe_load(text)
    key = f"{ENV_ID}/{task}"
    if key not in entries:
        raise ValueError(
            f"task must be one of {sorted(k.split('/')[1] for k in entries)} for {algo}, "
            f"got {task!r}"
        )
    return copy.deepcopy(entries[key])


@dataclass
class TrainConfig:
    """One training run (all of it goes into ``config.yaml``).

    Attributes:
        algo: ``"ppo"`` or ``"sac"``.
        task: The environment's task.
        timesteps: Environment steps (all environments together).
        seed: Seed of the agent and of the training environments
            (environment ``i`` is seeded ``seed + i``).
        n_envs: Parallel environments; the YAML's if ``None``.
        eval_freq: Evaluate every this many steps (all environments together).
        eval_episodes: Episodes per evaluation.
        checkpoints: Save a checkpoint every this many steps (0: none).
        tensorboard: Folder for TensorBoard logs, or ``None``.
        progress: Show SB3's progress bar.
    """

    algo: str = "ppo"
    task: str = "approach"
    timesteps: int = 100_000
    seed: int = 0
    n_envs: int | None = None
    eval_freq: int = 20_000
    eval_episodes: int = 8
    checkpoints: int = 0
    tensorboard: str | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        """Validate."""
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, got {self.algo!r}")
        if self.task not in TASKS or self.task == "free":
            raise ValueError(f"task must be one of {TASKS[1:]}, got {self.task!r}")
        for name in ("timesteps", "eval_freq", "eval_episodes"):
            if getattr(self, name) < 1:
                raise ValueError(
                    f"{name} must be at least 1, got {getattr(self, name)!r}"
                )
        if self.n_envs is not None and self.n_envs < 1:
            raise ValueError(f"n_envs must be at least 1, got {self.n_envs!r}")
        if self.checkpoints < 0:
            raise ValueError(
                f"checkpoints must be non-negative, got {self.checkpoints!r}"
            )


def make_vec_env(
    env_kwargs: dict[str, Any], n_envs: int, seed: int, noise_scale: float = 1.0
) -> Any:
    """The batched SB3 VecEnv with the default sensors, actions in ``[-1, 1]``, monitored."""
    from stable_baselines3.common.vec_env import VecMonitor

    from funnelgrasp.envs.sb3 import FingerSB3VecEnv

    joints, sensor = default_noise(noise_scale)
    env = FingerSB3VecEnv(
        n_envs, seed=seed, normalize_actions=True, observation_noise=joints,
        force_sensor=sensor, **env_kwargs,
    )  # fmt: skip
    return VecMonitor(env, info_keywords=("is_success",))


def train(config: TrainConfig, out: str | Path) -> dict[str, Any]:
    """Train, save the model, its normalisation, the resolved config and the learning curve.

    Returns:
        The learning curve and the run's record (what ``learning_curve.json`` holds).
    """
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
    from stable_baselines3.common.vec_env import VecNormalize

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    hyper = load_hyperparams(config.algo, config.task)
    env_kwargs = hyper.pop("env_kwargs")
    n_envs = int(config.n_envs or hyper.pop("n_envs"))
    hyper.pop("n_envs", None)
    hyper.pop("n_timesteps")
    normalize = hyper.pop("normalize")
    policy = hyper.pop("policy")
    torch.set_num_threads(1)  # same numbers on any machine with the same seed
    venv = VecNormalize(make_vec_env(env_kwargs, n_envs, config.seed), **normalize)
    eval_env = VecNormalize(
        make_vec_env(env_kwargs, config.eval_episodes, config.seed + EVAL_SEED_OFFSET),
        training=False, norm_obs=normalize.get("norm_obs", True), norm_reward=False,
    )  # fmt: skip
    algo = {"ppo": PPO, "sac": SAC}[config.algo]
    model = algo(
        policy, venv, seed=config.seed, device="cpu", verbose=0,
        tensorboard_log=config.tensorboard, **hyper,
    )  # fmt: skip
    callbacks: list[Any] = [
        EvalCallback(
            eval_env, n_eval_episodes=config.eval_episodes,
            eval_freq=max(1, config.eval_freq // n_envs), log_path=str(out),
            deterministic=True, verbose=0,
        )
    ]  # fmt: skip
    if config.checkpoints:
        callbacks.append(
            CheckpointCallback(
                max(1, config.checkpoints // n_envs), str(out / "checkpoints"),
                name_prefix=config.algo,
            )
        )  # fmt: skip
    started = time.perf_counter()
    model.learn(config.timesteps, callback=callbacks, progress_bar=config.progress)
    seconds = time.perf_counter() - started
    model.save(out / "model.zip")
    venv.save(str(out / "vecnormalize.pkl"))
    resolved = {
        "env_id": ENV_ID, "env_kwargs": env_kwargs, "n_envs": n_envs, "policy": policy,
        "normalize": normalize, "hyperparams": hyper, "run": asdict(config),
        "sensors": "envs.observation.default_noise(1.0)", "actions": "rescaled to [-1, 1]",
    }  # fmt: skip
    (out / "config.yaml").write_text(yaml.safe_dump(resolved, sort_keys=False))
    curve = _learning_curve(out / "evaluations.npz")
    record = {**curve, "seconds": seconds, "timesteps": config.timesteps,
              "steps_per_second": config.timesteps / seconds, "config": resolved}  # fmt: skip
    (out / "learning_curve.json").write_text(
        json.dumps(record, indent=2, allow_nan=False)
    )
    venv.close()
    eval_env.close()
    return record


def _learning_curve(path: Path) -> dict[str, list[float]]:
    """SB3's ``evaluations.npz`` as lists: timesteps, mean and spread of the return, success."""
    if not path.exists():
        return {
            "eval_timesteps": [],
            "mean_return": [],
            "std_return": [],
            "success_rate": [],
        }
    data = np.load(path)
    successes = data["successes"] if "successes" in data.files else None
    return {
        "eval_timesteps": data["timesteps"].astype(int).tolist(),
        "mean_return": data["results"].mean(axis=1).tolist(),
        "std_return": data["results"].std(axis=1).tolist(),
        "success_rate": []
        if successes is None or successes.size == 0
        else successes.mean(axis=1).tolist(),
    }
