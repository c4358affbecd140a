"""Drawing an episode: the unknown object, the start state and the references.

Everything an episode draws comes from the env's ``np_random`` through
:func:`sample_episode`, from the ranges that :mod:`funnelgrasp.tasks` defines.
The order of the draws is part of the env's behaviour (the same seed gives the
same episode): change it only with a new env version.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from funnelgrasp.plant import DiskObject, FingerModel, FingerParams, FingerPlant
from funnelgrasp.plant.sensors import NoiseStream
from funnelgrasp.plant.system import contact_state
from funnelgrasp.tasks import ObjectRanges, object_material, place_touching

__all__ = ["START_SPREAD", "Episode", "sample_episode"]

#: [rad] how far each joint's start is drawn from the rest pose, uniformly,
#: in the tasks that start at rest (the others start in a grasp pose)
START_SPREAD = {"free": 0.2, "approach": 0.1, "full": 0.1}


@dataclass
class Episode:
    """What one episode starts from (drawn by :func:`sample_episode`).

    Attributes:
        q: Start pose [rad].
        qdot: Start velocity [rad/s].
        obj: The unknown object (``None`` in ``free``).
        noise: The episode's measurement-noise stream.
        force_reference: ``F_ref`` [N] (0 where the task has none).
        target: ``s*`` [m] (0 where the task has none).
        initial_force: ``stabilize``/``manipulate``: the contact force of the
            start pose [N].
    """

    q: npt.NDArray[np.float64]
    qdot: npt.NDArray[np.float64]
    obj: DiskObject | None
    noise: NoiseStream
    force_reference: float = 0.0
    target: float = 0.0
    initial_force: float = 0.0


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(bounds[0], bounds[1]))


def _draw_material(
    rng: np.random.Generator, ranges: ObjectRanges, movable: bool
) -> dict:
    return object_material(lambda bounds: _uniform(rng, bounds), ranges, movable)


def sample_episode(
    task: str,
    params: FingerParams,
    ranges: ObjectRanges,
    rng: np.random.Generator,
) -> Episode:
    """Draw the starting state, the unknown object and the task's references."""
    model = FingerModel(params)
    movable = (
        task in ("manipulate", "full") or rng.uniform() < ranges.movable_probability
    )
    episode_force_ref = _uniform(rng, ranges.force_reference)
    target = _uniform(rng, ranges.target)
    force = _uniform(rng, ranges.initial_force)
    if task == "free":
        q = params.q_rest + rng.uniform(-START_SPREAD[task], START_SPREAD[task], 2)
        obj = None
    elif task in ("approach", "full"):
        q = params.q_rest + rng.uniform(-START_SPREAD[task], START_SPREAD[task], 2)
        for _ in range(20):  # redraw the rare object that overlaps the open finger
            obj = place_touching(
                model,
                _uniform(rng, ranges.touch_tension),
                _uniform(rng, ranges.approach_angle),
                _draw_material(rng, ranges, movable),
                penetration=0.0,
            )
            if (
                contact_state(
                    FingerPlant(params, obj), np.r_[q, 0, 0, 0, 0]
                ).penetration.max()
                < -2e-3
            ):
                break
    else:  # stabilize, manipulate: start in contact, in a grasp pose
        tension = _uniform(rng, ranges.touch_tension)
        q = model.static_equilibrium(tension)
        material = _draw_material(rng, ranges, movable)
        penetration = (force / material["contact_stiffness"]) ** (1 / 1.5)
        obj = place_touching(
            model, tension, _uniform(rng, ranges.approach_angle), material, penetration
        )
    return Episode(
        q=np.asarray(q, dtype=np.float64),
        qdot=np.zeros(2),
        obj=obj,
        force_reference=episode_force_ref
        if task in ("stabilize", "manipulate", "full")
        else 0.0,
        target=target if task in ("manipulate", "full") else 0.0,
        initial_force=force,
        noise=NoiseStream.draw(rng),
    )
