"""The tasks of a grasp, defined once: names, phases, limits, the unknown object's ranges.

Everything here is a definition (what a task is, what it measures, where its
objects come from); drawing an episode from these ranges is the environment's
job (:mod:`funnelgrasp.envs.episodes`). The controllers, the funnels and the
supervisor read the same definitions, so that a limit or a range is typed in
one place: the numbers below are the documented ranges and limits (they appear
in the env's docstring).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.checks import (
    check_interval,
    check_positive,
    check_range,
    dataclass_from_data,
    dataclass_to_data,
)
from funnelgrasp.plant import DiskObject, FingerModel, FingerParams, FingerPlant
from funnelgrasp.plant.stability import ContactBounds, FastestMode, check_physics_dt
from funnelgrasp.plant.system import contact_state

__all__ = [
    "CONTROL_DT",
    "ENV_ID",
    "MAX_EPISODE_STEPS",
    "OBSERVATION_NAMES",
    "OBS_FORCE",
    "OBS_FORCE_REFERENCE",
    "OBS_MANIPULATING",
    "OBS_PHASE",
    "OBS_Q",
    "OBS_Q_D",
    "OBS_Q_P",
    "OBS_TARGET",
    "OBS_VELOCITY",
    "OUTSIDE_RANGES",
    "PHASES",
    "SLIDE_DIRECTION",
    "TARGET_BOUND",
    "TASKS",
    "TASK_IDS",
    "TASK_PHASE",
    "VELOCITY_NAMES",
    "ObjectRanges",
    "TaskLimits",
    "check_task_physics_dt",
    "closing_direction",
    "nominal_object",
    "object_material",
    "place_touching",
    "pose_pressing",
    "task_phases",
]

#: Phase names, in a grasp's order; the observation holds them one-hot. Each
#: phase is scored by the env's step kernel (``envs/step_kernel.py``, ``_score``).
PHASES = ("approach", "stabilize", "manipulate")
#: How a task's episodes start (:attr:`Task.start`)
STARTS = ("rest", "before_object", "pressing")
#: What a task's object is (:attr:`Task.object`)
OBJECT_KINDS = ("none", "drawn", "movable")


@dataclass(frozen=True)
class Task:
    """What a task is, as data: its phases, its object, how it starts, what it draws.

    Everything that differs between tasks reads these fields (the env's draws
    and checks, its step kernel's phases, the runner's metrics); a new task is
    one more entry of :data:`TASK_SPECS`, built of the phases the step kernel
    scores.

    Attributes:
        name: Its name (``task=`` of the env).
        phases: The phases its episodes go through, in order (each scored by
            the step kernel; the episode succeeds at the end of the last; none:
            the finger alone, no success).
        object: ``"none"`` (no object), ``"drawn"`` (movable or fixed, drawn
            with ``ObjectRanges.movable_probability``) or ``"movable"``
            (always on its slide).
        start: ``"rest"`` (near the rest pose, no object), ``"before_object"``
            (near the rest pose, the object placed where the closing finger
            meets it) or ``"pressing"`` (the grasp pose a drawn tension holds,
            pressing the object with a drawn force).
        start_spread: The spread of a start near the rest pose [rad].
    """

    name: str
    phases: tuple[str, ...]
    object: str
    start: str
    start_spread: float = 0.0

    def __post_init__(self) -> None:
        """Check the phases, the object and the start."""
        if not set(self.phases) <= set(PHASES):
            raise ValueError(f"phases must be some of {PHASES}, got {self.phases!r}")
        if self.object not in OBJECT_KINDS:
            raise ValueError(
                f"object must be one of {OBJECT_KINDS}, got {self.object!r}"
            )
        if self.start not in STARTS:
            raise ValueError(f"start must be one of {STARTS}, got {self.start!r}")
        if (self.object == "none") != (self.start == "rest"):
            raise ValueError(
                f"a task starts at rest exactly when it has no object, got object "
                f"{self.object!r} and start {self.start!r}"
            )

    @property
    def has_object(self) -> bool:
        """Whether an object is drawn."""
        return self.object != "none"

    @property
    def draws_movable(self) -> bool:
        """Whether the object's mobility is drawn (else it is always movable, or absent)."""
        return self.object == "drawn"

    @property
    def first_phase(self) -> int | None:
        """The index of its first phase in :data:`PHASES` (``None``: no phase)."""
        return PHASES.index(self.phases[0]) if self.phases else None

    @property
    def last_phase(self) -> int:
        """The index of its last phase in :data:`PHASES` (``-1``: no phase)."""
        return PHASES.index(self.phases[-1]) if self.phases else -1

    @property
    def stabilizes(self) -> bool:
        """Whether it has a stabilize phase (its steady force error is measured)."""
        return "stabilize" in self.phases

    @property
    def draws_force_reference(self) -> bool:
        """Whether it draws ``F_ref`` (its stabilization holds it, its manipulation starts at it)."""
        return self.stabilizes or self.manipulates

    @property
    def manipulates(self) -> bool:
        """Whether it moves the object to a target (it draws ``s*``)."""
        return "manipulate" in self.phases

    @property
    def starts_near_rest(self) -> bool:
        """Whether its starts are drawn around the rest pose."""
        return self.start in ("rest", "before_object")


