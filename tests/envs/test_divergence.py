"""Divergence caught where it starts: the step-length check and the energy balance."""

from __future__ import annotations

import re

import gymnasium as gym
import numpy as np
import pytest

import funnelgrasp  # noqa: F401  (registers the env)
from funnelgrasp.envs import step_kernel
from funnelgrasp.plant import FingerPlant
from funnelgrasp.plant.energy import ENERGY_TOLERANCE
from funnelgrasp.sim.integrators import rk4_step
from funnelgrasp.supervisors import EventSwitching, FunnelSupervisor

ENV_ID = "UnderactuatedFinger-v0"
#: a long, heavy proximal link and a short, stiff distal one, undamped
SPINNING = {
    "l_p": 3.9,
    "l_d": 0.0176,
    "m_p": 1.6e-4,
    "k_d": 0.92,
    "d_p": 0.0,
    "d_d": 0.0,
}
WIDE_JOINTS = {"joint_limits": ((-50.0, 50.0), (-50.0, 50.0))}


def _limit_of(message: str) -> float:
    return float(re.search(r"needs physics_dt <= ([0-9.e+-]+) s", message)[1])


def _balance(env, actions):
    """Run ``actions``; return (reason, steps, gains, losses) from numpy's energy and work.

    ``gains``: the most energy gained beyond the inputs' work over any stretch,
    ``losses``: the most lost, both over the episode's energy scale.
    """
    batch = env.unwrapped.batch
    config = env.unwrapped.config
    plant = FingerPlant(config.params)
    radii = config.params.tendon_jacobian
    energy = [float(plant.energy(batch.x[0]))]
    work = [0.0]
    q = batch.x[0, :2].copy()
    steps = 0
    for action in actions:
        steps += 1
        _, _, terminated, truncated, info = env.step(action)
        applied = info["action"]
        torque = applied[0] * radii if config.action_mode == "tendon" else applied
        work.append(work[-1] + float(torque @ (batch.x[0, :2] - q)))
        q = batch.x[0, :2].copy()
        energy.append(float(plant.energy(batch.x[0])))
        if terminated or truncated:
            break
    created = np.array(energy) - energy[0] - np.array(work)
    scale = max(batch.packed_config[step_kernel.C_ENERGY_FLOOR], max(energy))
    gains = np.max(created - np.minimum.accumulate(created)) / scale
    return info["termination_reason"], steps, gains, -created.min() / scale


# -- the step-length check ----------------------------------------------------------
def test_a_1e8_object_at_1_ms_is_refused_with_the_largest_step_named():
    stiff = {"contact_stiffness": (1e8, 1e8)}
    with pytest.raises(ValueError, match=r"physics_dt = 0.001 s is too long") as error:
        gym.make(ENV_ID, task="full", physics_dt=1e-3, object_ranges=stiff)
    message = str(error.value)
    assert "1e+08 N/m^1.5" in message
    assert "linearised at 5 N" in message
    limit = _limit_of(message)
    assert 1e-4 < limit < 1e-3
    gym.make(ENV_ID, task="full", physics_dt=limit, object_ranges=stiff).close()


def test_the_default_step_passes_with_room_for_the_default_objects():
    """Default finger and object ranges: 1e-4 s is well inside the limit."""
    for task in ("free", "approach", "full"):
        gym.make(ENV_ID, task=task).close()
    with pytest.raises(ValueError, match="too long") as error:
        gym.make(ENV_ID, task="full", physics_dt=1e-2)
    assert 2e-4 < _limit_of(str(error.value)) < 1e-3


# -- the energy balance -------------------------------------------------------------
def test_the_spinning_finger_passes_the_step_check_and_diverges_as_diverged():
    """Its linear fastest mode (about 1333 rad/s) is resolved at 1e-4 s, but random
    torques spin the distal link past what the step resolves: the energy balance
    breaks, and the episode ends as ``diverged``, not as a joint or force limit."""
    rng = np.random.default_rng(1)
    actions = rng.uniform(-0.2, 0.2, (1000, 2))
    env = gym.make(
        ENV_ID,
        task="free",
        params=SPINNING,
        action_mode="joint_torque",
        limits=WIDE_JOINTS,
    )
    env.reset(seed=1)
    reason, steps, gains, losses = _balance(env, actions)
    assert reason == "diverged"
    assert max(gains, losses) > ENERGY_TOLERANCE
    assert np.all(np.isfinite(env.unwrapped.batch.x))
    # a ten times shorter step follows the same actions without breaking the balance
    fine = gym.make(
        ENV_ID,
        task="free",
        params=SPINNING,
        action_mode="joint_torque",
        limits=WIDE_JOINTS,
        physics_dt=1e-5,
    )
    fine.reset(seed=1)
    reason, fine_steps, gains, losses = _balance(fine, actions[:steps])
    assert reason == ""
    assert fine_steps == steps
    assert max(gains, losses) < ENERGY_TOLERANCE


