"""Writing results so that nothing a user ran is lost or mixed up.

Every result file the commands write goes through this module:

- :func:`prepare_output` checks the output folder *before* the work (it can be
  made and written to; the results it would replace are refused unless the
  user asked to overwrite or resume them);
- :func:`write_json` and :func:`write_text` write atomically (a temporary file
  in the same folder, then a rename), so that a file is either the old one or
  the whole new one, never half of it, whatever interrupts the write;
- :func:`provenance` is what each JSON records beside its configuration and
  seeds: the package's version, the git commit of the checkout it runs from
  (when it runs from one), Python's and the key dependencies' versions, the
  command line, the time and the machine;
- :class:`EpisodeLog` keeps an evaluation's finished episodes as JSON lines,
  one written as each ends, so an interrupted evaluation keeps them and a
  resumed one goes on from the next seed.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import subprocess
import sys
import tempfile
from collections.abc import Iterable, Iterator
from datetime import datetime, timezone
from functools import cache
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = [
    "DEPENDENCIES",
    "EpisodeLog",
    "Interrupted",
    "check_writable",
    "prepare_output",
    "provenance",
    "replacing",
    "write_json",
    "write_text",
]

#: the distributions whose versions a result records (those installed)
DEPENDENCIES = (
    "numpy",
    "scipy",
    "numba",
    "gymnasium",
    "stable-baselines3",
    "torch",
    "rl_zoo3",
    "matplotlib",
)


class Interrupted(Exception):
    """A run stopped by the user (Ctrl-C) after keeping what it had finished.

    Its message is the one line a command prints: what was kept, where, and
    how to go on.
    """


@cache
def _git_commit(folder: Path) -> dict[str, Any] | None:
    """The commit of the git checkout holding ``folder`` and whether it has changes."""
    try:
        commit = subprocess.run(
            ["git", "-C", str(folder), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        changes = subprocess.run(
            ["git", "-C", str(folder), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):  # no git, or not a checkout
        return None
    return {"commit": commit, "uncommitted_changes": bool(changes)}


def _version(distribution: str) -> str | None:
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return None


def provenance() -> dict[str, Any]:
    """Where a result comes from: code, versions, command line, time and machine.

    ``git`` is ``None`` when the package does not run from a git checkout (an
    installed wheel); ``dependencies`` lists the versions of those of
    :data:`DEPENDENCIES` that are installed.
    """
    return {
        "funnelgrasp": _version("funnelgrasp"),
        "git": _git_commit(Path(__file__).resolve().parent),
        "python": platform.python_version(),
        "dependencies": {
            name: version
            for name in DEPENDENCIES
            if (version := _version(name)) is not None
        },
        "command": [Path(sys.argv[0]).name, *sys.argv[1:]],
        "time": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "machine": {
            "platform": platform.platform(),
            "node": platform.node(),
            "cpus": os.cpu_count(),
        },
    }


def _created_mode() -> int:
    """The mode a new file gets from ``open``: ``0o666`` less the process's umask.

    ``mkstemp`` makes its file ``0o600`` (private), which the rename would
    keep: a results folder shared with a group would be unreadable to it.
    """
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _temporary(path: Path, prefix: str, suffix: str) -> tuple[int, str]:
    """A temporary file beside ``path`` with the mode ``open`` would give ``path``."""
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=prefix, suffix=suffix)
    os.chmod(temporary, _created_mode())
    return handle, temporary


@contextlib.contextmanager
def replacing(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` that replaces it when the block ends well.

    For writers that take a path (``savefig``, ``np.savez``, a GIF): the
    temporary file has ``path``'s suffix, so that they infer the same format.
    If the block raises, the temporary file is removed and ``path`` is left
    as it was.
    """
    path = Path(path)
    handle, temporary = _temporary(path, f".{path.stem}.", path.suffix)
    os.close(handle)
    try:
        yield Path(temporary)
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (a temporary file, then a rename).

    Returns:
        The path written.
    """
    path = Path(path)
    handle, temporary = _temporary(path, f".{path.name}.", ".tmp")
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as file:
            file.write(text)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, path)
    except BaseException:  # Ctrl-C included: leave no temporary behind
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise
    return path


def write_json(
    path: str | Path, data: dict[str, Any], *, with_provenance: bool = True
) -> Path:
    """Write ``data`` as JSON atomically, with its :func:`provenance` unless told not.

    Non-finite numbers are refused (``ValueError``): JSON has none, and a
    result that holds one is a bug to be seen, not a ``NaN`` to be read back.

    Returns:
        The path written.
    """
    if with_provenance:
        data = {**data, "provenance": provenance()}
    return write_text(path, json.dumps(data, indent=2, allow_nan=False) + "\n")


def check_writable(out: str | Path) -> Path:
    """Check, making nothing, that ``out`` is or can be made a folder to write in.

    For a command that must refuse its other arguments before it writes
    anything; :func:`prepare_output` makes the folder.

    Returns:
        ``out`` as a path.

    Raises:
        FileExistsError: If ``out``, or a folder it would be made in, is a file.
        PermissionError: If it cannot be written to or made.
    """
    out = Path(out)
    existing = out
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise FileExistsError(
            f"out must be a folder, got {str(out)!r} ({str(existing)!r} is a file)"
        )
    if not os.access(existing, os.W_OK | os.X_OK):
        raise PermissionError(
            f"out must be a folder that can be written to, got {str(out)!r} "
            f"({str(existing)!r} is not writable)"
        )
    return out


def prepare_output(
    out: str | Path,
    results: Iterable[str] = (),
    *,
    overwrite: bool = False,
    resume: bool = False,
) -> Path:
    """Make the output folder and check, before any work, that results can go there.

    Args:
        out: The output folder (made if missing).
        results: Names (in ``out``) of the files or folders the run writes
            that an earlier run's results would be: refused if one exists,
            unless ``overwrite`` (they are removed now) or ``resume`` (the run
            goes on from them).
        overwrite: Replace earlier results.
        resume: Go on from earlier results.

    Returns:
        ``out`` as a path.

    Raises:
        ValueError: If both ``overwrite`` and ``resume`` are asked.
        FileExistsError: If an earlier result exists and neither is asked, or
            ``out`` is a file.
        PermissionError: If ``out`` cannot be made or written to.
    """
    if overwrite and resume:
        raise ValueError("overwrite and resume exclude each other: ask for one")
    out = check_writable(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as error:
        raise PermissionError(
            f"out must be a folder that can be written to, got {str(out)!r} "
            f"({error.strerror or error})"
        ) from error
    existing = [name for name in results if (out / name).exists()]
    if existing and not (overwrite or resume):
        raise FileExistsError(
            f"{str(out)!r} already holds results ({', '.join(existing)}): "
            "--resume to go on from them, --overwrite to replace them, or "
            "another --out"
        )
    if overwrite:
        import shutil

        for name in existing:
            target = out / name
            if target.is_dir():
                shutil.rmtree(target)
            else:
                target.unlink()
    return out


class EpisodeLog:
    """An evaluation's finished episodes as JSON lines, written as each ends.

    The first line is a header (the run's configuration); each further line
    one episode. A run resumed on the same file must have the same
    configuration; it reads the episodes back and goes on after them. A last
    line cut short (the process killed mid-write) is dropped on reading: that
    episode runs again.

    Args:
        path: The ``.jsonl`` file.
        config: The run's configuration (plain JSON data); a resumed run's
            must equal the file's.
        resume: Read the file's episodes and append after them; otherwise
            start the file anew.

    Raises:
        ValueError: If ``resume`` and the file holds another configuration,
            or is not such a log.
    """

    def __init__(self, path: str | Path, config: dict[str, Any], resume: bool) -> None:
        """Open the log, reading it back when resuming."""
        self.path = Path(path)
        self.episodes: list[dict[str, Any]] = []
        header = json.loads(json.dumps({"config": config}))  # as it reads back
        if resume and self.path.exists():
            data = self.path.read_bytes()
            whole = data[: data.rfind(b"\n") + 1]  # a line cut mid-write is dropped
            self.episodes = self._read(whole.decode("utf-8"), header)
            if len(whole) < len(data):
                with self.path.open("r+b") as file:
                    file.truncate(len(whole))
        else:
            write_text(self.path, json.dumps(header, allow_nan=False) + "\n")
        self._file = self.path.open("a", encoding="utf-8")

    def _read(self, text: str, header: dict[str, Any]) -> list[dict[str, Any]]:
        """The episodes of the log's whole lines ``text``, once its header matches."""
        lines = text.splitlines()
        try:
            stored = json.loads(lines[0]) if lines else None
        except json.JSONDecodeError:
            stored = None
        if not isinstance(stored, dict) or "config" not in stored:
            raise ValueError(
                f"{str(self.path)!r} is not an episode log of this package: "
                "--overwrite to replace it"
            )
        if stored["config"] != header["config"]:
            different = sorted(
                key
                for key in {*stored["config"], *header["config"]}
                if stored["config"].get(key) != header["config"].get(key)
            )
            raise ValueError(
                f"{str(self.path)!r} holds a run of another configuration "
                f"(differs in {', '.join(different)}): resume with the same "
                "arguments, or --overwrite to replace it"
            )
        return [json.loads(line) for line in lines[1:]]

    def append(self, episode: dict[str, Any]) -> None:
        """Write one finished episode (flushed: it survives the process)."""
        self._file.write(json.dumps(episode, allow_nan=False) + "\n")
        self._file.flush()
        self.episodes.append(episode)

    def close(self) -> None:
        """Close the file."""
        self._file.close()

    def __enter__(self) -> EpisodeLog:
        """The log itself."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Close the file, whatever ended the run."""
        self.close()
