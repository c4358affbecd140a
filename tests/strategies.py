"""Shared hypothesis strategies and helpers for the tests."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from funnelgrasp.plant import FingerParams

#: Physically sensible ranges around Table II (a finger of 3-15 cm).
finger_params = st.builds(
    FingerParams,
    l_p=st.floats(0.03, 0.15),
    l_d=st.floats(0.03, 0.15),
    r_p=st.floats(0.005, 0.03),
    r_d=st.floats(0.005, 0.03),
    m_p=st.floats(0.005, 0.05),
    m_d=st.floats(0.005, 0.05),
    k_p=st.floats(0.01, 0.5),
    k_d=st.floats(0.01, 0.5),
    q_p0=st.floats(-1.0, 2.0),
    q_d0=st.floats(-1.0, 2.0),
    d_p=st.floats(0.0, 0.02),
    d_d=st.floats(0.0, 0.02),
)

angles = st.floats(-np.pi, np.pi)
rates = st.floats(-20.0, 20.0)
joint_pairs = st.tuples(angles, angles).map(np.array)
rate_pairs = st.tuples(rates, rates).map(np.array)

# ---------------------------------------------------------------- bad input
#: Values of every kind a caller might pass by mistake: numbers of each
#: Python and NumPy type (NaN, infinities, signs, extremes), booleans,
#: strings, None, containers of the wrong length and arbitrary objects.
scalars = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(2**70), 2**70),
    st.booleans(),
    st.floats(-1e3, 1e3).map(np.float32),
    st.integers(-1000, 1000).map(np.int64),
    st.booleans().map(np.bool_),
)
junk = st.one_of(
    scalars,
    st.none(),
    st.text(max_size=5),
    st.sampled_from([object(), {}, [], (), {"kind": "nope"}, np.zeros((2, 2))]),
)
#: a pair, or something that is almost one (one value, three, junk inside)
pairs = st.one_of(
    st.tuples(scalars, scalars),
    st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)).map(sorted).map(tuple),
    st.lists(scalars, max_size=3),
    junk,
)
anything = st.one_of(junk, pairs)


def _ordered(low: float, high: float) -> st.SearchStrategy:
    """An ordered pair ``(a, b)`` with ``low <= a <= b <= high``."""
    return st.tuples(st.floats(low, high), st.floats(low, high)).map(sorted).map(tuple)


def _one_wrong(
    plausible: st.SearchStrategy, keys: tuple[str, ...]
) -> st.SearchStrategy:
    """Plausible mappings, half of them with one key's value (maybe a new key) made junk."""

    def spoil(case: tuple[dict, tuple[str, object] | None]) -> dict:
        data, wrong = case
        if wrong is not None:
            data = {**data, wrong[0]: wrong[1]}
        return data

    wrong = st.one_of(st.none(), st.tuples(st.sampled_from(keys), anything))
    return st.tuples(plausible, wrong).map(spoil)


#: ``ObjectRanges`` fields, mostly near the defaults (some past what the env
#: takes: references the observation cannot show, tensions past F_max)
_RANGES = {
    "touch_tension": _ordered(0.0, 12.0),
    "approach_angle": _ordered(-2.0, 2.0),
    "radius": _ordered(0.005, 0.05),
    "contact_stiffness": _ordered(1e3, 1e5),
    "contact_damping": _ordered(0.0, 3.0),
    "friction": _ordered(0.0, 1.5),
    "mass": _ordered(0.01, 0.3),
    "slide_stiffness": _ordered(0.0, 80.0),
    "slide_damping": _ordered(0.0, 8.0),
    "initial_force": _ordered(0.0, 0.5),
    "force_reference": _ordered(0.0, 6.0),
    "target": _ordered(-0.06, 0.06),
    "movable_probability": st.floats(0.0, 1.0),
}
object_ranges_data = _one_wrong(
    st.fixed_dictionaries({}, optional=_RANGES), (*_RANGES, "colour")
)
_LIMITS = {
    "tension_max": st.floats(1.0, 20.0),
    "joint_torque_max": st.floats(0.05, 1.0),
    "joint_limits": st.tuples(_ordered(-1.0, 3.0), _ordered(-1.0, 3.0)),
    "safety_force": st.floats(0.5, 10.0),
    "impact_bound": st.floats(0.1, 5.0),
    "touch_force": st.floats(0.01, 0.5),
    "force_band": _ordered(0.0, 5.0),
    "dwell": st.floats(1e-3, 0.5),
}
limits_data = _one_wrong(st.fixed_dictionaries({}, optional=_LIMITS), tuple(_LIMITS))
_WEIGHTS = {name: st.floats(0.0, 100.0) for name in ("force", "ctrl", "success")}
reward_weights_data = _one_wrong(
    st.fixed_dictionaries({}, optional=_WEIGHTS), tuple(_WEIGHTS)
)
_PARAMS = {
    "l_p": st.floats(0.05, 0.15),
    "k_p": st.floats(0.02, 0.3),
    "r_d": st.floats(0.005, 0.03),
    "q_p0": st.floats(-0.6, 2.0),
    "d_d": st.floats(0.0, 0.02),
}
params_data = _one_wrong(st.fixed_dictionaries({}, optional=_PARAMS), tuple(_PARAMS))

