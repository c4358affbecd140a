"""docs/design.md is true at HEAD: every home its table names exists.

The table's right-hand column names homes as file paths (``plant/kernel.py``,
``funnels/data/grasp-noise-*.json``, relative to the package) and as names:
dotted (``controllers.gains.TABLE_II``, relative to ``funnelgrasp``) or bare
(``advance_rows``), a bare name belonging to the module or class named last
before it in the same row.
"""

from __future__ import annotations

import dataclasses
import importlib
import pkgutil
import re
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

import funnelgrasp

PACKAGE = Path(funnelgrasp.__file__).parent
DESIGN = Path(__file__).parents[1] / "docs" / "design.md"
#: a table row ``| what | home |`` below the header
ROW = re.compile(r"^\| (?P<what>[^|]+) \| (?P<home>.+) \|$")
CODE = re.compile(r"`([^`]+)`")
NAME = re.compile(r"^[A-Za-z_]\w*(?:\.\w+)*$")


def _home_rows(text: str) -> list[tuple[str, str]]:
    """``(what, home)`` of each row of the table of homes."""
    lines = text.splitlines()
    header = lines.index("| what | home |")
    rows = []
    for line in lines[header + 2 :]:
        match = ROW.match(line)
        if match is None:
            break
        rows.append((match["what"], match["home"]))
    return rows


def _has(owner: Any, name: str) -> bool:
    """Whether ``owner`` (a module or a class) has ``name``, a dataclass field too."""
    if hasattr(owner, name):
        return True
    return dataclasses.is_dataclass(owner) and name in {
        f.name for f in dataclasses.fields(owner)
    }


def _resolve(dotted: str) -> tuple[Any, Any]:
    """``(owner, object)`` of ``funnelgrasp.<dotted>``: the longest importable module, then attributes."""
    parts = dotted.split(".")
    for split in range(len(parts), 0, -1):
        try:
            owner: Any = importlib.import_module(
                ".".join(["funnelgrasp", *parts[:split]])
            )
        except ModuleNotFoundError:
            continue
        value = owner
        for part in parts[split:]:
            if not _has(value, part):
                raise LookupError(f"funnelgrasp.{dotted}: no {part!r} in {value!r}")
            owner, value = value, getattr(value, part, None)
        return owner, value
    raise LookupError(f"funnelgrasp.{dotted}: no such module")


def _missing(home: str) -> list[str]:
    """The names and paths of one row's home that do not exist."""
    missing = []
    # what a bare name may belong to: the module and the class named last
    module: ModuleType | None = None
    owner: Any = None
    for token in CODE.findall(home):
        if token.endswith((".py", ".json")) or "/" in token:
            paths = list(PACKAGE.glob(token))
            if not paths:
                missing.append(token)
            elif token.endswith(".py"):
                name = ".".join(Path(token).with_suffix("").parts)
                module = owner = importlib.import_module(f"funnelgrasp.{name}")
        elif " " in token or NAME.match(token) is None:
            continue  # a command line or an expression, not a name
        elif "." in token:
            try:
                parent, value = _resolve(token)
            except LookupError:
                missing.append(token)
                continue
            owner = value if isinstance(value, (ModuleType, type)) else parent
            module = owner if isinstance(owner, ModuleType) else _module_of(owner)
        elif owner is not None:
            if not (_has(owner, token) or (module and _has(module, token))):
                missing.append(token)
        elif not any(_has(layer, token) for layer in _layers()):
            missing.append(token)  # first in its row: a name a layer exports
    return missing


def _module_of(value: Any) -> ModuleType:
    """The module a class or function was defined in."""
    return importlib.import_module(value.__module__)


def _layers() -> list[ModuleType]:
    """The package and its top modules, whose names a bare name first in its row may be."""
    return [funnelgrasp] + [
        importlib.import_module(f"funnelgrasp.{module.name}")
        for module in pkgutil.iter_modules(funnelgrasp.__path__)
    ]


ROWS = _home_rows(DESIGN.read_text())


def test_the_table_is_found():
    assert len(ROWS) > 20


@pytest.mark.parametrize(("what", "home"), ROWS, ids=[what for what, _ in ROWS])
def test_every_home_named_exists(what, home):
    assert _missing(home) == []


def test_a_missing_home_is_found():
    """The check fails on a file, a module's name or a class's field that is not there."""
    assert _missing("`plant/kernel.py` (`advance_rows`)") == ["advance_rows"]
    assert _missing("`plant/nowhere.py`") == ["plant/nowhere.py"]
    assert _missing("`tasks.TaskLimits.tension_max`, `width`") == ["width"]
    assert _missing("`controllers.gains.NOT_A_GAIN`") == [
        "controllers.gains.NOT_A_GAIN"
    ]
    assert _missing("`funnelgrasp funnels --store DIR`, `tasks.TaskLimits`") == []
    assert _missing("`funnels.evidence.Setting`, `fingerprint`") == []
    assert _missing("`Nowhere`") == ["Nowhere"]
