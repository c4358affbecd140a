"""Train an SB3 agent on the batched finger: hyperparameters from YAML, saved with everything.

``funnelgrasp train --algo ppo --task full --timesteps N --seed S --out DIR``
reads ``hyperparams/<algo>.yml`` (RL Zoo's file, read as the zoo reads it: the
entry of the task's id, ``UnderactuatedFinger<Task>-v0``), trains on the
batched SB3 ``VecEnv`` (:class:`~funnelgrasp.envs.sb3.FingerSB3VecEnv`, the
default sensors) under the entry's ``vec_env_wrapper`` list and
``VecNormalize``, evaluates every ``eval_freq`` steps on environments seeded
apart from the training ones, checkpoints, and writes to ``DIR``:

- ``model.zip`` and ``vecnormalize.json`` (the observation statistics the
  policy needs at evaluation, plain data): the agent at the end of training;
- ``best_model.zip`` and ``best_vecnormalize.json``: the agent of the highest
  evaluation success rate (the evaluation's seeds are not the training's nor
  those ``funnelgrasp evaluate`` uses by default);
- ``config.yaml``: the resolved hyperparameters, the seed and the budget;
- ``evaluations.npz`` (SB3's) and ``learning_curve.json``: timesteps, mean and
  spread of the evaluation return, success rate, the best agent's step,
  rewritten after each evaluation (``finished`` once training ends);
- ``progress.csv``: SB3's training log (losses, entropy, rollout returns);
- ``checkpoints/`` (every ``checkpoints`` steps, and on Ctrl-C): each a
  complete agent, ``<algo>_<steps>_steps.zip`` with its
  ``<algo>_vecnormalize_<steps>_steps.json`` and the run's ``config.yaml``,
  the newest with SAC's replay buffer; TensorBoard logs if asked.

``DIR`` must be new or empty unless ``overwrite`` (it holds a training run and
nothing else) or ``resume`` (its run goes on from its newest checkpoint, with
the same configuration). Each file is written to a temporary name and renamed,
so it is the old one or the whole new one. Ctrl-C stops training at the next
step, saves the agent as a checkpoint and raises
:class:`~funnelgrasp.results.Interrupted`, whose line says what was kept.

The env always runs at its 1 ms step, as in the evaluation.
:class:`~funnelgrasp.rl.rate.ActionRepeatVecEnv` trains an agent that acts
every ``repeat`` steps, :class:`~funnelgrasp.rl.rate.TensionRateVecEnv` one
that commands a rate of tension; ``config.yaml`` records them as
``action_repeat`` and ``tension_rate``, and
:class:`~funnelgrasp.rl.policy.SB3Policy` does the same in the evaluation.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import json
import os
import re
import signal
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from funnelgrasp.checks import check_seed
from funnelgrasp.options import option
from funnelgrasp.plant.sensors import default_sensors
from funnelgrasp.progress import enabled as progress_enabled
from funnelgrasp.results import Interrupted, prepare_output, write_json, write_text
from funnelgrasp.tasks import TASK_IDS

__all__ = [
    "ALGOS",
    "RUN_FILES",
    "TRAINABLE_TASKS",
    "Checkpoint",
    "TrainConfig",
    "check_env_kwargs",
    "last_checkpoint",
    "load_hyperparams",
    "make_vec_env",
    "resolved_config",
    "sweep_folder",
    "train",
    "train_sweep",
]

ALGOS = ("ppo", "sac")
#: the tasks with an entry in every ``hyperparams/<algo>.yml`` (a test checks it)
TRAINABLE_TASKS = ("approach", "full")
#: the VecEnv wrappers a hyperparameter file may list, in this order (the
#: evaluation, :class:`~funnelgrasp.rl.policy.SB3Policy`, reproduces them)
VEC_ENV_WRAPPERS = (
    "funnelgrasp.rl.rate.ActionRepeatVecEnv",
    "funnelgrasp.rl.rate.TensionRateVecEnv",
)
#: [steps] the longest interval between evaluations by default
EVAL_FREQ = 25_000
#: seeds of the evaluation environments start this far from the training ones
EVAL_SEED_OFFSET = 1_000_000


def _yaml_entries(algo: str) -> dict[str, Any]:
    """The entries of ``hyperparams/<algo>.yml``, by env id."""
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    text = resources.files(__package__).joinpath(f"hyperparams/{algo}.yml").read_text()
    return yaml.safe_load(text)


def load_hyperparams(
    algo: str, task: str, overrides: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The entry of ``hyperparams/<algo>.yml`` for the task's id (``TASK_IDS[task]``).

    Args:
        algo: ``"ppo"`` or ``"sac"``.
        task: The task.
        overrides: Values that replace the entry's, as RL Zoo's
            ``--hyperparams``; a dotted key reaches into a mapping
            (``{"env_kwargs.reward_weights.success": 10.0}``) or into the
            wrapper of that class name in a wrapper list
            (``{"vec_env_wrapper.TensionRateVecEnv.max_rate": 10.0}``; ``None``
            for the wrapper itself removes it).

    Raises:
        ValueError: For an unknown algorithm, a task without an entry, or an
            override whose path crosses a value that is neither a mapping nor
            a wrapper list, or names no wrapper in the list.
    """
    entries = _yaml_entries(algo)
    trainable = tuple(task for task, key in TASK_IDS.items() if key in entries)
    if task not in trainable:
        raise ValueError(f"task must be one of {trainable} for {algo}, got {task!r}")
    entry = copy.deepcopy(entries[TASK_IDS[task]])
    for dotted, value in (overrides or {}).items():
        _override(entry, dotted, value)
    return entry


