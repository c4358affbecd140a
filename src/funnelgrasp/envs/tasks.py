"""The tasks of a grasp: constants, the unknown object's ranges, starting states.

Everything an episode draws comes from the env's ``np_random`` through
:func:`sample_episode`; the numbers below are the documented ranges and limits
(they appear in the env's docstring).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.plant import DiskObject, FingerModel, FingerParams, FingerPlant
from funnelgrasp.plant.params import check_positive
from funnelgrasp.plant.system import contact_state

__all__ = [
    "PHASES",
    "TASKS",
    "Episode",
    "ObjectRanges",
    "TaskLimits",
    "nominal_object",
    "pose_pressing",
    "sample_episode",
]

#: Task names, in the order of a grasp ("free" is the finger alone).
TASKS = ("free", "approach", "stabilize", "manipulate", "full")
#: Phase names; the observation holds them one-hot.
PHASES = ("approach", "stabilize", "manipulate")
#: The phase each single-phase task runs (``None``: no phase).
TASK_PHASE = {"free": None, "approach": 0, "stabilize": 1, "manipulate": 2, "full": 0}
#: The slide of a movable object: the fingertip pushes it along -x (the palm's
#: length), and its spring pulls it back.
SLIDE_DIRECTION = (-1.0, 0.0)


_LIMIT_UNITS = {
    "tension_max": "N", "joint_torque_max": "N·m", "safety_force": "N", "impact_bound": "N",
    "touch_force": "N", "force_tolerance": "N", "position_tolerance": "m", "dwell": "s",
    "lost_contact_time": "s", "approach_dwell": "s",
}  # fmt: skip


@dataclass(frozen=True)
class TaskLimits:
    """Bounds, thresholds and timings shared by the tasks.

    Attributes:
        tension_max: Largest tendon tension ``F_max`` [N].
        joint_torque_max: Largest joint torque in ``joint_torque`` mode [N·m].
        joint_limits: ``((q_p_min, q_p_max), (q_d_min, q_d_max))`` [rad]; leaving
            them ends the episode as a failure.
        safety_force: A true contact force above it ends the episode [N].
        impact_bound: ``approach``: the peak force at touch must stay below [N].
        touch_force: A true force above it counts as contact [N].
        force_tolerance: ``stabilize``: ``|F − F_ref| ≤ max(this, 10 % F_ref)`` [N].
        position_tolerance: ``manipulate``: ``|s − s*|`` below it [m].
        force_band: ``manipulate``: the contact force must stay in it [N].
        dwell: How long a success condition must hold [s].
        lost_contact_time: ``manipulate``: losing contact this long fails [s].
        approach_dwell: ``approach``: how long the touch must last [s].
    """

    tension_max: float = 10.0
    joint_torque_max: float = 0.2
    joint_limits: tuple[tuple[float, float], tuple[float, float]] = (
        (-0.6, 2.6),
        (-0.6, 2.6),
    )
    safety_force: float = 5.0
    impact_bound: float = 1.0
    touch_force: float = 0.05
    force_tolerance: float = 0.05
    position_tolerance: float = 2e-3
    force_band: tuple[float, float] = (0.05, 3.0)
    dwell: float = 0.2
    lost_contact_time: float = 0.1
    approach_dwell: float = 0.05

    def __post_init__(self) -> None:
        """Check every bound is finite and ordered and every threshold positive."""
        for name in (
            "tension_max",
            "joint_torque_max",
            "safety_force",
            "impact_bound",
            "touch_force",
            "force_tolerance",
            "position_tolerance",
            "dwell",
            "lost_contact_time",
            "approach_dwell",
        ):
            check_positive(name, getattr(self, name), _LIMIT_UNITS[name])
        for name, pair in (
            ("joint_limits[0]", self.joint_limits[0]),
            ("joint_limits[1]", self.joint_limits[1]),
            ("force_band", self.force_band),
        ):
            low, high = (float(v) for v in pair)
            if not (math.isfinite(low) and math.isfinite(high) and low < high):
                raise ValueError(
                    f"{name} must be a finite (low, high) with low < high, got {pair!r}"
                )


@dataclass(frozen=True)
class ObjectRanges:
    """Uniform ranges the unknown object is drawn from at reset.

    The object's position is drawn through where it meets the finger: the
    tendon tension at which the fingertip would first touch it on its closing
    path (``approach``, ``full``) or the tension of the grasp pose the episode
    starts in (``stabilize``, ``manipulate``), and an angle that turns the
    approach direction.

    Attributes:
        touch_tension: Tension of the touching pose [N].
        approach_angle: Turn of the contact normal from the closing direction [rad].
        radius: Disk radius [m].
        contact_stiffness: Hunt–Crossley ``k`` [N/m^1.5].
        contact_damping: Hunt–Crossley ``λ`` [s/m].
        friction: Coulomb coefficient [-].
        mass: Mass of a movable object [kg].
        slide_stiffness: Its slide spring [N/m].
        slide_damping: Its slide damper [N·s/m].
        movable_probability: Chance the object is movable in ``approach`` and
            ``stabilize`` (always movable in ``manipulate`` and ``full``).
        initial_force: ``stabilize``/``manipulate``: contact force at the start [N].
        force_reference: Reference contact force ``F_ref`` [N].
        target: Manipulation target: displacement along the slide ``s*`` [m].
    """

    touch_tension: tuple[float, float] = (1.0, 2.0)
    approach_angle: tuple[float, float] = (-0.3, 0.3)
    radius: tuple[float, float] = (0.015, 0.03)
    contact_stiffness: tuple[float, float] = (1e4, 5e4)
    contact_damping: tuple[float, float] = (0.2, 2.0)
    friction: tuple[float, float] = (0.3, 1.0)
    mass: tuple[float, float] = (0.02, 0.1)
    slide_stiffness: tuple[float, float] = (20.0, 50.0)
    slide_damping: tuple[float, float] = (1.0, 5.0)
    movable_probability: float = 0.0
    initial_force: tuple[float, float] = (0.05, 0.3)
    force_reference: tuple[float, float] = (0.1, 0.6)
    target: tuple[float, float] = (0.003, 0.012)

    def __post_init__(self) -> None:
        """Check every range is finite and ordered."""
        for name, value in self.__dict__.items():
            if name == "movable_probability":
                if not 0.0 <= value <= 1.0:
                    raise ValueError(
                        f"movable_probability must be in [0, 1], got {value!r}"
                    )
                continue
            low, high = value
            if not (math.isfinite(low) and math.isfinite(high) and low <= high):
                raise ValueError(
                    f"{name} must be a finite (low, high) with low <= high, got {value!r}"
                )

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready ``dict``."""
        return {
            k: list(v) if isinstance(v, tuple) else v for k, v in self.__dict__.items()
        }


