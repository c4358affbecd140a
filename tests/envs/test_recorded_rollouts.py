"""Today's env against rollouts recorded from the code of before (``recorded_rollouts.py``)."""

import numpy as np
import pytest

from funnelgrasp.tasks import TASKS
from tests.envs.recorded_rollouts import DATA, STEPS, rollout

RECORDED = dict(np.load(DATA))


@pytest.mark.parametrize("workload", STEPS)
@pytest.mark.parametrize("task", TASKS)
def test_the_env_gives_the_recorded_rollouts(task, workload):
    today = rollout(task, workload)
    recorded = {key: RECORDED[f"{task}/{workload}/{key}"] for key in today}
    assert recorded["ended"].any(), "the recording must cross episode boundaries"
    # the physics within 1e-8 rad, everything the agent sees as it was
    np.testing.assert_allclose(today["q"], recorded["q"], rtol=0.0, atol=1e-8)
    np.testing.assert_array_equal(today["obs"], recorded["obs"])
    np.testing.assert_array_equal(today["reward"], recorded["reward"])
    np.testing.assert_array_equal(today["ended"], recorded["ended"])
