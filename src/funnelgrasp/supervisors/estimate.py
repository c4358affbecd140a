"""What the supervisor knows of the grasp: a feature vector of estimates, and boxes over it.

The supervisor never sees the true state. At every sample it forms the
**estimate** ``ξ̂`` of :data:`FEATURES` from the observation and the active
controller's observer:

=================  =====  ===========================================================
feature            unit   estimate
=================  =====  ===========================================================
``closure``        N      tendon tension whose rest pose is nearest the measured ``q``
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
``force_error``    N      ``force − force_reference``
``travel_error``   m      ``travel − target``
=================  =====  ===========================================================

The first eight are *base* features; the last two are derived from them.
A funnel's domain and goal are :class:`Box` es over the features: membership
with a margin shrinks the box by the margin in every bounded direction, so a
margin that covers the estimation error makes membership of the estimate
imply membership of the truth.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers.estimators import VelocityEstimator
from funnelgrasp.controllers.manipulation import SLIDE_DIRECTION
from funnelgrasp.plant import FingerModel, FingerParams

__all__ = [
    "BASE_FEATURES",
    "FEATURES",
    "FEATURE_UNITS",
    "Box",
    "GraspEstimator",
    "complete",
]

Array = npt.NDArray[np.float64]

BASE_FEATURES = (
    "closure",
    "off_path",
    "speed",
    "force",
    "travel",
    "force_reference",
    "target",
    "manipulating",
)
FEATURES = (*BASE_FEATURES, "force_error", "travel_error")
FEATURE_UNITS = dict(
    zip(FEATURES, ("N", "rad", "rad/s", "N", "m", "N", "m", "-", "N", "m"), strict=True)
)
_INDEX = {name: k for k, name in enumerate(FEATURES)}
#: features that cannot be negative (norms): a lower bound at 0 is no boundary
#: a state can cross, so a margin does not move it
_FLOOR = np.array(
    [0.0 if name in ("off_path", "speed") else -math.inf for name in FEATURES]
)
#: where :meth:`Box.sample` draws a base feature that a box leaves unbounded:
#: the physically meaningful span of each (tension up to F_max, speeds the
#: finger reaches, forces up to the safety limit, the references' ranges)
SAMPLING_RANGE = {
    "closure": (-1.0, 10.0),
    "off_path": (0.0, 0.5),
    "speed": (0.0, 10.0),
    "force": (0.0, 5.0),
    "travel": (-0.02, 0.02),
    "force_reference": (0.1, 0.6),
    "target": (0.003, 0.012),
    "manipulating": (0.0, 1.0),
}


def complete(base: npt.ArrayLike) -> Array:
    """The full feature vectors ``(..., 10)`` of base features ``(..., 8)``."""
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
        """Whether each feature vector ``(..., 10)`` lies in the box shrunk by ``margin``.

        Args:
            features: Feature vectors.
            margin: Per-feature margins ``{feature: value}`` (or a ``(10,)``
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

    def sample(self, n: int, rng: np.random.Generator, max_rounds: int = 50) -> Array:
        """``n`` feature vectors drawn uniformly from the box (rejection on derived features).

        Base features are drawn in the box's bounds intersected with
        :data:`SAMPLING_RANGE`; ``manipulating`` is 0 or 1.

        Raises:
            ValueError: If the box holds no sample after ``max_rounds`` rounds.
        """
        low = np.empty(len(BASE_FEATURES))
        high = np.empty(len(BASE_FEATURES))
        for k, name in enumerate(BASE_FEATURES):
            lo, hi = SAMPLING_RANGE[name]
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
            flag = _INDEX["manipulating"]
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
    """A ``(10,)`` margin vector from a mapping, a vector or ``None`` (zero)."""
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
    if not np.all((vector >= 0) & np.isfinite(vector)):
        raise ValueError(f"margin must be non-negative and finite, got {margin!r}")
    return vector


class GraspEstimator:
    """Forms the estimate ``ξ̂`` (:data:`FEATURES`) at every sample.

    Args:
        params: The finger (known to the supervisor).
        force_time_constant: Time constant of the force filter [s].
        speed_time_constant: Time constant of the speed filter [s].
        touch_force: A filtered force at or below it counts as free when
            :meth:`confirm_touch` looks back for where the contact began [N].
        history: How far back :meth:`confirm_touch` looks [s].
        slide_direction: The slide the travel is measured along.
    """

    def __init__(
        self,
        params: FingerParams | None = None,
        force_time_constant: float = 0.01,
        speed_time_constant: float = 0.01,
        touch_force: float = 0.05,
        history: float = 0.5,
        slide_direction: tuple[float, float] = SLIDE_DIRECTION,
    ) -> None:
        """Validate; :meth:`reset` starts an episode."""
        for name, value in (
            ("force_time_constant", force_time_constant),
            ("speed_time_constant", speed_time_constant),
        ):
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"{name} must be positive [s], got {value!r}")
        self.params = params if params is not None else FingerParams()
        self.model = FingerModel(self.params)
        self.force_time_constant = float(force_time_constant)
        self.speed_time_constant = float(speed_time_constant)
        self.touch_force = float(touch_force)
        self._history: deque[tuple[float, Array]] = deque(
            maxlen=max(1, round(history / 1e-3))
        )
        self.slide_direction = np.asarray(slide_direction, dtype=np.float64)
        self.slide_direction /= np.linalg.norm(self.slide_direction)
        # dq*/dF_a: the rest poses q_rest + K⁻¹ J_aᵀ F_a form a line in joint space
        self._path = self.model.tendon_jacobian() / np.asarray(self.params.stiffness)
        self._q_rest = np.asarray(self.params.q_rest, dtype=np.float64)
        self.force = 0.0
        self.speed = 0.0
        self.touch_point: Array | None = None
        self._t: float | None = None

    def reset(self) -> None:
        """Forget the episode."""
        self.force = 0.0
        self.speed = 0.0
        self.touch_point = None
        self._t = None
        self._history.clear()

    def closure(self, q: npt.ArrayLike) -> tuple[Array, Array]:
        """``(closure [N], off_path [rad])`` of poses ``q`` ``(..., 2)``."""
        q = np.asarray(q, dtype=np.float64)
        closure = (q - self._q_rest) @ self._path / float(self._path @ self._path)
        nearest = self._q_rest + closure[..., None] * self._path
        return closure, np.linalg.norm(q - nearest, axis=-1)

    def confirm_touch(self) -> None:
        """A contact is confirmed now: take where it began as the touch point.

        The touch point is the fingertip at the last sample of the recent
        history whose filtered force was free (at most ``touch_force``): the
        object was at rest there. A contact that has lasted longer than the
        history keeps the touch point it has. Looking back, instead of taking
        the first force over a threshold, keeps sensor noise (which crosses
        any low threshold before the real touch) from anchoring the travel
        early, and keeps the approach's light pushing after the touch from
        anchoring it late.
        """
        for force, q in reversed(self._history):
            if force <= self.touch_force:
                self.touch(q)
                return

    def touch(self, q: npt.ArrayLike) -> None:
        """Take the fingertip at pose ``q`` as the touch point (the travel's origin)."""
        self.touch_point = self.model.fingertip_position(
            np.asarray(q, dtype=np.float64)
        )

    def update(
        self, t: float, obs: Array, estimator: VelocityEstimator | None
    ) -> Array:
        """The estimate ``ξ̂`` ``(10,)`` at time ``t`` from observation ``obs``.

        Args:
            t: Time [s].
            obs: The environment's observation (``q``, force, ``F_ref``, ``s*``,
                the phase flags).
            estimator: The active controller's velocity estimator (``None``
                before the first controller runs: speed 0).
        """
        q = np.asarray(obs[0:2], dtype=np.float64)
        measured = float(obs[2])
        speed = 0.0 if estimator is None else float(np.linalg.norm(estimator.velocity))
        if self._t is None:
            self.force, self.speed = measured, speed
        else:  # first-order low-pass filters, exact for a held input
            span = t - self._t
            self.force += (1.0 - math.exp(-span / self.force_time_constant)) * (
                measured - self.force
            )
            self.speed += (1.0 - math.exp(-span / self.speed_time_constant)) * (
                speed - self.speed
            )
        self._t = t
        self._history.append((self.force, q))
        closure, off_path = self.closure(q)
        travel = (
            0.0
            if self.touch_point is None
            else float(
                (self.model.fingertip_position(q) - self.touch_point)
                @ self.slide_direction
            )
        )
        manipulating = float(obs[7]) if obs.shape[0] > 7 else 0.0
        return complete(
            [
                float(closure),
                float(off_path),
                self.speed,
                self.force,
                travel,
                float(obs[3]),
                float(obs[4]),
                manipulating,
            ]
        )
