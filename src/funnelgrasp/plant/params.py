"""Physical parameters of the two-link tendon-driven finger (the paper's Table I/II)."""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.checks import check_finite, check_nonnegative, check_positive

__all__ = ["FingerParams"]


#: Field name -> (kind of check, unit). Order is the kernel's packing order.
_FIELD_RULES: dict[str, tuple[str, str]] = {
    "l_p": ("positive", "m"),
    "l_d": ("positive", "m"),
    "r_p": ("positive", "m"),
    "r_d": ("positive", "m"),
    "m_p": ("positive", "kg"),
    "m_d": ("positive", "kg"),
    "k_p": ("positive", "N·m/rad"),
    "k_d": ("positive", "N·m/rad"),
    "q_p0": ("finite", "rad"),
    "q_d0": ("finite", "rad"),
    "d_p": ("nonnegative", "N·m·s/rad"),
    "d_d": ("nonnegative", "N·m·s/rad"),
}

#: [unit] the scale of a finger: positive fields and damping must lie within
#: it. Far outside, the model's terms underflow to zero or overflow (a
#: 1e-36 m link divides by zero in the kernel), which no check of sign catches.
_SCALE: dict[str, tuple[float, float]] = {
    "m": (1e-4, 10.0),
    "kg": (1e-9, 1e3),
    "N·m/rad": (1e-6, 1e4),
    "N·m·s/rad": (0.0, 1e4),
}

_CHECKS = {
    "positive": check_positive,
    "nonnegative": check_nonnegative,
    "finite": check_finite,
}


@dataclass(frozen=True)
class FingerParams:
    """Physical parameters of the under-actuated finger.

    Defaults are the paper's Table II; the paper gives no joint damping, so
    ``d_p = d_d = 5e-3`` is ours (docs/paper-deviations.md §3). Links are uniform rods, so each
    centre of mass sits at half the link length and ``I = m l² / 12``.

    Attributes:
        l_p: Proximal link length [m].
        l_d: Distal link length [m].
        r_p: Proximal joint pulley radius [m].
        r_d: Distal joint pulley radius [m].
        m_p: Proximal link mass [kg].
        m_d: Distal link mass [kg].
        k_p: Proximal joint spring stiffness [N·m/rad].
        k_d: Distal joint spring stiffness [N·m/rad].
        q_p0: Proximal spring rest angle [rad] (not an initial state).
        q_d0: Distal spring rest angle [rad] (not an initial state).
        d_p: Proximal joint viscous damping [N·m·s/rad].
        d_d: Distal joint viscous damping [N·m·s/rad].

    Raises:
        ValueError: On construction, if a field is out of its range; the message
            names the field, the range with its unit, and the value received.
            Lengths must lie in [1e-4, 10] m, masses in [1e-9, 1e3] kg,
            stiffnesses in [1e-6, 1e4] N·m/rad and damping in [0, 1e4]
            N·m·s/rad (beyond, the model's terms underflow or overflow).

    Example:
        >>> from dataclasses import replace
        >>> params = replace(FingerParams(), d_p=0.0, d_d=0.0)
        >>> FingerParams.from_dict(params.to_dict()) == params
        True
    """

    l_p: float = 0.1
    l_d: float = 0.1
    r_p: float = 0.02
    r_d: float = 0.012
    m_p: float = 0.02
    m_d: float = 0.02
    k_p: float = 0.043
    k_d: float = 0.185
    q_p0: float = math.pi / 10
    q_d0: float = math.pi / 3
    d_p: float = 5e-3
    d_d: float = 5e-3

    def __post_init__(self) -> None:
        """Validate every field and store it as a plain float."""
        for name, (kind, unit) in _FIELD_RULES.items():
            value = _CHECKS[kind](name, getattr(self, name), unit)
            low, high = _SCALE.get(unit, (-math.inf, math.inf))
            if not low <= value <= high:
                raise ValueError(
                    f"{name} must be in [{low:g}, {high:g}] [{unit}] (the scale of a "
                    f"finger), got {getattr(self, name)!r}"
                )
            object.__setattr__(self, name, value)

    @property
    def q_rest(self) -> npt.NDArray[np.float64]:
        """Spring rest angles ``[q_p0, q_d0]`` [rad]."""
        return np.array([self.q_p0, self.q_d0])

    @property
    def stiffness(self) -> npt.NDArray[np.float64]:
        """Diagonal of the joint stiffness matrix ``K`` [N·m/rad]."""
        return np.array([self.k_p, self.k_d])

    @property
    def damping(self) -> npt.NDArray[np.float64]:
        """Diagonal of the joint damping matrix ``D`` [N·m·s/rad]."""
        return np.array([self.d_p, self.d_d])

    @property
    def tendon_jacobian(self) -> npt.NDArray[np.float64]:
        """Tendon Jacobian ``J_a = [r_p, r_d]`` [m/rad] (eq. 1)."""
        return np.array([self.r_p, self.r_d])

    def to_array(self) -> npt.NDArray[np.float64]:
        """Fields as a float64 vector in declaration order (the kernel's layout)."""
        return np.array([getattr(self, name) for name in _FIELD_RULES])

    def to_dict(self) -> dict[str, float]:
        """Fields as a plain ``dict`` of floats."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FingerParams:
        """Build from a mapping of field names; unknown keys raise ``TypeError``.

        Raises:
            TypeError: If ``data`` holds a key that is not a field.
            ValueError: If a value is out of its range.
        """
        unknown = set(data) - set(_FIELD_RULES)
        if unknown:
            # Python's own wording, as FingerParams(**data) would say it
            raise TypeError(
                "FingerParams.__init__() got an unexpected keyword argument "
                f"{sorted(unknown)[0]!r}; expected some of {sorted(_FIELD_RULES)}"
            )
        return cls(**data)

    def to_json(self) -> str:
        """Serialise to a JSON object string."""
        return json.dumps(self.to_dict())

    @classmethod
    def from_json(cls, text: str) -> FingerParams:
        """Parse the output of :meth:`to_json`."""
        return cls.from_dict(json.loads(text))
