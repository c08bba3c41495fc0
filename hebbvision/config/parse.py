"""The whole configuration: ``Config`` (one field per section), its jsonargparse parser, YAML load and save.

The parser is ``jsonargparse`` (types and unknown keys are checked by it, from the section dataclasses);
the impossible-value checks live in each section's ``__post_init__`` and name the key, the value and
what is allowed. The same parser serves the CLI and Python (``load_config``), so a YAML file, a
``--section.key value`` override and a Python call all resolve the same way.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from jsonargparse import ArgumentParser, set_parsing_settings

from ..util.atomic import atomic_write_text
from .animation import AnimationConfig
from .base import ConfigError, finite
from .env import EnvConfig
from .evaluation import EvalConfig
from .learning import BackpropConfig, BootstrapConfig
from .physics import (
    ControlConfig,
    DynamicsConfig,
    EyeConfig,
    OpticsConfig,
    RenderConfig,
    RunConfig,
    SimConfig,
    WorldConfig,
)
from .yamlfile import (
    config_files,
    key_line,
    load_yaml,
    read_config_file,
    shipped_configs,
    with_resolved_configs,
)

__all__ = [
    "Config",
    "build_parser",
    "config_from_dict",
    "config_from_yaml",
    "config_to_dict",
    "config_yaml",
    "ideal_eye_config",
    "load_config",
    "parse_args",
    "save_config",
    "sections",
    "with_subrays",
]


@dataclass
class Config:
    """Every setting of a hebbvision run; sections mirror the package's modules."""

    run: RunConfig = field(default_factory=RunConfig)
    """Seed, device, dtype."""
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    """The rigid body and its integration."""
    eye: EyeConfig = field(default_factory=EyeConfig)
    """The eye map."""
    optics: OpticsConfig = field(default_factory=OpticsConfig)
    """Acceptance, temporal filter, quantization, noise."""
    world: WorldConfig = field(default_factory=WorldConfig)
    """The 3D world."""
    render: RenderConfig = field(default_factory=RenderConfig)
    """The ray-cast backend."""
    sim: SimConfig = field(default_factory=SimConfig)
    """The batched simulator."""
    control: ControlConfig = field(default_factory=ControlConfig)
    """The control law and gains."""
    bootstrap: BootstrapConfig = field(default_factory=BootstrapConfig)
    """Hebbian bootstrapping and the train program."""
    backprop: BackpropConfig = field(default_factory=BackpropConfig)
    """The backprop comparison (bootstrap.method = backprop)."""
    eval: EvalConfig = field(default_factory=EvalConfig)
    """The eval program: convergent examples and region of attraction."""
    animation: AnimationConfig = field(default_factory=AnimationConfig)
    """Flight animations (eval, hebbvision-fly) and the chase camera."""
    env: EnvConfig = field(default_factory=EnvConfig)
    """The Gymnasium environment: episodes, actions, reward, termination."""


def build_parser(prog: str = "hebbvision", description: str = ""):
    """A jsonargparse parser for ``Config``: ``--config FILE.yaml`` then ``--section.key value`` overrides."""
    set_parsing_settings(docstring_parse_attribute_docstrings=True)
    parser = ArgumentParser(prog=prog, description=description, allow_abbrev=False)
    names = ", ".join(shipped_configs())
    help_text = f"A YAML config file or a shipped config's name ({names})."
    parser.add_argument("--config", action="config", help=help_text)
    for name, cls in sections().items():
        parser.add_class_arguments(cls, name, instantiate=False)
    return parser


def sections() -> dict[str, type]:
    """Section name -> its dataclass, in the order of ``Config``'s fields."""
    return {f.name: type(f.default_factory()) for f in dataclasses.fields(Config)}


def config_from_dict(values: dict) -> Config:
    """Nested dict -> Config, running every section's value checks; keys must exist."""
    built = {}
    for name, cls in sections().items():
        given = values.get(name) or {}
        if not isinstance(given, dict):
            raise ConfigError(f"{name} = {given!r} is not allowed: a mapping of the section's keys")
        allowed = [g.name for g in dataclasses.fields(cls)]
        unknown = set(given) - set(allowed)
        if unknown:
            raise ConfigError(f"unknown key(s) {sorted(unknown)} in section '{name}'; allowed: {allowed}")
        for key, value in given.items():
            if not finite(value):
                raise ConfigError(f"{name}.{key} = {value!r} is not allowed: a finite number (not inf, nan)")
        try:
            built[name] = cls(**given)
        except ConfigError as err:
            raise ConfigError(f"{name}.{err}") from None
    unknown = set(values) - set(built)
    if unknown:
        raise ConfigError(f"unknown section(s) {sorted(unknown)}; allowed: {sorted(built)}")
    return Config(**built)


