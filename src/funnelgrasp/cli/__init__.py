"""The ``funnelgrasp`` command: each subcommand runs one study and writes its results.

Every subcommand's options are built from the fields of its configuration
dataclass (:func:`funnelgrasp.options.option`): the names, types, defaults,
choices and help, with units, are typed once, in the configuration.

Each subcommand is registered once, as a :class:`Command` in :data:`COMMANDS`
(``funnelgrasp.cli.commands``): its configuration, help, handler, its own
options and the shared ones it takes.
"""

from funnelgrasp.cli.commands import COMMANDS, Command
from funnelgrasp.cli.parser import add_config_options, config_from_args
from funnelgrasp.cli.program import (
    DESCRIPTION,
    INTERRUPTED,
    USER_ERRORS,
    build_parser,
    main,
    subcommands,
)

__all__ = [
    "COMMANDS",
    "DESCRIPTION",
    "INTERRUPTED",
    "USER_ERRORS",
    "Command",
    "add_config_options",
    "build_parser",
    "config_from_args",
    "main",
    "subcommands",
]
