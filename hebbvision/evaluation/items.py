"""The finished work items of an evaluation, kept on disk so that an interrupted one resumes.

A paper-grade evaluation is hours of flying (configs/eval-paper.yaml: about an hour per controller on a
2-core machine), so each (controller, batch) work item is written to DIR/items as soon as it is flown,
and ``hebbvision-eval --resume`` flies only the items that are missing. Each item is one ``.npz`` file
(numpy arrays only, read with ``allow_pickle=False``: loading never executes code from the file),
written atomically, so a kill mid-write leaves no half item, and it records which controller flew it
(label and checkpoint sha256) and which code (``util.provenance.code_version``: summary.json counts the
items by version, so a table of items flown by several versions says so). DIR/items/key.json records
the resolved config the items are results of, the learning sections and the controller list aside: a
resume with another config is refused with the differences named (the items would no longer be the
same runs), while a resume with controllers added flies only the new ones (the runs, their initial
conditions and every law's gain matching do not depend on the other controllers).
"""

from __future__ import annotations

import json
import zipfile
from collections import Counter
from pathlib import Path

import numpy as np
import torch

from ..animation import FlightRecord
from ..config import config_to_dict
from ..runs.rundir import write_json
from ..util.atomic import atomic_path
from ..util.provenance import code_version
from .controllers import EvalSetupError

__all__ = ["ITEMS", "KEY_SKIPS", "ItemStore", "ResumeError", "controller_identity", "evaluation_key"]

ITEMS = "items"
"""The directory of the finished work items inside an evaluation's directory."""
_KEY = "key.json"
_SEP = "/"
_MANIFEST = "__manifest__"
_WHO = "__controller__"
_CODE = "__code__"
_UNRECORDED = "unrecorded"


class ResumeError(EvalSetupError):
    """An evaluation that cannot be resumed (nothing to resume, or other config / controllers)."""


KEY_SKIPS = ("bootstrap", "backprop", "env")
"""Config sections that do not shape an evaluation's runs (learning, the Gymnasium env): not in its key,
so that a learning default changed in another version does not strand an evaluation's items."""


def evaluation_key(cfg) -> dict:
    """What an evaluation's items are results of: the resolved config less ``KEY_SKIPS`` and the
    controller list (learned laws are identified by their checkpoints, ``controller_identity``)."""
    sections = {k: v for k, v in config_to_dict(cfg).items() if k not in KEY_SKIPS}
    sections["eval"] = {k: v for k, v in sections["eval"].items() if k != "controllers"}
    return {"config": json.dumps(sections, indent=1, sort_keys=True)}


def controller_identity(controller) -> str:
    """An ``Evaluated`` controller's label and, if learned, its checkpoint's sha256."""
    sha = controller.checkpoint["sha256"] if controller.checkpoint else "known geometry"
    return f"{controller.label} {sha}"


