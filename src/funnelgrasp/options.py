"""Options of the studies: configuration fields that carry their help, unit and choices.

Each study's configuration is a dataclass (``EvaluateConfig``, ``DoaConfig``,
...) whose fields are made with :func:`option`. The ``funnelgrasp`` command
builds its arguments from those fields (name, type, default, choices, help
with the unit), so a default or a choice is typed once, in the configuration,
and the command line cannot drift from the library.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["option", "option_help"]


def option(
    default: Any = dataclasses.MISSING,
    *,
    help: str,
    unit: str | None = None,
    choices: Sequence[Any] | None = None,
    default_factory: Callable[[], Any] | Any = dataclasses.MISSING,
    command_line: bool = True,
) -> Any:
    """A dataclass field with what the command line shows of it.

    Args:
        default: The default value.
        help: What the option sets, one phrase.
        unit: Its unit (``"s"``, ``"N"``, ``"1/s"``); shown in brackets.
        choices: The values it may take.
        default_factory: A factory for a mutable default (instead of ``default``).
        command_line: ``False`` for a field the command line sets otherwise
            (a mapping built from other arguments).
    """
    metadata = {
        "help": help,
        "unit": unit,
        "choices": None if choices is None else tuple(choices),
        "command_line": command_line,
    }
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def option_help(field: dataclasses.Field) -> str:
    """The field's help with its unit: ``"control rate [Hz]"``."""
    text = field.metadata.get("help", "").replace("`", "")  # plain text, no markup
    unit = field.metadata.get("unit")
    return f"{text} [{unit}]" if unit else text
