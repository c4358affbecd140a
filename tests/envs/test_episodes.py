"""Episodes drawn together are those each env draws alone, to the last bit."""

import numpy as np
import pytest

import funnelgrasp  # noqa: F401  (registers the ids)
from funnelgrasp.envs import ObjectRanges
from funnelgrasp.envs.episodes import EpisodeSampler, sample_episode
from funnelgrasp.envs.finger import make_batch
from funnelgrasp.plant import FingerModel, FingerParams, FingerPlant, contact_state
from funnelgrasp.plant.sensors import NoiseStream
from funnelgrasp.tasks import TASKS, object_material, place_touching, task_spec


def reference_sample_episode(task, params, ranges, rng):
    """The per-env draw the batched one replaced, kept as it was: the reference.

    Returns:
        ``(q, qdot, obj, noise, force_reference, target, initial_force)`` and
        the number of objects drawn.
    """

    def uniform(bounds):
        return float(rng.uniform(bounds[0], bounds[1]))

    def material(movable):
        return object_material(uniform, ranges, movable)

    model = FingerModel(params)
    tries = 0
    movable = (
        task in ("manipulate", "full") or rng.uniform() < ranges.movable_probability
    )
    episode_force_ref = uniform(ranges.force_reference)
    target = uniform(ranges.target)
    force = uniform(ranges.initial_force)
    if task == "free":
        q = params.q_rest + rng.uniform(
            -task_spec(task).start_spread, task_spec(task).start_spread, 2
        )
        obj = None
    elif task in ("approach", "full"):
        q = params.q_rest + rng.uniform(
            -task_spec(task).start_spread, task_spec(task).start_spread, 2
        )
        for _ in range(20):  # redraw the rare object that overlaps the open finger
            tries += 1
            obj = place_touching(
                model,
                uniform(ranges.touch_tension),
                uniform(ranges.approach_angle),
                material(movable),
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
        tension = uniform(ranges.touch_tension)
        q = model.static_equilibrium(tension)
        drawn = material(movable)
        penetration = (force / drawn["contact_stiffness"]) ** (1 / 1.5)
        obj = place_touching(
            model, tension, uniform(ranges.approach_angle), drawn, penetration
        )
    episode = (
        np.asarray(q, dtype=np.float64),
        np.zeros(2),
        obj,
        NoiseStream.draw(rng),
        episode_force_ref if task in ("stabilize", "manipulate", "full") else 0.0,
        target if task in ("manipulate", "full") else 0.0,
        force,
    )
    return episode, tries


#: the default ranges, ranges under which the object is movable half the
#: time, and ranges that place some objects so near the open finger that the
#: approach redraws them (a few of them all 20 times)
RANGES = {
    "default": ObjectRanges(),
    "mixed": ObjectRanges(movable_probability=0.5),
    "redraws": ObjectRanges(touch_tension=(0.0, 0.1), movable_probability=0.3),
}
SEEDS = range(40)


@pytest.mark.parametrize("ranges", RANGES, ids=str)
@pytest.mark.parametrize("task", TASKS)
def test_a_batch_of_episodes_is_each_env_drawn_alone(task, ranges):
    params, object_ranges = FingerParams(), RANGES[ranges]
    alone = [np.random.default_rng(seed) for seed in SEEDS]
    together = [np.random.default_rng(seed) for seed in SEEDS]
    batch = EpisodeSampler(task, params, object_ranges).draw(together)
    for k, rng in enumerate(alone):
        (q, qdot, obj, noise, force_reference, target, force), _ = (
            reference_sample_episode(task, params, object_ranges, rng)
        )
        np.testing.assert_array_equal(batch.q[k], q)
        np.testing.assert_array_equal(batch.qdot[k], qdot)
        assert batch.object_of(k) == obj
        expected_row = FingerPlant(params, obj).pack()
        np.testing.assert_array_equal(batch.plant_rows[k], expected_row)
        assert (int(batch.noise_key[k]), float(batch.noise_phase[k])) == noise
        assert batch.force_reference[k] == force_reference
        assert batch.target[k] == target
        assert batch.initial_force[k] == force
        # the same draws in the same order: the generators end in the same state
        assert together[k].bit_generator.state == rng.bit_generator.state
        episode = sample_episode(task, params, object_ranges, np.random.default_rng(k))
        assert episode.obj == obj
        np.testing.assert_array_equal(episode.q, q)


@pytest.mark.parametrize("task", ["approach", "full"])
def test_the_redraws_happen(task):
    """The "redraws" ranges make some approaches draw again, a few up to the cap."""
    tries = [
        reference_sample_episode(
            task, FingerParams(), RANGES["redraws"], np.random.default_rng(seed)
        )[1]
        for seed in SEEDS
    ]
    assert min(tries) == 1
    assert any(1 < t < 20 for t in tries)
    assert max(tries) == 20


@pytest.mark.parametrize("task", TASKS)
def test_resetting_envs_together_is_resetting_each_alone(task):
    """One reset of many envs leaves each as a reset of it alone would."""
    n = 12
    together = make_batch(n, task=task)
    alone = make_batch(n, task=task)
    together.reset_seeded(range(n), [7 + i for i in range(n)])
    for i in range(n):
        alone.reset_seeded([i], [7 + i])
    for _ in range(3):  # and again, continuing each env's generator
        np.testing.assert_array_equal(together.observation(), alone.observation())
        for name in ("x", "p", "task_state", "keys", "out", "status"):
            np.testing.assert_array_equal(
                getattr(together, name), getattr(alone, name), err_msg=name
            )
        assert list(together.plants) == list(alone.plants)
        resetting = [1, 4, 5, 11]
        together.reset_seeded(resetting, [None] * len(resetting))
        for i in resetting:
            alone.reset_seeded([i], [None])
