"""Drawing episodes: the unknown object, the start state and the references.

Everything an episode draws comes from its env's ``np_random``, from the
ranges that :mod:`funnelgrasp.tasks` defines. The order of the draws is part
of the env's behaviour (the same seed gives the same episode): change it only
with a new env version.

The envs that reset at one step are drawn together (:class:`EpisodeSampler`):
each env's generator gives its raw numbers in the order above (a few calls,
each drawing a run of them), and the geometry (where the object touches the
finger, whether it overlaps the open finger) is then computed for all of them
at once. Nothing is built per env: the objects are rows of arrays, and the
ranges were checked once, when the configuration was made.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from funnelgrasp.plant import DiskObject, FingerModel, FingerParams, kernel
from funnelgrasp.plant.objects import pack_plant_params
from funnelgrasp.plant.sensors import NoiseStream
from funnelgrasp.tasks import SLIDE_DIRECTION, ObjectRanges, task_spec

__all__ = [
    "MATERIAL_FIELDS",
    "Episode",
    "EpisodeBatch",
    "EpisodeSampler",
    "sample_episode",
]

Array = npt.NDArray[np.float64]

#: [rad] how far each joint's start is drawn from the rest pose, uniformly,
#: in the tasks that start at rest (the others start in a grasp pose)
#: the drawn object's material, in the order of :func:`~funnelgrasp.tasks.object_material`'s
#: draws (a fixed object draws the first four only)
MATERIAL_FIELDS = (
    "radius",
    "contact_stiffness",
    "contact_damping",
    "friction",
    "mass",
    "slide_stiffness",
    "slide_damping",
)
_FIXED_MATERIAL = 4
#: how many objects an approach draws before it keeps one that overlaps the open finger
_OBJECT_TRIES = 20
#: [m] an approach's object must stay this far from the open finger
_CLEARANCE = 2e-3
_DISK_DEFAULTS = {field.name: field.default for field in dataclasses.fields(DiskObject)}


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


@dataclass
class EpisodeBatch:
    """The starts of ``n`` episodes, drawn together (one row per env).

    Attributes:
        q: Start poses ``(n, 2)`` [rad].
        qdot: Start velocities ``(n, 2)`` [rad/s].
        has_object: Whether the task has an object (all or none of the rows).
        center: The objects' centres ``(n, 2)`` [m] (0 without object).
        material: The objects' :data:`MATERIAL_FIELDS` ``(n, 7)`` (a fixed
            object: infinite mass and :class:`~funnelgrasp.plant.DiskObject`'s
            default slide).
        plant_rows: The kernel's parameter rows ``(n, N_PARAMS)``.
        force_reference: ``F_ref`` ``(n,)`` [N] (0 where the task has none).
        target: ``s*`` ``(n,)`` [m] (0 where the task has none).
        initial_force: The contact force of the start pose ``(n,)`` [N].
        noise_key: The noise streams' keys ``(n,)`` (uint64).
        noise_phase: The noise streams' sinusoid phases ``(n,)`` [rad].
    """

    q: Array
    qdot: Array
    has_object: bool
    center: Array
    material: Array
    plant_rows: Array
    force_reference: Array
    target: Array
    initial_force: Array
    noise_key: npt.NDArray[np.uint64]
    noise_phase: Array

    def object_of(self, k: int) -> DiskObject | None:
        """Row ``k``'s object as a :class:`~funnelgrasp.plant.DiskObject` (``None`` without)."""
        return (
            object_from_row(self.center[k], self.material[k])
            if self.has_object
            else None
        )

    def episode(self, k: int) -> Episode:
        """Row ``k`` as an :class:`Episode`."""
        return Episode(
            q=self.q[k].copy(),
            qdot=self.qdot[k].copy(),
            obj=self.object_of(k),
            noise=NoiseStream(int(self.noise_key[k]), float(self.noise_phase[k])),
            force_reference=float(self.force_reference[k]),
            target=float(self.target[k]),
            initial_force=float(self.initial_force[k]),
        )


def object_from_row(center: Array, material: Array) -> DiskObject:
    """The drawn object of centre ``center`` and :data:`MATERIAL_FIELDS` ``material``.

    Built as the object was drawn (a fixed one without mass or slide), so that
    it equals field for field the one a per-env draw made.
    """
    fields = dict(zip(MATERIAL_FIELDS, material.tolist(), strict=True))
    if not math.isfinite(fields["mass"]):
        fields = {name: fields[name] for name in MATERIAL_FIELDS[:_FIXED_MATERIAL]}
    return DiskObject(
        center=(float(center[0]), float(center[1])),
        slide_direction=SLIDE_DIRECTION,
        **fields,
    )


