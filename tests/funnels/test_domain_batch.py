"""The domain measurement gives every start the record it gets alone.

Start by start, for each of the grasp's funnels, on the measurement's sensors
and on ten times their noise, and for the trained approach agent: the seed,
the options, the features, the observer's error, the outcome and its time
equal, bit for bit, one finger at a time and with fewer fingers than starts
(a finger takes the next start when one ends).
"""

from __future__ import annotations

import dataclasses

import pytest

from funnelgrasp.controllers import GraspApproachController
from funnelgrasp.experiments.funnels import HORIZON, measure_domain
from funnelgrasp.funnels import Box, Funnel, proposed_funnels
from funnelgrasp.plant import FingerModel


def _both(funnel: Funnel, name: str, samples: int, seed: int, noise_scale: float):
    """The measurement of the same starts one at a time and two at a time."""
    args = (name, samples, seed, funnel, noise_scale)
    return measure_domain(*args, fingers=1), measure_domain(*args, fingers=2)


def _assert_same(serial, batched) -> None:
    for k, (expected, got) in enumerate(
        zip(serial.starts, batched.starts, strict=True)
    ):
        assert got == expected, f"start {k}"
    assert batched == serial


@pytest.mark.parametrize(("noise_scale", "seed"), [(1.0, 0), (10.0, 2)])
@pytest.mark.parametrize("name", list(HORIZON))
def test_each_start_ends_as_it_does_alone(
    name: str, noise_scale: float, seed: int
) -> None:
    funnel = next(f for f in proposed_funnels() if f.name == name)
    serial, batched = _both(funnel, name, 5, seed, noise_scale)
    _assert_same(serial, batched)
    if (name, seed) == ("manipulate", 0):  # not only successes: one fails
        assert serial.outcomes == {"reached": 4, "force_limit": 1}


def test_a_start_that_times_out_ends_so_in_the_batch_too() -> None:
    """The hold's controller against a goal it cannot hold (a force it never
    presses with): every start times out at the horizon, on either path."""
    hold = next(f for f in proposed_funnels() if f.name == "hold")
    never = dataclasses.replace(hold, goal=Box({"force": (50.0, 60.0)}))
    serial, batched = _both(never, "hold", 3, 1, 1.0)
    assert serial.outcomes == {"timeout": 3}
    assert {s["time"] for s in serial.starts} == {HORIZON["hold"]}
    _assert_same(serial, batched)


def test_a_funnel_of_its_own_is_measured_on_the_same_runner() -> None:
    """A user's funnel (a controller of its own, under a name of its own) runs
    through the same runner, compiled, and one that cannot reach the goal is
    measured so."""
    approach = proposed_funnels()[1]
    rest = FingerModel().static_equilibrium(0.0)
    idle = Funnel(
        "my-approach",
        approach.domain,
        approach.goal,
        make=lambda obs, estimate: GraspApproachController(
            target=rest, duration=0.2, action_mode="tendon"
        ),
    )
    # a controller that holds the rest pose never touches: measured so
    one, two = _both(idle, "approach", 2, 0, 1.0)
    assert one.outcomes == {"timeout": 2}
    assert one.reached == 0
    assert one.lower_bound == 0.0
    _assert_same(one, two)


def test_the_trained_approach_agent_runs_batched_to_the_same_records() -> None:
    """The learned funnel (an SB3 agent, a kind of the bank) from the approach's
    starts; its goal here the finger at rest, which each start reaches at its
    own time, so the times say the trajectories are the single path's."""
    pytest.importorskip("stable_baselines3")
    from funnelgrasp.rl.funnel import LEARNED_ROLE, load_learned_chain

    learned = load_learned_chain("policies/ppo-approach/best_model.zip")[1]
    at_rest = dataclasses.replace(learned, goal=Box({"speed": (0.0, 0.05)}))
    for noise_scale, seed in [(1.0, 0), (10.0, 2)]:
        serial, batched = _both(at_rest, LEARNED_ROLE, 3, seed, noise_scale)
        assert serial.outcomes == {"reached": 3}
        assert len({s["time"] for s in serial.starts}) == 3
        _assert_same(serial, batched)
