"""The record of a simulation, saved and loaded as ``.npz`` with JSON metadata."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.results import replacing

__all__ = ["SimulationResult"]

Array = npt.NDArray[np.float64]

_ARRAY_FIELDS = (
    "time",
    "states",
    "inputs",
    "actions",
    "measured_q",
    "contact_force",
    "proximal_contact_force",
    "measured_contact_force",
    "diverged",
    "divergence_time",
)


@dataclass
class SimulationResult:
    """A simulated response (in the spirit of python-control's ``TimeResponseData``).

    Arrays are time-major. For a batch of ``N`` runs the second axis is the
    sample; for a single run (an unbatched initial state) it is dropped.
    Samples are recorded at the controller's sampling instants; the inputs,
    actions and internals of row ``k`` are what the controller chose at
    ``t_k`` and held until ``t_{k+1}``, so their last row is NaN.

    Attributes:
        time: Sample times ``(T,)`` [s].
        states: Plant states ``(T, [N,] 6)``: ``q`` [rad], ``q̇`` [rad/s], object
            slide displacement [m] and speed [m/s].
        inputs: Plant inputs ``(T, [N,] 5)``: ``[F_a, τ_p, τ_d, F_x, F_y]``.
        actions: The controller's outputs ``(T, [N,] k)`` in its action mode.
        measured_q: Joint angles the controller saw ``(T, [N,] 2)`` [rad].
        contact_force: True normal contact force on the distal link (the
            fingertip) ``(T, [N])`` [N].
        proximal_contact_force: True normal force on the proximal link [N].
        measured_contact_force: The force sensor's reading ``(T, [N])`` [N].
        internals: Controller internals by name, each ``(T, [N,] ...)``.
        diverged: Whether each run diverged ``([N])``; after divergence a run's
            records are NaN (flagged here, never silent).
        divergence_time: End of the control period in which each run diverged
            [s], NaN if it did not.
        success: No run diverged.
        message: What happened, in words.
        config: Everything needed to rerun it (plant, rates, noise, seed).
    """

    time: Array
    states: Array
    inputs: Array
    actions: Array
    measured_q: Array
    contact_force: Array
    proximal_contact_force: Array
    measured_contact_force: Array
    diverged: npt.NDArray[np.bool_]
    divergence_time: Array
    success: bool
    message: str
    internals: dict[str, Array] = field(default_factory=dict)
    config: dict[str, Any] = field(default_factory=dict)

    @property
    def q(self) -> Array:
        """Joint angles ``(T, [N,] 2)`` [rad]."""
        return self.states[..., 0:2]

    @property
    def qdot(self) -> Array:
        """Joint velocities ``(T, [N,] 2)`` [rad/s]."""
        return self.states[..., 2:4]

    @property
    def object_position(self) -> Array:
        """Object displacement along its slide ``(T, [N])`` [m]."""
        return self.states[..., 4]

    def save(self, path: str | Path) -> Path:
        """Write to ``path`` (``.npz``); the metadata go in as JSON.

        Returns:
            The path written.
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {name: np.asarray(getattr(self, name)) for name in _ARRAY_FIELDS}
        arrays.update(
            {f"internals/{k}": np.asarray(v) for k, v in self.internals.items()}
        )
        metadata = {
            "success": self.success,
            "message": self.message,
            "config": self.config,
        }
        with replacing(path) as temporary:
            np.savez_compressed(
                temporary, metadata=np.array(json.dumps(metadata)), **arrays
            )
        return path

    @classmethod
    def load(cls, path: str | Path) -> SimulationResult:
        """Read a result written by :meth:`save`."""
        with np.load(Path(path), allow_pickle=False) as data:
            metadata = json.loads(str(data["metadata"]))
            arrays = {name: data[name] for name in _ARRAY_FIELDS}
            internals = {
                key.split("/", 1)[1]: data[key]
                for key in data.files
                if key.startswith("internals/")
            }
        arrays["diverged"] = arrays["diverged"].astype(bool)
        return cls(**arrays, internals=internals, **metadata)
