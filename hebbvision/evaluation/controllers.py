"""Which controllers an evaluation compares: learned ones from checkpoints and the known-geometry laws.

``eval.controllers`` lists names: ``checkpoint`` stands for every ``--checkpoint`` given (each labelled
by its kind: ``hebbian``, ``backprop``; ``hebbian-2``... when several share a kind); any other name is a
law of ``hebbvision.control.available_laws()``. Everything is checked before any simulation: an
unknown name, a law for the other dynamics order, or a checkpoint learned with another eye map is an
``EvalSetupError`` / ``CheckpointError`` saying which and what to do.

With eye faults (``eye.faults``) the known-geometry laws are built from the eye the engineer has
(``eval.known_geometry_eye``): the nominal map (default), or the true eye as a calibration would give it
(``eye.faults.calibrated_eye``, with the photoreceptors' gains and offsets undone: ``SensorCorrected``).
A law name may choose for itself: ``pd@true``, ``photometric@nominal`` (labelled so in the summary), so
one evaluation flies both on the same initial conditions. Learned laws always see the true eye they fly
with.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from ..control import available_laws, law_from_config, needs_nearness
from ..eye.faults import calibrated_eye
from ..runs.checkpoint import load_controller

__all__ = [
    "EvalSetupError",
    "Evaluated",
    "SensorCorrected",
    "build_controllers",
    "checkpoint_identity",
    "known_geometry_eye",
    "split_name",
]


class EvalSetupError(ValueError):
    """An evaluation that cannot start (bad controller name, wrong order, no checkpoint...)."""


@dataclass
class Evaluated:
    """One controller under evaluation: its label in summary.json and, if learned, its checkpoint."""

    label: str
    module: nn.Module
    checkpoint: dict | None = None


def checkpoint_identity(path, meta: dict) -> dict:
    """What identifies a checkpoint in a summary: path, sha256 of the file, kind, eye identity, episodes."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return {
        "path": str(Path(path).resolve()),
        "sha256": digest.hexdigest(),
        "kind": meta.get("kind"),
        "eye_name": meta.get("eye_name"),
        "eye_identity": meta.get("eye_identity"),
        "episodes": meta.get("episodes"),
    }


class SensorCorrected(nn.Module):
    """A known-geometry law behind the calibration of a faulty sensor: it sees (y - offset) / gain for
    y and g and y_dot / gain (stuck ommatidia: 0; the calibrated eye gives them no weight)."""

    def __init__(self, law: nn.Module, sensor):
        super().__init__()
        self.law, self.name, self.sensor = law, getattr(law, "name", "law"), sensor
        self.needs_nearness = needs_nearness(law)
        usable = ~sensor.stuck
        self.register_buffer("scale", torch.where(usable, 1.0 / sensor.gain, 0.0).float())
        self.register_buffer("offset", torch.where(usable, sensor.offset, 0.0).float())

    def forward(self, y, y_dot, g, mu=None):
        scale, offset = self.scale.to(y), self.offset.to(y)
        return self.law((y - offset) * scale, y_dot * scale, (g - offset) * scale, mu)

    def with_output_gains(self, p_a: float, d_a: float, p_b: float, d_b: float) -> SensorCorrected:
        """The corrected law with its outputs' gains scaled (gain matching)."""
        scaled = self.law.with_output_gains(p_a, d_a, p_b, d_b)
        return SensorCorrected(scaled, self.sensor).to(self.scale.device)


MAPS = ("nominal", "true")
"""The maps a known-geometry law can be built from (``eval.known_geometry_eye``, or ``law@map``)."""


def known_geometry_eye(cfg, eye, which: str | None = None):
    """The eye the known-geometry laws are built from: the true ``eye``'s nominal map, or its calibration
    (``which``; default ``eval.known_geometry_eye``)."""
    which = which or cfg.eval.known_geometry_eye
    return eye.nominal_map() if which == "nominal" else calibrated_eye(eye)


