"""Checkpoints: the learned tensors with everything needed to rebuild and trust the controller.

Format: one safetensors file (tensors + string metadata; loading never executes code from the file).
Metadata holds ``format`` (this module's version), ``kind`` (hebbian | backprop), the resolved
config (YAML), the eye map's identity (sha256 of its directions in order) and name, gains and
calibration factors, progress counters and library versions. Writes are atomic: a temporary file in
the same directory, fsync, then ``os.replace``, so a crash mid-write leaves the previous checkpoint.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy
import safetensors
import torch
import trimesh
import yaml
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file

from . import __version__
from .atomic import atomic_path
from .config import config_from_dict
from .control import learned_controller
from .eye import eye_from_config

__all__ = [
    "FORMAT",
    "CheckpointError",
    "eye_from_checkpoint",
    "library_versions",
    "load_checkpoint",
    "load_controller",
    "save_checkpoint",
]

FORMAT = "hebbvision-checkpoint/1"
_CONTROLLER_SECTIONS = ("run", "dynamics", "eye", "control")


class CheckpointError(ValueError):
    """A file that is not a usable hebbvision checkpoint; the message says why and what to do."""


def library_versions() -> dict[str, str]:
    return {
        "hebbvision": __version__,
        "torch": torch.__version__,
        "numpy": numpy.__version__,
        "trimesh": trimesh.__version__,
        "safetensors": safetensors.__version__,
    }


def save_checkpoint(path: str | os.PathLike, tensors: dict[str, torch.Tensor], meta: dict) -> Path:
    """Write ``tensors`` (name -> tensor) and JSON-serializable ``meta`` atomically to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    metadata = {"format": FORMAT, "meta": json.dumps(meta)}
    contiguous = {k: v.detach().cpu().contiguous() for k, v in tensors.items()}
    with atomic_path(path) as tmp:
        save_file(contiguous, str(tmp), metadata=metadata)
    return path


def load_checkpoint(path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], dict]:
    """(tensors, meta) from a checkpoint; CheckpointError naming the problem for a missing file, a file
    of another type, a truncated file or another format version."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(
            f"{path}: no such checkpoint file (train one with hebbvision-train --out DIR; "
            "it writes DIR/checkpoint.safetensors)"
        )
    size = path.stat().st_size
    try:
        with open(path, "rb") as fh:
            header_len = int.from_bytes(fh.read(8), "little")
    except OSError as err:
        raise CheckpointError(f"{path}: cannot be read: {err}") from None
    if size < 8 or header_len <= 0 or header_len > min(size - 8, 100_000_000):
        raise CheckpointError(
            f"{path}: not a hebbvision checkpoint (not a safetensors file, {size} bytes); "
            "pass the checkpoint.safetensors that hebbvision-train wrote"
        )
    try:
        with safe_open(str(path), framework="pt") as fh:
            metadata = fh.metadata() or {}
        tensors = load_file(str(path))
    except (SafetensorError, ValueError, OSError, RuntimeError) as err:
        raise CheckpointError(
            f"{path}: damaged or truncated checkpoint ({err}); use an earlier copy or "
            "re-run training with --resume from the last good checkpoint"
        ) from None
    if metadata.get("format") != FORMAT:
        raise CheckpointError(f"{path}: format {metadata.get('format')!r}, this hebbvision reads {FORMAT!r}")
    return tensors, json.loads(metadata["meta"])


def load_controller(
    path: str | os.PathLike, eye=None, device: str | torch.device = "cpu", precision: str | None = None
):
    """The ready controller module of a checkpoint (any kind: hebbian or backprop).

    ``eye``: the eye it will see through; if given, its identity must be the checkpoint's (same
    directions in the same order), else the error names both. Without it the check is skipped.
    ``precision``: "auto", "float32" or "bfloat16" for the contraction (default: the stored
    control.precision; "auto" is resolved for ``device`` when the law is built).
    """
    tensors, meta = load_checkpoint(path)
    if eye is not None and eye.identity() != meta["eye_identity"]:
        raise CheckpointError(
            f"{path} was learned with eye {meta['eye_name']!r} (identity {meta['eye_identity'][:12]}…, "
            f"n = {meta['n']}), but the eye given is {eye.name!r} (identity {eye.identity()[:12]}…, "
            f"n = {eye.n}): "
            "a learned tensor only fits the eye map and ommatidia order it was learned with; bootstrap "
            "again for this eye, or pass the eye from the checkpoint's config "
            "(hebbvision.checkpoint.eye_from_checkpoint)"
        )
    stored = yaml.safe_load(meta["config"])
    if precision is not None:
        stored.setdefault("control", {})["precision"] = precision
    # only the sections the controller is built from: a checkpoint written by an older hebbvision stays
    # loadable when another section's keys or checks have changed since (e.g. the eval criteria)
    cfg = config_from_dict({k: stored[k] for k in _CONTROLLER_SECTIONS if k in stored})
    ctrl = learned_controller(
        tensors["A"],
        tensors["B"],
        cfg,
        name=meta.get("kind", "learned"),
        y_offset=tensors.get("y_offset"),
        device=device,
    )
    ctrl.checkpoint_meta = meta
    return ctrl.to(device)


def eye_from_checkpoint(path: str | os.PathLike):
    """The eye a checkpoint was learned with, rebuilt from its stored config and checked by identity."""
    _, meta = load_checkpoint(path)
    eye = eye_from_config(config_from_dict(yaml.safe_load(meta["config"])).eye)
    if eye.identity() != meta["eye_identity"]:
        raise CheckpointError(
            f"{path}: rebuilding eye {meta['eye_name']!r} from the stored config gave another "
            "eye map than the one learned with (was the eye file changed since?)"
        )
    return eye
