"""Typed configuration: one dataclass per section, YAML files, command-line overrides.

    cfg = load_config("configs/forest.yaml", ["--dynamics.dt", "0.005"])

Sections: ``physics.py`` (run, dynamics, eye, optics, world, render, sim, control), ``learning.py``
(bootstrap, backprop), ``evaluation.py`` (eval), ``animation.py`` (animation), ``env.py`` (env, the
Gymnasium environment); ``parse.py`` holds ``Config`` and its parser.
"""

from .animation import AnimationConfig
from .base import ConfigError, require
from .env import EnvConfig
from .evaluation import EvalConfig
from .learning import BackpropConfig, BootstrapConfig
from .parse import (
    Config,
    build_parser,
    config_from_dict,
    config_from_yaml,
    config_to_dict,
    config_yaml,
    ideal_eye_config,
    load_config,
    parse_args,
    save_config,
    sections,
    with_subrays,
)
from .physics import (
    ControlConfig,
    DynamicsConfig,
    EyeConfig,
    FaultConfig,
    OpticsConfig,
    RenderConfig,
    RunConfig,
    SimConfig,
    WorldConfig,
)

__all__ = [
    "AnimationConfig",
    "BackpropConfig",
    "BootstrapConfig",
    "Config",
    "ConfigError",
    "ControlConfig",
    "DynamicsConfig",
    "EnvConfig",
    "EvalConfig",
    "EyeConfig",
    "FaultConfig",
    "OpticsConfig",
    "RenderConfig",
    "RunConfig",
    "SimConfig",
    "WorldConfig",
    "build_parser",
    "config_from_dict",
    "config_from_yaml",
    "config_to_dict",
    "config_yaml",
    "ideal_eye_config",
    "load_config",
    "parse_args",
    "require",
    "save_config",
    "sections",
    "with_subrays",
]
