"""A training run's folder: what it holds, the checks before a run, its checkpoints.

The files a run writes (:data:`RUN_FILES`), each written to a temporary name
and renamed (:func:`save_atomic`); the checks of the folder before any work
(:func:`check_out`: new, overwritten, or resumed from its newest complete
:class:`Checkpoint`); the record read back (:func:`read_curve`) and SB3's
training log going on after a resume (:func:`training_logger`).
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import re
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    "EVALUATIONS_WRITING",
    "REPLAY_BUFFER_ALGOS",
    "RESUME_MAY_CHANGE",
    "RUN_FILES",
    "Checkpoint",
    "check_out",
    "is_temporary",
    "last_checkpoint",
    "read_curve",
    "remove_temporaries",
    "save_agent",
    "save_atomic",
    "training_logger",
]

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
EVALUATIONS_WRITING = ".evaluations.tmp"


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


def is_temporary(name: str) -> bool:
    """Whether ``name`` is a file a run was writing when it was stopped (a temporary)."""
    return name.startswith(".") and ".tmp" in name


def remove_temporaries(out: Path) -> None:
    """Remove the temporaries a killed run left in ``out`` and ``out/checkpoints``."""
    for folder in (out, out / "checkpoints"):
        for path in folder.glob(".*") if folder.is_dir() else []:
            if path.is_file() and is_temporary(path.name):
                path.unlink()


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


def check_out(
    out: Path,
    algo: str,
    resolved: dict[str, Any],
    overwrite: bool,
    resume: bool,
) -> Checkpoint | None:
    """Check ``out`` before any work: the checkpoint to resume from, or ``None`` to start.

    ``out`` must be missing or empty, unless ``overwrite`` (it holds a training
    run's files and nothing else; they are removed later) or ``resume`` (it
    holds a run of the same configuration, unfinished, with a checkpoint).
    Nothing is written or removed here.

    Args:
        out: The run's folder.
        algo: The run's algorithm (its checkpoints' names start with it).
        resolved: What the run would record in ``config.yaml``.
        overwrite: Whether the run replaces the one ``out`` holds.
        resume: Whether the run continues the one ``out`` holds.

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
    foreign = [
        name for name in names if name not in RUN_FILES and not is_temporary(name)
    ]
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
    return _resume_point(out, algo, resolved)


def _resume_point(out: Path, algo: str, resolved: dict[str, Any]) -> Checkpoint:
    """The newest complete checkpoint of the run in ``out``, once it is the same run, unfinished.

    Raises:
        ValueError: If the run has another configuration than ``resolved``.
        FileExistsError: If the run is finished.
        FileNotFoundError: If it has no ``config.yaml`` or no complete checkpoint.
    """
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
    curve = read_curve(out)
    if (out / "model.zip").is_file() and curve.get("finished", True):
        raise FileExistsError(
            f"{str(out)!r} holds a finished run ({stored['timesteps']} steps): "
            "nothing to resume; --overwrite to train again, or another --out"
        )
    checkpoint = last_checkpoint(out, algo)
    if checkpoint is None:
        raise FileNotFoundError(
            f"--resume needs a complete checkpoint in {str(out / 'checkpoints')!r} "
            "(saved every --checkpoints N steps and on Ctrl-C), found none: "
            "--overwrite to start again"
        )
    return checkpoint


def read_curve(out: Path) -> dict[str, Any]:
    """``learning_curve.json``'s record, or an empty one.

    Args:
        out: The run's folder.
    """
    path = out / "learning_curve.json"
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError:  # written atomically: not ours, or damaged
        return {}


def save_atomic(save: Callable[[Path], Any], path: Path) -> Path:
    """Have ``save`` write a temporary file beside ``path``, then rename it to ``path``.

    The temporary keeps ``path``'s suffix: SB3 adds its own otherwise.

    Args:
        save: Writes the file at the path it is given (``model.save``).
        path: Where the file ends up.

    Returns:
        ``path``.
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


def save_agent(model: Any, model_path: Path, normalization_path: Path) -> None:
    """The model and its observation statistics (JSON), each written atomically.

    Args:
        model: The SB3 agent, on its ``VecNormalize``.
        model_path: Where the model goes (``model.zip``).
        normalization_path: Where its statistics go (``vecnormalize.json``).
    """
    from funnelgrasp.rl.normalization import save_normalization

    # the statistics first: a model is never on disk without its own beside it
    # but for the instant between the two renames
    save_normalization(normalization_path, model.get_vec_normalize_env())
    save_atomic(model.save, model_path)


def training_logger(
    out: Path, tensorboard: str | None, start: Checkpoint | None
) -> Any:
    """SB3's training log: ``progress.csv`` in ``out``, TensorBoard if asked.

    A resumed run's ``progress.csv`` keeps the rows up to its checkpoint and
    goes on after them.

    Args:
        out: The run's folder.
        tensorboard: The TensorBoard log folder, or ``None``.
        start: The checkpoint the run resumes from, or ``None``.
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
