"""The package's architecture: imports run down the data's way, in no circle, through public names.

No function is longer than :data:`MAX_FUNCTION_LINES`.

The layers, from the bottom (docs/design.md draws them)::

    checks, options, progress, results, backends → plant → sim → tasks → controllers → funnels
        → supervisors → envs → rl → runner → experiments → cli → funnelgrasp/__init__

A module may import its own layer and the layers below it. Every import
counts: at module level or inside a function, absolute or relative, and a
module named in a string (``importlib.import_module("funnelgrasp.x")``, the
command's ``"funnelgrasp.x:Config"``).
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterator, Mapping
from pathlib import Path

import pytest

import funnelgrasp

PACKAGE = Path(funnelgrasp.__file__).parent
LAYERS = (
    ("checks", "options", "progress", "results", "backends"),
    "plant",
    "sim",
    "tasks",
    "controllers",
    "funnels",
    "supervisors",
    "envs",
    "rl",
    "runner",
    "experiments",
    "cli",
    "__init__",
)
RANK = {
    name: rank
    for rank, layer in enumerate(LAYERS)
    for name in (layer if isinstance(layer, tuple) else (layer,))
}
#: a module named in a string: "funnelgrasp.a.b" or "funnelgrasp.a.b:Name"
MODULE_STRING = re.compile(r"^(funnelgrasp(?:\.\w+)+)(?::\w+)?$")


def _module_name(path: Path, root: Path = PACKAGE) -> str:
    parts = path.relative_to(root.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(path): path for path in sorted(PACKAGE.rglob("*.py"))}


def _layer(module: str) -> int:
    """The layer of ``funnelgrasp[.x[...]]``: the root package is the top."""
    parts = module.split(".")
    return RANK[parts[1] if len(parts) > 1 else "__init__"]


def _absolute(module: str, node: ast.ImportFrom, modules: Mapping[str, Path]) -> str:
    """The module an ``ImportFrom`` names, relative imports resolved against ``module``."""
    if not node.level:
        return node.module or ""
    package = (
        module if modules[module].name == "__init__.py" else module.rsplit(".", 1)[0]
    )
    base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
    return f"{base}.{node.module}" if node.module else base


def _imports(
    module: str, modules: Mapping[str, Path] = MODULES
) -> Iterator[tuple[str, str, int]]:
    """``(imported module, imported name or "", line)`` for every funnelgrasp import."""
    tree = ast.parse(modules[module].read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "funnelgrasp":
                    yield alias.name, "", node.lineno
        elif isinstance(node, ast.ImportFrom):
            source = _absolute(module, node, modules)
            if source.split(".")[0] != "funnelgrasp":
                continue
            for alias in node.names:
                submodule = f"{source}.{alias.name}"
                if submodule in modules:  # ``from package import submodule``
                    yield submodule, "", node.lineno
                else:
                    yield source, alias.name, node.lineno
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            named = MODULE_STRING.match(node.value)
            if named and named.group(1) in modules:
                yield named.group(1), "", node.lineno


def _uphill(modules: Mapping[str, Path]) -> list[str]:
    return [
        f"{module}:{line} imports {target}"
        for module in modules
        for target, _, line in _imports(module, modules)
        if _layer(target) > _layer(module)
    ]


def _circles(modules: Mapping[str, Path]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan's algorithm)."""
    edges = {
        module: {t for t, _, _ in _imports(module, modules) if t != module}
        for module in modules
    }
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in edges[node]:
            if target not in modules:
                continue
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for module in modules:
        if module not in index:
            visit(module)
    return circles


def _private_uses(modules: Mapping[str, Path]) -> list[str]:
    """Imports of another module's ``_name`` and reads of ``module._name``."""
    found = [
        f"{module}:{line} imports {target}.{name}"
        for module in modules
        for target, name, line in _imports(module, modules)
        if name.startswith("_") and not name.startswith("__")
    ]
    for module, path in modules.items():
        tree = ast.parse(path.read_text())
        aliases = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                source = _absolute(module, node, modules)
                aliases |= {
                    alias.asname or alias.name
                    for alias in node.names
                    if f"{source}.{alias.name}" in modules
                }
            elif isinstance(node, ast.Import):
                aliases |= {
                    alias.asname or alias.name
                    for alias in node.names
                    if alias.name in modules
                }
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Name)
                and node.value.id in aliases
                and node.attr.startswith("_")
                and not node.attr.startswith("__")
            ):
                found.append(f"{module}:{node.lineno} {node.value.id}.{node.attr}")
    return found


