"""A configuration dataclass as command-line options, and back.

Each field made with :func:`funnelgrasp.options.option` becomes one option:
its name, type, default, choices and help, with units, are typed once, in the
configuration.
"""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from collections.abc import Sequence
from typing import Any

from funnelgrasp.options import option_help

__all__ = ["HelpFormatter", "add_config_options", "config_from_args"]


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows each option's default after its help."""


def _numbers(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from None


def _pair(text: str) -> tuple[float, float]:
    values = _numbers(text)
    if len(values) != 2:
        raise argparse.ArgumentTypeError(
            f"expected two comma-separated numbers, got {text!r}"
        )
    return values[0], values[1]


def _argument(hint: Any) -> dict[str, Any]:
    """``add_argument`` keywords for a field's type (``X | None`` as ``X``)."""
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        hint = next(a for a in typing.get_args(hint) if a is not type(None))
    if hint is bool:
        return {"action": argparse.BooleanOptionalAction}
    if hint in (int, float, str):
        return {"type": hint}
    origin = typing.get_origin(hint)
    if origin is not None and issubclass(origin, Sequence):
        items = typing.get_args(hint)
        if items and items[0] is str:
            return {"nargs": "+", "type": str}
        if len(items) == 2 and items[1] is not Ellipsis:
            return {"type": _pair, "metavar": "A,B"}
        return {"type": _numbers, "metavar": "X,Y,..."}
    raise TypeError(f"no command-line form for a field of type {hint!r}")


def add_config_options(
    parser: argparse.ArgumentParser, config: type, skip: Sequence[str] = ()
) -> None:
    """One option per field of the dataclass ``config`` made with :func:`option`.

    Args:
        parser: The subcommand's parser.
        config: The configuration dataclass.
        skip: Fields the subcommand sets otherwise.
    """
    hints = typing.get_type_hints(config)
    for field in dataclasses.fields(config):
        if field.name in skip or not field.metadata.get("command_line", True):
            continue
        keywords = _argument(hints[field.name])
        default = (
            field.default_factory()  # type: ignore[misc]
            if field.default is dataclasses.MISSING
            else field.default
        )
        choices = field.metadata.get("choices")
        if choices is not None:
            keywords["choices"] = choices
        if keywords.get("nargs") == "+":
            default = None if default is None else list(default)
        elif keywords.get("type") in (_numbers, _pair) and default is not None:
            # as the command line writes it (argparse parses a string default);
            # repr-exact, so the parsed default is the field's to the last bit
            default = ",".join(str(float(value)) for value in default)
        parser.add_argument(
            f"--{field.name.replace('_', '-')}",
            dest=field.name,
            default=default,
            help=option_help(field),
            **keywords,
        )


def config_from_args(config: type, args: argparse.Namespace, **values: Any) -> Any:
    """The ``config`` dataclass from the parsed options (and ``values`` besides).

    A configuration that refuses a value (``ValueError``, ``TypeError``) ends
    the command with its message and exit status 2, as argparse does.
    """
    for field in dataclasses.fields(config):
        from_line = field.metadata.get("command_line", True)
        if from_line and field.name not in values and hasattr(args, field.name):
            value = getattr(args, field.name)
            values[field.name] = tuple(value) if isinstance(value, list) else value
    try:
        return config(**values)
    except (TypeError, ValueError) as error:
        args.parser.error(str(error))
