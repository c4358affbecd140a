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
import numpy.typing as npt

__all__ = [
    "check_array",
    "check_bool",
    "check_finite",
    "check_finite_rows",
    "check_integer",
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
    ceiling: float = math.inf,
) -> tuple[float, float]:
    """Return ``(low, high)`` as floats or raise ``ValueError`` unless it is an interval.

    Args:
        name: Name of the argument, used in the message.
        value: The pair received.
        unit: Its unit.
        floor: The smallest value ``low`` may take.
        strict: Require ``low < high`` (else ``low <= high``).
        ceiling: The largest value ``high`` may take.

    Raises:
        ValueError: Unless ``value`` is two finite real numbers, ordered, with
            ``low >= floor`` and ``high <= ceiling``.
    """
    order = "<" if strict else "<="
    bound = "" if math.isinf(floor) else f" and low >= {floor:g}"
    if not math.isinf(ceiling):
        bound += f" and high <= {ceiling:g}"
    expected = f"a finite (low, high) with low {order} high{bound}"
    try:
        low, high = value  # type: ignore[misc]
        low = _check(name, low, unit, expected, lambda v: v >= floor)
        high = _check(name, high, unit, expected, lambda v: v <= ceiling)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {expected} [{unit}], got {value!r}") from None
    if not (low < high if strict else low <= high):
        raise ValueError(f"{name} must be {expected} [{unit}], got {value!r}")
    return low, high


def check_bool(name: str, value: object) -> bool:
    """Return ``value`` as a ``bool`` or raise ``TypeError`` unless it is one.

    NumPy's ``np.bool_`` counts; ``0``, ``1``, ``"no"`` and ``None`` do not
    (``bool("no")`` is ``True``: a flag given as text would mean its opposite).

    Raises:
        TypeError: If ``value`` is not a ``bool`` or ``np.bool_``.
    """
    if not isinstance(value, bool | np.bool_):
        raise TypeError(f"{name} must be a bool (True or False), got {value!r}")
    return bool(value)


def check_integer(
    name: str, value: object, unit: str, low: int = 1, high: int | None = None
) -> int:
    """Return ``value`` as an int or raise ``ValueError`` unless it is a whole number in range.

    NumPy integers count; booleans and whole floats (``3.0``) do not.

    Args:
        name: Name of the argument, used in the message.
        value: The value received.
        unit: Its unit (``"steps"``, ``"px"``, ...).
        low: The smallest value allowed.
        high: The largest value allowed (``None``: no bound).

    Raises:
        ValueError: If ``value`` is not an integer in ``[low, high]``.
    """
    whole = isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if not (whole and low <= int(value) and (high is None or int(value) <= high)):
        span = f"[{low}, inf)" if high is None else f"[{low}, {high}]"
        raise ValueError(f"{name} must be an integer in {span} [{unit}], got {value!r}")
    return int(value)


def check_array(
    name: str, value: object, shape: tuple[int, ...], unit: str
) -> npt.NDArray[np.float64]:
    """Return ``value`` as a float64 array of exactly ``shape``, or raise.

    The shape must match, not merely the size: a transposed batch of actions
    holds as many numbers as the right one and would give them to the wrong
    envs. Finiteness is left to the caller (:func:`check_finite_rows` says
    which rows fail).

    Args:
        name: Name of the argument, used in the message.
        value: An array or nested sequence of real numbers.
        shape: The shape it must have.
        unit: Its unit.

    Raises:
        TypeError: If ``value`` is not numbers (strings, booleans, complex or
            arbitrary objects, ragged sequences).
        ValueError: If its shape is not ``shape``; the message gives both shapes.
    """
    if isinstance(value, np.ndarray) and value.dtype == np.float64:
        array = value  # the hot path: the envs' own batches
    else:
        try:
            array = np.asarray(value)
        except (TypeError, ValueError):  # ragged sequences
            array = None
        if array is not None and array.dtype.kind == "O":
            # numbers as Python objects (Decimal, Fraction): each must be one, or
            # None would pass as NaN
            real = all(
                isinstance(v, numbers.Real) and not isinstance(v, bool | np.bool_)
                for v in array.flat
            )
            array = array.astype(np.float64) if real else None
        if array is None or array.dtype.kind not in "iuf":
            raise TypeError(
                f"{name} must be an array of real numbers [{unit}] of shape {shape}, "
                f"got {_describe(value)}"
            )
        array = array.astype(np.float64, copy=False)
    if array.shape != shape:
        raise ValueError(
            f"{name} must have shape {shape} [{unit}], got shape {array.shape}"
        )
    return array


def check_finite_rows(
    name: str, array: npt.NDArray[np.float64], unit: str, rows: str = "envs"
) -> None:
    """Raise ``ValueError`` naming the rows of ``array`` that hold a NaN or infinity.

    Args:
        name: Name of the argument, used in the message.
        array: A 2-D array, one row per env (or per whatever ``rows`` says).
        unit: Its unit.
        rows: What a row is, for the message.

    Raises:
        ValueError: If any entry is not finite; the message lists the rows'
            indices (the first ten) and the first rows' values, not the whole
            batch.
    """
    bad = np.flatnonzero(~np.isfinite(array).reshape(len(array), -1).all(axis=1))
    if bad.size == 0:
        return
    shown = bad[:10].tolist()
    more = f" and {bad.size - 10} more" if bad.size > 10 else ""
    values = array[bad[:3]].tolist()
    raise ValueError(
        f"{name} must be finite [{unit}]; the rows of {rows} {shown}{more} are not "
        f"({bad.size} of {len(array)}): {values}{' ...' if bad.size > 3 else ''}"
    )


def _describe(value: object) -> str:
    """A short account of a value for a message: its repr, or its type if long."""
    text = repr(value)
    return text if len(text) <= 80 else f"a {type(value).__name__}"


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