def test_every_subpackage_has_a_layer():
    unplaced = {m.split(".")[1] for m in MODULES if "." in m} - set(RANK)
    assert unplaced == set()


def test_imports_only_go_down_the_layers():
    assert _uphill(MODULES) == []


def test_the_import_graph_has_no_circle():
    assert _circles(MODULES) == []


def test_no_module_uses_another_modules_private_names():
    assert _private_uses(MODULES) == []


@pytest.mark.parametrize(
    "module", [m for m in MODULES if MODULES[m].name != "__init__.py"]
)
def test_every_module_states_its_public_names(module):
    tree = ast.parse(MODULES[module].read_text())
    names = [
        target.id
        for node in tree.body
        if isinstance(node, ast.Assign)
        for target in node.targets
        if isinstance(target, ast.Name)
    ]
    assert "__all__" in names, f"{module} has no __all__"


#: the longest a function may be [lines], its decorators and docstring included
MAX_FUNCTION_LINES = 80


def _long_functions(modules: Mapping[str, Path]) -> list[str]:
    """``module:line name (n lines)`` for each function longer than the limit."""
    found = []
    for module, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                start = min([node.lineno, *(d.lineno for d in node.decorator_list)])
                lines = node.end_lineno - start + 1
                if lines > MAX_FUNCTION_LINES:
                    found.append(f"{module}:{node.lineno} {node.name} ({lines} lines)")
    return found


def test_no_function_is_longer_than_the_limit():
    assert _long_functions(MODULES) == []


def _fake_package(tmp_path: Path, files: Mapping[str, str]) -> dict[str, Path]:
    """Modules written under ``tmp_path/funnelgrasp`` from ``{relative path: source}``."""
    root = tmp_path / "funnelgrasp"
    for relative, source in files.items():
        path = root / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(source)
    return {_module_name(p, root): p for p in sorted(root.rglob("*.py"))}


def test_the_checks_see_what_they_forbid(tmp_path):
    """Each rule fails on a package that breaks it (the rules can fail)."""
    modules = _fake_package(
        tmp_path,
        {
            "__init__.py": "",
            "plant/__init__.py": "",
            "plant/a.py": "from funnelgrasp.envs import core\n",
            "plant/b.py": "from . import c\nimport funnelgrasp.plant.c as m\nm._hidden\n",
            "plant/c.py": "from funnelgrasp.plant.b import _secret\n",
            "envs/__init__.py": "",
            "envs/core.py": "import importlib\nimportlib.import_module('funnelgrasp.cli')\n",
            "cli.py": "",
        },
    )
    assert sorted(_uphill(modules)) == [
        "funnelgrasp.envs.core:2 imports funnelgrasp.cli",
        "funnelgrasp.plant.a:1 imports funnelgrasp.envs.core",
    ]
    assert _circles(modules) == [["funnelgrasp.plant.b", "funnelgrasp.plant.c"]]
    assert sorted(_private_uses(modules)) == [
        "funnelgrasp.plant.b:3 m._hidden",
        "funnelgrasp.plant.c:1 imports funnelgrasp.plant.b._secret",
    ]
    long = "def long():\n" + "    x = 1\n" * MAX_FUNCTION_LINES
    limit = "def fits():\n" + "    x = 1\n" * (MAX_FUNCTION_LINES - 1)
    lengthy = _fake_package(tmp_path / "lengthy", {"a.py": long + limit})
    assert _long_functions(lengthy) == [
        f"funnelgrasp.a:1 long ({MAX_FUNCTION_LINES + 1} lines)"
    ]


def test_the_tests_use_the_public_api():
    """No test reads a private name (``obj._x``, ``from m import _x``) of the package."""
    found = []
    for path in sorted(Path(__file__).parent.rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            private = None
            if isinstance(node, ast.Attribute) and node.attr.startswith("_"):
                private = node.attr
            elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith(
                "funnelgrasp"
            ):
                private = next(
                    (a.name for a in node.names if a.name.startswith("_")), None
                )
            if private and not private.startswith("__"):
                found.append(f"{path.name}:{node.lineno} {private}")
    assert found == []