def split_name(name: str) -> tuple[str, str | None]:
    """``pd@true`` -> ("pd", "true"); ``pd`` -> ("pd", None)."""
    law, _, which = name.partition("@")
    return law, which or None


def _known(cfg, eye, name: str) -> nn.Module:
    """Law ``name`` (``law`` or ``law@map``) built from the known-geometry eye of ``eye`` (the calibrated
    one corrects the sensor)."""
    law, which = split_name(name)
    which = which or cfg.eval.known_geometry_eye
    try:
        module = law_from_config(cfg, known_geometry_eye(cfg, eye, which), law)
    except ValueError as err:  # the law commands the other dynamics order
        raise EvalSetupError(f"eval.controllers: {err}") from None
    module = module.to(cfg.run.device)
    calibrated = which == "true" and eye.sensor is not None
    if calibrated and hasattr(module, "with_output_gains"):  # no control needs no calibration
        module = SensorCorrected(module, eye.sensor.to(cfg.run.device))
    return module


def _learned(cfg, eye, path) -> tuple[nn.Module, dict]:
    # CheckpointError on another eye; the contraction's precision is this evaluation's (control.precision)
    module = load_controller(
        path,
        eye=eye,
        device=cfg.run.device,
        precision=cfg.control.precision,
        allow_other_faults=cfg.eval.allow_other_faults,
    )
    meta = module.checkpoint_meta
    order = getattr(module, "order", cfg.dynamics.order)
    if order != cfg.dynamics.order:
        raise EvalSetupError(
            f"{path} commands a {order}-order system, but dynamics.order = {cfg.dynamics.order!r}: "
            f"evaluate it with --dynamics.order {order}"
        )
    if cfg.eval.gains == "config":
        if not hasattr(module, "gains"):
            raise EvalSetupError(f"{path}: eval.gains = config needs a tensor controller with gains")
        second = module.order == "second"
        module.gains = dataclasses.replace(
            module.gains, k_p=cfg.control.k_p, k_d=cfg.control.k_d if second else 0.0
        )
    return module, checkpoint_identity(path, meta)


def build_controllers(cfg, eye, checkpoints: list[str] | tuple[str, ...] = ()) -> list[Evaluated]:
    """The controllers of ``cfg.eval.controllers`` for the true ``eye``, in that order (see the module
    docstring).

    Without checkpoints, ``checkpoint`` is dropped from the list (an error if nothing else remains);
    checkpoints given while ``checkpoint`` is not listed are an error (they would be ignored silently).
    """
    names = list(cfg.eval.controllers)
    laws = available_laws()

    def known(name: str) -> bool:
        law, which = split_name(name)
        return law in laws and which in (None, *MAPS)

    unknown = [n for n in names if n != "checkpoint" and not known(n)]
    if unknown:
        raise EvalSetupError(
            f"eval.controllers: unknown controller(s) {unknown}; available: checkpoint (the --checkpoint "
            f"files), {', '.join(laws)}, each optionally with @nominal or @true (the map it is built from)"
        )
    if len(set(names)) != len(names):
        raise EvalSetupError(f"eval.controllers = {names} names a controller twice")
    if checkpoints and "checkpoint" not in names:
        raise EvalSetupError(
            f"--checkpoint given but eval.controllers = {names} has no 'checkpoint' entry: add it"
        )
    if not checkpoints:
        names = [n for n in names if n != "checkpoint"]
        if not names:
            raise EvalSetupError("eval.controllers = [checkpoint] but no --checkpoint was given")
    out: list[Evaluated] = []
    for name in names:
        if name != "checkpoint":
            out.append(Evaluated(name, _known(cfg, eye, name)))
            continue
        for path in checkpoints:
            module, ident = _learned(cfg, eye, path)
            label = ident["kind"] or "learned"
            taken = {e.label for e in out} | set(names)
            if label in taken:
                label = next(f"{label}-{i}" for i in range(2, 10_000) if f"{label}-{i}" not in taken)
            out.append(Evaluated(label, module, ident))
    return out