def _override(entry: dict[str, Any], dotted: str, value: Any) -> None:
    """Set ``entry``'s value at the dotted path (see :func:`load_hyperparams`)."""
    *parents, leaf = dotted.split(".")
    node: Any = entry
    for depth, name in enumerate([*parents, leaf]):
        last = depth == len(parents)
        if isinstance(node, list):  # a wrapper list: [{class path: kwargs}, ...]
            index = _wrapper_index(node, name, dotted)
            if last:
                if value is None:
                    del node[index]
                else:
                    node[index] = {next(iter(node[index])): value}
                return
            path = next(iter(node[index]))
            if node[index][path] is None:
                node[index][path] = {}
            node = node[index][path]
        elif isinstance(node, dict):
            if last:
                node[name] = value
                return
            node = node.setdefault(name, {})
        else:
            raise ValueError(
                f"hyperparams key {dotted!r} must reach into mappings or wrapper "
                f"lists, but {parents[depth - 1]!r} is {node!r}"
            )


def _wrapper_index(wrappers: list[Any], name: str, dotted: str) -> int:
    """The position in a zoo wrapper list of the wrapper whose class is ``name``."""
    for index, item in enumerate(wrappers):
        path = next(iter(item)) if isinstance(item, dict) else item
        if isinstance(path, str) and path.rsplit(".", 1)[-1] == name:
            if not isinstance(item, dict):  # a bare class path: no keywords yet
                wrappers[index] = {path: {}}
            return index
    names = [
        (next(iter(item)) if isinstance(item, dict) else str(item)).rsplit(".", 1)[-1]
        for item in wrappers
    ]
    raise ValueError(
        f"hyperparams key {dotted!r} must name a wrapper of the list, one of "
        f"{names}, got {name!r}"
    )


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


#: the ``env_kwargs`` a trained agent may have: the evaluation runs the env's
#: defaults otherwise (its sensors, step, limits), so an agent trained on other
#: settings would be evaluated on an env it never met
TRAINING_ENV_KWARGS = ("task", "action_mode", "reward_weights")


def check_env_kwargs(env_kwargs: dict[str, Any]) -> None:
    """Refuse ``env_kwargs`` the evaluation would not reproduce.

    Raises:
        ValueError: For a key outside :data:`TRAINING_ENV_KWARGS` (an agent
            that acts less often than every 1 ms step has ``action_repeat``).
    """
    extra = sorted(set(env_kwargs) - set(TRAINING_ENV_KWARGS))
    if extra:
        raise ValueError(
            f"env_kwargs must hold only {TRAINING_ENV_KWARGS} (the evaluation runs "
            "the env's defaults otherwise; to act every k ms, list "
            "ActionRepeatVecEnv: {repeat: k} in vec_env_wrapper), "
            f"got {extra}"
        )


def make_vec_env(
    env_kwargs: dict[str, Any],
    n_envs: int,
    seed: int,
    noise_scale: float = 1.0,
    vec_env_wrapper: list[Any] | None = None,
) -> Any:
    """The batched SB3 VecEnv with the default sensors, under the entry's wrappers, monitored.

    The env runs at its 1 ms step. ``vec_env_wrapper`` is a hyperparameter
    file's list, RL Zoo's form (``[{"funnelgrasp.rl.rate.ActionRepeatVecEnv":
    {"repeat": 10}}, ...]``), applied in order as the zoo does:
    :class:`~funnelgrasp.rl.rate.ActionRepeatVecEnv` holds each action for
    ``repeat`` steps, :class:`~funnelgrasp.rl.rate.TensionRateVecEnv` makes
    the actions rates of tension. Without a tension rate the actions are
    rescaled to ``[-1, 1]``.
    """
    from stable_baselines3.common.vec_env import VecMonitor

    from funnelgrasp.envs.sb3 import FingerSB3VecEnv

    check_env_kwargs(env_kwargs)
    wrappers = _vec_env_wrappers(vec_env_wrapper)
    joints, sensor = default_sensors(noise_scale)
    env = FingerSB3VecEnv(
        n_envs,
        seed=seed,
        normalize_actions=_timing(wrappers)["tension_rate"] is None,
        observation_noise=joints,
        force_sensor=sensor,
        **env_kwargs,
    )
    for wrapper, kwargs in wrappers:
        env = wrapper(env, **kwargs)
    return VecMonitor(env, info_keywords=("is_success",))


def _vec_env_wrappers(listed: list[Any] | None) -> list[tuple[type, dict[str, Any]]]:
    """The classes and keywords of a ``vec_env_wrapper`` list (RL Zoo's form).

    Raises:
        ValueError: For a wrapper outside :data:`VEC_ENV_WRAPPERS` or out of
            its order (the evaluation could not reproduce it).
    """
    import importlib

    items = [] if listed is None else listed if isinstance(listed, list) else [listed]
    named: list[tuple[str, dict[str, Any]]] = []
    for item in items:
        if isinstance(item, dict) and len(item) == 1:
            path, kwargs = next(iter(item.items()))
        else:
            path, kwargs = item, {}
        named.append((path, dict(kwargs or {})))
    paths = [path for path, _ in named]
    if (
        any(path not in VEC_ENV_WRAPPERS for path in paths)
        or paths != sorted(paths, key=VEC_ENV_WRAPPERS.index)
        or len(set(paths)) != len(paths)
    ):
        raise ValueError(
            f"vec_env_wrapper must list some of {list(VEC_ENV_WRAPPERS)}, once each "
            f"and in that order (the evaluation reproduces only those), got {paths}"
        )
    classes = []
    for path, kwargs in named:
        module, name = path.rsplit(".", 1)
        classes.append((getattr(importlib.import_module(module), name), kwargs))
    return classes


