"""What the supervisor knows of the grasp: a feature vector of estimates, and boxes over it.

The supervisor never sees the true state. At every sample it forms the
**estimate** ``ξ̂`` of :data:`FEATURES` from the observation and the active
controller's observer:

=================  =====  ===========================================================
feature            unit   estimate
=================  =====  ===========================================================
``rest_tension``        N      tendon tension whose rest pose is nearest the measured ``q``
                          (``(q − q_rest)ᵀ P / |P|²``, ``P = K⁻¹ J_aᵀ`` the rest path);
                          0 at the rest pose, negative when opened past it
``off_path``       rad    distance of ``q`` from that rest pose
``speed``          rad/s  ``|x̂₂|``, the observer's velocity estimate, low-pass filtered
``force``          N      measured fingertip force, low-pass filtered
``travel``         m      fingertip travel along the slide since the touch point
                          (0 before a touch is confirmed; see
                          :meth:`GraspEstimator.confirm_touch`)
``force_reference`` N     the task's ``F_ref`` (observed)
``target``         m      the task's ``s*`` (observed)
``manipulating``   −      1 when the task asks for manipulation (observed phase)
``touch_confirmed`` −     1 when the task has moved past its approach (observed
                          phase: the touch held, or a task that starts in contact)
``force_error``    N      ``force − force_reference``
``travel_error``   m      ``travel − target``
=================  =====  ===========================================================

The first nine are *base* features; the last two are derived from them.
A funnel's domain and goal are :class:`Box` es over the features: membership
with a margin shrinks the box by the margin in every bounded direction, so a
margin that covers the estimation error makes membership of the estimate
imply membership of the truth.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers import kernel
from funnelgrasp.controllers.actuation import TendonActuation
from funnelgrasp.controllers.estimators import VelocityEstimator
from funnelgrasp.funnels.estimate_kernel import (
    EstimateRows,
    confirm_touch_rows,
    estimate_rows,
    observation_columns,
    state_features,
)
from funnelgrasp.plant import FingerModel, FingerParams
from funnelgrasp.tasks import (
    SLIDE_DIRECTION,
    ObjectRanges,
    TaskLimits,
)

__all__ = [
    "BASE_FEATURES",
    "FEATURES",
    "FEATURE_UNITS",
    "FLAGS",
    "SAMPLING_RANGE",
    "WORLD",
    "Box",
    "Containment",
    "GraspEstimator",
    "complete",
    "margin_vector",
    "sampling_range",
    "world_of",
]

Array = npt.NDArray[np.float64]

BASE_FEATURES = (
    "rest_tension",
    "off_path",
    "speed",
    "force",
    "travel",
    "force_reference",
    "target",
    "manipulating",
    "touch_confirmed",
)
FEATURES = (*BASE_FEATURES, "force_error", "travel_error")
FEATURE_UNITS = dict(
    zip(
        FEATURES,
        ("N", "rad", "rad/s", "N", "m", "N", "m", "-", "-", "N", "m"),
        strict=True,
    )
)
#: features that are flags (0 or 1), observed, never estimated
FLAGS = ("manipulating", "touch_confirmed")
_INDEX = {name: k for k, name in enumerate(FEATURES)}
#: features that cannot be negative (norms): a lower bound at 0 is no boundary
#: a state can cross, so a margin does not move it
_FLOOR = np.array(
    [0.0 if name in ("off_path", "speed") else -math.inf for name in FEATURES]
)


def world_of(objects: ObjectRanges | None = None) -> dict[str, tuple[float, float]]:
    """What the world allows, whatever a box says, for objects drawn from ``objects``.

    The references lie in the objects' ranges (``F_ref``, ``s*``), the flags
    in [0, 1], norms are non-negative (:meth:`Box.within` reasons with these;
    the rest is unbounded). The env's default objects if ``None``.
    """
    objects = objects or ObjectRanges()
    return {
        "force_reference": objects.force_reference,
        "target": objects.target,
        "manipulating": (0.0, 1.0),
        "touch_confirmed": (0.0, 1.0),
        "speed": (0.0, math.inf),
        "off_path": (0.0, math.inf),
    }


def sampling_range(
    world: Mapping[str, tuple[float, float]],
) -> dict[str, tuple[float, float]]:
    """Where :meth:`Box.sample` draws a base feature that a box leaves unbounded.

    The physically meaningful span of each (tension up to F_max, speeds the
    finger reaches, forces up to the safety limit); the world's where it has one.
    """
    return {
        "rest_tension": (-1.0, TaskLimits().tension_max),
        "off_path": (0.0, 0.5),
        "speed": (0.0, 10.0),
        "force": (0.0, TaskLimits().safety_force),
        "travel": (-0.02, 0.02),
        **{
            name: world[name]
            for name in ("force_reference", "target", "manipulating", "touch_confirmed")
        },
    }


#: the world of the env's default objects (:func:`world_of`)
WORLD = world_of()
#: :func:`sampling_range` of :data:`WORLD`
SAMPLING_RANGE = sampling_range(WORLD)
#: the features as linear maps of the base features: features = base @ _LINEAR.T
_LINEAR = np.vstack(
    [
        np.eye(len(BASE_FEATURES)),
        np.eye(len(BASE_FEATURES))[3] - np.eye(len(BASE_FEATURES))[5],  # force_error
        np.eye(len(BASE_FEATURES))[4] - np.eye(len(BASE_FEATURES))[6],  # travel_error
    ]
)


@dataclass(frozen=True)
class Containment:
    """Whether one box lies inside another shrunk by a margin, found exactly (linear programs).

    Attributes:
        holds: Every point of the inner box (within the world's bounds) lies
            inside the outer box shrunk by the margin.
        slack: Per feature, the least distance inside the shrunk outer bound
            over the inner box [the feature's unit]; ``inf`` where the outer
            box does not bound it, ``-inf`` where the inner box is unbounded
            towards an outer bound.
        worst: The point of the inner box farthest out on the feature with
            the least slack (a counterexample when ``holds`` is false).
    """

    holds: bool
    slack: Array
    worst: Array


def complete(base: npt.ArrayLike) -> Array:
    """The full feature vectors ``(..., 11)`` of base features ``(..., 9)``."""
    base = np.asarray(base, dtype=np.float64)
    if base.shape[-1] != len(BASE_FEATURES):
        raise ValueError(
            f"base features must have {len(BASE_FEATURES)} columns {BASE_FEATURES}, "
            f"got shape {base.shape}"
        )
    force_error = base[..., 3] - base[..., 5]
    travel_error = base[..., 4] - base[..., 6]
    return np.concatenate([base, force_error[..., None], travel_error[..., None]], -1)


def _feature_vector(values: Mapping[str, float], default: float, what: str) -> Array:
    vector = np.full(len(FEATURES), default)
    for name, value in values.items():
        if name not in _INDEX:
            raise ValueError(
                f"{what}: unknown feature {name!r}; expected one of {FEATURES}"
            )
        vector[_INDEX[name]] = float(value)
    return vector


@dataclass(frozen=True)
class Box:
    """An axis-aligned box over :data:`FEATURES`; unnamed features are unbounded.

    Args:
        bounds: ``{feature: (low, high)}`` in the feature's unit
            (:data:`FEATURE_UNITS`); ``±inf`` for a one-sided bound.
    """

    bounds: Mapping[str, tuple[float, float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        """Check the names and that every bound is ordered."""
        for name, pair in self.bounds.items():
            if name not in _INDEX:
                raise ValueError(
                    f"bounds: unknown feature {name!r}; expected one of {FEATURES}"
                )
            low, high = (float(v) for v in pair)
            if math.isnan(low) or math.isnan(high) or not low <= high:
                raise ValueError(
                    f"bounds[{name!r}] must be (low, high) with low <= high "
                    f"[{FEATURE_UNITS[name]}], got {pair!r}"
                )
        low = {k: v[0] for k, v in self.bounds.items()}
        high = {k: v[1] for k, v in self.bounds.items()}
        # frozen: the vectors are caches of the bounds
        object.__setattr__(self, "_low", _feature_vector(low, -math.inf, "bounds"))
        object.__setattr__(self, "_high", _feature_vector(high, math.inf, "bounds"))

    def contains(
        self, features: npt.ArrayLike, margin: Mapping[str, float] | Array | None = None
    ) -> npt.NDArray[np.bool_]:
        """Whether each feature vector ``(..., 11)`` lies in the box shrunk by ``margin``.

        Args:
            features: Feature vectors.
            margin: Per-feature margins ``{feature: value}`` (or a ``(11,)``
                vector) in the features' units; the box shrinks by them.
        """
        features = np.asarray(features, dtype=np.float64)
        m = margin_vector(margin)
        low, high = self._shrunk(m)
        return np.all((features >= low) & (features <= high), axis=-1)

    def _shrunk(self, m: Array) -> tuple[Array, Array]:
        """The bounds moved inwards by ``m`` (not the unbounded sides, not the floors)."""
        low = np.where(self._low > _FLOOR, self._low + m, -math.inf)
        high = np.where(np.isfinite(self._high), self._high - m, self._high)
        return low, high

    def slack(
        self, features: npt.ArrayLike, margin: Mapping[str, float] | Array | None = None
    ) -> Array:
        """Per feature, how far inside the shrunk box each vector is (negative: outside)."""
        features = np.asarray(features, dtype=np.float64)
        low, high = self._shrunk(margin_vector(margin))
        return np.minimum(features - low, high - features)

    def sample(
        self,
        n: int,
        rng: np.random.Generator,
        max_rounds: int = 50,
        world: Mapping[str, tuple[float, float]] | None = None,
    ) -> Array:
        """``n`` feature vectors drawn uniformly from the box (rejection on derived features).

        Base features are drawn in the box's bounds intersected with
        :func:`sampling_range` of ``world`` (:data:`WORLD` if ``None``); the
        :data:`FLAGS` are 0 or 1.

        Raises:
            ValueError: If ``n`` is not positive, or the box holds no sample
                after ``max_rounds`` rounds.
        """
        if n < 1:
            raise ValueError(f"n must be at least 1 sample, got {n!r}")
        spans = SAMPLING_RANGE if world is None else sampling_range(world)
        low = np.empty(len(BASE_FEATURES))
        high = np.empty(len(BASE_FEATURES))
        for k, name in enumerate(BASE_FEATURES):
            lo, hi = spans[name]
            low[k] = max(lo, self._low[k])
            high[k] = min(hi, self._high[k])
            if low[k] > high[k]:  # the box lies outside the sampled span
                low[k] = high[k] = (
                    self._low[k] if math.isfinite(self._low[k]) else self._high[k]
                )
        kept: list[Array] = []
        total = 0
        for _ in range(max_rounds):
            base = rng.uniform(low, high, size=(max(16 * n, 4096), len(BASE_FEATURES)))
            for name in FLAGS:
                flag = _INDEX[name]
                base[:, flag] = np.where(
                    rng.random(base.shape[0]) < 0.5,
                    math.ceil(low[flag]),
                    math.floor(high[flag]),
                )
            features = complete(base)
            inside = features[self.contains(features)]
            kept.append(inside)
            total += inside.shape[0]
            if total >= n:
                return np.concatenate(kept)[:n]
        raise ValueError(
            f"the box {dict(self.bounds)} holds no sampled point: is it empty?"
        )

    def within(
        self,
        outer: Box,
        margin: Mapping[str, float] | Array | None = None,
        scale: Array | None = None,
        world: Mapping[str, tuple[float, float]] | None = None,
    ) -> Containment:
        """Whether this box lies inside ``outer`` shrunk by ``margin``, exactly.

        The box is a polytope in the base features (its bounds on the derived
        ones are linear constraints), intersected with :data:`WORLD`; for
        every bound of the shrunk ``outer`` a linear program finds the
        extreme of that feature over the polytope.

        Args:
            outer: The box that must contain this one.
            margin: Shrinks ``outer`` (see :meth:`contains`).
            scale: Per-feature units the least slack is judged in (the
                margins); ones if ``None``.
            world: What the world allows (:func:`world_of`); :data:`WORLD`
                if ``None``.

        Raises:
            ValueError: If this box holds no point of the world.
        """
        from scipy.optimize import linprog

        low, high = outer._shrunk(margin_vector(margin))
        a_ub, b_ub, variables = self._polytope(WORLD if world is None else world)
        slack = np.full(len(FEATURES), math.inf)
        points: list[Array] = [np.zeros(len(BASE_FEATURES))] * len(FEATURES)
        for j in range(len(FEATURES)):
            for sign, bound in ((1.0, high[j]), (-1.0, low[j])):
                if not math.isfinite(bound):
                    continue
                # maximise sign · feature_j over the polytope
                result = linprog(
                    -sign * _LINEAR[j],
                    A_ub=a_ub,
                    b_ub=b_ub,
                    bounds=variables,
                    method="highs",
                )
                if result.status == 2:
                    raise ValueError(
                        f"the box {dict(self.bounds)} holds no point of the world"
                    )
                if result.status == 3:  # unbounded towards the outer bound
                    value, point = -math.inf, points[j]
                else:
                    extreme = float(sign * _LINEAR[j] @ result.x)
                    value, point = sign * bound - extreme, result.x
                if value < slack[j]:
                    slack[j], points[j] = value, point
        units = np.ones(len(FEATURES)) if scale is None else np.asarray(scale, float)
        tightest = int(np.argmin(slack / units))
        return Containment(bool(np.all(slack >= 0)), slack, _LINEAR @ points[tightest])

    def _polytope(
        self, world: Mapping[str, tuple[float, float]]
    ) -> tuple[Array | None, Array | None, list[tuple[float | None, float | None]]]:
        """The box in the base features, as ``linprog`` takes it: ``A_ub``, ``b_ub``, bounds.

        Its bounds on every feature (derived ones included) are rows of
        ``A_ub x ≤ b_ub``; the base features' own bounds are the world's.
        """
        rows, bounds = [], []
        for j in range(len(FEATURES)):
            if math.isfinite(self._high[j]):
                rows.append(_LINEAR[j])
                bounds.append(self._high[j])
            if math.isfinite(self._low[j]):
                rows.append(-_LINEAR[j])
                bounds.append(-self._low[j])
        bounds_of = [world.get(name, (-math.inf, math.inf)) for name in BASE_FEATURES]
        variables = [
            (None if not math.isfinite(a) else a, None if not math.isfinite(b) else b)
            for a, b in bounds_of
        ]
        if not rows:
            return None, None, variables
        return np.array(rows), np.array(bounds), variables

    def as_dict(self) -> dict[str, list[float]]:
        """For the JSON records (``inf`` as strings is not JSON: ``None`` for unbounded)."""
        return {
            name: [
                float(lo) if math.isfinite(lo) else None,
                float(hi) if math.isfinite(hi) else None,
            ]
            for name, (lo, hi) in self.bounds.items()
        }


def margin_vector(margin: Mapping[str, float] | npt.ArrayLike | None) -> Array:
    """A ``(11,)`` margin vector from a mapping, a vector or ``None`` (zero)."""
    if margin is None:
        return np.zeros(len(FEATURES))
    if isinstance(margin, Mapping):
        vector = _feature_vector(margin, 0.0, "margin")
    else:
        vector = np.asarray(margin, dtype=np.float64)
        if vector.shape != (len(FEATURES),):
            raise ValueError(
                f"margin must be a mapping or a ({len(FEATURES)},) vector, got {vector.shape}"
            )
    bad = np.flatnonzero(~((vector >= 0) & np.isfinite(vector)))
    if bad.size:
        name = FEATURES[int(bad[0])]
        raise ValueError(
            f"margin[{name!r}] must be non-negative and finite [{FEATURE_UNITS[name]}], "
            f"got {vector[bad[0]]!r}"
        )
    return vector


class GraspEstimator:
    """Forms the estimate ``ξ̂`` (:data:`FEATURES`) at every sample of one episode.

    A view onto one row of an :class:`~.estimate_kernel.EstimateRows`: the
    batched runner forms many episodes' estimates with the same compiled
    :func:`~.estimate_kernel.estimate_rows` (:meth:`settings`,
    :meth:`packed_model` are what it needs of this estimator).

    Args:
        params: The finger (known to the supervisor).
        force_time_constant: Time constant of the force filter [s].
        speed_time_constant: Time constant of the speed filter [s].
        touch_force: A filtered force at or below it counts as free when
            :meth:`confirm_touch` looks back for where the contact began [N].
        history: How many samples back :meth:`confirm_touch` looks (500:
            0.5 s at the environment's 1 ms).
        slide_direction: The slide the travel is measured along.
    """

    def __init__(
        self,
        params: FingerParams | None = None,
        force_time_constant: float = 0.01,
        speed_time_constant: float = 0.01,
        touch_force: float = 0.05,
        history: int = 500,
        slide_direction: tuple[float, float] = SLIDE_DIRECTION,
    ) -> None:
        """Validate; :meth:`reset` starts an episode."""
        for name, value in (
            ("force_time_constant", force_time_constant),
            ("speed_time_constant", speed_time_constant),
        ):
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"{name} must be positive [s], got {value!r}")
        if not (touch_force >= 0 and math.isfinite(touch_force)):
            raise ValueError(
                f"touch_force must be non-negative [N], got {touch_force!r}"
            )
        if isinstance(history, bool) or not (isinstance(history, int) and history >= 1):
            raise ValueError(
                f"history must be a whole number of samples >= 1, got {history!r}"
            )
        direction = np.asarray(slide_direction, dtype=np.float64)
        if direction.shape != (2,) or not (np.linalg.norm(direction) > 0):
            raise ValueError(
                f"slide_direction must be a non-zero (2,) vector, got {slide_direction!r}"
            )
        self.params = params if params is not None else FingerParams()
        self.model = FingerModel(self.params)
        self.force_time_constant = float(force_time_constant)
        self.speed_time_constant = float(speed_time_constant)
        self.touch_force = float(touch_force)
        self.history = int(history)
        self.slide_direction = direction / np.linalg.norm(direction)
        self.tendon = TendonActuation(self.params)
        self._model = kernel.pack_model(self.params)
        self.rows = EstimateRows(1)

    def settings(self) -> Array:
        """The settings :func:`~.estimate_kernel.estimate_rows` takes (filters, touch, slide)."""
        return np.array(
            [
                self.force_time_constant,
                self.speed_time_constant,
                self.touch_force,
                *self.slide_direction,
            ]
        )

    def packed_model(self) -> Array:
        """The finger's constants the estimate reads (:func:`~funnelgrasp.controllers.kernel.pack_model`)."""
        return self._model

    @property
    def force(self) -> float:
        """The filtered measured force [N]."""
        return float(self.rows.force[0])

    @property
    def speed(self) -> float:
        """The filtered speed estimate [rad/s]."""
        return float(self.rows.speed[0])

    @property
    def touch_point(self) -> Array | None:
        """Where the contact began [m] (``None`` before one is confirmed)."""
        point = self.rows.touch_point[0]
        return None if np.isnan(point[0]) else point.copy()

    def reset(self) -> None:
        """Forget the episode."""
        self.rows.reset(0)

    def pose_features(self, q: npt.ArrayLike) -> tuple[Array, Array]:
        """``(rest_tension [N], off_path [rad])`` of poses ``q`` ``(..., 2)``."""
        q = np.asarray(q, dtype=np.float64)
        flat = np.ascontiguousarray(q.reshape(-1, 2))
        out = np.empty((flat.shape[0], 3))
        state_features(flat, np.zeros_like(flat), self._model, out)
        shape = q.shape[:-1]
        return out[:, 0].reshape(shape), out[:, 1].reshape(shape)

    def confirm_touch(self) -> None:
        """A contact is confirmed now: take where it began as the touch point.

        The touch point is the fingertip at the last sample of the recent
        history whose filtered force was free (at most ``touch_force``): the
        object was at rest there. Only the episode's first contact sets it:
        after a fall back the object may still be on its way back along its
        slide, and the first touch is where it was at rest. Looking back, instead of taking
        the first force over a threshold, keeps sensor noise (which crosses
        any low threshold before the real touch) from anchoring the travel
        early, and keeps the approach's light pushing after the touch from
        anchoring it late.
        """
        rows = self.rows
        confirm_touch_rows(
            np.zeros(1, dtype=np.intp), rows.touch_point, rows.free_q,
            rows.free_age, float(self.history), self._model,
        )  # fmt: skip

    def touch(self, q: npt.ArrayLike) -> None:
        """Take the fingertip at pose ``q`` as the touch point (the travel's origin)."""
        self.rows.touch_point[0] = self.model.fingertip_position(
            np.asarray(q, dtype=np.float64)
        )

    def update(
        self, t: float, obs: Array, estimator: VelocityEstimator | None
    ) -> Array:
        """The estimate ``ξ̂`` ``(11,)`` at time ``t`` from observation ``obs``.

        Args:
            t: Time [s].
            obs: The environment's observation (``q``, force, ``F_ref``, ``s*``,
                the phase flags).
            estimator: The active controller's velocity estimator (``None``
                before the first controller runs: speed 0).
        """
        obs = np.ascontiguousarray(np.asarray(obs, dtype=np.float64).reshape(1, -1))
        velocity = (
            np.full((1, 2), np.nan)
            if estimator is None
            else np.ascontiguousarray(estimator.velocity[:1], dtype=np.float64)
        )
        rows = self.rows
        estimate_rows(
            np.zeros(1, dtype=np.intp), np.array([float(t)]), obs,
            observation_columns(obs.shape[1]), velocity, rows.last_t, rows.force,
            rows.speed, rows.touch_point, rows.free_q, rows.free_age, self._model,
            self.settings(), rows.estimate,
        )  # fmt: skip
        return rows.estimate[0].copy()