def _random_params(rng):
    def log_uniform(low, high):
        return float(np.exp(rng.uniform(np.log(low), np.log(high))))

    damping = 0.0 if rng.uniform() < 0.5 else log_uniform(1e-5, 1e-2)
    return {
        "l_p": log_uniform(0.01, 4.0),
        "l_d": log_uniform(0.01, 4.0),
        "m_p": log_uniform(1e-4, 1.0),
        "m_d": log_uniform(1e-4, 1.0),
        "k_p": log_uniform(1e-3, 10.0),
        "k_d": log_uniform(1e-3, 10.0),
        "r_p": log_uniform(2e-3, 5e-2),
        "r_d": log_uniform(2e-3, 5e-2),
        "d_p": damping,
        "d_d": damping,
    }


@pytest.mark.parametrize("seed", range(3))
def test_wide_random_fingers_keep_the_balance_or_are_flagged(seed):
    """Whenever the step check passes, the run keeps its energy balance (measured
    here in numpy, independently of the kernel) or ends as ``diverged``; and a
    run flagged did break it (no false alarm)."""
    rng = np.random.default_rng(seed)
    counts = {"kept": 0, "flagged": 0, "refused": 0}
    for n in range(10):
        params = _random_params(rng)
        mode = ("tendon", "joint_torque")[n % 2]
        try:
            env = gym.make(
                ENV_ID, task="free", params=params, action_mode=mode, limits=WIDE_JOINTS
            )
        except ValueError as error:  # the step check refused this finger
            if "too long" not in str(error):
                raise
            counts["refused"] += 1
            continue
        env.action_space.seed(n)
        env.reset(seed=n)
        actions = [env.action_space.sample() for _ in range(300)]
        reason, _, gains, losses = _balance(env, actions)
        conservative = params["d_p"] == 0.0
        broken = gains > ENERGY_TOLERANCE or (
            conservative and losses > ENERGY_TOLERANCE
        )
        if reason == "diverged":
            counts["flagged"] += 1
            # numpy's balance, one step coarser than the kernel's, sees it broken too
            assert gains > 0.5 * ENERGY_TOLERANCE or losses > 0.5 * ENERGY_TOLERANCE
        else:
            counts["kept"] += 1
            assert not broken, (params, mode, gains, losses)
    assert counts["kept"] > 0


# -- normal episodes never trip it ----------------------------------------------------
@pytest.mark.parametrize(
    "task", ["free", "approach", "stabilize", "manipulate", "full"]
)
@pytest.mark.parametrize("mode", ["tendon", "joint_torque"])
def test_random_actions_on_the_default_finger_never_diverge(task, mode):
    env = gym.make(ENV_ID, task=task, action_mode=mode, max_episode_steps=1500)
    for seed in range(3):
        env.action_space.seed(seed)
        env.reset(seed=seed)
        while True:
            *_, terminated, truncated, info = env.step(env.action_space.sample())
            assert not info["diverged"], (task, mode, seed, info["time"])
            if terminated or truncated:
                break


@pytest.mark.parametrize("policy", [FunnelSupervisor, EventSwitching])
def test_the_controllers_never_diverge(policy):
    env = gym.make(ENV_ID, task="full")
    supervisor = policy()
    for seed in range(2):
        obs, _ = env.reset(seed=seed)
        start = True
        while True:
            action, _ = supervisor.predict(obs, episode_start=start)
            start = False
            obs, _, terminated, truncated, info = env.step(action)
            assert not info["diverged"], (policy.__name__, seed, info["time"])
            if terminated or truncated:
                break


def test_the_physics_is_the_plain_kernels_bit_for_bit():
    """The balance only reads the state: the env's trajectory is rk4_step's."""
    env = gym.make(ENV_ID, task="full")
    env.action_space.seed(0)
    env.reset(seed=0)
    batch = env.unwrapped.batch
    x = batch.x.copy()
    p = batch.p.copy()
    for _ in range(300):
        action = env.action_space.sample()
        *_, terminated, _, info = env.step(action)
        u = np.zeros((1, 5))
        u[0, 0] = info["action"][0]
        x, _ = rk4_step(x, u, p, dt=batch.substep, n_steps=batch.n_substeps)
        assert np.array_equal(x, batch.x)
        if terminated:
            break