#: every task, in the order of a grasp ("free" is the finger alone)
TASK_SPECS = {
    task.name: task
    for task in (
        Task("free", (), "none", "rest", start_spread=0.2),
        Task("approach", ("approach",), "drawn", "before_object", start_spread=0.1),
        Task("stabilize", ("stabilize",), "drawn", "pressing"),
        Task("manipulate", ("manipulate",), "movable", "pressing"),
        Task("full", PHASES, "movable", "before_object", start_spread=0.1),
    )
}
#: Task names, in the order of a grasp.
TASKS = tuple(TASK_SPECS)
#: the env's registered id, the task a keyword (``task="full"`` by default)
ENV_ID = "UnderactuatedFinger-v0"
#: one registered id per task, the task preset (the other keywords as for
#: :data:`ENV_ID`): for tools that key their settings by id
TASK_IDS = {task: f"UnderactuatedFinger{task.capitalize()}-v0" for task in TASKS}
#: The phase each task starts in (``None``: no phase).
TASK_PHASE = {name: task.first_phase for name, task in TASK_SPECS.items()}


def task_spec(task: str) -> Task:
    """The description of ``task``.

    Raises:
        ValueError: For an unknown task.
    """
    if task not in TASK_SPECS:
        raise ValueError(f"task must be one of {TASKS}, got {task!r}")
    return TASK_SPECS[task]


def task_phases(task: str) -> tuple[str, ...]:
    """The phases an episode of ``task`` goes through, in order.

    Raises:
        ValueError: For an unknown task.
    """
    return task_spec(task).phases


#: The slide of a movable object: the fingertip pushes it along -x (the palm's
#: length), and its spring pulls it back.
SLIDE_DIRECTION = (-1.0, 0.0)
#: What a controller observes, in order: the measured joint angles and fingertip
#: force, the task's references and its phase one-hot (the env's observation;
#: the true velocities are appended, :data:`VELOCITY_NAMES`, only on request).
OBSERVATION_NAMES = (
    "q_p",
    "q_d",
    "contact_force",
    "force_reference",
    "target",
    "phase_approach",
    "phase_stabilize",
    "phase_manipulate",
)
VELOCITY_NAMES = ("qdot_p", "qdot_d")
#: Columns of the observation, by name (what the env writes, what the
#: supervisor and the studies read).
OBS_Q_P, OBS_Q_D, OBS_FORCE, OBS_FORCE_REFERENCE, OBS_TARGET = (
    OBSERVATION_NAMES.index(name)
    for name in ("q_p", "q_d", "contact_force", "force_reference", "target")
)
#: the measured joint angles
OBS_Q = slice(OBS_Q_P, OBS_Q_D + 1)
#: the first of the three one-hot phase columns (approach, stabilize, manipulate)
OBS_PHASE = OBSERVATION_NAMES.index("phase_approach")
#: the phase column that says the task asks for manipulation
OBS_MANIPULATING = OBSERVATION_NAMES.index("phase_manipulate")
#: the first velocity column (``observe_velocity`` only)
OBS_VELOCITY = len(OBSERVATION_NAMES)
#: [s] the environments' default control period (the 1 kHz control rate)
CONTROL_DT = 1e-3
#: [steps] the default episode length: 5 s at the default control rate
MAX_EPISODE_STEPS = 5000
#: [m] the observation's bound on the manipulation target ``|s*|`` (the
#: targets drawn and those set at reset must lie within it)
TARGET_BOUND = 0.05