@dataclass
class Episode:
    """What one episode starts from (drawn by :func:`sample_episode`)."""

    q: npt.NDArray[np.float64]
    qdot: npt.NDArray[np.float64]
    obj: DiskObject | None
    force_reference: float = 0.0
    target: float = 0.0
    initial_force: float = 0.0
    noise_key: int = 0
    sine_phase: float = 0.0


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(bounds[0], bounds[1]))


def closing_direction(model: FingerModel, tension: float) -> npt.NDArray[np.float64]:
    """Unit direction the fingertip moves as the tendon tension grows, at ``tension``."""
    q = model.static_equilibrium(tension)
    dq = model.tendon_jacobian() / model.params.stiffness  # dq*/dF_a
    velocity = model.fingertip_jacobian(q) @ dq
    return velocity / np.linalg.norm(velocity)


def _material(
    pick: Callable[[tuple[float, float]], float], ranges: ObjectRanges, movable: bool
) -> dict:
    """The object's material, each quantity ``pick(range)`` (a draw or the midpoint)."""
    material = {
        "radius": pick(ranges.radius),
        "contact_stiffness": pick(ranges.contact_stiffness),
        "contact_damping": pick(ranges.contact_damping),
        "friction": pick(ranges.friction),
        "slide_direction": SLIDE_DIRECTION,
    }
    if movable:
        material.update(
            mass=pick(ranges.mass),
            slide_stiffness=pick(ranges.slide_stiffness),
            slide_damping=pick(ranges.slide_damping),
        )
    return material


