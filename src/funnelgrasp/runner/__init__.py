"""The one episode runner: any policy, any number of episodes at once, one record each.

:func:`run_episodes` runs a policy's episodes over the batched env, each
finger starting the next seed when its episode ends; :func:`run_episode`
is one episode of a single env. ``evaluate``, ``compare``, ``demo`` and the
funnels' domain measurement all run here, and every episode's record says
which code ran it (compiled or Python, the rule and the laws).
"""

from funnelgrasp.runner.episodes import (
    PolicyPath,
    policy_path,
    run_episode,
    run_episodes,
)
from funnelgrasp.runner.record import STEADY_WINDOW, episode_cause, episode_record

__all__ = [
    "STEADY_WINDOW",
    "PolicyPath",
    "episode_cause",
    "episode_record",
    "policy_path",
    "run_episode",
    "run_episodes",
]
