"""The ``funnelgrasp`` program: the parser of every command in :data:`COMMANDS`, and ``main``."""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path

from funnelgrasp.cli.commands import COMMANDS, one_line
from funnelgrasp.cli.parser import HelpFormatter
from funnelgrasp.results import Interrupted

__all__ = [
    "DESCRIPTION",
    "INTERRUPTED",
    "USER_ERRORS",
    "build_parser",
    "main",
    "subcommands",
]

DESCRIPTION = (
    "funnelgrasp: funnel-based control of an under-actuated, tendon-driven finger. "
    "Each command runs one study, prints a table and writes JSON (and plots with "
    "the plot extra) into --out."
)


def subcommands() -> list[tuple[str, str, Callable[[argparse.Namespace], int], str]]:
    """``(name, help, runner, configuration's import path)`` of each subcommand."""
    return [(c.name, c.help, c.run, c.config) for c in COMMANDS]


def _missing_extra(
    name: str, error: ImportError
) -> Callable[[argparse.Namespace], int]:
    def refuse(args: argparse.Namespace) -> int:
        args.parser.error(
            f"{name} needs the rl extra (pip install 'funnelgrasp[rl]'): {error}"
        )
        return 2

    return refuse


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``funnelgrasp`` command."""
    parser = argparse.ArgumentParser(prog="funnelgrasp", description=DESCRIPTION)
    subparsers = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        sub = subparsers.add_parser(
            command.name,
            help=command.help,
            description=command.help,
            formatter_class=HelpFormatter,
        )
        sub.add_argument(
            "--out", default=f"results/{command.name}", help="output folder"
        )
        sub.set_defaults(func=command.run, parser=sub)
        try:
            config = command.config_class()
        except ImportError as error:  # an optional extra is missing
            sub.set_defaults(func=_missing_extra(command.name, error))
            continue
        command.add_options(sub, config)
        if "progress" not in {field.name for field in dataclasses.fields(config)}:
            sub.add_argument(
                "--no-progress",
                dest="progress",
                action="store_false",
                default=argparse.SUPPRESS,  # a bar unless asked (no "default: True")
                help="no progress bar (there is none either when stderr is not "
                "a terminal)",
            )
    return parser


#: what a command raises on a user's mistake found while it runs (a model
#: trained for another task or algorithm, a file that is not a model, sensors
#: no evidence was measured for): one line and exit status 2, as argparse's own
USER_ERRORS = (
    ValueError,
    FileNotFoundError,
    NotADirectoryError,
    FileExistsError,
    PermissionError,
    OverflowError,
    zipfile.BadZipFile,
)


#: the exit status after Ctrl-C (a shell's 128 + SIGINT)
INTERRUPTED = 130


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``funnelgrasp`` console script.

    A user's mistake ends it with one line naming what was wrong and exit
    status 2 (``FUNNELGRASP_TRACEBACK=1`` shows the traceback instead).
    """
    args = build_parser().parse_args(argv)
    from funnelgrasp import progress

    if not getattr(args, "progress", True):
        progress.disable()
    progress.announce_compiles()
    out = Path(getattr(args, "out", "."))
    if out.exists() and not out.is_dir():
        args.parser.error(f"--out must be a folder, got {str(out)!r} (a file)")
    if os.environ.get("FUNNELGRASP_TRACEBACK", "0") not in ("", "0"):
        return int(args.func(args))
    try:
        return int(args.func(args))
    except USER_ERRORS as error:
        args.parser.error(one_line(error))
    except MemoryError:
        args.parser.error("out of memory: a smaller study (fewer episodes, samples)")
    except Interrupted as stopped:  # what it finished is kept; it says where
        print(f"{args.parser.prog}: {stopped}", file=sys.stderr)
        return INTERRUPTED
    except KeyboardInterrupt:
        print(f"{args.parser.prog}: interrupted", file=sys.stderr)
        return INTERRUPTED
    return 2  # parser.error exits; for the type checker