def config_to_dict(cfg: Config) -> dict:
    return dataclasses.asdict(cfg)


def config_from_yaml(text: str, source: str, sections: tuple[str, ...] | None = None) -> Config:
    """The Config of a YAML text (a checkpoint's stored config), read as strictly as a --config file;
    ConfigError naming ``source``. ``sections``: build only these from the text (the rest default), so
    that a config stored by an older hebbvision stays usable where another section has changed since."""
    values = load_yaml(text, source)
    if sections is not None:
        values = {k: v for k, v in values.items() if k in sections}
    try:
        return config_from_dict(values)
    except ConfigError as err:
        raise ConfigError(f"{source}: {err}") from None


def parse_args(argv: list[str] | None, prog: str, description: str, options: type | None = None):
    """Parse a program's command line: returns the Config and the program's own options, an instance of
    the dataclass ``options`` (None without one).

    ``options``: the program's options dataclass (``--out``, ...; one docstring per field, shown by
    ``--help``), added at the top level beside the config sections. A field whose metadata has
    ``"append"`` (its help text) is a repeatable string option: ``--checkpoint A --checkpoint B`` gives
    ``["A", "B"]``. A boolean option given alone (``--overwrite``) means true. Value errors exit with
    status 2 and a message naming the key, as jsonargparse does for unknown keys and wrong types.
    """
    parser = build_parser(prog, description)
    classes = [] if options is None else [options]
    for cls in classes:
        appended = {f.name: f.metadata["append"] for f in dataclasses.fields(cls) if "append" in f.metadata}
        parser.add_class_arguments(cls, None, instantiate=False, skip=set(appended) or None)
        for name, help_text in appended.items():
            parser.add_argument(f"--{name}", action="append", type=str, default=None, help=help_text)
    flags = _boolean_options(classes)
    argv = _normalized(list(sys.argv[1:] if argv is None else argv), flags)
    values = _parse_raising(parser, argv).as_dict()
    names = sections()
    cfg = config_from_dict({k: v for k, v in values.items() if k in names})
    given = {k: v for k, v in values.items() if k not in names and k != "config"}
    return cfg, None if options is None else options(**given)


def _boolean_options(extras: list[type]) -> set[str]:
    """``--key`` of every boolean field of the config sections and of the programs' option classes."""
    flags = set()
    for prefix, cls in [*sections().items(), *((None, c) for c in extras)]:
        for f in dataclasses.fields(cls):
            if f.type in (bool, "bool"):
                flags.add(f"--{prefix}.{f.name}" if prefix else f"--{f.name}")
    return flags


_NEGATIVE = re.compile(r"-(\d+\.?\d*|\.\d+)(e[-+]?\d+)?|-\.?inf|-\.?nan", re.IGNORECASE)
"""A negative number argparse would take for an option (it knows only -1 and -1.5, not -1e-6)."""


def _normalized(argv: list[str], flags: set[str] = frozenset()) -> list[str]:
    """``argv`` with a lone boolean option (``--overwrite`` followed by another option or nothing) as
    ``--overwrite=true`` and ``--key -1e-6`` as ``--key=-1e-6``."""
    out = []
    for i, arg in enumerate(argv):
        following = argv[i + 1] if i + 1 < len(argv) else None
        if out and out[-1].startswith("--") and "=" not in out[-1] and _NEGATIVE.fullmatch(arg):
            out[-1] = f"{out[-1]}={arg}"
        elif arg in flags and (following is None or following.startswith("--")):
            out.append(f"{arg}=true")
        else:
            out.append(arg)
    return out


