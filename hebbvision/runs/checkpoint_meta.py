"""A checkpoint's metadata checked as strictly as a config: every field hebbvision-train writes, for type,
range and consistency with the tensors, so that an edited checkpoint is refused (naming the field)
instead of believed: a negative batch counter resumed past the end of the run, an unknown ``kind``
printed as a controller's name, a NaN gain, an ``n`` that is not the tensors' size.

Fields a checkpoint lacks are not invented here (an older or hand-made checkpoint may lack some); the
programs that need a field require it (``hebbvision.runs.checkpoint.require_meta``). Standard library only.
"""

from __future__ import annotations

import math
import re

__all__ = ["KINDS", "meta_problem"]

KINDS = ("hebbian", "backprop")
"""The learners that write checkpoints (``Learner.kind``)."""
_SHA256 = re.compile(r"[0-9a-f]{64}")


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _counter(value) -> str | None:
    return None if _is_int(value) and value >= 0 else "a whole number >= 0"


def _finite(value) -> str | None:
    return None if _is_number(value) else "a finite number"


def _nonnegative(value) -> str | None:
    return None if _is_number(value) and value >= 0 else "a finite number >= 0"


def _positive_or_none(value) -> str | None:
    return None if value is None or (_is_number(value) and value > 0) else "null or a finite number > 0"


def _text(value) -> str | None:
    return None if isinstance(value, str) and value else "a non-empty string"


def _kind(value) -> str | None:
    return None if value in KINDS else f"one of {', '.join(KINDS)}"


def _digest(value) -> str | None:
    return None if isinstance(value, str) and _SHA256.fullmatch(value) else "a sha256 (64 hex digits)"


def _flag(value) -> str | None:
    return None if isinstance(value, bool) else "true or false"


def _positive_int(value) -> str | None:
    return None if _is_int(value) and value >= 1 else "a whole number >= 1"


def _faults(value) -> str | None:
    ok = isinstance(value, list) and all(
        isinstance(f, list) and len(f) == 3 and _text(f[0]) is None and _is_number(f[1]) and _is_int(f[2])
        for f in value
    )
    return None if ok else "a list of [kind, level, seed]"


def _numbers(*keys: str):
    """A mapping holding exactly ``keys`` (or any keys when none are given), each a finite number."""

    def check(value) -> str | None:
        ok = isinstance(value, dict) and all(_is_number(v) for v in value.values())
        if ok and keys:
            ok = set(value) == set(keys)
        return None if ok else f"a mapping of {', '.join(keys) or 'names'} to finite numbers"

    return check


_FIELDS = {
    "kind": _kind,
    "law": _text,
    "n": _positive_int,
    "eye_name": _text,
    "eye_identity": _digest,
    "eye_nominal_identity": _digest,
    "eye_faults": _faults,
    "config": _text,
    "calibration": _numbers("c_a", "c_b"),
    "motion_saturation": _positive_or_none,
    "gains": _numbers("k_p", "k_d"),
    "next_batch": _counter,
    "episodes": _counter,
    "seconds": _nonnegative,
    "interrupted": _flag,
    "world_size": _positive_int,
    "samples": _numbers(),
    "optimizer_steps": _counter,
    "recipe": _text,
}
"""Field -> its check (None: valid, else what the field must be)."""


def meta_problem(meta: dict, tensors: dict | None = None) -> str | None:
    """What is wrong with ``meta`` (and, given the tensors, with its consistency with them), naming the
    field and what it must be; None when every field present is valid."""
    for name, check in _FIELDS.items():
        if name in meta and (must := check(meta[name])) is not None:
            return f"its metadata {name!r} = {_shown(meta[name])} is not {must}"
    if meta.get("eye_faults") == [] and "eye_nominal_identity" in meta and "eye_identity" in meta:
        if meta["eye_identity"] != meta["eye_nominal_identity"]:
            return "its metadata 'eye_identity' differs from 'eye_nominal_identity' for an eye with no faults"
    if tensors is not None and "n" in meta:
        return _size_problem(meta["n"], tensors)
    return None


def _size_problem(n: int, tensors: dict) -> str | None:
    """The controller tensors' sizes against ``n``: A and B are (n, 3, n), y_offset (n,)."""
    expected = {"A": (n, 3, n), "B": (n, 3, n), "y_offset": (n,)}
    for key, shape in expected.items():
        if key in tensors and tuple(tensors[key].shape) != shape:
            actual = tuple(tensors[key].shape)
            return f"its metadata 'n' = {n} does not fit tensor {key} of shape {actual} (expected {shape})"
    return None


def _shown(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
