"""Checkpoints: the learned tensors with everything needed to rebuild and trust the controller.

Format: one safetensors file (tensors + string metadata; loading never executes code from the file).
Metadata holds ``format`` (this module's version), ``kind`` (hebbian | backprop), the resolved
config (YAML), the eye map's identity (sha256 of its directions in order) and name, gains and
calibration factors, progress counters and library versions. Writes are atomic: the file is serialized
in memory, written to the project's own temporary name in the same directory, synced, then renamed, so a
kill at any instant leaves the previous checkpoint or the new one, and nothing the clean-up of
``hebbvision.runs.rundir`` does not know (safetensors' own ``save_file`` writes through a temporary name of
its own, which a killed run left behind). Metadata is checked on every load as strictly as a config
(``hebbvision.runs.checkpoint_meta``): an edited field is refused, named.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy
import safetensors
import torch
import trimesh
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save

from .. import __version__
from ..config import Config, ConfigError, config_from_yaml
from ..control import law_from_entries, learned_controller
from ..eye.faults import eye_from_config
from ..util.atomic import atomic_write_bytes
from .checkpoint_meta import KINDS, meta_problem

__all__ = [
    "FORMAT",
    "KINDS",
    "CheckpointError",
    "checkpoint_config",
    "eye_from_checkpoint",
    "library_versions",
    "load_checkpoint",
    "load_controller",
    "read_meta",
    "require_meta",
    "save_checkpoint",
]

CONTROLLER_META = {"config": str, "eye_identity": str, "eye_name": str, "n": int}
"""What every learned controller's checkpoint holds in its metadata (``require_meta``)."""
_REWRITE = "use the checkpoint.safetensors that hebbvision-train wrote (or train again)"

FORMAT = "hebbvision-checkpoint/1"
CONTROLLER_SECTIONS = ("run", "dynamics", "eye", "control")
"""The config sections a learned controller is built from: only these of a stored config are read, so
a checkpoint written by an older hebbvision stays loadable when another section has changed since."""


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
    return atomic_write_bytes(path, save(contiguous, metadata=metadata))


def read_meta(path: str | os.PathLike) -> dict:
    """The metadata of a checkpoint, without reading its tensors; CheckpointError naming the problem for a
    missing file, a file of another type, a truncated file, another format version or edited metadata."""
    path = Path(path)
    if path.is_dir():
        inside = path / "checkpoint.safetensors"
        raise CheckpointError(
            f"{path} is a directory: pass the checkpoint file inside it ({inside}, which "
            "hebbvision-train writes)"
        )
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
    except (SafetensorError, ValueError, OSError, RuntimeError) as err:
        raise _damaged(path, err) from None
    if metadata.get("format") != FORMAT:
        raise CheckpointError(f"{path}: format {metadata.get('format')!r}, this hebbvision reads {FORMAT!r}")
    try:
        meta = json.loads(metadata["meta"])
    except KeyError:
        raise CheckpointError(f"{path}: its metadata has no 'meta' entry (edited?): {_REWRITE}") from None
    except ValueError as err:
        message = f"{path}: its metadata 'meta' is not JSON ({err}; edited?): {_REWRITE}"
        raise CheckpointError(message) from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{path}: its metadata 'meta' is not a JSON object (edited?): {_REWRITE}")
    _check_meta(path, meta)
    return meta


def _check_meta(path: Path, meta: dict, tensors: dict | None = None) -> None:
    """CheckpointError naming the first invalid metadata field (``hebbvision.runs.checkpoint_meta``)."""
    problem = meta_problem(meta, tensors)
    if problem is not None:
        raise CheckpointError(f"{path}: {problem} (edited?): {_REWRITE}")


def _damaged(path: Path, err: Exception) -> CheckpointError:
    return CheckpointError(
        f"{path}: damaged or truncated checkpoint ({err}); use an earlier copy or "
        "re-run training with --resume from the last good checkpoint"
    )


def load_checkpoint(path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], dict]:
    """(tensors, meta) from a checkpoint; CheckpointError as ``read_meta`` says, or for damaged tensors."""
    meta = read_meta(path)
    try:
        tensors = load_file(str(path))
    except (SafetensorError, ValueError, OSError, RuntimeError) as err:
        raise _damaged(Path(path), err) from None
    _check_meta(Path(path), meta, tensors)
    return tensors, meta


def require_meta(path: str | os.PathLike, meta: dict, fields: dict[str, type]) -> None:
    """CheckpointError naming the entries of ``fields`` (name -> type) that ``meta`` lacks or has of
    another type: a checkpoint whose metadata was edited, or not written by hebbvision-train."""
    # bool is an int to isinstance, and never a valid counter or identity here
    bad = [k for k, t in fields.items() if not isinstance(meta.get(k), t) or isinstance(meta.get(k), bool)]
    if bad:
        names = ", ".join(map(repr, bad))
        raise CheckpointError(f"{path}: its metadata lacks a valid {names} (edited?): {_REWRITE}")


def checkpoint_config(path: str | os.PathLike, meta: dict, sections: tuple[str, ...] | None = None) -> Config:
    """The config a checkpoint stores (``sections``: only those; the rest default), read as strictly as a
    --config file; CheckpointError naming the checkpoint if it is missing or unusable."""
    require_meta(path, meta, {"config": str})
    try:
        return config_from_yaml(meta["config"], f"the config stored in {path}", sections)
    except ConfigError as err:
        raise CheckpointError(f"{err}; {_REWRITE}") from None


