"""Fuzzing the env's arguments, reset options and actions.

Whatever a caller passes, the env either refuses it with a ``TypeError`` or
``ValueError`` whose message names the argument, or runs with finite results
and observations inside the observation space that show the references (and,
without noise, the joints) as they truly are: nothing is clipped silently.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import funnelgrasp  # noqa: F401  (registers the ids)
from funnelgrasp.envs import TASKS, UnderactuatedFingerEnv
from funnelgrasp.envs import step_kernel as sk
from funnelgrasp.envs.sb3 import FingerSB3VecEnv
from funnelgrasp.envs.vector import UnderactuatedFingerVectorEnv
from funnelgrasp.tasks import OBS_FORCE_REFERENCE, OBS_PHASE, OBS_Q, OBS_TARGET
from tests.strategies import actions_for, env_kwargs, reset_options

_HEALTH = [HealthCheck.too_slow, HealthCheck.filter_too_much]
#: small enough that this module runs in well under a minute on two busy cores
FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=_HEALTH)
#: the ``expensive`` variants: each property over many more cases (minutes)
LONG = settings(max_examples=600, deadline=None, suppress_health_check=_HEALTH)


def _quick_and_long(check: Callable[..., None], **strategies: Any) -> tuple[Any, Any]:
    """Two tests of the property ``check``: a quick one and an ``expensive`` long one."""
    quick = FUZZ(given(**strategies)(check))
    long = pytest.mark.expensive(LONG(given(**strategies)(check)))
    return quick, long


def _attempt(call: Callable[[], Any], *errors: type[Exception]) -> tuple[Any, Any]:
    """``(call(), None)``, or ``(None, the error)`` if it raised one of ``errors``."""
    try:
        return call(), None
    except errors as error:
        return None, error


def _names_one_of(error: Exception, names: Any) -> bool:
    message = str(error)
    return any(str(name) in message for name in names)


def _check_observation(
    env: UnderactuatedFingerEnv, obs: np.ndarray, info: dict
) -> None:
    """In the space, finite, and the truth wherever the observation is noise-free."""
    assert obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    state = env.batch.task_state[0]
    # the references and the phase are never noisy: they must be exact
    assert obs[OBS_FORCE_REFERENCE] == np.float32(state[sk.S_FORCE_REFERENCE])
    assert obs[OBS_TARGET] == np.float32(state[sk.S_TARGET])
    phase = int(state[sk.S_PHASE])
    one_hot = np.zeros(3, np.float32)
    if phase >= 0:
        one_hot[phase] = 1.0
    np.testing.assert_array_equal(obs[OBS_PHASE : OBS_PHASE + 3], one_hot)
    if env.config.observation_noise is None and not info["termination_reason"]:
        np.testing.assert_array_equal(obs[OBS_Q], info["q"].astype(np.float32))


def _any_arguments_build_an_env_or_name_the_wrong_one(kwargs, seed):
    env, error = _attempt(
        lambda: UnderactuatedFingerEnv(**kwargs), TypeError, ValueError
    )
    event("refused" if error else "built")
    if error is not None:
        assert _names_one_of(error, kwargs), error
        return
    started, error = _attempt(lambda: env.reset(seed=seed), ValueError)
    event("reset refused" if error else "reset")
    if error is not None:
        # ranges every field of which is fine, but that together place a drawn
        # object where the drawn start overlaps it: the message names the range
        assert "object_ranges" in str(error), error
        return
    obs, info = started
    _check_observation(env, obs, info)
    space = env.action_space
    for action in (space.low, space.high, (space.low + space.high) / 2):
        obs, reward, terminated, truncated, info = env.step(action)
        assert math.isfinite(reward)
        assert not truncated  # the raw class leaves truncation to TimeLimit
        _check_observation(env, obs, info)
        if terminated:
            with pytest.raises(ResetNeeded, match="after the episode terminated"):
                env.step(action)
            break


_ENVS: dict[str, UnderactuatedFingerEnv] = {}


def _env(task: str, **kwargs: Any) -> UnderactuatedFingerEnv:
    """One env per configuration for the whole module (building is the slow part)."""
    key = repr((task, sorted(kwargs.items())))
    if key not in _ENVS:
        _ENVS[key] = UnderactuatedFingerEnv(task=task, **kwargs)
    return _ENVS[key]


def _any_reset_options_start_an_episode_or_name_the_wrong_one(task, options, noisy):
    env = _env(task, observation_noise="default" if noisy else None)
    started, error = _attempt(
        lambda: env.reset(seed=0, options=options), TypeError, ValueError
    )
    event("refused" if error else "started")
    if error is not None:
        assert _names_one_of(error, [repr(key) for key in options]), error
        return
    obs, info = started
    _check_observation(env, obs, info)
    # what was set is what the agent sees, exactly (no clipping)
    for key, column in (
        ("force_reference", OBS_FORCE_REFERENCE),
        ("target", OBS_TARGET),
    ):
        if key in options:
            assert obs[column] == np.float32(float(options[key]))
    if "q" in options:
        np.testing.assert_array_equal(info["q"], np.asarray(options["q"], float))
        if not noisy:
            np.testing.assert_array_equal(obs[OBS_Q], info["q"].astype(np.float32))
    if "qdot" in options:
        np.testing.assert_array_equal(info["qdot"], np.asarray(options["qdot"], float))


def _is_valid(
    action: Any, shape: tuple[int, ...], rows: np.ndarray | None = None
) -> bool:
    """Whether ``action`` is real numbers of ``shape``, finite (in ``rows``, if given)."""
    if not isinstance(action, np.ndarray) or action.dtype.kind != "f":
        return False
    if action.shape != shape:
        return False
    finite = np.isfinite(action)
    return bool(finite.all() if rows is None else finite[rows].all())


def _any_action_steps_or_is_refused_by_name(mode, data):
    env = _env("free", action_mode=mode)
    env.reset(seed=0)
    space = env.action_space
    action = data.draw(actions_for(space.shape))
    stepped, error = _attempt(lambda: env.step(action), TypeError, ValueError)
    event("refused" if error else "stepped")
    if error is not None:
        assert str(error).startswith("action must"), error
        assert not _is_valid(action, space.shape)
        return
    obs, reward, _, _, info = stepped
    assert _is_valid(action, space.shape)  # nothing else is taken
    limits = env.config.limits  # the exact bounds (the Box holds float32 images)
    bound = limits.tension_max if mode == "tendon" else limits.joint_torque_max
    low = 0.0 if mode == "tendon" else -bound
    np.testing.assert_array_equal(
        info["action"], np.clip(action.astype(np.float64), low, bound)
    )
    assert math.isfinite(reward)
    _check_observation(env, obs, info)


_VECTOR_ENVS: dict[str, UnderactuatedFingerVectorEnv] = {}
#: each vector env's envs whose episode ended on its last step (NEXT_STEP
#: resets them on the next)
_ENDED: dict[str, np.ndarray] = {}


def _any_vector_action_steps_or_is_refused_by_name(autoreset, data):
    if autoreset not in _VECTOR_ENVS:
        _VECTOR_ENVS[autoreset] = UnderactuatedFingerVectorEnv(
            num_envs=3,
            task="free",
            action_mode="joint_torque",
            max_episode_steps=3,  # envs often wait to be reset (NEXT_STEP)
            autoreset_mode=autoreset,
        )
        _VECTOR_ENVS[autoreset].reset(seed=0)
        _ENDED[autoreset] = np.zeros(3, bool)
    venv = _VECTOR_ENVS[autoreset]
    if autoreset == "DISABLED":  # never waits for a masked reset here
        venv.reset(seed=0)
        _ENDED[autoreset][:] = False
    # NEXT_STEP ignores the actions of the envs it resets, whatever they hold
    stepping = ~_ENDED[autoreset] if autoreset == "NEXT_STEP" else np.ones(3, bool)
    shape = venv.action_space.shape
    actions = data.draw(actions_for(shape))
    stepped, error = _attempt(lambda: venv.step(actions), TypeError, ValueError)
    event("refused" if error else "stepped")
    if error is not None:
        assert str(error).startswith("actions must"), error
        assert not _is_valid(actions, shape, stepping)
        if "finite" in str(error):  # the envs whose rows are bad, by index
            bad = np.flatnonzero(~np.isfinite(actions).all(axis=1) & stepping)
            assert f"the rows of envs {bad.tolist()} " in str(error), error
        return
    obs, reward, terminated, truncated, _ = stepped
    _ENDED[autoreset] = terminated | truncated
    assert _is_valid(actions, shape, stepping)
    assert np.isfinite(reward).all()
    assert venv.observation_space.contains(obs)


def _any_sb3_action_steps_or_is_refused_by_name(normalize, data):
    venv = FingerSB3VecEnv(num_envs=2, task="free", normalize_actions=normalize, seed=0)
    venv.reset()
    shape = (2, *venv.action_space.shape)
    actions = data.draw(actions_for(shape))

    def step() -> tuple:
        venv.step_async(actions)
        return venv.step_wait()

    stepped, error = _attempt(step, TypeError, ValueError)
    if error is not None:
        assert str(error).startswith("actions must"), error
        assert not _is_valid(actions, shape)
        return
    obs, reward, _, _ = stepped
    assert _is_valid(actions, shape)
    assert np.isfinite(reward).all()
    assert all(venv.observation_space.contains(row) for row in obs)  # the single Box


(
    test_any_arguments_build_an_env_or_name_the_wrong_one,
    test_any_arguments_build_an_env_or_name_the_wrong_one_at_length,
) = _quick_and_long(
    _any_arguments_build_an_env_or_name_the_wrong_one,
    kwargs=env_kwargs,
    seed=st.integers(0, 2**32),
)
(
    test_any_reset_options_start_an_episode_or_name_the_wrong_one,
    test_any_reset_options_start_an_episode_or_name_the_wrong_one_at_length,
) = _quick_and_long(
    _any_reset_options_start_an_episode_or_name_the_wrong_one,
    task=st.sampled_from(TASKS),
    options=reset_options,
    noisy=st.booleans(),
)
(
    test_any_action_steps_or_is_refused_by_name,
    test_any_action_steps_or_is_refused_by_name_at_length,
) = _quick_and_long(
    _any_action_steps_or_is_refused_by_name,
    mode=st.sampled_from(("tendon", "joint_torque")),
    data=st.data(),
)
(
    test_any_vector_action_steps_or_is_refused_by_name,
    test_any_vector_action_steps_or_is_refused_by_name_at_length,
) = _quick_and_long(
    _any_vector_action_steps_or_is_refused_by_name,
    autoreset=st.sampled_from(("NEXT_STEP", "SAME_STEP", "DISABLED")),
    data=st.data(),
)
(
    test_any_sb3_action_steps_or_is_refused_by_name,
    test_any_sb3_action_steps_or_is_refused_by_name_at_length,
) = _quick_and_long(
    _any_sb3_action_steps_or_is_refused_by_name, normalize=st.booleans(), data=st.data()
)
