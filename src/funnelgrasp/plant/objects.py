"""Objects the finger touches, external disturbances, and how they are packed.

The object is *unknown* to the controllers: they only ever see the measured
contact force (:mod:`funnelgrasp.plant.sensors`) and the noisy joint angles.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.plant import kernel
from funnelgrasp.plant.params import (
    FingerParams,
    check_finite,
    check_nonnegative,
    check_positive,
)

__all__ = ["DiskObject", "Disturbance", "pack_plant_params"]


def _check_pair(name: str, value: Any, unit: str) -> tuple[float, float]:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (2,):
        raise ValueError(f"{name} must have shape (2,) [{unit}], got {value!r}")
    return (
        check_finite(f"{name}[0]", array[0], unit),
        check_finite(f"{name}[1]", array[1], unit),
    )


@dataclass(frozen=True)
class DiskObject:
    """A rigid disk in the finger's plane with a compliant contact.

    The finger's two links are capsules of radius ``pad_radius`` around their
    centre lines; each touches the disk at the point of the link closest to the
    disk's centre. The normal force is Hunt–Crossley,
    ``F_n = max(0, k δⁿ (1 + λ δ̇))`` on the penetration ``δ``: it is zero at
    first touch (continuous) and never pulls. Friction is regularised Coulomb,
    ``F_t = −μ F_n z / sqrt(1 + z²)``, ``z = v_t / v_ε``, on the sliding speed ``v_t``
    of the pad surface (an algebraic sigmoid: as smooth as ``tanh``, cheaper).

    A disk with finite ``mass`` sits on a slide through ``center`` along
    ``slide_direction`` with a spring and a damper (a movable object for
    manipulation); ``mass = inf`` fixes it.

    Attributes:
        center: Disk centre at rest, palm frame [m].
        radius: Disk radius [m].
        pad_radius: Half-thickness of the finger's links (the pad) [m].
        contact_stiffness: Hunt–Crossley ``k`` [N/mⁿ].
        contact_damping: Hunt–Crossley ``λ`` [s/m].
        contact_exponent: Hunt–Crossley ``n`` [-], at least 1 (1.5 is Hertz).
        friction: Coulomb coefficient ``μ`` [-].
        friction_velocity: Regularisation speed ``v_ε`` [m/s].
        mass: Mass on the slide [kg]; ``inf`` for a fixed object.
        slide_direction: Direction of the slide (normalised on construction) [-].
        slide_stiffness: Slide spring [N/m].
        slide_damping: Slide damper [N·s/m].
    """

    center: tuple[float, float] = (-0.02, 0.175)
    radius: float = 0.025
    pad_radius: float = 0.005
    contact_stiffness: float = 2.0e4
    contact_damping: float = 5.0
    contact_exponent: float = 1.5
    friction: float = 0.5
    friction_velocity: float = 1e-3
    mass: float = math.inf
    slide_direction: tuple[float, float] = (1.0, 0.0)
    slide_stiffness: float = 20.0
    slide_damping: float = 2.0

    def __post_init__(self) -> None:
        """Validate the fields and normalise ``slide_direction``."""
        object.__setattr__(self, "center", _check_pair("center", self.center, "m"))
        for name, unit in (
            ("radius", "m"),
            ("contact_stiffness", "N/m^n"),
            ("friction_velocity", "m/s"),
        ):
            object.__setattr__(
                self, name, check_positive(name, getattr(self, name), unit)
            )
        for name, unit in (
            ("pad_radius", "m"),
            ("contact_damping", "s/m"),
            ("friction", "-"),
            ("slide_stiffness", "N/m"),
            ("slide_damping", "N·s/m"),
        ):
            object.__setattr__(
                self, name, check_nonnegative(name, getattr(self, name), unit)
            )
        exponent = check_finite("contact_exponent", self.contact_exponent, "-")
        if exponent < 1.0:
            raise ValueError(
                f"contact_exponent must be in [1, inf) [-], got {self.contact_exponent!r}"
            )
        object.__setattr__(self, "contact_exponent", exponent)
        mass = float(self.mass)
        if not (mass > 0.0):  # inf is allowed: a fixed object
            raise ValueError(f"mass must be in (0, inf] [kg], got {self.mass!r}")
        object.__setattr__(self, "mass", mass)
        direction = _check_pair("slide_direction", self.slide_direction, "-")
        norm = math.hypot(*direction)
        if norm == 0.0:
            raise ValueError(
                f"slide_direction must be a non-zero vector [-], got {self.slide_direction!r}"
            )
        object.__setattr__(
            self, "slide_direction", (direction[0] / norm, direction[1] / norm)
        )

    @property
    def movable(self) -> bool:
        """Whether the disk moves on its slide (finite mass)."""
        return math.isfinite(self.mass)

    def to_dict(self) -> dict[str, Any]:
        """Fields as a JSON-ready ``dict`` (``mass = inf`` becomes ``None``)."""
        data = dataclasses.asdict(self)
        data["center"] = list(self.center)
        data["slide_direction"] = list(self.slide_direction)
        data["mass"] = self.mass if self.movable else None
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DiskObject:
        """Inverse of :meth:`to_dict`."""
        data = dict(data)
        if data.get("mass", 0.0) is None:
            data["mass"] = math.inf
        for key in ("center", "slide_direction"):
            if key in data:
                data[key] = tuple(data[key])
        return cls(**data)


@dataclass(frozen=True)
class Disturbance:
    """Unknown disturbance forces ``F_e`` on the links, entering as ``τ_e = J_eᵀ F_e``.

    ``F_e(t) = offset + amplitude · sin(frequency · t + phase)`` for ``t ≥ start``
    and zero before: a constant (``amplitude = 0``), a step (``start > 0``) or a
    time-varying push. The forces are perpendicular to the links at distances
    ``b_p``, ``b_d`` from their joints (the paper's ``J_e``, eq. 2), positive in
    the direction of flexion.

    Attributes:
        offset: Constant part ``[F_ep, F_ed]`` [N].
        amplitude: Sinusoid amplitude per link [N].
        frequency: Angular frequency [rad/s].
        phase: Phase [rad].
        start: Onset time [s].
        b_p: Proximal application distance [m]; ``None`` means ``l_p``.
        b_d: Distal application distance [m]; ``None`` means ``l_d``.
    """

    offset: tuple[float, float] = (0.0, 0.0)
    amplitude: tuple[float, float] = (0.0, 0.0)
    frequency: float = 0.0
    phase: float = 0.0
    start: float = 0.0
    b_p: float | None = None
    b_d: float | None = None

    def __post_init__(self) -> None:
        """Validate the fields."""
        object.__setattr__(self, "offset", _check_pair("offset", self.offset, "N"))
        object.__setattr__(
            self, "amplitude", _check_pair("amplitude", self.amplitude, "N")
        )
        object.__setattr__(
            self, "frequency", check_finite("frequency", self.frequency, "rad/s")
        )
        object.__setattr__(self, "phase", check_finite("phase", self.phase, "rad"))
        object.__setattr__(self, "start", check_finite("start", self.start, "s"))
        for name in ("b_p", "b_d"):
            if getattr(self, name) is not None:
                object.__setattr__(
                    self, name, check_nonnegative(name, getattr(self, name), "m")
                )

    def force(self, t: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """``F_e(t)`` [N], shape ``(..., 2)``."""
        t = np.asarray(t, dtype=np.float64)[..., None]
        value = np.asarray(self.offset) + np.asarray(self.amplitude) * np.sin(
            self.frequency * t + self.phase
        )
        return np.where(t >= self.start, value, 0.0)

    def to_dict(self) -> dict[str, Any]:
        """Fields as a JSON-ready ``dict``."""
        data = dataclasses.asdict(self)
        data["offset"], data["amplitude"] = list(self.offset), list(self.amplitude)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Disturbance:
        """Inverse of :meth:`to_dict`."""
        data = dict(data)
        for key in ("offset", "amplitude"):
            if key in data:
                data[key] = tuple(data[key])
        return cls(**data)


def pack_plant_params(
    params: FingerParams | None = None,
    obj: DiskObject | None = None,
    disturbance: Disturbance | None = None,
) -> npt.NDArray[np.float64]:
    """Pack finger, object and disturbance into the kernel's parameter row.

    Args:
        params: Finger parameters; Table II if ``None``.
        obj: The object; ``None`` for the finger alone.
        disturbance: Disturbance forces; ``None`` for none.

    Returns:
        A float64 vector of length :data:`funnelgrasp.plant.kernel.N_PARAMS`.
        Stack rows to give each sample of a batch its own plant.
    """
    params = params if params is not None else FingerParams()
    row = np.zeros(kernel.N_PARAMS)
    row[: kernel.N_FINGER_PARAMS] = params.to_array()
    if obj is not None:
        row[kernel.P_HAS_OBJECT] = 1.0
        row[kernel.P_CENTER_X], row[kernel.P_CENTER_Y] = obj.center
        row[kernel.P_RADIUS] = obj.radius
        row[kernel.P_PAD_RADIUS] = obj.pad_radius
        row[kernel.P_CONTACT_STIFFNESS] = obj.contact_stiffness
        row[kernel.P_CONTACT_DAMPING] = obj.contact_damping
        row[kernel.P_CONTACT_EXPONENT] = obj.contact_exponent
        row[kernel.P_FRICTION] = obj.friction
        row[kernel.P_FRICTION_VELOCITY] = obj.friction_velocity
        row[kernel.P_INVERSE_MASS] = 1.0 / obj.mass  # 0 for a fixed object
        row[kernel.P_SLIDE_X], row[kernel.P_SLIDE_Y] = obj.slide_direction
        row[kernel.P_SLIDE_STIFFNESS] = obj.slide_stiffness
        row[kernel.P_SLIDE_DAMPING] = obj.slide_damping
    disturbance = disturbance if disturbance is not None else Disturbance()
    for name, value, length in (
        ("b_p", disturbance.b_p, params.l_p),
        ("b_d", disturbance.b_d, params.l_d),
    ):
        if value is not None and value > length:
            raise ValueError(
                f"disturbance {name} must be in [0, {length}] m (on the link), got {value!r}"
            )
    row[kernel.P_DIST_OFFSET_P], row[kernel.P_DIST_OFFSET_D] = disturbance.offset
    row[kernel.P_DIST_AMPLITUDE_P], row[kernel.P_DIST_AMPLITUDE_D] = (
        disturbance.amplitude
    )
    row[kernel.P_DIST_FREQUENCY] = disturbance.frequency
    row[kernel.P_DIST_PHASE] = disturbance.phase
    row[kernel.P_DIST_START] = disturbance.start
    row[kernel.P_DIST_B_P] = params.l_p if disturbance.b_p is None else disturbance.b_p
    row[kernel.P_DIST_B_D] = params.l_d if disturbance.b_d is None else disturbance.b_d
    return row
