"""RL Zoo's hyperparameter files: read an entry, override it, check its wrappers.

``hyperparams/<algo>.yml`` holds one entry per task id
(``UnderactuatedFinger<Task>-v0``), read as RL Zoo reads it. An entry's
``vec_env_wrapper`` list may name only the wrappers the evaluation reproduces
(:data:`VEC_ENV_WRAPPERS`, in that order), and its ``env_kwargs`` only the
keywords it reproduces (:data:`TRAINING_ENV_KWARGS`).
"""

from __future__ import annotations

import copy
from importlib import resources
from typing import Any

import yaml

from funnelgrasp.tasks import TASK_IDS

__all__ = [
    "ALGOS",
    "TRAINABLE_TASKS",
    "TRAINING_ENV_KWARGS",
    "VEC_ENV_WRAPPERS",
    "agent_timing",
    "check_env_kwargs",
    "load_hyperparams",
    "vec_env_wrappers",
]

ALGOS = ("ppo", "sac")
#: the tasks with an entry in every ``hyperparams/<algo>.yml`` (a test checks it)
TRAINABLE_TASKS = ("approach", "full")
#: the VecEnv wrappers a hyperparameter file may list, in this order (the
#: evaluation, :class:`~funnelgrasp.rl.policy.SB3Policy`, reproduces them)
VEC_ENV_WRAPPERS = (
    "funnelgrasp.rl.rate.ActionRepeatVecEnv",
    "funnelgrasp.rl.rate.TensionRateVecEnv",
)

#: the ``env_kwargs`` a trained agent may have: the evaluation runs the env's
#: defaults otherwise (its sensors, step, limits), so an agent trained on other
#: settings would be evaluated on an env it never met
TRAINING_ENV_KWARGS = ("task", "action_mode", "reward_weights")


def _yaml_entries(algo: str) -> dict[str, Any]:
    """The entries of ``hyperparams/<algo>.yml``, by env id."""
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    text = resources.files(__package__).joinpath(f"hyperparams/{algo}.yml").read_text()
    return yaml.safe_load(text)


