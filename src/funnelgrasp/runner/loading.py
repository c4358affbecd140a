"""A user's policy by name: ``module:attribute``, found in any process that runs it.

``evaluate --policy NAME=module:attribute`` and ``compare --policy ...`` name a
policy of the user's own: anything with SB3's ``predict`` (an object), or a
factory called with the evaluation's env configuration (:class:`PolicySettings`)
that returns one. The module is a dotted name on ``sys.path`` or a ``.py``
file; a worker process of the pool or of Ray imports it by the same spec (a
file's path is made absolute first, :func:`absolute_spec`).
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["PolicySettings", "absolute_spec", "load_policy", "split_named"]


@dataclass(frozen=True)
class PolicySettings:
    """What a policy factory is called with: the evaluation's env configuration.

    Attributes:
        task: The task.
        noise_scale: The default sensors' noise, scaled.
        pushes: Whether the episodes are pushed.
        objects: Where the objects are drawn (``"training"`` or ``"outside"``).
        env_kwargs: The env's ``gym.make`` keyword arguments.
    """

    task: str
    noise_scale: float
    pushes: bool
    objects: str
    env_kwargs: dict[str, Any]


def split_named(text: str) -> tuple[str, str]:
    """``NAME=module:attribute`` as ``(NAME, module:attribute)``.

    Raises:
        ValueError: Unless it has a name, an ``=``, a module and an attribute.
    """
    name, sep, spec = text.partition("=")
    module, colon, attribute = spec.rpartition(":")
    if not (sep and name and colon and module and attribute):
        raise ValueError(
            f"policy must be NAME=module:attribute (e.g. mine=my_package.policies:"
            f"make_policy or mine=path/to/file.py:policy), got {text!r}"
        )
    return name, spec


def absolute_spec(spec: str) -> str:
    """``spec`` with a ``.py`` file's path made absolute (what another process can find)."""
    module, _, attribute = spec.rpartition(":")
    if module.endswith(".py"):
        module = str(Path(module).resolve())
    return f"{module}:{attribute}"


def _module(name: str) -> Any:
    """The module ``name``: a dotted name, or a ``.py`` file (loaded once per process)."""
    if not name.endswith(".py"):
        return importlib.import_module(name)
    path = Path(name).resolve()
    if not path.is_file():
        raise FileNotFoundError(f"policy module {name} does not exist")
    key = "funnelgrasp_user_" + hashlib.sha256(str(path).encode()).hexdigest()[:12]
    if key not in sys.modules:
        spec = importlib.util.spec_from_file_location(key, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[key] = module
        spec.loader.exec_module(module)
    return sys.modules[key]


def load_policy(spec: str, settings: PolicySettings) -> Any:
    """The policy ``module:attribute`` names: the object, or what the factory returns.

    Raises:
        ValueError: If the spec is malformed, or it names neither a policy
            (SB3's ``predict``) nor a factory of one.
    """
    module, _, attribute = spec.rpartition(":")
    if not (module and attribute):
        raise ValueError(f"policy must be module:attribute, got {spec!r}")
    found = getattr(_module(module), attribute)
    if callable(getattr(found, "predict", None)) and not isinstance(found, type):
        return found
    if not callable(found):
        raise ValueError(
            f"policy {spec} must have SB3's predict or be a factory of one, "
            f"got {type(found).__name__}"
        )
    policy = found(settings)
    if not callable(getattr(policy, "predict", None)):
        raise ValueError(
            f"policy {spec}'s factory must return something with SB3's predict, "
            f"got {type(policy).__name__}"
        )
    return policy