class EpisodeSampler:
    """Draws the episodes of one configuration (task, finger, ranges) for many envs at once.

    Everything that depends only on the configuration (the finger's closing
    path, the ranges as bounds of the draws, the parameter row of the finger
    alone) is made here, once; :meth:`draw` then only draws and computes.

    Args:
        task: The task's name.
        params: The finger.
        ranges: The ranges the objects and references are drawn from (checked
            by :class:`~funnelgrasp.tasks.ObjectRanges`: every drawn object is
            a valid :class:`~funnelgrasp.plant.DiskObject`).
    """

    def __init__(self, task: str, params: FingerParams, ranges: ObjectRanges) -> None:
        """Precompute the configuration's bounds and constants."""
        self.task, self.params, self.ranges = task, params, ranges
        self.spec = task_spec(task)
        self.model = FingerModel(params)
        #: the movable-or-not draw (a number in [0, 1)) comes first where the task allows both
        self._draws_movable = not self.spec.has_object or self.spec.draws_movable
        self._starts_at_rest = self.spec.starts_near_rest
        head = [ranges.force_reference, ranges.target, ranges.initial_force]
        if self._draws_movable:
            head.insert(0, (0.0, 1.0))
        if self._starts_at_rest:
            spread = self.spec.start_spread
            head += [(-spread, spread), (-spread, spread)]
        self._head = _Draws(head, list(range(len(head))))
        material = [getattr(ranges, name) for name in MATERIAL_FIELDS]
        # the object's draws, as columns of (tension, angle, material...):
        # approach, full: tension, angle, material; stabilize, manipulate:
        # tension, material, angle
        self._object_draws = {}
        for movable in (False, True):
            drawn = material[: _material_count(movable)]
            columns = list(range(2 + len(drawn)))
            if self.spec.start == "before_object":
                bounds = [ranges.touch_tension, ranges.approach_angle, *drawn]
            else:
                bounds = [ranges.touch_tension, *drawn, ranges.approach_angle]
                columns = [0, *columns[2:], 1]
            self._object_draws[movable] = _Draws(bounds, columns)
        self._plain_row = pack_plant_params(params)
        # tension -> pose is affine: dq*/dF_a is the same at every tension
        self._tendon, self._stiffness = params.tendon_jacobian, params.stiffness
        self._pose_per_tension = self._tendon / self._stiffness
        self._fixed_slide = [
            math.inf,
            _DISK_DEFAULTS["slide_stiffness"],
            _DISK_DEFAULTS["slide_damping"],
        ]
        # the drawn objects take DiskObject's defaults for what is not drawn;
        # built once, this checks those defaults and the slide direction
        disk = DiskObject(slide_direction=SLIDE_DIRECTION)
        self._pad_radius = disk.pad_radius
        # the finger's row with what every drawn object shares; a draw fills in the rest
        self._object_row = self._plain_row.copy()
        for column, value in {
            kernel.P_HAS_OBJECT: 1.0,
            kernel.P_PAD_RADIUS: disk.pad_radius,
            kernel.P_CONTACT_EXPONENT: disk.contact_exponent,
            kernel.P_FRICTION_VELOCITY: disk.friction_velocity,
            kernel.P_SLIDE_X: disk.slide_direction[0],
            kernel.P_SLIDE_Y: disk.slide_direction[1],
        }.items():
            self._object_row[column] = value

    def draw(self, rngs: Sequence[np.random.Generator]) -> EpisodeBatch:
        """One episode per generator, each drawn from its own as a lone env's would be."""
        n = len(rngs)
        head = self._head.size
        uniforms = np.empty((n, head))
        draws = np.empty((n, 2 + len(MATERIAL_FIELDS)))
        if self._draws_movable:  # the first number says how many the object takes
            for k, rng in enumerate(rngs):
                uniforms[k] = rng.random(head)
            # the Generator's uniform(0, 1) is 0 + 1 * random(): the number itself
            movable = uniforms[:, 0] < self.ranges.movable_probability
            if self.spec.has_object:
                self._draw_objects(rngs, np.arange(n), movable, draws)
        else:  # always movable: the reset's first numbers in one call per env
            movable = np.ones(n, dtype=bool)
            layout = self._object_draws[True]
            together = np.array([rng.random(head + layout.size) for rng in rngs])
            uniforms = together[:, :head]
            draws[:, layout.columns] = layout.values(together[:, head:])
        heads = self._head.values(uniforms)
        references = heads[:, int(self._draws_movable) :]
        force_reference, target, initial_force = references[:, :3].T
        q = np.zeros((n, 2))
        if self._starts_at_rest:
            q = self.params.q_rest + references[:, 3:5]
        if not self.spec.has_object:
            center = np.zeros((n, 2))
            material = np.zeros((n, len(MATERIAL_FIELDS)))
            rows = np.tile(self._plain_row, (n, 1))
        else:
            q, center, material, rows = self._place_objects(
                rngs, q, movable, initial_force, draws
            )
        noise = [NoiseStream.draw(rng) for rng in rngs]  # last: after any redraw
        return EpisodeBatch(
            q=q,
            qdot=np.zeros((n, 2)),
            has_object=self.spec.has_object,
            center=center,
            material=material,
            plant_rows=rows,
            force_reference=force_reference
            if self.spec.draws_force_reference
            else np.zeros(n),
            target=target if self.spec.manipulates else np.zeros(n),
            initial_force=initial_force,
            noise_key=np.array([stream.key for stream in noise], dtype=np.uint64),
            noise_phase=np.array([stream.phase for stream in noise]),
        )

    def _draw_objects(
        self,
        rngs: Sequence[np.random.Generator],
        envs: npt.NDArray[np.int64],
        movable: npt.NDArray[np.bool_],
        draws: Array,
    ) -> None:
        """Rows ``envs`` of ``draws`` (tension, angle, material), each from its env's generator."""
        for kind in (False, True):
            members = envs[movable[envs] == kind]
            if members.size == 0:
                continue
            layout = self._object_draws[kind]
            uniforms = np.array([rngs[k].random(layout.size) for k in members])
            draws[np.ix_(members, layout.columns)] = layout.values(uniforms)
            if not kind:
                draws[members, 2 + _FIXED_MATERIAL :] = self._fixed_slide

    def _place_objects(
        self,
        rngs: Sequence[np.random.Generator],
        q: Array,
        movable: npt.NDArray[np.bool_],
        initial_force: Array,
        draws: Array,
    ) -> tuple[Array, Array, Array, Array]:
        """Place every env's object; redraw those that overlap the open finger (approach, full).

        Returns:
            ``(q, center, material, plant_rows)``.
        """
        tension = draws[:, 0]
        if self.spec.start == "before_object":
            penetration = np.zeros(len(rngs))
        else:  # start in the grasp pose the tension holds, pressing with the force
            q = self.model.static_equilibrium(tension)
            # Python's power, not numpy's: the SIMD power rounds differently
            penetration = np.array(
                [
                    (force / stiffness) ** (1 / 1.5)
                    for force, stiffness in zip(
                        initial_force.tolist(), draws[:, 3].tolist(), strict=True
                    )
                ]
            )
        center = self._touching_centers(tension, draws[:, 1], draws[:, 2], penetration)
        rows = self._object_rows(center, draws[:, 2:])
        if self.spec.start == "before_object":
            pending = np.arange(len(rngs))
            for _ in range(_OBJECT_TRIES - 1):
                pending = pending[~self._clear_of_finger(q[pending], rows[pending])]
                if pending.size == 0:
                    break
                self._draw_objects(rngs, pending, movable, draws)
                center[pending] = self._touching_centers(
                    draws[pending, 0],
                    draws[pending, 1],
                    draws[pending, 2],
                    penetration[pending],
                )
                rows[pending] = self._object_rows(center[pending], draws[pending, 2:])
        return q, center, draws[:, 2:].copy(), rows

    def _touching_centers(
        self, tension: Array, angle: Array, radius: Array, penetration: Array
    ) -> Array:
        """Where each disk touches the fingertip at the rest pose under its tension [m].

        The batched :func:`~funnelgrasp.tasks.place_touching`: the contact
        normal is the closing direction turned by ``angle`` [rad], the disk
        pressed in by ``penetration`` [m]. Each row is computed with the same
        floating-point operations as the lone call, so the objects are the
        same to the last bit.
        """
        params = self.params
        # FingerModel's static_equilibrium, fingertip_jacobian and
        # fingertip_position, written out with the same operations (theirs
        # stack arrays, which costs more than the arithmetic at a reset)
        pose = params.q_rest + tension[:, None] * self._tendon / self._stiffness
        proximal, angle_d = pose[:, 0], pose[:, 0] + pose[:, 1]
        cos_p, sin_p = np.cos(proximal), np.sin(proximal)
        cos_d, sin_d = np.cos(angle_d), np.sin(angle_d)
        jacobian = np.empty((tension.size, 2, 2))
        jacobian[:, 0, 1] = params.l_d * -sin_d
        jacobian[:, 1, 1] = params.l_d * cos_d
        jacobian[:, 0, 0] = params.l_p * -sin_p + jacobian[:, 0, 1]
        jacobian[:, 1, 0] = params.l_p * cos_p + jacobian[:, 1, 1]
        velocity = jacobian @ self._pose_per_tension
        # a stacked matmul of the row with itself is the lone call's dot
        # product (the norm of np.linalg.norm); a sum of squares rounds otherwise
        norm = np.sqrt((velocity[:, None, :] @ velocity[:, :, None])[:, 0, 0])
        direction_x, direction_y = (velocity / norm[:, None]).T
        cos = np.array([math.cos(turn) for turn in angle.tolist()])
        sin = np.array([math.sin(turn) for turn in angle.tolist()])
        distance = radius + self._pad_radius - penetration
        center = np.empty((tension.size, 2))
        center[:, 0] = (params.l_p * cos_p + params.l_d * cos_d) + distance * (
            cos * direction_x - sin * direction_y
        )
        center[:, 1] = (params.l_p * sin_p + params.l_d * sin_d) + distance * (
            sin * direction_x + cos * direction_y
        )
        if not np.isfinite(center).all():  # as DiskObject refuses a centre
            raise ValueError(
                "the finger's closing path gives no place for the object at the "
                f"drawn touch tensions {tension[~np.isfinite(center).all(axis=1)].tolist()} N "
                "(its fingertip does not move with the tension there); change params "
                "or object_ranges.touch_tension"
            )
        return center

    def _object_rows(self, center: Array, material: Array) -> Array:
        """The kernel's parameter rows of the finger with these objects (``pack_plant_params``)."""
        rows = np.tile(self._object_row, (center.shape[0], 1))
        rows[:, kernel.P_CENTER_X] = center[:, 0]
        rows[:, kernel.P_CENTER_Y] = center[:, 1]
        (
            rows[:, kernel.P_RADIUS],
            rows[:, kernel.P_CONTACT_STIFFNESS],
            rows[:, kernel.P_CONTACT_DAMPING],
            rows[:, kernel.P_FRICTION],
            mass,
            rows[:, kernel.P_SLIDE_STIFFNESS],
            rows[:, kernel.P_SLIDE_DAMPING],
        ) = material.T
        rows[:, kernel.P_INVERSE_MASS] = 1.0 / mass  # 0 for a fixed object
        return rows

    def _clear_of_finger(self, q: Array, rows: Array) -> npt.NDArray[np.bool_]:
        """Whether each object lies clear of the finger at rest in pose ``q``."""
        x = np.zeros((q.shape[0], kernel.N_STATES))
        x[:, 0:2] = q
        out = np.empty((q.shape[0], kernel.N_CONTACT_OUTPUTS))
        kernel.contact_batch(x, rows, out)
        per_link = out.reshape(-1, 2, kernel.CONTACT_PER_LINK)
        return per_link[..., kernel.C_PENETRATION].max(axis=1) < -_CLEARANCE