class ItemStore:
    """DIR/items: ``save(phase, who, j, result)`` after each item, ``load(phase, who, j)`` -> it or None.

    ``phase`` names the pass ("eval", or "k_p 2" for a gain sweep's), ``who`` the controller
    (``controller_identity``), ``j`` the batch. A fresh evaluation (``resume``
    False) starts with no items; ``resume`` True requires DIR/items/key.json equal to ``key``
    (ResumeError naming what differs otherwise)."""

    def __init__(self, directory: str | Path, key: dict, resume: bool):
        self.path = Path(directory) / ITEMS
        self.key, self.resume = key, resume
        if resume:
            self._check(key)
        self.resumed = 0
        self.by_code: Counter[str] = Counter()
        """Items saved or loaded, counted by the code version that flew them ("unrecorded": an item of a
        version before items recorded it)."""

    def _check(self, key: dict) -> None:
        stored = self.path / _KEY
        if not stored.is_file():
            raise ResumeError(
                f"--resume: {self.path.parent} has no interrupted evaluation to continue ({stored} is "
                "missing): drop --resume to start one"
            )
        earlier = json.loads(stored.read_text())
        if earlier != key:
            old, new = earlier.get("config", "").splitlines(), key["config"].splitlines()
            changed = [f"{a.strip()!r} -> {b.strip()!r}" for a, b in zip(old, new, strict=False) if a != b]
            raise ResumeError(
                f"--resume: the evaluation in {self.path.parent} was started with another config "
                f"({'; '.join(changed[:5]) or 'lines added or removed'}): resume it with the same config "
                "(controllers may be added), or pass --overwrite (or another --out) for a new evaluation"
            )

    def begin(self) -> None:
        """Write key.json (rank 0, once the run has started; a resumed run's key is the same)."""
        self.path.mkdir(exist_ok=True)
        write_json(self.path / _KEY, self.key)

    def _file(self, phase: str, who: str, j: int) -> Path:
        def slug(text: str) -> str:
            return "".join(ch if ch.isalnum() or ch in "-." else "_" for ch in text)

        return self.path / f"{slug(phase)}-{slug(who.split(' ')[0])}-b{j:04d}.npz"

    def save(self, phase: str, who: str, j: int, result: dict) -> None:
        """Write one finished item (atomic)."""
        self.path.mkdir(exist_ok=True)
        arrays, manifest = {}, {}
        _flatten(result, "", arrays, manifest)
        arrays[_MANIFEST] = np.frombuffer(json.dumps(manifest).encode(), dtype=np.uint8)
        arrays[_WHO] = np.frombuffer(who.encode(), dtype=np.uint8)
        code = code_version()
        arrays[_CODE] = np.frombuffer(code.encode(), dtype=np.uint8)
        with atomic_path(self._file(phase, who, j)) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **arrays)  # a file object: numpy adds no ".npz" to the temporary name
        self.by_code[code] += 1

    def load(self, phase: str, who: str, j: int) -> dict | None:
        """The item flown before (``resume`` only) by the same controller (label and checkpoint), or None:
        not on disk, or flown by another checkpoint under that label (then it is flown again)."""
        path = self._file(phase, who, j)
        if not self.resume or not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as data:
                if bytes(data[_WHO]).decode() != who:
                    return None
                manifest = json.loads(bytes(data[_MANIFEST]).decode())
                code = bytes(data[_CODE]).decode() if _CODE in data.files else _UNRECORDED
                skip = (_MANIFEST, _WHO, _CODE)
                result = _unflatten({k: data[k] for k in data.files if k not in skip}, manifest)
        except (OSError, ValueError, KeyError, zipfile.BadZipFile) as err:
            raise ResumeError(
                f"--resume: {path} cannot be read ({type(err).__name__}: {err}); it was edited or written by "
                "another version: delete it (that work item is flown again) and resume"
            ) from None
        self.resumed += 1
        self.by_code[code] += 1
        return result


def _flatten(value, prefix: str, arrays: dict, manifest: dict) -> None:
    """Nested dicts of tensors / arrays / numbers / FlightRecords -> flat arrays and a type manifest."""
    if isinstance(value, dict):
        if not value:
            manifest[prefix] = "dict"
        for k, v in value.items():
            _flatten(v, f"{prefix}{_SEP}{k}" if prefix else str(k), arrays, manifest)
    elif isinstance(value, FlightRecord):
        manifest[prefix] = "FlightRecord"
        for name in ("t", "rotation", "position", "y"):
            arrays[f"{prefix}{_SEP}{name}"] = np.asarray(getattr(value, name))
    elif isinstance(value, torch.Tensor):
        manifest[prefix], arrays[prefix] = "tensor", value.detach().cpu().numpy()
    elif isinstance(value, np.ndarray):
        manifest[prefix], arrays[prefix] = "ndarray", value
    elif isinstance(value, bool | int | float):
        manifest[prefix], arrays[prefix] = type(value).__name__, np.asarray(value)
    else:
        raise TypeError(f"an evaluation item holds {type(value).__name__} at {prefix!r}: not storable")


def _unflatten(arrays: dict, manifest: dict) -> dict:
    out: dict = {}
    casts = {"bool": bool, "int": int, "float": float}
    for key, kind in manifest.items():
        *parents, name = key.split(_SEP)
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        if kind == "dict":
            node[name] = {}
        elif kind == "FlightRecord":
            node[name] = FlightRecord(
                **{f: arrays[f"{key}{_SEP}{f}"] for f in ("t", "rotation", "position", "y")}
            )
        elif kind == "tensor":
            node[name] = torch.from_numpy(np.array(arrays[key]))
        elif kind == "ndarray":
            node[name] = np.array(arrays[key])
        else:
            node[name] = casts[kind](arrays[key].item())
    return out