def _draw_material(
    rng: np.random.Generator, ranges: ObjectRanges, movable: bool
) -> dict:
    return _material(lambda bounds: _uniform(rng, bounds), ranges, movable)


def _middle(bounds: tuple[float, float]) -> float:
    return 0.5 * (bounds[0] + bounds[1])


def _place_touching(
    model: FingerModel, tension: float, angle: float, material: dict, penetration: float
) -> DiskObject:
    """A disk touching the fingertip at the rest pose under ``tension`` [N].

    The contact normal is the closing direction turned by ``angle`` [rad]; the
    disk is pressed in by ``penetration`` [m].
    """
    direction = closing_direction(model, tension)
    c, s = math.cos(angle), math.sin(angle)
    normal = np.array(
        [c * direction[0] - s * direction[1], s * direction[0] + c * direction[1]]
    )
    obj = DiskObject(center=(0.0, 0.0), **material)
    distance = obj.radius + obj.pad_radius - penetration
    center = (
        model.fingertip_position(model.static_equilibrium(tension)) + distance * normal
    )
    return replace(obj, center=(float(center[0]), float(center[1])))


def nominal_object(
    params: FingerParams | None = None,
    ranges: ObjectRanges | None = None,
    movable: bool = False,
) -> DiskObject:
    """The object in the middle of ``ranges``: every drawn quantity at its range's midpoint.

    It touches the fingertip on its closing path (no penetration) at the middle
    touch tension and the middle approach angle. A fixed disk unless ``movable``.
    """
    params = params if params is not None else FingerParams()
    ranges = ranges if ranges is not None else ObjectRanges()
    return _place_touching(
        FingerModel(params),
        _middle(ranges.touch_tension),
        _middle(ranges.approach_angle),
        _material(_middle, ranges, movable),
        penetration=0.0,
    )


def pose_pressing(
    params: FingerParams, obj: DiskObject, force: float, tension_max: float
) -> npt.NDArray[np.float64]:
    """A rest pose on the tendon's path ``q_rest + K⁻¹ J_aᵀ F_a`` touching ``obj`` with ``force``.

    Finds the smallest tension at which the rest pose presses on the disk with
    the Hunt–Crossley force ``force`` [N] (penetration ``(force / k)^(1/n)``).

    Raises:
        ValueError: If no tension in ``[0, tension_max]`` makes the finger touch
            the object (it lies off the finger's closing path).
    """
    model = FingerModel(params)
    plant = FingerPlant(params, obj)
    wanted = (force / obj.contact_stiffness) ** (1.0 / obj.contact_exponent)

    def depth(tension: float) -> float:
        q = model.static_equilibrium(tension)
        return (
            float(contact_state(plant, np.r_[q, 0.0, 0.0, 0.0, 0.0]).penetration.max())
            - wanted
        )

    grid = np.linspace(0.0, tension_max, 201)
    depths = np.array([depth(t) for t in grid])
    if depths[0] >= 0.0:
        raise ValueError(
            "reset option 'object' overlaps the finger at its rest pose; give 'q' too"
        )
    above = np.flatnonzero(depths >= 0.0)
    if above.size == 0:
        raise ValueError(
            "reset option 'object' is off the finger's closing path: no tension in "
            f"[0, {tension_max}] N makes the finger touch it; give 'q' too"
        )
    low, high = grid[above[0] - 1], grid[above[0]]
    for _ in range(60):  # bisection on the penetration
        middle = 0.5 * (low + high)
        low, high = (middle, high) if depth(middle) < 0.0 else (low, middle)
    return model.static_equilibrium(high)


def sample_episode(
    task: str,
    params: FingerParams,
    ranges: ObjectRanges,
    rng: np.random.Generator,
    limits: TaskLimits,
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
        q = params.q_rest + rng.uniform(-0.2, 0.2, 2)
        obj = None
    elif task in ("approach", "full"):
        q = params.q_rest + rng.uniform(-0.1, 0.1, 2)
        for _ in range(20):  # redraw the rare object that overlaps the open finger
            obj = _place_touching(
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
        obj = _place_touching(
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
        noise_key=int(rng.integers(0, 2**63 - 1)),
        sine_phase=float(rng.uniform(0.0, 2 * math.pi)),
    )
