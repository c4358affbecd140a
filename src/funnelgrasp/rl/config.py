"""A training run's configuration: its options, the YAML entry resolved against them.

:class:`TrainConfig` is what the command line sets; :func:`resolve_setup`
splits the entry of ``hyperparams/<algo>.yml`` (with the run's overrides) into
its parts as RL Zoo does; :func:`resolved_config` is what ``config.yaml``
records. Nothing here imports Stable-Baselines3.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from funnelgrasp.checks import check_seed
from funnelgrasp.options import option
from funnelgrasp.rl.hyperparameters import (
    ALGOS,
    TRAINABLE_TASKS,
    agent_timing,
    load_hyperparams,
    vec_env_wrappers,
)
from funnelgrasp.tasks import TASK_IDS

__all__ = [
    "EVAL_FREQ",
    "TrainConfig",
    "TrainingSetup",
    "evaluation_interval",
    "resolve_setup",
    "resolved_config",
]

#: [steps] the longest interval between evaluations by default
EVAL_FREQ = 25_000


@dataclass
class TrainConfig:
    """One training run (all of it goes into ``config.yaml``).

    Attributes:
        algo: ``"ppo"`` or ``"sac"``.
        task: The environment's task.
        timesteps: Environment steps (all environments together); the YAML's
            ``n_timesteps`` if ``None``.
        seed: Seed of the agent and of the training environments
            (environment ``i`` is seeded ``seed + i``).
        n_envs: Parallel environments; the YAML's if ``None``.
        eval_freq: Evaluate every this many steps (all environments together);
            ``None``: a tenth of the budget, at most :data:`EVAL_FREQ` (so
            that every run, however short, evaluates about ten times and
            writes ``best_model.zip``).
        eval_episodes: Episodes per evaluation.
        checkpoints: Save a checkpoint every this many steps (0: none; one
            is saved on Ctrl-C whatever this is):
            ``checkpoints/<algo>_<steps>_steps.zip`` with its normalisation
            (``<algo>_vecnormalize_<steps>_steps.json``, SB3's names but
            plain data) and the run's ``config.yaml`` beside it, so
            ``evaluate --model`` loads it; the newest also keeps SAC's replay
            buffer (``<algo>_replay_buffer_<steps>_steps.pkl``) to resume.
        tensorboard: Folder for TensorBoard logs, or ``None``.
        progress: Show SB3's progress bar.
        hyperparams: Overrides of the YAML entry, RL Zoo's ``--hyperparams``:
            a dotted key reaches into a mapping (``"env_kwargs.reward_weights"``).
    """

    algo: str = option("ppo", help="the algorithm", choices=ALGOS)
    task: str = option(
        "approach",
        help="the task (one with an entry in hyperparams/<algo>.yml)",
        choices=TRAINABLE_TASKS,
    )
    timesteps: int | None = option(
        None, help="environment steps; the YAML's n_timesteps if omitted"
    )
    seed: int = option(0, help="seed of the agent and of the training environments")
    n_envs: int | None = option(
        None, help="parallel environments; the YAML's if omitted"
    )
    eval_freq: int | None = option(
        None,
        help="environment steps between evaluations; a tenth of the budget, "
        "at most 25000, if omitted",
    )
    eval_episodes: int = option(32, help="episodes per evaluation")
    checkpoints: int = option(0, help="environment steps between checkpoints (0: none)")
    tensorboard: str | None = option(None, help="TensorBoard log folder")
    progress: bool = option(True, help="show SB3's progress bar")
    hyperparams: dict[str, Any] = option(
        help="overrides of the YAML entry",
        default_factory=dict,
        command_line=False,
    )

    def __post_init__(self) -> None:
        """Validate."""
        check_seed("seed", self.seed)
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, got {self.algo!r}")
        if self.task not in TRAINABLE_TASKS:
            raise ValueError(
                f"task must be one of {TRAINABLE_TASKS}, got {self.task!r}"
            )
        for name in ("timesteps", "eval_freq", "eval_episodes"):  # None: defaults
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise ValueError(
                    f"{name} must be at least 1 (steps or episodes), "
                    f"got {getattr(self, name)!r}"
                )
        if self.n_envs is not None and self.n_envs < 1:
            raise ValueError(f"n_envs must be at least 1, got {self.n_envs!r}")
        if self.checkpoints < 0:
            raise ValueError(
                f"checkpoints must be non-negative (steps; 0: none), got {self.checkpoints!r}"
            )


@dataclass
class TrainingSetup:
    """The YAML entry resolved against the run's options.

    Attributes:
        env_kwargs: The environment's keywords
            (:data:`~funnelgrasp.rl.hyperparameters.TRAINING_ENV_KWARGS`).
        n_envs: Parallel training environments.
        timesteps: Environment steps (all environments together).
        normalize: ``VecNormalize``'s keywords.
        policy: SB3's policy name.
        vec_env_wrapper: The entry's wrapper list, RL Zoo's form.
        hyperparams: The rest of the entry: the algorithm's keywords.
    """

    env_kwargs: dict[str, Any]
    n_envs: int
    timesteps: int
    normalize: dict[str, Any]
    policy: str
    vec_env_wrapper: list[Any]
    hyperparams: dict[str, Any]

    @property
    def timing(self) -> dict[str, Any]:
        """``tension_rate`` [N/s] (``None``: the agent commands the tension), ``action_repeat``."""
        return agent_timing(vec_env_wrappers(self.vec_env_wrapper))


def resolve_setup(config: TrainConfig) -> TrainingSetup:
    """Split the YAML entry (with the run's overrides) into its parts, as RL Zoo does.

    Args:
        config: The run: its algorithm, task, overrides, and the budget and
            environments that replace the entry's.

    Returns:
        The entry's parts, the run's options applied.

    Raises:
        ValueError: For an ``env_wrapper`` (the batched finger takes VecEnv
            wrappers only) or a wrapper the evaluation does not reproduce.
    """
    hyper = load_hyperparams(config.algo, config.task, config.hyperparams)
    if hyper.get("env_wrapper") is not None:
        raise ValueError(
            f"env_wrapper must be absent: funnelgrasp train runs the batched finger, "
            f"which takes vec_env_wrapper only, got {hyper['env_wrapper']!r}"
        )
    hyper.pop("env_wrapper", None)
    env_kwargs = {"task": config.task, **(hyper.pop("env_kwargs", None) or {})}
    yaml_envs, yaml_timesteps = hyper.pop("n_envs", 1), hyper.pop("n_timesteps")
    wrappers = hyper.pop("vec_env_wrapper", None) or []
    wrappers = wrappers if isinstance(wrappers, list) else [wrappers]
    vec_env_wrappers(wrappers)  # checked before anything is built
    normalize = hyper.pop("normalize", None)
    if normalize is True:
        normalize = {}
    if not isinstance(normalize, dict):  # the agents are saved with their statistics
        raise ValueError(
            f"normalize must be true or VecNormalize's keywords, got {normalize!r}"
        )
    normalize = dict(normalize)
    if "gamma" in hyper:  # the zoo discounts the normalised reward as the agent does
        normalize["gamma"] = hyper["gamma"]
    return TrainingSetup(
        env_kwargs=env_kwargs,
        n_envs=int(config.n_envs or yaml_envs),
        timesteps=int(config.timesteps or yaml_timesteps),
        normalize=normalize,
        policy=hyper.pop("policy"),
        vec_env_wrapper=wrappers,
        hyperparams=hyper,
    )


def evaluation_interval(eval_freq: int | None, timesteps: int) -> int:
    """Steps between evaluations: ``eval_freq``, or a tenth of ``timesteps`` (≤ :data:`EVAL_FREQ`)."""
    if eval_freq is not None:
        return eval_freq
    return max(1, min(EVAL_FREQ, timesteps // 10))


def resolved_config(
    config: TrainConfig, setup: TrainingSetup | None = None
) -> dict[str, Any]:
    """What a run of ``config`` records in ``config.yaml`` (nothing is trained).

    The hyperparameters as the YAML file and the overrides resolve them,
    the run's settings and its budget.

    Args:
        config: The run.
        setup: ``resolve_setup(config)``, if the caller has it already.
    """
    if setup is None:
        setup = resolve_setup(config)
    timing = setup.timing
    return {
        "env_id": TASK_IDS[config.task],
        "env_kwargs": setup.env_kwargs,
        "n_envs": setup.n_envs,
        "policy": setup.policy,
        "normalize": setup.normalize,
        "vec_env_wrapper": setup.vec_env_wrapper,
        "tension_rate": timing["tension_rate"],
        "action_repeat": timing["action_repeat"],
        "hyperparams": setup.hyperparams,
        "timesteps": setup.timesteps,
        "eval_interval": evaluation_interval(config.eval_freq, setup.timesteps),
        "run": asdict(config),
        "sensors": "plant.sensors.default_sensors(1.0)",
        "actions": "rescaled to [-1, 1]"
        if timing["tension_rate"] is None
        else f"tension rate in [-1, 1] x {timing['tension_rate']} N/s",
    }