#: the scalar limits and their units (each must be positive)
_LIMIT_UNITS = {
    "tension_max": "N",
    "joint_torque_max": "N·m",
    "safety_force": "N",
    "impact_bound": "N",
    "touch_force": "N",
    "force_tolerance": "N",
    "position_tolerance": "m",
    "dwell": "s",
    "lost_contact_time": "s",
    "approach_dwell": "s",
}
#: each range's unit, the smallest value its low end and the largest its high
#: end may take (the env checks the references against its observation's
#: bounds too, which depend on its limits)
_RANGE_UNITS = {
    "touch_tension": ("N", 0.0, math.inf),
    # turned by a right angle or more, the disk would sit beside or behind the
    # closing fingertip, which could never reach it
    "approach_angle": ("rad", -0.5 * math.pi, 0.5 * math.pi),
    "radius": ("m", 1e-6, math.inf),
    "contact_stiffness": ("N/m^1.5", 1e-6, math.inf),
    "contact_damping": ("s/m", 0.0, math.inf),
    "friction": ("-", 0.0, math.inf),
    "mass": ("kg", 1e-9, math.inf),
    "slide_stiffness": ("N/m", 0.0, math.inf),
    "slide_damping": ("N·s/m", 0.0, math.inf),
    "initial_force": ("N", 0.0, math.inf),
    "force_reference": ("N", 0.0, math.inf),
    "target": ("m", -TARGET_BOUND, TARGET_BOUND),
}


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
        """Check every bound is finite and ordered, every threshold positive, and that they agree.

        Raises:
            ValueError: Naming the field (``TaskLimits.dwell``), its range with
                its unit, and the value.
        """
        for name, unit in _LIMIT_UNITS.items():
            value = check_positive(f"TaskLimits.{name}", getattr(self, name), unit)
            object.__setattr__(self, name, value)
        joints = self.joint_limits
        try:
            pairs = tuple(joints)  # type: ignore[arg-type]
        except TypeError:
            pairs = ()
        if len(pairs) != 2:
            raise ValueError(
                "TaskLimits.joint_limits must be ((q_p_min, q_p_max), (q_d_min, "
                f"q_d_max)) [rad], got {joints!r}"
            )
        object.__setattr__(
            self,
            "joint_limits",
            tuple(
                check_interval(
                    f"TaskLimits.joint_limits[{k}]", pair, "rad", strict=True
                )
                for k, pair in enumerate(pairs)
            ),
        )
        band = check_interval(
            "TaskLimits.force_band", self.force_band, "N", floor=0.0, strict=True
        )
        object.__setattr__(self, "force_band", band)
        # a touch that counts only above the impact bound (or the safety
        # limit) always fails the approach it completes
        for other in ("impact_bound", "safety_force"):
            if not self.touch_force < getattr(self, other):
                raise ValueError(
                    f"TaskLimits.touch_force must be below TaskLimits.{other} = "
                    f"{getattr(self, other):g} N (a touch would always fail), got "
                    f"{self.touch_force!r}"
                )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TaskLimits:
        """From a mapping of its fields (lists for the pairs, as JSON and YAML give them).

        Raises:
            TypeError: On a name that is not a field.
            ValueError: On a value out of its range.
        """
        return dataclass_from_data(cls, data, "limits")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready ``dict`` (:meth:`from_dict` reads it back)."""
        return dataclass_to_data(self)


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
        """Check every range is finite, ordered and physical (named with its unit).

        Raises:
            ValueError: Naming the field (``ObjectRanges.radius``), its range
                with its unit, and the value.
        """
        for name, (unit, floor, ceiling) in _RANGE_UNITS.items():
            pair = check_interval(
                f"ObjectRanges.{name}",
                getattr(self, name),
                unit,
                floor=floor,
                ceiling=ceiling,
            )
            object.__setattr__(self, name, pair)
        probability = check_range(
            "ObjectRanges.movable_probability", self.movable_probability, "-", 0.0, 1.0
        )
        object.__setattr__(self, "movable_probability", probability)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ObjectRanges:
        """From a mapping of its fields (lists for the ranges, as JSON and YAML give them).

        Raises:
            TypeError: On a name that is not a field.
            ValueError: On a range that is not finite, ordered and physical.
        """
        return dataclass_from_data(cls, data, "object_ranges")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready ``dict`` (:meth:`from_dict` reads it back)."""
        return dataclass_to_data(self)


