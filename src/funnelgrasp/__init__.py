"""funnelgrasp: funnel-based control of an under-actuated compliant finger.

Importing the package registers ``UnderactuatedFinger-v0`` with Gymnasium (the
task a keyword, ``task="full"`` by default) and one id per task with that task
preset: ``UnderactuatedFingerFree-v0``, ``UnderactuatedFingerApproach-v0``,
``UnderactuatedFingerStabilize-v0``, ``UnderactuatedFingerManipulate-v0`` and
``UnderactuatedFingerFull-v0`` (for tools that key their settings by id, or
take ``task`` for the id). ``gym.make("funnelgrasp:<id>")`` imports the package
for you, in a worker process too.
"""

from gymnasium.envs.registration import register, registry

from funnelgrasp.plant import FingerModel, FingerParams, FingerPlant
from funnelgrasp.tasks import CONTROL_DT, ENV_ID, MAX_EPISODE_STEPS, TASK_IDS

__version__ = "0.1.0"

for _id, _kwargs in ((ENV_ID, {}), *((i, {"task": t}) for t, i in TASK_IDS.items())):
    if _id not in registry:
        register(
            id=_id,
            entry_point="funnelgrasp.envs.finger:UnderactuatedFingerEnv",
            vector_entry_point="funnelgrasp.envs.vector:UnderactuatedFingerVectorEnv",
            max_episode_steps=MAX_EPISODE_STEPS,
            kwargs=_kwargs,
        )

__all__ = [
    "CONTROL_DT",
    "ENV_ID",
    "MAX_EPISODE_STEPS",
    "TASK_IDS",
    "FingerModel",
    "FingerParams",
    "FingerPlant",
    "__version__",
]