#: keyword arguments of ``UnderactuatedFinger-v0``: a few at a time, each
#: plausible (some in conflict with each other), half the time one made junk
_ENV_KWARGS = {
    "action_mode": st.sampled_from(("tendon", "joint_torque")),
    "control_dt": st.floats(1e-4, 5e-3),
    "physics_dt": st.floats(1e-5, 1e-3),
    "observation_noise": st.sampled_from(
        (None, "default", "gaussian", "sinusoid", "quantised", "all")
    ),
    "observe_velocity": st.booleans(),
    "object_ranges": object_ranges_data,
    "limits": limits_data,
    "reward_weights": reward_weights_data,
    "params": params_data,
    "render_size": st.integers(16, 64),
    "render_fps": st.floats(1.0, 100.0),
}
env_kwargs = _one_wrong(
    st.fixed_dictionaries(
        {
            "task": st.sampled_from(
                ("free", "approach", "stabilize", "manipulate", "full")
            )
        },
        optional=_ENV_KWARGS,
    ),
    (*_ENV_KWARGS, "task", "colour"),
)

#: ``reset``'s options: plausible values for each (some out of range), half
#: the time one made junk or a stray name
_OPTIONS = {
    "q": st.tuples(st.floats(-1.0, 3.0), st.floats(-1.0, 3.0)),
    "qdot": st.tuples(st.floats(-80.0, 80.0), st.floats(-80.0, 80.0)),
    "object": st.fixed_dictionaries(
        {"center": st.tuples(st.floats(-0.2, 0.2), st.floats(-0.2, 0.3))},
        optional={
            "radius": st.floats(0.005, 0.05),
            "mass": st.one_of(st.none(), st.floats(0.01, 0.2)),
        },
    ),
    "force_reference": st.floats(-0.1, 6.0),
    "target": st.floats(-0.06, 0.06),
}
reset_options = _one_wrong(
    st.fixed_dictionaries({}, optional=_OPTIONS), (*_OPTIONS, "speed")
)


def actions_for(shape: tuple[int, ...]) -> st.SearchStrategy:
    """Actions for an action space of ``shape``: right, transposed, flat, odd or junk."""
    value = st.one_of(
        st.floats(-50.0, 50.0),
        st.floats(-50.0, 50.0),
        st.floats(allow_nan=True, allow_infinity=True),
    )
    size = int(np.prod(shape))
    shapes = st.one_of(
        st.just(shape),  # half the time the right shape
        st.sampled_from(
            [shape[::-1], (size,), (*shape, 1), (1, *shape), (1,), (), (size + 1,)]
        ),
    )
    arrays = shapes.flatmap(
        lambda s: st.lists(
            value, min_size=int(np.prod(s)), max_size=int(np.prod(s))
        ).map(lambda v: np.array(v, dtype=np.float64).reshape(s))
    )
    # float32 copies of the same numbers (huge ones overflow to inf, as intended)
    as_float32 = arrays.map(lambda a: np.clip(a, -1e38, 1e38).astype(np.float32))
    return st.one_of(arrays, arrays, as_float32, junk)
