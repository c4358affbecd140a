"""Fuzzing ``FingerParams``: any value is a named ``ValueError`` or a finite, checked field.

And any finger the checks let through either builds an env that runs with
finite results inside its observation space, or is refused by the env with
a message that names what to change (its rest pose outside the joint limits).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from funnelgrasp.envs import UnderactuatedFingerEnv
from funnelgrasp.plant import FingerModel, FingerParams
from tests.strategies import anything, finger_params

FIELDS = [f.name for f in dataclasses.fields(FingerParams)]
#: which fields may be zero or negative (the rest angles any finite value,
#: the damping zero)
FINITE = {"q_p0", "q_d0"}
NONNEGATIVE = {"d_p", "d_d"}
#: the documented scale of each field (FingerParams' Raises section)
SCALES = {
    **dict.fromkeys(("l_p", "l_d", "r_p", "r_d"), (1e-4, 10.0)),
    **dict.fromkeys(("m_p", "m_d"), (1e-9, 1e3)),
    **dict.fromkeys(("k_p", "k_d"), (1e-6, 1e4)),
    **dict.fromkeys(("d_p", "d_d"), (0.0, 1e4)),
}
FUZZ = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)


def _is_real(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)


def _attempt(call: Callable[[], Any]) -> tuple[Any, ValueError | None]:
    """``(call(), None)``, or ``(None, the error)`` if it raised a ``ValueError``."""
    try:
        return call(), None
    except ValueError as error:
        return None, error


@FUZZ
@given(
    name=st.sampled_from(FIELDS),
    value=st.one_of(anything, st.floats(1e-40, 1e40), st.floats(-1e-3, 1e5)),
)
def test_a_field_is_a_finite_float_or_a_named_error(name, value):
    params, error = _attempt(lambda: FingerParams(**{name: value}))
    refused = error is not None
    real = _is_real(value) and math.isfinite(float(value))
    number = float(value) if real else math.nan
    if name in FINITE:
        allowed = real
    else:  # within a finger's scale (which excludes zero but for damping)
        allowed = SCALES[name][0] <= number <= SCALES[name][1]
        allowed = allowed and (name in NONNEGATIVE or number > 0.0)
    assert refused != allowed
    if refused:
        message = str(error)
        assert message.startswith(f"{name} must be "), message
        assert message.endswith(f"got {value!r}"), message
        return
    stored = getattr(params, name)
    assert type(stored) is float
    assert stored == float(value)
    assert FingerParams.from_dict(params.to_dict()) == params
    assert FingerParams.from_json(params.to_json()) == params


@FUZZ
@given(params=finger_params)
def test_any_valid_finger_has_a_finite_model(params):
    model = FingerModel(params)
    q = model.static_equilibrium(1.0)
    assert np.all(np.isfinite(q))
    inertia = model.mass_matrix(q)
    assert np.all(np.isfinite(inertia))
    np.testing.assert_allclose(inertia, inertia.T, rtol=1e-12, atol=0.0)
    assert np.all(np.linalg.eigvalsh(inertia) > 0.0)  # kinetic energy is positive


@FUZZ
@given(
    params=finger_params,
    task=st.sampled_from(("free", "approach", "stabilize")),
    seed=st.integers(0, 2**32),
)
def test_any_valid_finger_runs_in_the_env_or_is_refused_by_name(params, task, seed):
    env, error = _attempt(
        lambda: UnderactuatedFingerEnv(task=task, params=params, observation_noise=None)
    )
    if error is not None:
        # the two checks a valid finger can fail: its starts within the joint
        # limits, and a step its fastest mode allows (named, with the step
        # that would do)
        if "physics_dt" in str(error):
            assert "fastest mode" in str(error), error
            assert "needs physics_dt <=" in str(error), error
            return
        assert "limits.joint_limits" in str(error), error
        assert "params" in str(error), error
        return
    started, error = _attempt(lambda: env.reset(seed=seed))
    if error is not None:
        # a stiff finger whose touching pose (the default touch tensions) lies
        # within the start's spread: the drawn start overlaps the object, and
        # the message says which range to change
        assert "raise object_ranges.touch_tension" in str(error), error
        return
    obs, info = started
    assert env.observation_space.contains(obs)
    for tension in (0.0, 2.0, 10.0):
        obs, reward, terminated, _, info = env.step(np.array([tension]))
        assert math.isfinite(reward)
        assert env.observation_space.contains(obs)
        assert np.all(np.isfinite(info["q"]))
        if terminated:
            assert info["termination_reason"] in (
                "joint_limit",
                "force_limit",
                "impact",
                "diverged",
                "success",
            )
            break


@pytest.mark.parametrize("name", FIELDS)
def test_numpy_scalars_are_taken_as_floats(name):
    params = FingerParams(**{name: np.float32(0.0625)})
    assert type(getattr(params, name)) is float
    assert getattr(params, name) == 0.0625
