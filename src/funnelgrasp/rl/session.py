"""A training run as it learns: its best agent, checkpoints and curve; the callbacks; Ctrl-C.

:class:`TrainingRun` writes the run's folder while SB3 trains: the best agent
after each evaluation, the checkpoints, ``learning_curve.json``.
:func:`training_callbacks` are SB3's callbacks that drive it (a resumed run's
counting from its checkpoint), :class:`Interrupt` turns Ctrl-C into a stop at
the next step.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from funnelgrasp.results import Interrupted, write_json, write_text
from funnelgrasp.rl.config import TrainConfig, TrainingSetup, evaluation_interval
from funnelgrasp.rl.runs import (
    EVALUATIONS_WRITING,
    Checkpoint,
    read_curve,
    save_agent,
    save_atomic,
)

__all__ = ["Interrupt", "TrainingRun", "training_callbacks"]


class Interrupt:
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

    def __enter__(self) -> Interrupt:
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


class TrainingRun:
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
        stored = read_curve(out) if start is not None else {}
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

    def write_config(self) -> None:
        """``config.yaml``, and a copy in ``checkpoints/`` if the run saves checkpoints.

        Written first: the best agent and the checkpoints are usable while
        training goes on (a checkpoint's folder has the run's config too).
        """
        text = yaml.safe_dump(self.resolved, sort_keys=False)
        write_text(self.out / "config.yaml", text)
        if self.config.checkpoints:
            self.checkpoints.mkdir(exist_ok=True)
            write_text(self.checkpoints / "config.yaml", text)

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
            save_atomic(model.save_replay_buffer, checkpoint.replay_buffer)
        save_agent(model, checkpoint.model, checkpoint.normalization)  # the model last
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
        written = self.out / f"{EVALUATIONS_WRITING}.npz"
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
            save_agent(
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

    def save_stopped(self, model: Any, evaluation: Any) -> Interrupted:
        """Save the agent of a run stopped by Ctrl-C as a checkpoint; the line saying so.

        Args:
            model: The SB3 agent, as it stopped.
            evaluation: SB3's evaluation callback (the evaluations so far).

        Returns:
            The exception to raise: what was kept, and how to go on.
        """
        checkpoint = self.save_checkpoint(model)
        record = self.write_curve(evaluation, checkpoint.timesteps, finished=False)
        beside = (
            "statistics, replay buffer" if checkpoint.replay_buffer else "statistics"
        )
        best = record["best"]
        best_text = (
            f", the best agent so far ({best['success_rate']:.0%} success at "
            f"{best['timesteps']} steps) in {self.out / 'best_model.zip'}"
            if best
            else ""
        )
        return Interrupted(
            f"stopped by Ctrl-C at {checkpoint.timesteps} of {self.budget} steps: "
            f"kept the agent as {checkpoint.model} (its {beside} and config beside "
            f"it; evaluate --model loads it){best_text} and the learning curve in "
            f"{self.out / 'learning_curve.json'}; the same command with --resume "
            "goes on from there"
        )


def _learning_curve(evaluation: Any) -> dict[str, list[float]]:
    """The evaluations so far: timesteps, mean and spread of the return, success rate."""
    results = [np.asarray(r, dtype=np.float64) for r in evaluation.evaluations_results]
    return {
        "eval_timesteps": [int(t) for t in evaluation.evaluations_timesteps],
        "mean_return": [float(r.mean()) for r in results],
        "std_return": [float(r.std()) for r in results],
        "success_rate": [float(np.mean(s)) for s in evaluation.evaluations_successes],
    }


def training_callbacks(
    config: TrainConfig,
    setup: TrainingSetup,
    eval_env: Any,
    run: TrainingRun,
    interrupt: Interrupt,
) -> tuple[list[Any], Any]:
    """The evaluation callback, the checkpoints if asked, the stop on Ctrl-C; and the evaluation.

    A resumed run's callbacks count from its checkpoint (evaluations and
    checkpoints fall on the steps they would have) and its evaluation
    callback holds the earlier evaluations up to the checkpoint.

    Args:
        config: The run's options.
        setup: The run's resolved hyperparameters.
        eval_env: The evaluation VecEnv.
        run: The run's folder, which the callbacks write.
        interrupt: Ctrl-C, which the last callback obeys.

    Returns:
        The callbacks, in the order SB3 is to call them, and the evaluation
        callback among them (the evaluations it holds make the curve).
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
    evaluation.log_path = str(run.out / EVALUATIONS_WRITING)  # renamed once written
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
