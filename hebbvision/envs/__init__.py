"""Pose stabilization as a Gymnasium environment, over the batched simulator.

    import gymnasium, hebbvision.envs                     # importing hebbvision.envs registers the id
    env = gymnasium.make("hebbvision/PoseStabilization-v0", config="configs/smoke.yaml")
    envs = gymnasium.make_vec("hebbvision/PoseStabilization-v0", num_envs=64, config="configs/forest.yaml")

(or ``gymnasium.make("hebbvision.envs:hebbvision/PoseStabilization-v0", ...)``, which imports it).
``make`` gives the single-body ``PoseStabilizationEnv``; ``make_vec`` the batched
``PoseStabilizationVectorEnv`` (all bodies in one simulator; next-step autoreset). Observations,
actions, reward and termination: ``core.py`` and the ``env`` config section.
"""

import gymnasium

from .core import PoseStabilization
from .gym import PoseStabilizationEnv, PoseStabilizationVectorEnv, resolve_config

__all__ = [
    "ENV_ID",
    "PoseStabilization",
    "PoseStabilizationEnv",
    "PoseStabilizationVectorEnv",
    "resolve_config",
]

ENV_ID = "hebbvision/PoseStabilization-v0"
"""The id registered with gymnasium."""

if ENV_ID not in gymnasium.registry:
    gymnasium.register(
        id=ENV_ID,
        entry_point="hebbvision.envs.gym:PoseStabilizationEnv",
        vector_entry_point="hebbvision.envs.gym:PoseStabilizationVectorEnv",
    )
