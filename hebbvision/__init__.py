"""hebbvision: purely visual pose stabilization with bootstrappable, bio-plausible control laws.

A batched torch simulator of a fully actuated rigid body on SE(3) that sees 3D worlds through the
*Drosophila* compound eye, the control laws of Han, Censi, Straw & Murray as one tensor controller,
and Hebbian bootstrapping of its control tensors. Heavy submodules (scenes, render, learning, programs) are
imported on first use of their names, so ``import hebbvision`` stays light (docs/architecture.md: the
layers).
"""

import importlib

from .config import Config, ConfigError, load_config, save_config
from .dynamics import BodyParams, BodyState, NonFiniteStateError, RigidBody

__version__ = "0.1.0"

_LAZY = {
    "Eye": "eye",
    "get_eye": "eye",
    "available_eyes": "eye",
    "World": "scenes",
    "get_world": "scenes",
    "load_world": "scenes",
    "WorldLoadError": "scenes",
    "Simulator": "simulator",
    "Observation": "simulator",
    "EyeRenderer": "render.renderer",
    "TensorController": "control",
    "make_law": "control",
    "law_from_config": "control",
    "load_controller": "checkpoint",
    "CheckpointError": "checkpoint",
    "train": "programs.train",
    "closed_loop": "evaluation",
    "evaluate": "programs.evaluate",
    "fly": "episodes",
    "Start": "episodes",
    "FlightAnimator": "animation",
    "ChaseCamera": "animation",
    "PoseStabilizationEnv": "envs",
    "PoseStabilizationVectorEnv": "envs",
}

__all__ = [
    "BodyParams",
    "BodyState",
    "ChaseCamera",
    "CheckpointError",
    "Config",
    "ConfigError",
    "Eye",
    "EyeRenderer",
    "FlightAnimator",
    "NonFiniteStateError",
    "Observation",
    "PoseStabilizationEnv",
    "PoseStabilizationVectorEnv",
    "RigidBody",
    "Simulator",
    "Start",
    "TensorController",
    "World",
    "WorldLoadError",
    "__version__",
    "available_eyes",
    "closed_loop",
    "evaluate",
    "fly",
    "get_eye",
    "get_world",
    "law_from_config",
    "load_config",
    "load_controller",
    "load_world",
    "make_law",
    "save_config",
    "train",
]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'hebbvision' has no attribute {name!r}")