def load_config(path: str | os.PathLike | None = None, overrides: list[str] | tuple[str, ...] = ()) -> Config:
    """Python API: a YAML file plus ``["--dynamics.dt", "0.005", ...]`` overrides -> Config.

    Raises ConfigError (instead of exiting) on an unknown key, wrong type or impossible value.
    """
    parser = build_parser("load_config")
    argv = (["--config", str(path)] if path is not None else []) + list(overrides)
    values = _parse_raising(parser, _normalized(argv)).as_dict()
    return config_from_dict({k: v for k, v in values.items() if k != "config"})


def _parse_raising(parser, argv: list[str]):
    """``parser.parse_args(argv)``, every --config file read strictly first (``yamlfile``); a parse
    error is a one-line ConfigError (``--help`` still exits after printing). A ``--config`` value may
    name a shipped config (``forest``) instead of a file."""
    argv = with_resolved_configs(argv)
    prog = parser.prog if parser.prog != "load_config" else "hebbvision-train"
    for path in config_files(argv):
        _check_section_keys(path, read_config_file(path), prog)
    parser.exit_on_error = False
    try:
        return parser.parse_args(argv)
    except (argparse.ArgumentError, ValueError, TypeError) as err:  # jsonargparse names the key
        raise ConfigError(f"{_one_line(err)} (every key and its type: {prog} --help)") from None


def _check_section_keys(path: str, data: dict, prog: str) -> None:
    """ConfigError naming the file, the line and the key for a key no section has (jsonargparse names
    the key alone: "Group 'sim' does not accept option ...")."""
    for name, cls in sections().items():
        given = data.get(name)
        if not isinstance(given, dict):
            continue
        allowed = [f.name for f in dataclasses.fields(cls)]
        unknown = [k for k in given if k not in allowed]
        if unknown:
            line = key_line(Path(path).read_text(), name, str(unknown[0]))
            where = f"line {line}: " if line else ""
            raise ConfigError(
                f"{path}: {where}unknown key {unknown[0]!r} in section '{name}'; allowed: "
                f"{', '.join(allowed)} (every key and its type: {prog} --help)"
            )


_NOT_FINITE = re.compile(r"([\w.]+): Expected a float\. Got value: ([-+]?(inf|infinity|nan))\b.*", re.I)
"""jsonargparse's answer to ``--key inf``: it is a float, only not a finite one."""


def _one_line(err: Exception) -> str:
    """jsonargparse's message on one line, Python's type reprs as plain names."""
    text = " ".join(str(err).split())
    text = re.sub(r'Parser key "([^"]+)": ', r"\1: ", text)
    text = re.sub(r"<class '([\w.]+)'>", r"\1", text)
    return _NOT_FINITE.sub(r"\1 = \2 is not allowed: a finite number (not inf, nan)", text)


def config_yaml(cfg: Config) -> str:
    """The resolved config as YAML, sections in ``Config``'s order (run dirs, checkpoints, TensorBoard)."""
    return yaml.safe_dump(config_to_dict(cfg), sort_keys=False)


def save_config(cfg: Config, path: str | os.PathLike) -> Path:
    """Write the resolved config as YAML atomically (temp file + rename); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write_text(path, config_yaml(cfg))


def with_subrays(cfg: Config, subrays: int | None, pattern: str | None = None) -> Config:
    """``cfg`` with ``optics.subrays`` replaced by ``subrays`` and ``optics.subray_pattern`` by
    ``pattern`` (None or the same: kept; nothing to replace: ``cfg`` itself): the config a learning
    (``bootstrap.subrays``) or evaluation (``eval.subrays``, ``eval.subray_pattern``) simulator runs with."""
    changes = {k: v for k, v in (("subrays", subrays), ("subray_pattern", pattern)) if v is not None}
    if all(getattr(cfg.optics, k) == v for k, v in changes.items()):
        return cfg
    return dataclasses.replace(cfg, optics=dataclasses.replace(cfg.optics, **changes))


def ideal_eye_config(cfg: Config) -> Config:
    """``cfg`` with an ideal eye (no photoreceptor filter, no quantization, no shot noise) on the
    first-order system: one step then gives exactly the image motion of the commanded velocity (held-out
    states, the stability certificate)."""
    optics = dataclasses.replace(cfg.optics, filter="none", quantize=False, shot_noise_photons=0.0)
    dynamics = dataclasses.replace(cfg.dynamics, order="first")
    return dataclasses.replace(cfg, optics=optics, dynamics=dynamics)