#: Objects past the training ranges in every physical property, on one side
#: (stiffer, heavier, larger, more damped, more slippery, a stiffer slide);
#: where the object sits and the task's references stay in the training
#: ranges. The evaluations' "outside" objects, and the stiffest objects the
#: grasp's close is designed for.
OUTSIDE_RANGES = ObjectRanges(
    radius=(0.03, 0.04),
    contact_stiffness=(5e4, 1e5),
    contact_damping=(2.0, 4.0),
    friction=(0.2, 0.3),
    mass=(0.1, 0.2),
    slide_stiffness=(50.0, 80.0),
    slide_damping=(5.0, 8.0),
)


def closing_direction(model: FingerModel, tension: float) -> npt.NDArray[np.float64]:
    """Unit direction the fingertip moves as the tendon tension grows, at ``tension``."""
    q = model.static_equilibrium(tension)
    dq = model.tendon_jacobian() / model.params.stiffness  # dq*/dF_a
    velocity = model.fingertip_jacobian(q) @ dq
    return velocity / np.linalg.norm(velocity)


def object_material(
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


def check_task_physics_dt(
    physics_dt: float,
    task: str,
    params: FingerParams,
    ranges: ObjectRanges,
    limits: TaskLimits,
) -> FastestMode:
    """Refuse a ``physics_dt`` that cannot resolve the task's fastest mode.

    The mode of the finger and of the stiffest contact the task's objects can
    make: the largest stiffness and contact damping of ``ranges``, pressed to
    the safety force (which ends the episode), against the lightest object on
    the stiffest, most damped slide where the task may draw a movable one;
    over the distal joint's range (:func:`~funnelgrasp.plant.stability.fastest_mode`).

    Returns:
        The limiting mode.

    Raises:
        ValueError: If ``physics_dt`` [s] is longer than the mode allows.
    """
    contact = None
    if task != "free":
        movable = task in ("manipulate", "full") or ranges.movable_probability > 0.0
        contact = ContactBounds(
            stiffness=ranges.contact_stiffness[1],
            damping=ranges.contact_damping[1],
            # the drawn objects keep DiskObject's exponent (object_material)
            exponent=DiskObject.contact_exponent,
            force=limits.safety_force,
            mass=ranges.mass[0] if movable else math.inf,
            slide_stiffness=ranges.slide_stiffness[1] if movable else 0.0,
            slide_damping=ranges.slide_damping[1] if movable else 0.0,
        )
    try:
        return check_physics_dt(physics_dt, params, contact, limits.joint_limits[1])
    except ValueError as error:  # say which arguments set the mode
        inputs = (
            "params"
            if contact is None
            else (
                "params, object_ranges (its stiffest contact, lightest object) and "
                "limits.safety_force (the force the contact is linearised at)"
            )
        )
        raise ValueError(
            f"{error}; the mode follows from {inputs}: a shorter physics_dt, or "
            "change those"
        ) from None


def _middle(bounds: tuple[float, float]) -> float:
    return 0.5 * (bounds[0] + bounds[1])


def place_touching(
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
    return place_touching(
        FingerModel(params),
        _middle(ranges.touch_tension),
        _middle(ranges.approach_angle),
        object_material(_middle, ranges, movable),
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
    # packed once, and the grid's poses in one call of the contact kernel: the
    # same numbers as pose by pose (it runs row by row), for a tenth of the time
    plant = FingerPlant(params, obj).pack()[None, :]
    wanted = (force / obj.contact_stiffness) ** (1.0 / obj.contact_exponent)

    def depth(tensions: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        x = np.zeros((tensions.size, 6))  # at rest, the object too
        x[:, 0:2] = model.static_equilibrium(tensions)
        return contact_state(plant, x).penetration.max(axis=-1) - wanted

    grid = np.linspace(0.0, tension_max, 201)
    depths = depth(grid)
    if depths[0] >= 0.0:
        raise ValueError("the object overlaps the finger at its rest pose")
    above = np.flatnonzero(depths >= 0.0)
    if above.size == 0:
        raise ValueError(
            "the object is off the finger's closing path: no tension in "
            f"[0, {tension_max}] N makes the finger touch it"
        )
    low, high = grid[above[0] - 1], grid[above[0]]
    for _ in range(60):  # bisection on the penetration
        middle = 0.5 * (low + high)
        below = depth(np.array([middle]))[0] < 0.0
        low, high = (middle, high) if below else (low, middle)
    return model.static_equilibrium(high)
