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

The parts live beside this module: :mod:`.hyperparameters` reads the YAML
entry, :mod:`.config` resolves it against :class:`TrainConfig`, :mod:`.runs`
checks and writes the run's folder, :mod:`.session` drives it while SB3
learns. The names this module has always offered stay importable from it.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from funnelgrasp.plant.sensors import default_sensors
from funnelgrasp.progress import enabled as progress_enabled
from funnelgrasp.results import Interrupted, prepare_output
from funnelgrasp.rl.config import (
    EVAL_FREQ,
    TrainConfig,
    TrainingSetup,
    evaluation_interval,
    resolve_setup,
    resolved_config,
)
from funnelgrasp.rl.hyperparameters import (
    ALGOS,
    TRAINABLE_TASKS,
    TRAINING_ENV_KWARGS,
    VEC_ENV_WRAPPERS,
    agent_timing,
    check_env_kwargs,
    load_hyperparams,
    vec_env_wrappers,
)
from funnelgrasp.rl.runs import (
    REPLAY_BUFFER_ALGOS,
    RESUME_MAY_CHANGE,
    RUN_FILES,
    Checkpoint,
    check_out,
    last_checkpoint,
    read_curve,
    remove_temporaries,
    save_agent,
    training_logger,
)
from funnelgrasp.rl.session import Interrupt, TrainingRun, training_callbacks

__all__ = [
    "ALGOS",
    "EVAL_FREQ",
    "EVAL_SEED_OFFSET",
    "REPLAY_BUFFER_ALGOS",
    "RESUME_MAY_CHANGE",
    "RUN_FILES",
    "TRAINABLE_TASKS",
    "TRAINING_ENV_KWARGS",
    "VEC_ENV_WRAPPERS",
    "Checkpoint",
    "TrainConfig",
    "check_env_kwargs",
    "evaluation_interval",
    "last_checkpoint",
    "load_hyperparams",
    "make_vec_env",
    "resolved_config",
    "sweep_folder",
    "train",
    "train_sweep",
]

#: seeds of the evaluation environments start this far from the training ones
EVAL_SEED_OFFSET = 1_000_000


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
    wrappers = vec_env_wrappers(vec_env_wrapper)
    joints, sensor = default_sensors(noise_scale)
    env = FingerSB3VecEnv(
        n_envs,
        seed=seed,
        normalize_actions=agent_timing(wrappers)["tension_rate"] is None,
        observation_noise=joints,
        force_sensor=sensor,
        **env_kwargs,
    )
    for wrapper, kwargs in wrappers:
        env = wrapper(env, **kwargs)
    return VecMonitor(env, info_keywords=("is_success",))


def _training_envs(
    config: TrainConfig, setup: TrainingSetup, start: Checkpoint | None = None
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


def _make_model(config: TrainConfig, setup: TrainingSetup, venv: Any) -> Any:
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
    setup = resolve_setup(config)
    resolved = resolved_config(config, setup)
    start = check_out(out, config.algo, resolved, overwrite, resume)
    torch.set_num_threads(1)  # same numbers on any machine with the same seed
    venv, eval_env = _training_envs(config, setup, start)
    if start is None:  # refuses bad values before any output
        model = _make_model(config, setup, venv)
    else:
        model = _resumed_model(config, venv, start)
    run = _open_run(out, config, resolved, start, model, overwrite, resume)
    try:
        return _learn(model, run, setup, eval_env, callbacks, resumed=start is not None)
    except KeyboardInterrupt:  # a second Ctrl-C: stopped at once, saving nothing more
        raise _stopped_at_once(run, int(model.num_timesteps)) from None
    finally:
        venv.close()
        eval_env.close()


def _open_run(
    out: Path,
    config: TrainConfig,
    resolved: dict[str, Any],
    start: Checkpoint | None,
    model: Any,
    overwrite: bool,
    resume: bool,
) -> TrainingRun:
    """Make ``out`` the run's folder: an earlier run's files gone, the log open, the config in."""
    prepare_output(out, RUN_FILES, overwrite=overwrite, resume=resume)
    remove_temporaries(out)
    model.set_logger(training_logger(out, config.tensorboard, start))
    run = TrainingRun(out, config, resolved, start)
    run.write_config()
    return run


def _learn(
    model: Any,
    run: TrainingRun,
    setup: TrainingSetup,
    eval_env: Any,
    callbacks: Sequence[Any],
    resumed: bool,
) -> dict[str, Any]:
    """Train ``model`` for the rest of the budget; save it and the finished curve.

    Raises:
        funnelgrasp.results.Interrupted: On Ctrl-C, once the agent is saved
            as a checkpoint.
    """
    config = run.config
    shown = config.progress and progress_enabled()  # a terminal, and not turned off
    remaining = max(0, setup.timesteps - int(model.num_timesteps))
    with Interrupt() as interrupt:
        own, evaluation = training_callbacks(config, setup, eval_env, run, interrupt)
        model.learn(
            remaining,
            callback=[*callbacks, *own],
            progress_bar=shown,
            reset_num_timesteps=not resumed,
        )
    if interrupt.asked:
        raise run.save_stopped(model, evaluation)
    save_agent(model, run.out / "model.zip", run.out / "vecnormalize.json")
    run.drop_replay_buffers()
    return run.write_curve(evaluation, int(model.num_timesteps), finished=True)


def _stopped_at_once(run: TrainingRun, trained: int) -> Interrupted:
    """The line of a run stopped by a second Ctrl-C: where its newest checkpoint is."""
    kept = last_checkpoint(run.out, run.config.algo)
    return Interrupted(
        f"stopped at once at {trained} of {run.budget} steps, "
        "nothing more saved; "
        + (
            f"the newest checkpoint is {kept.model} ({kept.timesteps} steps): "
            "the same command with --resume goes on from it"
            if kept is not None
            else "no checkpoint to resume from: the same command with "
            "--overwrite starts again"
        )
    )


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
        curve = read_curve(folder) if folder.is_dir() else {}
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
