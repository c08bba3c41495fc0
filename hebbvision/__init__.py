"""hebbvision: purely visual pose stabilization with bootstrappable, bio-plausible control laws.

A batched torch simulator of a fully actuated rigid body on SE(3) that sees 3D worlds through the
*Drosophila* compound eye, the control laws of Han, Censi, Straw & Murray as one tensor controller,
and Hebbian bootstrapping of its control tensors. Every name is imported on first use, so ``import
hebbvision`` (and the programs' entry points, which start by importing ``hebbvision.programs.cli``) costs
nothing before the programs' Ctrl-C and error handling is in place (docs/architecture.md: the layers).
It registers the Gymnasium id ``hebbvision/PoseStabilization-v0`` for when gymnasium is imported
(``hebbvision.registration``: no import of gymnasium here).
"""

import importlib

from .registration import register_when_imported

__version__ = "0.3.0"

register_when_imported()

_LAZY = {
    "Config": "config",
    "ConfigError": "config",
    "load_config": "config",
    "save_config": "config",
    "BodyParams": "body.dynamics",
    "BodyState": "body.dynamics",
    "NonFiniteStateError": "body.dynamics",
    "RigidBody": "body.dynamics",
    "Eye": "eye.map",
    "get_eye": "eye.registry",
    "available_eyes": "eye.registry",
    "apply_faults": "eye.faults",
    "eye_from_config": "eye.faults",
    "World": "scenes",
    "get_world": "scenes",
    "load_world": "scenes",
    "WorldLoadError": "scenes",
    "Simulator": "sim.simulator",
    "Observation": "sim.simulator",
    "EyeRenderer": "render.renderer",
    "TensorController": "control",
    "make_law": "control",
    "law_from_config": "control",
    "load_controller": "runs.checkpoint",
    "CheckpointError": "runs.checkpoint",
    "train": "programs.train",
    "closed_loop": "evaluation",
    "evaluate": "programs.evaluate",
    "fly": "sim.episodes",
    "Start": "sim.episodes",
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
    "apply_faults",
    "available_eyes",
    "closed_loop",
    "evaluate",
    "eye_from_config",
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
