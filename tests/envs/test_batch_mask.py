"""``FingerBatch.step(..., active=mask)``: the masked rows wait, the others step as without a mask."""

import numpy as np
import pytest

from funnelgrasp.envs.finger import make_batch
from funnelgrasp.plant import kernel

#: the arrays a step writes, each env's row its own
STATE = ("x", "status", "task_state", "out", "terms", "applied_action", "_obs")


def _pair(n, task):
    """Two batches reset alike (env ``i`` seeded ``100 + i``)."""
    batches = [make_batch(n, max_episode_steps=60, task=task) for _ in range(2)]
    for batch in batches:
        batch.reset_seeded(range(n), [100 + i for i in range(n)])
    return batches


@pytest.mark.parametrize(
    ("task", "n"),
    [("full", 6), ("approach", 6), ("full", kernel.PARALLEL_THRESHOLD)],
)  # the last takes the threaded kernel
def test_masked_rows_wait_and_the_others_step_as_without_a_mask(task, n, rng):
    masked, plain = _pair(n, task)
    active = np.zeros(n, dtype=bool)
    active[::2] = True
    before = {name: getattr(masked, name)[~active].copy() for name in STATE}
    ended = 0
    for _ in range(80):
        action = rng.uniform(0.0, 10.0, (n, 1))
        obs_m, reward_m, term_m, trunc_m = masked.step(action, active=active)
        obs_p, reward_p, term_p, trunc_p = plain.step(action)
        # the active rows: bit for bit the step without the mask
        for name in STATE:
            np.testing.assert_array_equal(
                getattr(masked, name)[active], getattr(plain, name)[active]
            )
        np.testing.assert_array_equal(obs_m[active], obs_p[active])
        np.testing.assert_array_equal(reward_m[active], reward_p[active])
        np.testing.assert_array_equal(term_m[active], term_p[active])
        np.testing.assert_array_equal(trunc_m[active], trunc_p[active])
        # the waiting rows: untouched, reporting nothing
        for name in STATE:
            np.testing.assert_array_equal(getattr(masked, name)[~active], before[name])
        np.testing.assert_array_equal(obs_m[~active], before["_obs"])
        assert not reward_m[~active].any()
        assert not term_m[~active].any()
        assert not trunc_m[~active].any()
        ended_now = np.flatnonzero((term_p | trunc_p) & active)
        ended += ended_now.size
        # restart the ended episodes alike, so that the rows keep stepping
        for batch in (masked, plain):
            batch.reset_seeded(ended_now, [1000 + int(i) for i in ended_now])
    assert ended > 0, "the rollout must cross episode boundaries"


def test_the_inactive_rows_actions_are_not_read(rng):
    n = 4
    masked, plain = _pair(n, "full")
    active = np.array([True, False, True, False])
    action = rng.uniform(0.0, 10.0, (n, 1))
    garbage = action.copy()
    garbage[~active] = np.nan  # waiting rows may hold anything
    masked.step(garbage, active=active)
    plain.step(action)
    np.testing.assert_array_equal(masked.x[active], plain.x[active])
    garbage[0, 0] = np.inf
    with pytest.raises(ValueError, match=r"\[0\]"):  # names the active env only
        masked.step(garbage, active=active)


def test_an_all_true_mask_is_the_step_without_one(rng):
    masked, plain = _pair(4, "full")
    for _ in range(30):
        action = rng.uniform(0.0, 10.0, (4, 1))
        got = masked.step(action, active=np.ones(4, dtype=bool))
        want = plain.step(action)
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    ("active", "error"),
    [
        (np.ones(3, dtype=bool), ValueError),
        (np.ones((4, 1), dtype=bool), ValueError),
        (np.ones(4), TypeError),
        ([1, 0, 1, 0], TypeError),
    ],
)
def test_a_bad_mask_is_refused(active, error):
    batch = _pair(4, "full")[0]
    with pytest.raises(error, match="active"):
        batch.step(np.ones((4, 1)), active=active)
