"""Train an SB3 agent on the batched finger: hyperparameters from YAML, saved with everything.

``funnelgrasp train --algo ppo --task full --timesteps N --seed S --out DIR``
reads ``hyperparams/<algo>.yml`` (RL Zoo's file, read as the zoo reads it: the
entry of the task's id, ``UnderactuatedFinger<Task>-v0``), trains on the
batched SB3 ``VecEnv`` (:class:`~funnelgrasp.envs.sb3.FingerSB3VecEnv`, the
default sensors) under the entry's ``vec_env_wrapper`` list and
``VecNormalize``, evaluates every ``eval_freq`` steps on environments seeded
apart from the training ones, checkpoints, and writes to ``DIR``:

- ``model.zip`` and ``vecnormalize.pkl`` (the observation statistics the
  policy needs at evaluation): the agent at the end of training;
- ``best_model.zip`` and ``best_vecnormalize.pkl``: the agent of the highest
  evaluation success rate (the evaluation's seeds are not the training's nor
  those ``funnelgrasp evaluate`` uses by default);
- ``config.yaml``: the resolved hyperparameters, the seed and the budget;
- ``evaluations.npz`` (SB3's) and ``learning_curve.json``: timesteps, mean and
  spread of the evaluation return, success rate, the best agent's step;
- ``progress.csv``: SB3's training log (losses, entropy, rollout returns);
- ``checkpoints/``; TensorBoard logs if asked.

The env always runs at its 1 ms step, as in the evaluation.
:class:`~funnelgrasp.rl.rate.ActionRepeatVecEnv` trains an agent that acts
every ``repeat`` steps, :class:`~funnelgrasp.rl.rate.TensionRateVecEnv` one
that commands a rate of tension; ``config.yaml`` records them as
``action_repeat`` and ``tension_rate``, and
:class:`~funnelgrasp.rl.policy.SB3Policy` does the same in the evaluation.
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

from funnelgrasp.checks import check_seed
from funnelgrasp.options import option
from funnelgrasp.plant.sensors import default_sensors
from funnelgrasp.progress import enabled as progress_enabled
from funnelgrasp.tasks import TASK_IDS

__all__ = [
    "ALGOS",
    "TRAINABLE_TASKS",
    "TrainConfig",
    "check_env_kwargs",
    "load_hyperparams",
    "make_vec_env",
    "train",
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
        checkpoints: Save a checkpoint every this many steps (0: none):
            ``checkpoints/<algo>_<steps>_steps.zip`` with its normalisation
            (``<algo>_vecnormalize_<steps>_steps.pkl``, SB3's names) and the
            run's ``config.yaml`` beside it, so ``evaluate --model`` loads it.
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


def _training_envs(config: TrainConfig, setup: _TrainingSetup) -> tuple[Any, Any]:
    """The normalised training VecEnv and the evaluation one (frozen statistics, seeded apart)."""
    from stable_baselines3.common.vec_env import VecNormalize

    wrappers = {"vec_env_wrapper": setup.vec_env_wrapper}
    venv = VecNormalize(
        make_vec_env(setup.env_kwargs, setup.n_envs, config.seed, **wrappers),
        **setup.normalize,
    )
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
        return algo(
            setup.policy, venv, seed=config.seed, device="cpu", verbose=0, **hyper
        )
    except (TypeError, ValueError, AssertionError) as error:  # SB3's own checks
        given = ", ".join(f"{k}={v!r}" for k, v in config.hyperparams.items())
        raise ValueError(
            f"hyperparams must hold values {algo.__name__} accepts (--hyperparams "
            f"{given or 'none'}; the rest from the YAML entry), got: {error}"
        ) from error


def evaluation_interval(eval_freq: int | None, timesteps: int) -> int:
    """Steps between evaluations: ``eval_freq``, or a tenth of ``timesteps`` (≤ :data:`EVAL_FREQ`)."""
    if eval_freq is not None:
        return eval_freq
    return max(1, min(EVAL_FREQ, timesteps // 10))


def _callbacks(
    config: TrainConfig, setup: _TrainingSetup, eval_env: Any, best: Any, out: Path
) -> list[Any]:
    """The evaluation callback (``best`` after each evaluation) and the checkpoints if asked."""
    from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback

    n_envs = setup.n_envs

    callbacks: list[Any] = [
        EvalCallback(
            eval_env,
            n_eval_episodes=config.eval_episodes,
            eval_freq=max(
                1, evaluation_interval(config.eval_freq, setup.timesteps) // n_envs
            ),
            log_path=str(out),
            deterministic=True,
            verbose=0,
            callback_after_eval=best,
        )
    ]
    if config.checkpoints:
        callbacks.append(
            CheckpointCallback(
                max(1, config.checkpoints // n_envs),
                str(out / "checkpoints"),
                name_prefix=config.algo,
                save_vecnormalize=True,
            )
        )
    return callbacks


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


def train(config: TrainConfig, out: str | Path) -> dict[str, Any]:
    """Train, save the model, its normalisation, the resolved config and the learning curve.

    Returns:
        The learning curve and the run's record (what ``learning_curve.json`` holds).
    """
    import torch

    out = Path(out)
    setup = _resolve_setup(config)
    torch.set_num_threads(1)  # same numbers on any machine with the same seed
    venv, eval_env = _training_envs(config, setup)
    model = _make_model(config, setup, venv)  # refuses bad values before any output
    out.mkdir(parents=True, exist_ok=True)
    model.set_logger(_logger(out, config.tensorboard))
    best = _best_by_success(out)
    callbacks = _callbacks(config, setup, eval_env, best, out)
    # written first: the best agent and the checkpoints are usable while
    # training goes on (a checkpoint's folder has the run's config too)
    resolved = _resolved_config(config, setup)
    (out / "config.yaml").write_text(yaml.safe_dump(resolved, sort_keys=False))
    if config.checkpoints:
        (out / "checkpoints").mkdir(exist_ok=True)
        (out / "checkpoints" / "config.yaml").write_text(
            yaml.safe_dump(resolved, sort_keys=False)
        )
    timesteps = setup.timesteps
    started = time.perf_counter()
    shown = config.progress and progress_enabled()  # a terminal, and not turned off
    model.learn(timesteps, callback=callbacks, progress_bar=shown)
    seconds = time.perf_counter() - started
    model.save(out / "model.zip")
    venv.save(str(out / "vecnormalize.pkl"))
    curve = _learning_curve(out / "evaluations.npz")
    record = {
        **curve,
        "best": best.record,
        "seconds": seconds,
        "timesteps": timesteps,
        "steps_per_second": timesteps / seconds,
        "config": resolved,
    }
    (out / "learning_curve.json").write_text(
        json.dumps(record, indent=2, allow_nan=False)
    )
    venv.close()
    eval_env.close()
    return record


def _logger(out: Path, tensorboard: str | None) -> Any:
    """SB3's training log: ``progress.csv`` in ``out``, TensorBoard if asked."""
    from stable_baselines3.common.logger import Logger, make_output_format

    formats = [make_output_format("csv", str(out))]
    if tensorboard is not None:
        formats.append(make_output_format("tensorboard", tensorboard))
    return Logger(str(out), formats)


def _best_by_success(out: Path) -> Any:
    """A callback for after each evaluation: keep the agent with the best evaluation success.

    SB3's own best model is the best mean return; with a failure penalty ten
    times a phase's bonus, the best return can be an agent that never tries.
    This keeps ``best_model.zip`` and ``best_vecnormalize.pkl`` (the
    statistics at that moment) of the highest success rate, the higher
    return breaking ties.
    """
    from stable_baselines3.common.callbacks import BaseCallback

    class BestBySuccess(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.best: tuple[float, float] | None = None
            self.record: dict[str, float] = {}

        def _on_step(self) -> bool:
            evaluation = self.parent
            successes = evaluation.evaluations_successes
            score = (
                float(np.mean(successes[-1])) if successes else 0.0,
                float(evaluation.last_mean_reward),
            )
            if self.best is None or score > self.best:
                self.best = score
                self.record = {
                    "timesteps": int(self.num_timesteps),
                    "success_rate": score[0],
                    "mean_return": score[1],
                }
                self.model.save(out / "best_model.zip")
                normalization = self.model.get_vec_normalize_env()
                if normalization is not None:
                    normalization.save(str(out / "best_vecnormalize.pkl"))
            return True

    return BestBySuccess()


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
