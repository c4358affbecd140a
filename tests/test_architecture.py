"""The package's architecture: imports run down the data's way, in no circle, through public names.

The layers, from the bottom (docs/design.md draws them)::

    checks, options → plant → sim → tasks → controllers → funnels
        → supervisors → envs → rl → experiments → cli → funnelgrasp/__init__

A module may import its own layer and the layers below it; every import
(at module level or inside a function) counts.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

import funnelgrasp

PACKAGE = Path(funnelgrasp.__file__).parent
LAYERS = (
    ("checks", "options"),
    "plant",
    "sim",
    "tasks",
    "controllers",
    "funnels",
    "supervisors",
    "envs",
    "rl",
    "experiments",
    "cli",
    "__init__",
)


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(path): path for path in sorted(PACKAGE.rglob("*.py"))}


RANK = {
    name: rank
    for rank, layer in enumerate(LAYERS)
    for name in (layer if isinstance(layer, tuple) else (layer,))
}


def _layer(module: str) -> int:
    """The layer of ``funnelgrasp[.x[...]]``: the root package is the top."""
    parts = module.split(".")
    return RANK[parts[1] if len(parts) > 1 else "__init__"]


def _imports(module: str) -> Iterator[tuple[str, str, int]]:
    """``(imported module, imported name or "", line)`` for every funnelgrasp import."""
    tree = ast.parse(MODULES[module].read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "funnelgrasp":
                    yield alias.name, "", node.lineno
        elif isinstance(node, ast.ImportFrom) and node.module:
            if node.level or node.module.split(".")[0] != "funnelgrasp":
                continue
            for alias in node.names:
                submodule = f"{node.module}.{alias.name}"
                if submodule in MODULES:  # ``from package import submodule``
                    yield submodule, "", node.lineno
                else:
                    yield node.module, alias.name, node.lineno


def _edges() -> dict[str, set[str]]:
    return {
        module: {target for target, _, _ in _imports(module) if target != module}
        for module in MODULES
    }


def test_the_layers_cover_the_package():
    for module in MODULES:
        assert _layer(module) >= 0, module


def test_imports_only_go_down_the_layers():
    uphill = [
        f"{module}:{line} imports {target}"
        for module in MODULES
        for target, _, line in _imports(module)
        if _layer(target) > _layer(module)
    ]
    assert uphill == []


def test_the_import_graph_has_no_circle():
    """No strongly connected component of more than one module (Tarjan's algorithm)."""
    edges = _edges()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in edges.get(node, ()):
            if target not in MODULES:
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

    for module in MODULES:
        if module not in index:
            visit(module)
    assert circles == []


def test_no_module_imports_another_modules_private_names():
    private = [
        f"{module}:{line} imports {target}.{name}"
        for module in MODULES
        for target, name, line in _imports(module)
        if name.startswith("_") and not name.startswith("__")
    ]
    assert private == []


def test_no_module_reaches_into_another_modules_private_attributes():
    """``kernel._derivative`` and the like: an imported funnelgrasp module's private names."""
    found = []
    for module, path in MODULES.items():
        tree = ast.parse(path.read_text())
        aliases = {
            alias.asname or alias.name
            for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.module
            for alias in node.names
            if f"{node.module}.{alias.name}" in MODULES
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
    assert found == []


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


def test_the_checker_sees_an_uphill_import(tmp_path, monkeypatch):
    """The rule can fail: a plant module importing the env is caught."""
    fake = tmp_path / "funnelgrasp" / "plant" / "fake.py"
    fake.parent.mkdir(parents=True)
    fake.write_text("from funnelgrasp.envs import FingerBatch\n")
    monkeypatch.setitem(MODULES, "funnelgrasp.plant.fake", fake)
    uphill = [
        target
        for target, _, _ in _imports("funnelgrasp.plant.fake")
        if _layer(target) > _layer("funnelgrasp.plant.fake")
    ]
    assert uphill == ["funnelgrasp.envs"]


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
