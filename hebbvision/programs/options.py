"""What every program does with its command line: ``parse_program`` parses it (``hebbvision.config``) and
checks the names that only the registries above the config know (ray caster, eye, world, law), so a
misspelt name is a one-line error before any work instead of a KeyError deep in the set-up."""

from __future__ import annotations

from ..config import Config, parse_args, require
from ..control import available_laws
from ..eye.registry import available_eyes
from ..render import available_raycasters
from ..scenes import available_worlds

__all__ = ["check_names", "parse_program"]


def parse_program(argv: list[str] | None, prog: str, description: str, options: type | None = None):
    """``hebbvision.config.parse_args`` (-> the Config and an instance of the ``options`` dataclass) and
    ``check_names``."""
    cfg, parsed = parse_args(argv, prog, description, options)
    check_names(cfg)
    return cfg, parsed


def check_names(cfg: Config) -> None:
    """ConfigError naming the key, the value and the names available here, for a name no registry has."""
    for key, value, names in (
        ("render.backend", cfg.render.backend, available_raycasters()),
        ("eye.name", cfg.eye.name, available_eyes()),
        ("world.name", cfg.world.name, [*available_worlds(), "mesh"]),
        ("control.law", cfg.control.law, available_laws()),
    ):
        require(key, value, value in names, f"one of {', '.join(names)}")
