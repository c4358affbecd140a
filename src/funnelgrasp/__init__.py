"""funnelgrasp: funnel-based control of an under-actuated compliant finger.

Importing the package registers ``UnderactuatedFinger-v0`` with Gymnasium;
``gym.make("funnelgrasp:UnderactuatedFinger-v0")`` imports it for you.
"""

from gymnasium.envs.registration import register, registry

from funnelgrasp.plant import FingerModel, FingerParams, FingerPlant
from funnelgrasp.tasks import CONTROL_DT, MAX_EPISODE_STEPS

__version__ = "0.1.0"

if "UnderactuatedFinger-v0" not in registry:
    register(
        id="UnderactuatedFinger-v0",
        entry_point="funnelgrasp.envs.finger:UnderactuatedFingerEnv",
        vector_entry_point="funnelgrasp.envs.vector:UnderactuatedFingerVectorEnv",
        max_episode_steps=MAX_EPISODE_STEPS,
    )

__all__ = [
    "CONTROL_DT",
    "MAX_EPISODE_STEPS",
    "FingerModel",
    "FingerParams",
    "FingerPlant",
    "__version__",
]