def _timing(wrappers: list[tuple[type, dict[str, Any]]]) -> dict[str, Any]:
    """How often and what the agent commands: ``action_repeat`` [steps], ``tension_rate`` [N/s]."""
    timing: dict[str, Any] = {"tension_rate": None, "action_repeat": 1}
    for wrapper, kwargs in wrappers:
        if wrapper.__name__ == "ActionRepeatVecEnv":
            timing["action_repeat"] = int(kwargs.get("repeat", 1))
        else:
            timing["tension_rate"] = float(kwargs["max_rate"])
    return timing


@dataclass
class _TrainingSetup:
    """The YAML entry resolved against the run's options.

    Attributes:
        env_kwargs: The environment's keywords (:data:`TRAINING_ENV_KWARGS`).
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
        return _timing(_vec_env_wrappers(self.vec_env_wrapper))


def _resolve_setup(config: TrainConfig) -> _TrainingSetup:
    """Split the YAML entry (with the run's overrides) into its parts, as RL Zoo does.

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
    _vec_env_wrappers(wrappers)  # checked before anything is built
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
    return _TrainingSetup(
        env_kwargs=env_kwargs,
        n_envs=int(config.n_envs or yaml_envs),
        timesteps=int(config.timesteps or yaml_timesteps),
        normalize=normalize,
        policy=hyper.pop("policy"),
        vec_env_wrapper=wrappers,
        hyperparams=hyper,
    )


def _training_envs(
    config: TrainConfig, setup: _TrainingSetup, start: Checkpoint | None = None
) -> tuple[Any, Any]:
    """The normalised training VecEnv and the evaluation one (frozen statistics, seeded apart).

    A resumed run's training environments normalise with the checkpoint's
    statistics (still updated) and start new episodes: environment ``i`` is
    seeded ``seed + steps + i``, ``steps`` the checkpoint's.
    """
    from stable_baselines3.common.vec_env import VecNormalize

    from funnelgrasp.rl.normalization import load_normalization, to_vec_normalize

    wrappers = {"vec_env_wrapper": setup.vec_env_wrapper}
    seed = config.seed + (0 if start is None else start.timesteps)
    base = make_vec_env(setup.env_kwargs, setup.n_envs, seed, **wrappers)
    if start is None:
        venv = VecNormalize(base, **setup.normalize)
    else:
        stats = load_normalization(start.normalization)
        venv = to_vec_normalize(stats, base, training=True)
    eval_seed = config.seed + EVAL_SEED_OFFSET
    eval_env = VecNormalize(
        make_vec_env(setup.env_kwargs, config.eval_episodes, eval_seed, **wrappers),
        training=False,
        norm_obs=setup.normalize.get("norm_obs", True),
        norm_reward=False,
    )
    return venv, eval_env


def _make_model(config: TrainConfig, setup: _TrainingSetup, venv: Any) -> Any:
    """The SB3 agent on ``venv``, seeded, on the CPU.

    Raises:
        ValueError: If a hyperparameter is not one of the algorithm's keywords,
            or the algorithm refuses a value (``n_steps=abc``, ``n_steps=-4``).
    """
    import inspect

    from stable_baselines3 import PPO, SAC

    algo = {"ppo": PPO, "sac": SAC}[config.algo]
    hyper = setup.hyperparams
    keywords = set(inspect.signature(algo.__init__).parameters) - {"self", "env"}
    unknown = sorted(set(hyper) - keywords)
    if unknown:  # a misspelt YAML entry or --hyperparams key
        raise ValueError(
            f"hyperparams must be keywords of {algo.__name__} (YAML entry and "
            f"--hyperparams), got {unknown}"
        )
    try:
        # a copy: SB3 adds to the mappings it is given (policy_kwargs.use_sde),
        # and config.yaml is to hold the entry as resolved
        return algo(
            setup.policy,
            venv,
            seed=config.seed,
            device="cpu",
            verbose=0,
            **copy.deepcopy(hyper),
        )
    except (TypeError, ValueError, AssertionError) as error:  # SB3's own checks
        given = ", ".join(f"{k}={v!r}" for k, v in config.hyperparams.items())
        raise ValueError(
            f"hyperparams must hold values {algo.__name__} accepts (--hyperparams "
            f"{given or 'none'}; the rest from the YAML entry), got: {error}"
        ) from error


def _resumed_model(config: TrainConfig, venv: Any, start: Checkpoint) -> Any:
    """The checkpoint's agent on ``venv``, its replay buffer loaded, reseeded for the rest.

    Raises:
        ValueError: If the checkpoint's step count is not its name's.
    """
    from stable_baselines3 import PPO, SAC

    algo = {"ppo": PPO, "sac": SAC}[config.algo]
    model = algo.load(start.model, env=venv, device="cpu")
    if model.num_timesteps != start.timesteps:
        raise ValueError(
            f"checkpoint {start.model} must hold the agent at {start.timesteps} "
            f"steps (its name), got {model.num_timesteps}"
        )
    if start.replay_buffer is not None:
        model.load_replay_buffer(start.replay_buffer)
    # new random streams from here on, the same for every resume of this checkpoint
    model.set_random_seed(config.seed + start.timesteps)
    return model


def evaluation_interval(eval_freq: int | None, timesteps: int) -> int:
    """Steps between evaluations: ``eval_freq``, or a tenth of ``timesteps`` (≤ :data:`EVAL_FREQ`)."""
    if eval_freq is not None:
        return eval_freq
    return max(1, min(EVAL_FREQ, timesteps // 10))


#: what a training run writes in its folder (an earlier run's, refused without
#: ``overwrite`` or ``resume``); the ``.pkl`` statistics are an older run's
RUN_FILES = (
    "config.yaml",
    "model.zip",
    "vecnormalize.json",
    "best_model.zip",
    "best_vecnormalize.json",
    "evaluations.npz",
    "learning_curve.json",
    "progress.csv",
    "checkpoints",
    "vecnormalize.pkl",
    "best_vecnormalize.pkl",
)
#: the algorithms whose checkpoints keep a replay buffer (to resume off-policy)
REPLAY_BUFFER_ALGOS = ("sac",)
#: ``config.yaml``'s entries a resumed run may change: they change no number of
#: the run, only what it shows and where its TensorBoard logs go
RESUME_MAY_CHANGE = ("run.progress", "run.tensorboard")
#: SB3's evaluation log, written under this name and then renamed (SB3's
#: ``np.savez`` adds the ``.npz``): a reader never sees half of it
_EVALUATIONS_WRITING = ".evaluations.tmp"


@dataclass(frozen=True)
class Checkpoint:
    """A checkpoint's files: a complete agent, and what a resumed run needs.

    Attributes:
        timesteps: The agent's steps (all environments together).
        model: ``checkpoints/<algo>_<steps>_steps.zip``.
        normalization: ``checkpoints/<algo>_vecnormalize_<steps>_steps.json``.
        replay_buffer: ``checkpoints/<algo>_replay_buffer_<steps>_steps.pkl``
            for an off-policy algorithm (SAC), else ``None``.
    """

    timesteps: int
    model: Path
    normalization: Path
    replay_buffer: Path | None

    @classmethod
    def at(cls, folder: Path, algo: str, timesteps: int) -> Checkpoint:
        """The files of the checkpoint at ``timesteps`` in ``folder`` (SB3's names)."""
        replay = folder / f"{algo}_replay_buffer_{timesteps}_steps.pkl"
        return cls(
            timesteps,
            folder / f"{algo}_{timesteps}_steps.zip",
            folder / f"{algo}_vecnormalize_{timesteps}_steps.json",
            replay if algo in REPLAY_BUFFER_ALGOS else None,
        )

    @property
    def complete(self) -> bool:
        """Whether every file is there (the model is written last)."""
        needed = [self.model, self.normalization, self.replay_buffer]
        return all(path.is_file() for path in needed if path is not None)


def last_checkpoint(out: str | Path, algo: str) -> Checkpoint | None:
    """The complete checkpoint of the most steps in ``out/checkpoints``, or ``None``."""
    folder = Path(out) / "checkpoints"
    steps = []
    for path in folder.glob(f"{algo}_*_steps.zip"):
        match = re.fullmatch(rf"{re.escape(algo)}_(\d+)_steps", path.stem)
        if match:
            steps.append(int(match[1]))
    for timesteps in sorted(steps, reverse=True):
        checkpoint = Checkpoint.at(folder, algo, timesteps)
        if checkpoint.complete:
            return checkpoint
    return None


def _writing(name: str) -> bool:
    """Whether ``name`` is a file a run was writing when it was stopped (a temporary)."""
    return name.startswith(".") and ".tmp" in name


def _listed(names: list[str], most: int = 4) -> str:
    shown = ", ".join(names[:most])
    return shown + (f" and {len(names) - most} more" if len(names) > most else "")


def _differences(stored: Any, current: Any, prefix: str = "") -> list[str]:
    """The dotted keys whose values differ, each with both values."""
    if isinstance(stored, dict) and isinstance(current, dict):
        found = []
        for key in [*stored, *(k for k in current if k not in stored)]:
            dotted = f"{prefix}{key}"
            if dotted in RESUME_MAY_CHANGE:
                continue
            found += _differences(
                stored.get(key), current.get(key), prefix=f"{dotted}."
            )
        return found
    if stored != current:
        return [f"{prefix[:-1]} ({stored!r} in the run, {current!r} now)"]
    return []


def _check_out(
    out: Path,
    config: TrainConfig,
    resolved: dict[str, Any],
    overwrite: bool,
    resume: bool,
) -> Checkpoint | None:
    """Check ``out`` before any work: the checkpoint to resume from, or ``None`` to start.

    ``out`` must be missing or empty, unless ``overwrite`` (it holds a training
    run's files and nothing else; they are removed later) or ``resume`` (it
    holds a run of the same configuration, unfinished, with a checkpoint).
    Nothing is written or removed here.

    Raises:
        ValueError: If both are asked, or the run to resume has another
            configuration (the message names each difference).
        FileExistsError: If ``out`` is a file, is not empty and neither is
            asked, holds files a training run does not write, or holds a
            finished run to resume.
        FileNotFoundError: If the run to resume has no configuration or no
            complete checkpoint.
    """
    if overwrite and resume:
        raise ValueError("overwrite and resume exclude each other: ask for one")
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"out must be a folder, got {str(out)!r} (a file)")
    names = sorted(path.name for path in out.iterdir()) if out.is_dir() else []
    if not names:
        return None
    foreign = [name for name in names if name not in RUN_FILES and not _writing(name)]
    if not (overwrite or resume):
        # --resume and --overwrite are offered only where they would be taken
        remedy = (
            "another --out (it holds files no training run writes)"
            if foreign
            else "--resume to continue the training run it holds, --overwrite "
            "to replace it, or another --out"
        )
        raise FileExistsError(
            f"out must be a new or empty folder, got {str(out)!r}, which holds "
            f"{_listed(names)}: {remedy}"
        )
    if foreign:  # the shipped agents' funnel evidence, another run's folders
        raise FileExistsError(
            f"out must hold a training run and nothing else to be "
            f"{'resumed' if resume else 'overwritten'}, got {str(out)!r}, which "
            f"also holds {_listed(foreign)}: move them, or another --out"
        )
    if overwrite:
        return None
    stored_path = out / "config.yaml"
    if not stored_path.is_file():
        raise FileNotFoundError(
            f"--resume needs the run's config.yaml in {str(out)!r}; it has none "
            "(--overwrite to start again)"
        )
    stored = yaml.safe_load(stored_path.read_text())
    current = yaml.safe_load(yaml.safe_dump(resolved, sort_keys=False))  # as read back
    different = _differences(stored, current)
    if different:
        raise ValueError(
            f"--resume must continue the same training, but {stored_path} differs "
            f"in {'; '.join(different)}: the run's arguments, or --overwrite to "
            "start again"
        )
    curve = _read_curve(out)
    if (out / "model.zip").is_file() and curve.get("finished", True):
        raise FileExistsError(
            f"{str(out)!r} holds a finished run ({stored['timesteps']} steps): "
            "nothing to resume; --overwrite to train again, or another --out"
        )
    checkpoint = last_checkpoint(out, config.algo)
    if checkpoint is None:
        raise FileNotFoundError(
            f"--resume needs a complete checkpoint in {str(out / 'checkpoints')!r} "
            "(saved every --checkpoints N steps and on Ctrl-C), found none: "
            "--overwrite to start again"
        )
    return checkpoint


def _read_curve(out: Path) -> dict[str, Any]:
    """``learning_curve.json``'s record, or an empty one."""
    path = out / "learning_curve.json"
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError:  # written atomically: not ours, or damaged
        return {}


def _save_atomic(save: Callable[[Path], Any], path: Path) -> Path:
    """Have ``save`` write a temporary file beside ``path``, then rename it to ``path``.

    The temporary keeps ``path``'s suffix: SB3 adds its own otherwise.
    """
    handle, name = tempfile.mkstemp(
        dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp{path.suffix}"
    )
    os.close(handle)
    temporary = Path(name)
    try:
        save(temporary)
        os.replace(temporary, path)
    except BaseException:  # Ctrl-C included: leave no temporary behind
        with contextlib.suppress(OSError):
            temporary.unlink()
        raise
    return path


def _save_agent(model: Any, model_path: Path, normalization_path: Path) -> None:
    """The model and its observation statistics (JSON), each written atomically."""
    from funnelgrasp.rl.normalization import save_normalization

    # the statistics first: a model is never on disk without its own beside it
    # but for the instant between the two renames
    save_normalization(normalization_path, model.get_vec_normalize_env())
    _save_atomic(model.save, model_path)


class _Interrupt:
    """Ctrl-C during training asks it to stop at the next step; a second one stops at once.

    Training stopped so keeps a consistent agent (not one halfway through a
    gradient step) and its statistics, which are then saved as a checkpoint.
    Installed in the main thread only (Python delivers signals there).
    """

    def __init__(self) -> None:
        """Not asked yet."""
        self.asked = False
        self._previous: Any = None
        self._installed = False

    def _handle(self, signum: int, frame: Any) -> None:
        if self.asked:
            raise KeyboardInterrupt
        self.asked = True

    def __enter__(self) -> _Interrupt:
        """Catch Ctrl-C."""
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
            self._installed = True
        return self

    def __exit__(self, *exc: object) -> None:
        """Let Ctrl-C interrupt again."""
        if self._installed:
            previous = self._previous
            signal.signal(
                signal.SIGINT,
                signal.default_int_handler if previous is None else previous,
            )


class _Run:
    """One training's folder: its checkpoints, its best agent, its learning curve.

    Args:
        out: The folder.
        config: The run's options.
        resolved: What ``config.yaml`` holds.
        start: The checkpoint it resumes from, or ``None``.
    """

    def __init__(
        self,
        out: Path,
        config: TrainConfig,
        resolved: dict[str, Any],
        start: Checkpoint | None,
    ) -> None:
        """Read what a resumed run keeps: the best agent's record and the earlier sessions."""
        self.out = out
        self.config = config
        self.resolved = resolved
        self.budget = int(resolved["timesteps"])
        self.begin = 0 if start is None else start.timesteps
        self.started = time.perf_counter()
        stored = _read_curve(out) if start is not None else {}
        # the time and steps of the sessions before the checkpoint (a session
        # stopped after it, by a kill, counts up to the checkpoint only)
        self.sessions = [
            {**session, "to": min(session["to"], self.begin)}
            for session in stored.get("sessions", [])
            if session["from"] < self.begin
        ]
        self.best_record: dict[str, Any] = dict(stored.get("best") or {})
        self.best: tuple[float, float] | None = (
            None
            if not self.best_record
            else (self.best_record["success_rate"], self.best_record["mean_return"])
        )

    @property
    def checkpoints(self) -> Path:
        """``out/checkpoints``."""
        return self.out / "checkpoints"

    def save_checkpoint(self, model: Any) -> Checkpoint:
        """The agent as it is, complete: model, statistics, config, replay buffer (SAC).

        Only the newest checkpoint keeps a replay buffer (it may be large, and
        only a resume reads it); every checkpoint stays a loadable agent.
        """
        self.checkpoints.mkdir(exist_ok=True)
        config_path = self.checkpoints / "config.yaml"
        if not config_path.is_file():
            write_text(config_path, yaml.safe_dump(self.resolved, sort_keys=False))
        checkpoint = Checkpoint.at(
            self.checkpoints, self.config.algo, int(model.num_timesteps)
        )
        if checkpoint.replay_buffer is not None:
            _save_atomic(model.save_replay_buffer, checkpoint.replay_buffer)
        _save_agent(model, checkpoint.model, checkpoint.normalization)  # the model last
        for older in self.checkpoints.glob(f"{self.config.algo}_replay_buffer_*.pkl"):
            if older != checkpoint.replay_buffer:
                older.unlink()
        return checkpoint

    def drop_replay_buffers(self) -> None:
        """Remove the checkpoints' replay buffers: a finished run is not resumed."""
        for path in self.checkpoints.glob(f"{self.config.algo}_replay_buffer_*.pkl"):
            path.unlink()

    def after_evaluation(self, model: Any, evaluation: Any) -> None:
        """Publish SB3's evaluation log, keep the best agent, write the curve so far."""
        written = self.out / f"{_EVALUATIONS_WRITING}.npz"
        if written.is_file():
            os.replace(written, self.out / "evaluations.npz")
        successes = evaluation.evaluations_successes
        score = (
            float(np.mean(successes[-1])) if successes else 0.0,
            float(evaluation.last_mean_reward),
        )
        if self.best is None or score > self.best:
            self.best = score
            self.best_record = {
                "timesteps": int(model.num_timesteps),
                "success_rate": score[0],
                "mean_return": score[1],
            }
            _save_agent(
                model, self.out / "best_model.zip", self.out / "best_vecnormalize.json"
            )
        self.write_curve(evaluation, int(model.num_timesteps), finished=False)

    def write_curve(
        self, evaluation: Any, trained: int, finished: bool
    ) -> dict[str, Any]:
        """``learning_curve.json``: the evaluations, the best agent, the time; what it holds."""
        sessions = [
            *self.sessions,
            {
                "from": self.begin,
                "to": trained,
                "seconds": time.perf_counter() - self.started,
            },
        ]
        seconds = sum(session["seconds"] for session in sessions)
        steps = sum(session["to"] - session["from"] for session in sessions)
        record = {
            **_learning_curve(evaluation),
            "best": self.best_record,
            "seconds": seconds,
            "timesteps": self.budget,
            "trained_timesteps": trained,
            "steps_per_second": steps / seconds if seconds > 0 else 0.0,
            "finished": finished,
            "sessions": sessions,
            "config": self.resolved,
        }
        write_json(self.out / "learning_curve.json", record)
        return record


def _learning_curve(evaluation: Any) -> dict[str, list[float]]:
    """The evaluations so far: timesteps, mean and spread of the return, success rate."""
    results = [np.asarray(r, dtype=np.float64) for r in evaluation.evaluations_results]
    return {
        "eval_timesteps": [int(t) for t in evaluation.evaluations_timesteps],
        "mean_return": [float(r.mean()) for r in results],
        "std_return": [float(r.std()) for r in results],
        "success_rate": [float(np.mean(s)) for s in evaluation.evaluations_successes],
    }


def _callbacks(
    config: TrainConfig,
    setup: _TrainingSetup,
    eval_env: Any,
    run: _Run,
    interrupt: _Interrupt,
) -> tuple[list[Any], Any]:
    """The evaluation callback, the checkpoints if asked, the stop on Ctrl-C; and the evaluation.

    A resumed run's callbacks count from its checkpoint (evaluations and
    checkpoints fall on the steps they would have) and its evaluation
    callback holds the earlier evaluations up to the checkpoint.
    """
    from stable_baselines3.common.callbacks import BaseCallback, EvalCallback

    n_envs = setup.n_envs
    calls_before = run.begin // n_envs

    class AfterEvaluation(BaseCallback):
        def _on_step(self) -> bool:
            run.after_evaluation(self.model, self.parent)
            return True

    class Checkpoints(BaseCallback):
        def __init__(self, every: int) -> None:
            super().__init__()
            self.every = every

        def _on_step(self) -> bool:
            if self.n_calls % self.every == 0:
                run.save_checkpoint(self.model)
            return True

    class StopWhenAsked(BaseCallback):
        def _on_step(self) -> bool:
            return not interrupt.asked

    evaluation = EvalCallback(
        eval_env,
        n_eval_episodes=config.eval_episodes,
        eval_freq=max(
            1, evaluation_interval(config.eval_freq, setup.timesteps) // n_envs
        ),
        log_path=str(run.out),
        deterministic=True,
        verbose=0,
        callback_after_eval=AfterEvaluation(),
    )
    evaluation.log_path = str(run.out / _EVALUATIONS_WRITING)  # renamed once written
    _restore_evaluations(evaluation, run.out / "evaluations.npz", run.begin)
    callbacks: list[Any] = [evaluation]
    if config.checkpoints:
        callbacks.append(Checkpoints(max(1, config.checkpoints // n_envs)))
    callbacks.append(
        StopWhenAsked()
    )  # last: this step's evaluation and checkpoint first
    for callback in callbacks:
        callback.n_calls = calls_before
    return callbacks, evaluation


def _restore_evaluations(evaluation: Any, path: Path, until: int) -> None:
    """Give SB3's evaluation callback the evaluations in ``path`` up to step ``until``."""
    if until == 0 or not path.is_file():
        return
    with np.load(path) as data:
        keep = data["timesteps"] <= until
        evaluation.evaluations_timesteps = data["timesteps"][keep].tolist()
        evaluation.evaluations_results = data["results"][keep].tolist()
        evaluation.evaluations_length = data["ep_lengths"][keep].tolist()
        if "successes" in data.files and data["successes"].size:
            evaluation.evaluations_successes = data["successes"][keep].tolist()


def resolved_config(config: TrainConfig) -> dict[str, Any]:
    """What a run of ``config`` records in ``config.yaml`` (nothing is trained).

    The hyperparameters as the YAML file and the overrides resolve them,
    the run's settings and its budget.
    """
    return _resolved_config(config, _resolve_setup(config))


def _resolved_config(config: TrainConfig, setup: _TrainingSetup) -> dict[str, Any]:
    """What ``config.yaml`` holds: the resolved hyperparameters, the run, the budget."""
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


def train(
    config: TrainConfig,
    out: str | Path,
    *,
    overwrite: bool = False,
    resume: bool = False,
    callbacks: Sequence[Any] = (),
) -> dict[str, Any]:
    """Train, save the model, its normalisation, the resolved config and the learning curve.

    Args:
        config: The run.
        out: Its folder: missing or empty, unless ``overwrite`` or ``resume``.
        overwrite: Replace the training run ``out`` holds (only a run's files:
            a folder that holds others is refused).
        resume: Continue the unfinished run ``out`` holds, of the same
            configuration, from its newest complete checkpoint: its agent,
            statistics and replay buffer (SAC), the step count going on, the
            best agent and the learning curve kept. Its environments start
            new episodes, so it is reproducible from the checkpoint, not
            equal to the run uninterrupted. An empty ``out`` starts a run.
        callbacks: SB3 callbacks of the caller's, called at each step before
            the run's own (evaluation, checkpoints, Ctrl-C).

    Returns:
        The learning curve and the run's record (what ``learning_curve.json`` holds).

    Raises:
        FileExistsError, FileNotFoundError, ValueError: If ``out`` is refused
            (see the arguments), before any work.
        funnelgrasp.results.Interrupted: On Ctrl-C, once the agent as it was
            is saved as a checkpoint; the message says what was kept and how
            to go on.
    """
    import torch

    out = Path(out)
    setup = _resolve_setup(config)
    resolved = _resolved_config(config, setup)
    start = _check_out(out, config, resolved, overwrite, resume)
    torch.set_num_threads(1)  # same numbers on any machine with the same seed
    venv, eval_env = _training_envs(config, setup, start)
    if start is None:  # refuses bad values before any output
        model = _make_model(config, setup, venv)
    else:
        model = _resumed_model(config, venv, start)
    prepare_output(out, RUN_FILES, overwrite=overwrite, resume=resume)
    for folder in (out, out / "checkpoints"):  # a killed run's temporaries
        for path in folder.glob(".*") if folder.is_dir() else []:
            if path.is_file() and _writing(path.name):
                path.unlink()
    model.set_logger(_logger(out, config.tensorboard, start))
    run = _Run(out, config, resolved, start)
    # written first: the best agent and the checkpoints are usable while
    # training goes on (a checkpoint's folder has the run's config too)
    write_text(out / "config.yaml", yaml.safe_dump(resolved, sort_keys=False))
    if config.checkpoints:
        run.checkpoints.mkdir(exist_ok=True)
        write_text(
            run.checkpoints / "config.yaml", yaml.safe_dump(resolved, sort_keys=False)
        )
    shown = config.progress and progress_enabled()  # a terminal, and not turned off
    remaining = max(0, setup.timesteps - int(model.num_timesteps))
    try:
        with _Interrupt() as interrupt:
            own, evaluation = _callbacks(config, setup, eval_env, run, interrupt)
            model.learn(
                remaining,
                callback=[*callbacks, *own],
                progress_bar=shown,
                reset_num_timesteps=start is None,
            )
        if interrupt.asked:
            raise _stopped(run, model, evaluation)
        _save_agent(model, out / "model.zip", out / "vecnormalize.json")
        run.drop_replay_buffers()
        return run.write_curve(evaluation, int(model.num_timesteps), finished=True)
    except KeyboardInterrupt:  # a second Ctrl-C: stopped at once, saving nothing more
        kept = last_checkpoint(out, config.algo)
        raise Interrupted(
            f"stopped at once at {model.num_timesteps} of {setup.timesteps} steps, "
            "nothing more saved; "
            + (
                f"the newest checkpoint is {kept.model} ({kept.timesteps} steps): "
                "the same command with --resume goes on from it"
                if kept is not None
                else "no checkpoint to resume from: the same command with "
                "--overwrite starts again"
            )
        ) from None
    finally:
        venv.close()
        eval_env.close()


def sweep_folder(config: TrainConfig) -> str:
    """The folder of one run of a sweep inside the sweep's: ``<algo>-<task>-seed<k>``."""
    return f"{config.algo}-{config.task}-seed{config.seed}"


def _sweep_run(
    config: TrainConfig, out: str, overwrite: bool, resume: bool
) -> dict[str, Any]:
    """One run of a sweep, as a piece of work: :func:`train` in ``out``.

    Resumed, a finished run is kept as it is (its record read back), an
    unstarted one starts, an unfinished one goes on from its checkpoint.
    """
    folder = Path(out)
    if resume:
        curve = _read_curve(folder) if folder.is_dir() else {}
        if (folder / "model.zip").is_file() and curve.get("finished", False):
            return curve
        started = folder.is_dir() and any(folder.iterdir())
        resume = bool(started)
    return train(config, folder, overwrite=overwrite, resume=resume)


def train_sweep(
    configs: Sequence[TrainConfig],
    out: str | Path,
    *,
    backend: Any = None,
    overwrite: bool = False,
    resume: bool = False,
) -> dict[str, dict[str, Any]]:
    """Several training runs (seeds × algorithms × tasks), each a run of its own folder.

    Run ``config`` trains in ``out/<algo>-<task>-seed<k>`` (:func:`sweep_folder`)
    exactly what ``train(config, that folder)`` trains; the runs are pieces of
    work for ``backend`` (:mod:`funnelgrasp.backends`; one after another in
    this process if ``None``). On Ray, each run writes its folder on the node
    that trains it: ``out`` must be a folder every node sees (a shared file
    system) for the folders to end up together.

    Args:
        configs: The runs (distinct folders).
        out: The sweep's folder.
        backend: Where the runs train.
        overwrite: Replace each run's folder.
        resume: Keep the finished runs, go on with the unfinished ones from
            their checkpoints, start the others.

    Returns:
        Each run's record (:func:`train`'s), by its folder's name.

    Raises:
        ValueError: If two runs would share a folder.
        funnelgrasp.results.Interrupted: On Ctrl-C: the finished runs are
            kept, the one training here keeps its checkpoint.
    """
    from funnelgrasp.backends import LocalBackend, Work, run_in_order

    names = [sweep_folder(config) for config in configs]
    if len(set(names)) != len(names):
        raise ValueError(f"configs must be distinct runs, got the folders {names}")
    if overwrite and resume:
        raise ValueError("overwrite and resume exclude each other: ask for one")
    if backend is None:
        backend = LocalBackend()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    # an absolute folder: a worker of another process or node starts elsewhere
    work = [
        Work(_sweep_run, (config, str((out / name).resolve()), overwrite, resume))
        for config, name in zip(configs, names, strict=True)
    ]
    finished: list[str] = []
    try:
        records = run_in_order(backend, work, lambda i, _: finished.append(names[i]))
    except (KeyboardInterrupt, Interrupted) as stopped:
        run = f" ({stopped})" if isinstance(stopped, Interrupted) else ""
        raise Interrupted(
            f"interrupted{run}: {len(finished)} of {len(names)} runs finished in "
            f"{out}; the same command with --resume keeps them and goes on with "
            "the others"
        ) from None
    return dict(zip(names, records, strict=True))


def _stopped(run: _Run, model: Any, evaluation: Any) -> Interrupted:
    """Save the agent of a run stopped by Ctrl-C as a checkpoint; the line saying so."""
    checkpoint = run.save_checkpoint(model)
    record = run.write_curve(evaluation, checkpoint.timesteps, finished=False)
    beside = "statistics, replay buffer" if checkpoint.replay_buffer else "statistics"
    best = record["best"]
    best_text = (
        f", the best agent so far ({best['success_rate']:.0%} success at "
        f"{best['timesteps']} steps) in {run.out / 'best_model.zip'}"
        if best
        else ""
    )
    return Interrupted(
        f"stopped by Ctrl-C at {checkpoint.timesteps} of {run.budget} steps: kept "
        f"the agent as {checkpoint.model} (its {beside} and config beside it; "
        f"evaluate --model loads it){best_text} and the learning curve in "
        f"{run.out / 'learning_curve.json'}; the same command with --resume goes on "
        "from there"
    )


def _logger(out: Path, tensorboard: str | None, start: Checkpoint | None) -> Any:
    """SB3's training log: ``progress.csv`` in ``out``, TensorBoard if asked.

    A resumed run's ``progress.csv`` keeps the rows up to its checkpoint and
    goes on after them.
    """
    from stable_baselines3.common.logger import Logger, make_output_format

    path = out / "progress.csv"
    earlier = (
        path.read_text().splitlines(keepends=True)
        if start is not None and path.is_file()
        else []
    )
    csv_format = make_output_format("csv", str(out))  # opens progress.csv anew
    if earlier:
        keys = next(csv.reader([earlier[0]]))
        rows = [
            line
            for line in earlier[1:]
            if line.endswith("\n") and _row_step(keys, line) <= start.timesteps
        ]
        csv_format.file.write(earlier[0] + "".join(rows))
        csv_format.file.flush()
        csv_format.keys = keys  # SB3 adds a key it meets later to every row
    formats = [csv_format]
    if tensorboard is not None:
        formats.append(make_output_format("tensorboard", tensorboard))
    return Logger(str(out), formats)


def _row_step(keys: list[str], line: str) -> float:
    """The ``time/total_timesteps`` of a ``progress.csv`` row (0 if it has none)."""
    if "time/total_timesteps" not in keys:
        return 0.0
    values = next(csv.reader([line]))
    try:
        return float(values[keys.index("time/total_timesteps")])
    except (IndexError, ValueError):
        return 0.0
