"""Argument checks shared by every layer: each error names the argument, its range and unit.

The bottom of the package: it imports nothing of funnelgrasp. Messages follow
one form, ``"<name> must be <range> [<unit>], got <value!r>"``.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

import numpy as np

__all__ = [
    "check_finite",
    "check_interval",
    "check_nonnegative",
    "check_positive",
    "check_range",
    "check_seed",
    "dataclass_from_data",
    "dataclass_to_data",
]

T = TypeVar("T")


def _check(
    name: str, value: object, unit: str, expected: str, accept: Callable[[float], bool]
) -> float:
    # a real number only: no strings, and no booleans passing for 0 and 1
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        number = math.nan
    else:
        number = float(value)
    if not (math.isfinite(number) and accept(number)):
        raise ValueError(f"{name} must be {expected} [{unit}], got {value!r}")
    return number


def check_finite(name: str, value: object, unit: str) -> float:
    """Return ``value`` as a float or raise ``ValueError`` if it is not finite.

    Args:
        name: Name of the argument, used in the message.
        value: The value received.
        unit: Its unit, shown in the message (for example ``"rad"``).

    Raises:
        ValueError: If ``value`` is not a finite real number; the message names
            the argument, the expected range with its unit, and the value.
    """
    return _check(name, value, unit, "a finite real number", lambda v: True)


def check_positive(name: str, value: object, unit: str) -> float:
    """Return ``value`` as a float or raise ``ValueError`` unless it is in (0, inf).

    Raises:
        ValueError: If ``value`` is not finite and strictly positive.
    """
    return _check(
        name, value, unit, "positive and finite, in (0, inf)", lambda v: v > 0
    )


def check_nonnegative(name: str, value: object, unit: str) -> float:
    """Return ``value`` as a float or raise ``ValueError`` unless it is in [0, inf).

    Raises:
        ValueError: If ``value`` is not finite and non-negative.
    """
    return _check(
        name, value, unit, "non-negative and finite, in [0, inf)", lambda v: v >= 0
    )


def check_seed(name: str, value: object) -> int:
    """Return ``value`` as an int or raise ``ValueError`` unless it is a seed NumPy takes.

    Raises:
        ValueError: If ``value`` is not a whole number in ``[0, 2**63)``.
    """
    whole = isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if not (whole and 0 <= int(value) < 2**63):
        raise ValueError(
            f"{name} must be a whole number in [0, 2**63) (a reset's seed), got {value!r}"
        )
    return int(value)


def check_range(name: str, value: object, unit: str, low: float, high: float) -> float:
    """Return ``value`` as a float or raise ``ValueError`` unless it is in ``[low, high]``.

    Raises:
        ValueError: If ``value`` is not a finite number in the closed interval.
    """
    return _check(
        name, value, unit, f"in [{low:g}, {high:g}]", lambda v: low <= v <= high
    )


def check_interval(
    name: str,
    value: object,
    unit: str,
    floor: float = -math.inf,
    strict: bool = False,
) -> tuple[float, float]:
    """Return ``(low, high)`` as floats or raise ``ValueError`` unless it is an interval.

    Args:
        name: Name of the argument, used in the message.
        value: The pair received.
        unit: Its unit.
        floor: The smallest value ``low`` may take.
        strict: Require ``low < high`` (else ``low <= high``).

    Raises:
        ValueError: Unless ``value`` is two finite real numbers, ordered, with
            ``low >= floor``.
    """
    order = "<" if strict else "<="
    bound = "" if math.isinf(floor) else f" and low >= {floor:g}"
    expected = f"a finite (low, high) with low {order} high{bound}"
    try:
        low, high = value  # type: ignore[misc]
        low = _check(name, low, unit, expected, lambda v: v >= floor)
        high = _check(name, high, unit, expected, lambda v: True)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {expected} [{unit}], got {value!r}") from None
    if not (low < high if strict else low <= high):
        raise ValueError(f"{name} must be {expected} [{unit}], got {value!r}")
    return low, high


def _tuples(value: Any) -> Any:
    """Lists (from JSON or YAML) as tuples, nested: the dataclasses' tuple fields."""
    if isinstance(value, list | tuple):
        return tuple(_tuples(v) for v in value)
    return value


def dataclass_from_data(cls: type[T], data: Any, name: str) -> T:
    """An instance of the dataclass ``cls`` from itself or a mapping of its fields.

    Lists become tuples (JSON and YAML have no tuples). The instance's own
    ``__post_init__`` checks the values; its message is prefixed with
    ``name`` (``"limits: dwell must be positive ..."``).

    Args:
        cls: The dataclass.
        data: An instance of ``cls`` (returned as it is) or a mapping.
        name: The argument's name, for the messages.

    Raises:
        TypeError: If ``data`` is neither, or names a field ``cls`` does not have.
    """
    if isinstance(data, cls):
        return data
    if not isinstance(data, Mapping):
        raise TypeError(
            f"{name} must be a {cls.__name__} or a mapping of its fields, "
            f"got {type(data).__name__}"
        )
    fields = {f.name for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    unknown = sorted(set(data) - fields)
    if unknown:
        raise TypeError(
            f"{name}: unrecognized field {unknown[0]!r}; expected some of {sorted(fields)}"
        )
    try:
        return cls(**{key: _tuples(value) for key, value in data.items()})
    except ValueError as error:
        raise ValueError(f"{name}: {error}") from None


def dataclass_to_data(obj: Any) -> dict[str, Any]:
    """A dataclass instance as plain data (tuples as lists), the inverse of :func:`dataclass_from_data`."""

    def plain(value: Any) -> Any:
        if isinstance(value, tuple | list):
            return [plain(v) for v in value]
        return value

    return {f.name: plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
