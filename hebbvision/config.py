"""Typed configuration: one dataclass per section, YAML files, command-line overrides.

The parser is ``jsonargparse`` (types and unknown keys are checked by it, from these dataclasses);
the impossible-value checks live in each section's ``__post_init__`` and name the key, the value and
what is allowed. The same parser serves the CLI and Python (``load_config``), so a YAML file, a
``--section.key value`` override and a Python call all resolve the same way.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import yaml

__all__ = [
    "Config",
    "ConfigError",
    "DynamicsConfig",
    "RunConfig",
    "build_parser",
    "config_from_dict",
    "config_to_dict",
    "load_config",
    "save_config",
]


class ConfigError(ValueError):
    """A configuration value that is impossible; the message names key, value and what is allowed."""


def require(key: str, value, ok: bool, allowed: str) -> None:
    """Raise ConfigError ``key = value: allowed`` unless ``ok``."""
    if not ok:
        raise ConfigError(f"{key} = {value!r} is not allowed: {allowed}")


@dataclass
class RunConfig:
    """Where and how a program runs."""

    seed: int = 0
    """Seed of every random draw of the run (poses, inputs, worlds)."""
    device: str = "cpu"
    """Torch device for tensors: cpu, cuda, cuda:1, ..."""
    dtype: Literal["float32", "float64"] = "float32"
    """Floating-point type of the simulation."""

    def __post_init__(self):
        require(
            "device",
            self.device,
            self.device.split(":")[0] in {"cpu", "cuda", "mps"},
            "a torch device string such as cpu, cuda or cuda:0",
        )


@dataclass
class DynamicsConfig:
    """Fully actuated rigid body (eq. 1), SI units, fly-like scale by default."""

    order: Literal["second", "first"] = "second"
    """second: force/torque inputs (eq. 1); first: commanded body velocities."""
    dt: float = 0.01
    """Integration and control step, s (one render per step)."""
    mass: float = 1.0e-6
    """Body mass m, kg (Drosophila: about 1 mg)."""
    inertia: list[float] = field(default_factory=lambda: [4.0e-13, 4.0e-13, 4.0e-13])
    """Inertia I in the body frame, kg m^2: 3 values (diagonal) or 9 (row-major, symmetric)."""
    damping_rot: float = 8.0e-13
    """Natural rotational damping eps_w, N m s (default: time constant I/eps_w = 0.5 s)."""
    damping_trans: float = 2.0e-6
    """Natural translational damping eps_v, N s/m (default: time constant m/eps_v = 0.5 s)."""
    check_finite: bool = True
    """Raise a clear error naming the bodies whose state or input became NaN/inf."""

    def __post_init__(self):
        require("dt", self.dt, math.isfinite(self.dt) and self.dt > 0, "a time step > 0 s")
        require("mass", self.mass, math.isfinite(self.mass) and self.mass > 0, "a mass > 0 kg")
        require("damping_rot", self.damping_rot, self.damping_rot >= 0, "eps_w >= 0 N m s")
        require("damping_trans", self.damping_trans, self.damping_trans >= 0, "eps_v >= 0 N s/m")
        require(
            "inertia",
            self.inertia,
            len(self.inertia) in (3, 9) and _spd(self.inertia),
            "3 positive diagonal values or 9 values of a symmetric positive-definite matrix, kg m^2",
        )

    def inertia_matrix(self):
        """(3, 3) float64 tensor."""
        import torch

        vals = torch.tensor(self.inertia, dtype=torch.float64)
        return torch.diag(vals) if vals.numel() == 3 else vals.reshape(3, 3)

    def body_params(self, dtype=None, device=None):
        """The ``BodyParams`` of this section."""
        from .dynamics import BodyParams

        inertia = self.inertia_matrix().to(dtype=dtype, device=device)
        return BodyParams(inertia, self.mass, self.damping_rot, self.damping_trans)


def _spd(values: list[float]) -> bool:
    import numpy as np

    m = np.diag(values) if len(values) == 3 else np.asarray(values, dtype=float).reshape(3, 3)
    return bool(np.all(np.isfinite(m)) and np.allclose(m, m.T) and np.all(np.linalg.eigvalsh(m) > 0))


@dataclass
class Config:
    """Every setting of a hebbvision run; sections mirror the package's modules."""

    run: RunConfig = field(default_factory=RunConfig)
    """Seed, device, dtype."""
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    """The rigid body and its integration."""


def build_parser(prog: str = "hebbvision", description: str = ""):
    """A jsonargparse parser for ``Config``: ``--config FILE.yaml`` then ``--section.key value`` overrides."""
    from jsonargparse import ArgumentParser, set_parsing_settings

    set_parsing_settings(docstring_parse_attribute_docstrings=True)
    parser = ArgumentParser(prog=prog, description=description, allow_abbrev=False)
    parser.add_argument("--config", action="config", help="A YAML config file (see configs/).")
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
        given = dict(values.get(name) or {})
        allowed = [g.name for g in dataclasses.fields(cls)]
        unknown = set(given) - set(allowed)
        if unknown:
            raise ConfigError(f"unknown key(s) {sorted(unknown)} in section '{name}'; allowed: {allowed}")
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


def parse_args(argv: list[str] | None, prog: str, description: str, extra=None) -> tuple[Config, dict]:
    """Parse a program's command line: returns the Config and the program's own extra options.

    ``extra(parser)`` may add program options (e.g. ``--out``); value errors exit with status 2 and
    a message naming the key, as jsonargparse does for unknown keys and wrong types.
    """
    parser = build_parser(prog, description)
    if extra is not None:
        extra(parser)
    ns = parser.parse_args(argv)
    values = ns.as_dict()
    names = sections()
    try:
        cfg = config_from_dict({k: v for k, v in values.items() if k in names})
    except ConfigError as err:
        parser.error(str(err))
    options = {k: v for k, v in values.items() if k not in names and k != "config"}
    return cfg, options


def load_config(path: str | os.PathLike | None = None, overrides: list[str] | tuple[str, ...] = ()) -> Config:
    """Python API: a YAML file plus ``["--dynamics.dt", "0.005", ...]`` overrides -> Config.

    Raises ConfigError (instead of exiting) on an unknown key, wrong type or impossible value.
    """
    parser = build_parser("load_config")
    argv = (["--config", str(path)] if path is not None else []) + list(overrides)
    values = _parse_raising(parser, argv).as_dict()
    return config_from_dict({k: v for k, v in values.items() if k != "config"})


def _parse_raising(parser, argv):
    parser.exit_on_error = False
    try:
        return parser.parse_args(argv)
    except Exception as err:  # jsonargparse raises ArgumentError with the key in its message
        raise ConfigError(f"{err} (every key and its type: hebbvision-train --help)") from None


def save_config(cfg: Config, path: str | os.PathLike) -> Path:
    """Write the resolved config as YAML atomically (temp file + rename); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = yaml.safe_dump(config_to_dict(cfg), sort_keys=False)
    atomic_write_text(path, text)
    return path


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that a crash leaves either the old or the new file, never half."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