def load_controller(
    path: str | os.PathLike,
    eye=None,
    device: str | torch.device = "cpu",
    precision: str | None = None,
    allow_other_faults: bool = False,
):
    """The ready controller module of a checkpoint (any kind: hebbian or backprop).

    ``eye``: the eye it will see through; if given, its identity must be the checkpoint's (same
    directions in the same order, the same faults), else the error names both. Without it the check is
    skipped. ``allow_other_faults``: accept an eye of the same nominal map whose faults differ (an eye
    damaged, or repaired, after learning). ``precision``: "auto", "float32" or "bfloat16" for the
    contraction (default: the stored control.precision; "auto" is resolved for ``device`` when the law is
    built).
    """
    tensors, meta = load_checkpoint(path)
    require_meta(path, meta, CONTROLLER_META)
    try:  # a masked law is stored as its entries (A.indices, A.values): made a sparse tensor here
        laws = {k: law_from_entries(tensors, k, meta["n"]) for k in ("A", "B")}
        tensors.update({k: t for k, t in laws.items() if t is not None})
    except ValueError as err:
        raise CheckpointError(f"{path}: {err}: {_REWRITE}") from None
    missing = [k for k in ("A", "B") if k not in tensors]
    if missing:
        raise CheckpointError(f"{path}: holds no tensor {', '.join(missing)}: {_REWRITE}")
    cfg = checkpoint_config(path, meta, CONTROLLER_SECTIONS)
    if precision is not None:
        cfg = dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, precision=precision))
    if eye is not None and eye.identity() != meta["eye_identity"]:
        _check_faults(path, meta, eye, allow_other_faults)
        if allow_other_faults:
            return _controller(path, tensors, meta, cfg, device)
        raise CheckpointError(
            f"{path} was learned with eye {meta['eye_name']!r} (identity {meta['eye_identity'][:12]}…, "
            f"n = {meta['n']}), but the eye given is {eye.name!r} (identity {eye.identity()[:12]}…, "
            f"n = {eye.n}): "
            "a learned tensor only fits the eye map and ommatidia order it was learned with; bootstrap "
            "again for this eye, or pass the eye from the checkpoint's config "
            "(hebbvision.runs.checkpoint.eye_from_checkpoint)"
        )
    return _controller(path, tensors, meta, cfg, device)


def _faults_text(faults) -> str:
    if not faults:
        return "no faults"
    return "faults " + ", ".join(f"{kind} {level:g} (seed {seed})" for kind, level, seed in faults)


def _check_faults(path, meta: dict, eye, allow: bool) -> None:
    """CheckpointError for an eye of the checkpoint's nominal map whose faults differ, unless ``allow``;
    an eye of another map falls through to the identity error (or is refused here when ``allow``)."""
    nominal = meta.get("eye_nominal_identity", meta["eye_identity"])
    if eye.nominal_identity() != nominal:
        if allow:
            raise CheckpointError(
                f"{path} was learned with eye {meta['eye_name']!r} (n = {meta['n']}), another nominal map "
                f"than the eye given ({eye.name!r}, n = {eye.n}): other faults are allowed, not another map"
            )
        return
    learned = [tuple(f) for f in meta.get("eye_faults", [])]
    if learned == [tuple(f) for f in eye.faults]:  # the same map and faults: the identity was edited
        raise CheckpointError(
            f"{path}: its metadata 'eye_identity' ({meta['eye_identity'][:12]}…) is not the identity of "
            f"its eye {meta['eye_name']!r} with {_faults_text(learned)} ({eye.identity()[:12]}…) (edited?): "
            f"{_REWRITE}"
        )
    if not allow:
        raise CheckpointError(
            f"{path} was learned with eye {meta['eye_name']!r} with {_faults_text(learned)}, but the eye "
            f"given has {_faults_text(eye.faults)} (identity {eye.identity()[:12]}…, the checkpoint's "
            f"{meta['eye_identity'][:12]}…): a learned tensor fits the true eye it was learned with; set "
            "eye.faults as the checkpoint's config does, or fly it through this eye anyway (damage after "
            "learning) with --eval.allow_other_faults true"
        )


def _controller(path, tensors: dict, meta: dict, cfg: Config, device):
    ctrl = learned_controller(
        tensors["A"],
        tensors["B"],
        cfg,
        name=meta.get("kind", "learned"),
        y_offset=tensors.get("y_offset"),
        device=device,
        motion_saturation=meta.get("motion_saturation"),  # None in older checkpoints: off, as they were
    )
    ctrl.checkpoint_meta = meta
    return ctrl.to(device)


def eye_from_checkpoint(path: str | os.PathLike):
    """The eye a checkpoint was learned with, rebuilt from its stored config and checked by identity."""
    meta = read_meta(path)
    require_meta(path, meta, CONTROLLER_META)
    eye = eye_from_config(checkpoint_config(path, meta, ("eye",)).eye)
    if eye.identity() != meta["eye_identity"]:
        raise CheckpointError(
            f"{path}: rebuilding eye {meta['eye_name']!r} from the stored config gave another "
            "eye map than the one learned with (was the eye file changed since?)"
        )
    return eye
