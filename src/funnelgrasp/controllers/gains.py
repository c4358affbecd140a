"""The controllers' default gains, stated once, and the checks every gain goes through.

:data:`TABLE_II` holds the paper's Table II gains (the Grasp Approach
Controller's and the observer's); :data:`FORCE_GAINS` the contact-force
controller's, which the paper does not print (ours, docs/paper-deviations.md).
Every controller and every analysed closed loop takes its defaults from these
objects, so that Theorem 1's loop and the running controller start from the
same numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = [
    "FORCE_GAINS",
    "TABLE_II",
    "ForceGains",
    "TableIIGains",
    "diagonal_gain",
    "scalar_gain",
]


@dataclass(frozen=True)
class TableIIGains:
    """The paper's Table II gains: the GAC (eqs. 16–17) and the observer (eq. 19).

    Attributes:
        K_cp: GAC proportional gain [N·m/rad].
        K_cd: GAC damping gain (on the velocity estimate) [N·m·s/rad].
        K_ci: GAC integral gain [N·m/(rad·s)].
        K_od: Observer position-injection gain [1/s].
        K_op: Observer velocity-injection gain [N·m/rad].
    """

    K_cp: float = 5.8
    K_cd: float = 0.03
    K_ci: float = 1.0
    K_od: float = 500.0
    K_op: float = 5.8


@dataclass(frozen=True)
class ForceGains:
    """The contact-force controller's gains (eq. 26; the paper prints none).

    Attributes:
        K_fp: Proportional gain (torque-space force error to torque) [-].
        K_fd: Damping gain on the velocity estimate [N·m·s/rad].
        K_fi: Integral gain [1/s].
        K_hold: ``joint_torque`` mode: stiffness holding the pose across the
            force direction [N·m/rad].
    """

    K_fp: float = 0.3
    K_fd: float = 0.01
    K_fi: float = 3.0
    K_hold: float = 2.0


#: the paper's Table II
TABLE_II = TableIIGains()
#: the contact-force controller's defaults (ours)
FORCE_GAINS = ForceGains()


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
