"""The simulated physical system: the finger, the object it may touch, disturbances."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from funnelgrasp.plant import kernel
from funnelgrasp.plant.model import FingerModel
from funnelgrasp.plant.objects import DiskObject, Disturbance, pack_plant_params
from funnelgrasp.plant.params import FingerParams

__all__ = ["ContactState", "FingerPlant", "contact_state", "pack_plants"]


@dataclass(frozen=True)
class FingerPlant:
    """Finger parameters plus the (unknown) object and disturbance acting on it.

    Attributes:
        params: The finger's physical parameters.
        obj: The object, or ``None`` for the finger alone.
        disturbance: Disturbance forces on the links, or ``None``.
    """

    params: FingerParams = field(default_factory=FingerParams)
    obj: DiskObject | None = None
    disturbance: Disturbance | None = None

    @property
    def model(self) -> FingerModel:
        """The rigid-body model of the finger."""
        return FingerModel(self.params)

    def pack(self) -> npt.NDArray[np.float64]:
        """The kernel's parameter row (see :func:`pack_plant_params`)."""
        return pack_plant_params(self.params, self.obj, self.disturbance)

    def energy(self, x: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Total mechanical energy of finger, contact and object [J], ``x`` ``(..., 6)``.

        Finger kinetic and spring energy, the contact's elastic energy
        ``k δⁿ⁺¹ / (n + 1)`` per link, and the object's kinetic and slide-spring
        energy. Without damping, friction or input it is conserved.
        """
        x = np.asarray(x, dtype=np.float64)
        energy = self.model.energy(x[..., 0:2], x[..., 2:4])
        if self.obj is None:
            return energy
        flat = np.ascontiguousarray(x.reshape(-1, kernel.N_STATES))
        state = contact_state(self, flat)
        penetration = np.maximum(state.penetration, 0.0)
        n = self.obj.contact_exponent
        elastic = self.obj.contact_stiffness * penetration ** (n + 1) / (n + 1)
        energy = energy + elastic.sum(axis=-1).reshape(x.shape[:-1])
        if self.obj.movable:
            energy = energy + 0.5 * (
                self.obj.mass * x[..., 5] ** 2
                + self.obj.slide_stiffness * x[..., 4] ** 2
            )
        return energy

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready description."""
        return {
            "params": self.params.to_dict(),
            "obj": None if self.obj is None else self.obj.to_dict(),
            "disturbance": None
            if self.disturbance is None
            else self.disturbance.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FingerPlant:
        """Inverse of :meth:`to_dict`."""
        return cls(
            params=FingerParams.from_dict(data["params"]),
            obj=None if data.get("obj") is None else DiskObject.from_dict(data["obj"]),
            disturbance=None
            if data.get("disturbance") is None
            else Disturbance.from_dict(data["disturbance"]),
        )


def pack_plants(
    plants: FingerPlant | Sequence[FingerPlant] | npt.NDArray[np.float64],
) -> npt.NDArray[np.float64]:
    """Parameter rows ``(n, N_PARAMS)`` for one plant (``n = 1``), a sequence, or rows."""
    if isinstance(plants, FingerPlant):
        return plants.pack()[None, :]
    if isinstance(plants, np.ndarray):
        return np.ascontiguousarray(np.atleast_2d(plants), dtype=np.float64)
    rows = [plant.pack() for plant in plants]
    if not rows:
        raise ValueError(
            "plants must hold at least one FingerPlant, got an empty sequence"
        )
    return np.stack(rows)


class ContactState(NamedTuple):
    """True contact quantities per link (index 0 proximal, 1 distal).

    Attributes:
        normal_force: Normal force magnitude ``(N, 2)`` [N], never negative.
        force: World-frame force on the finger ``(N, 2, 2)`` [N] (link, xy).
        penetration: Penetration ``(N, 2)`` [m]; negative is the gap.
        distance: Contact point's distance along the link ``(N, 2)`` [m].
        moment: Moment of the friction force about each link's centre line
            ``(N, 2)`` [N·m] (friction acts on the pad surface).
    """

    normal_force: npt.NDArray[np.float64]
    force: npt.NDArray[np.float64]
    penetration: npt.NDArray[np.float64]
    distance: npt.NDArray[np.float64]
    moment: npt.NDArray[np.float64]


def contact_state(
    plants: FingerPlant | Sequence[FingerPlant] | npt.NDArray[np.float64],
    x: npt.ArrayLike,
) -> ContactState:
    """Evaluate the contact law at states ``x`` ``(N, 6)`` (one plant or ``N``, or their :func:`pack_plants` rows)."""
    x = np.ascontiguousarray(np.atleast_2d(np.asarray(x, dtype=np.float64)))
    out = np.empty((x.shape[0], kernel.N_CONTACT_OUTPUTS))
    kernel.contact_batch(x, pack_plants(plants), out)
    per_link = out.reshape(-1, 2, kernel.CONTACT_PER_LINK)
    return ContactState(
        normal_force=per_link[..., kernel.C_NORMAL],
        force=per_link[..., kernel.C_FORCE_X : kernel.C_FORCE_Y + 1],
        penetration=per_link[..., kernel.C_PENETRATION],
        distance=per_link[..., kernel.C_DISTANCE],
        moment=per_link[..., kernel.C_MOMENT],
    )