def load_hyperparams(
    algo: str, task: str, overrides: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The entry of ``hyperparams/<algo>.yml`` for the task's id (``TASK_IDS[task]``).

    Args:
        algo: ``"ppo"`` or ``"sac"``.
        task: The task.
        overrides: Values that replace the entry's, as RL Zoo's
            ``--hyperparams``; a dotted key reaches into a mapping
            (``{"env_kwargs.reward_weights.success": 10.0}``) or into the
            wrapper of that class name in a wrapper list
            (``{"vec_env_wrapper.TensionRateVecEnv.max_rate": 10.0}``; ``None``
            for the wrapper itself removes it).

    Raises:
        ValueError: For an unknown algorithm, a task without an entry, or an
            override whose path crosses a value that is neither a mapping nor
            a wrapper list, or names no wrapper in the list.
    """
    entries = _yaml_entries(algo)
    trainable = tuple(task for task, key in TASK_IDS.items() if key in entries)
    if task not in trainable:
        raise ValueError(f"task must be one of {trainable} for {algo}, got {task!r}")
    entry = copy.deepcopy(entries[TASK_IDS[task]])
    for dotted, value in (overrides or {}).items():
        _override(entry, dotted, value)
    return entry


def _override(entry: dict[str, Any], dotted: str, value: Any) -> None:
    """Set ``entry``'s value at the dotted path (see :func:`load_hyperparams`)."""
    *parents, leaf = dotted.split(".")
    node: Any = entry
    for depth, name in enumerate([*parents, leaf]):
        last = depth == len(parents)
        if isinstance(node, list):  # a wrapper list: [{class path: kwargs}, ...]
            index = _wrapper_index(node, name, dotted)
            if last:
                if value is None:
                    del node[index]
                else:
                    node[index] = {next(iter(node[index])): value}
                return
            path = next(iter(node[index]))
            if node[index][path] is None:
                node[index][path] = {}
            node = node[index][path]
        elif isinstance(node, dict):
            if last:
                node[name] = value
                return
            node = node.setdefault(name, {})
        else:
            raise ValueError(
                f"hyperparams key {dotted!r} must reach into mappings or wrapper "
                f"lists, but {parents[depth - 1]!r} is {node!r}"
            )


def _wrapper_index(wrappers: list[Any], name: str, dotted: str) -> int:
    """The position in a zoo wrapper list of the wrapper whose class is ``name``."""
    for index, item in enumerate(wrappers):
        path = next(iter(item)) if isinstance(item, dict) else item
        if isinstance(path, str) and path.rsplit(".", 1)[-1] == name:
            if not isinstance(item, dict):  # a bare class path: no keywords yet
                wrappers[index] = {path: {}}
            return index
    names = [
        (next(iter(item)) if isinstance(item, dict) else str(item)).rsplit(".", 1)[-1]
        for item in wrappers
    ]
    raise ValueError(
        f"hyperparams key {dotted!r} must name a wrapper of the list, one of "
        f"{names}, got {name!r}"
    )


def check_env_kwargs(env_kwargs: dict[str, Any]) -> None:
    """Refuse ``env_kwargs`` the evaluation would not reproduce.

    Args:
        env_kwargs: A hyperparameter entry's (or a trained run's) ``env_kwargs``.

    Raises:
        ValueError: For a key outside :data:`TRAINING_ENV_KWARGS` (an agent
            that acts less often than every 1 ms step has ``action_repeat``).
    """
    extra = sorted(set(env_kwargs) - set(TRAINING_ENV_KWARGS))
    if extra:
        raise ValueError(
            f"env_kwargs must hold only {TRAINING_ENV_KWARGS} (the evaluation runs "
            "the env's defaults otherwise; to act every k ms, list "
            "ActionRepeatVecEnv: {repeat: k} in vec_env_wrapper), "
            f"got {extra}"
        )


def vec_env_wrappers(listed: list[Any] | None) -> list[tuple[type, dict[str, Any]]]:
    """The classes and keywords of a ``vec_env_wrapper`` list (RL Zoo's form).

    Args:
        listed: An entry's ``vec_env_wrapper``: a list of class paths, each
            bare or a one-key mapping to its keywords, a single such item, or
            ``None`` (no wrapper).

    Returns:
        Each wrapper's class, imported, and its keywords, in the list's order.

    Raises:
        ValueError: For a wrapper outside :data:`VEC_ENV_WRAPPERS` or out of
            its order (the evaluation could not reproduce it).
    """
    import importlib

    items = [] if listed is None else listed if isinstance(listed, list) else [listed]
    named: list[tuple[str, dict[str, Any]]] = []
    for item in items:
        if isinstance(item, dict) and len(item) == 1:
            path, kwargs = next(iter(item.items()))
        else:
            path, kwargs = item, {}
        named.append((path, dict(kwargs or {})))
    paths = [path for path, _ in named]
    if (
        any(path not in VEC_ENV_WRAPPERS for path in paths)
        or paths != sorted(paths, key=VEC_ENV_WRAPPERS.index)
        or len(set(paths)) != len(paths)
    ):
        raise ValueError(
            f"vec_env_wrapper must list some of {list(VEC_ENV_WRAPPERS)}, once each "
            f"and in that order (the evaluation reproduces only those), got {paths}"
        )
    classes = []
    for path, kwargs in named:
        module, name = path.rsplit(".", 1)
        classes.append((getattr(importlib.import_module(module), name), kwargs))
    return classes


def agent_timing(wrappers: list[tuple[type, dict[str, Any]]]) -> dict[str, Any]:
    """How often and what the agent commands: ``action_repeat`` [steps], ``tension_rate`` [N/s].

    Args:
        wrappers: The wrappers :func:`vec_env_wrappers` returns.

    Returns:
        ``action_repeat`` (1 without :class:`~funnelgrasp.rl.rate.ActionRepeatVecEnv`)
        and ``tension_rate`` (``None`` without
        :class:`~funnelgrasp.rl.rate.TensionRateVecEnv`: the agent commands
        the tension).
    """
    timing: dict[str, Any] = {"tension_rate": None, "action_repeat": 1}
    for wrapper, kwargs in wrappers:
        if wrapper.__name__ == "ActionRepeatVecEnv":
            timing["action_repeat"] = int(kwargs.get("repeat", 1))
        else:
            timing["tension_rate"] = float(kwargs["max_rate"])
    return timing