def _material_count(movable: bool) -> int:
    """How many of :data:`MATERIAL_FIELDS` an object draws."""
    return len(MATERIAL_FIELDS) if movable else _FIXED_MATERIAL


class _Draws:
    """A run of uniform draws: their bounds, and the columns they fill.

    A Generator's ``uniform(low, high)`` is ``low + (high - low) * random()``
    in double precision; :meth:`values` computes it so from the generator's
    ``random`` numbers, for many envs at once (the generator's own array
    path checks its bounds on every call, which costs more than the draw).
    """

    def __init__(self, bounds: list[tuple[float, float]], columns: list[int]) -> None:
        self.low = np.array([low for low, _ in bounds])
        self.span = np.array([high for _, high in bounds]) - self.low
        self.columns = np.array(columns)
        self.size = len(bounds)

    def values(self, uniforms: Array) -> Array:
        """The uniform draws of ``random`` numbers ``uniforms`` ``(n, size)``."""
        return self.low + self.span * uniforms


def sample_episode(
    task: str,
    params: FingerParams,
    ranges: ObjectRanges,
    rng: np.random.Generator,
) -> Episode:
    """Draw the starting state, the unknown object and the task's references of one env."""
    return EpisodeSampler(task, params, ranges).draw([rng]).episode(0)
