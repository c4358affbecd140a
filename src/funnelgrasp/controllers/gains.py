"""Checking controller gains: diagonal, non-negative, finite, named in every error."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

__all__ = ["diagonal_gain", "scalar_gain"]


def diagonal_gain(
    name: str, value: npt.ArrayLike, unit: str, positive: bool = False
) -> npt.NDArray[np.float64]:
    """A diagonal gain matrix's diagonal ``(2,)`` from a scalar, a pair or a diagonal matrix.

    Args:
        name: The gain's name, used in messages (``"K_cp"``).
        value: A scalar, a length-2 vector, or a 2×2 diagonal matrix.
        unit: Its unit, shown in messages.
        positive: Require ``> 0`` instead of ``≥ 0``.

    Raises:
        ValueError: On a wrong shape, an off-diagonal entry, or a negative or
            non-finite entry; the message names the gain and shows the value.
    """
    array = np.asarray(value, dtype=np.float64)
    if array.ndim == 0:
        array = np.full(2, float(array))
    elif array.shape == (2, 2):
        if array[0, 1] != 0.0 or array[1, 0] != 0.0:
            raise ValueError(f"{name} must be diagonal [{unit}], got {value!r}")
        array = np.diag(array).copy()
    elif array.shape != (2,):
        raise ValueError(
            f"{name} must be a scalar, 2 values or a 2x2 diagonal matrix [{unit}], got "
            f"shape {array.shape!r}: {value!r}"
        )
    bound = "positive" if positive else "non-negative"
    ok = np.all(np.isfinite(array)) and (
        np.all(array > 0) if positive else np.all(array >= 0)
    )
    if not ok:
        raise ValueError(f"{name} must be {bound} and finite [{unit}], got {value!r}")
    return array


def scalar_gain(name: str, value: float, unit: str, positive: bool = True) -> float:
    """A scalar gain, finite and positive (or non-negative).

    Raises:
        ValueError: Otherwise, naming the gain.
    """
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = math.nan
    ok = math.isfinite(number) and (number > 0 if positive else number >= 0)
    if not ok:
        bound = "positive" if positive else "non-negative"
        raise ValueError(f"{name} must be {bound} and finite [{unit}], got {value!r}")
    return number
