"""Whether a run may ``--resume`` a checkpoint: its config against the checkpoint's, key by key.

A resumed run adds its batches to the checkpoint's running sums (or optimizer state), so every setting
that shapes what is learned must be the one the checkpoint was learned with: the world, eye, optics,
dynamics, control gains, the learning rule and its settings, the seed and the batch size (batch j's
episodes are drawn from the seed and j). Those keys differing is refused, each named with both values;
start a new run instead. A few keys only change how far or how the run goes on; they may change when
named in ``--allow_changes``. The rest only say how the run executes and may always differ.
"""

from __future__ import annotations

import fnmatch
import os

from ..config import Config, ConfigError, config_to_dict
from ..runs.checkpoint import checkpoint_config, read_meta, require_meta

__all__ = ["ALLOWED_WITH_FLAG", "EXECUTION_ONLY", "check_resume", "config_differences"]

EXECUTION_ONLY = ("run.device", "render.*", "eval.*", "bootstrap.log_every", "bootstrap.checkpoint_every")
"""Keys that change how the run executes, not what it learns: they may always differ on resume."""
ALLOWED_WITH_FLAG = (
    "bootstrap.episodes",
    "bootstrap.force_episodes",
    "bootstrap.heldout_states",
    "backprop.val_episodes",
    "control.precision",
    "bootstrap.normalization",
    "bootstrap.ridge",
    "bootstrap.locality",
    "bootstrap.remark3",
    "bootstrap.centered",
    "bootstrap.motion_saturation",
)
"""Keys that change how far the run goes (the episode counts; a backprop run's learning-rate schedule
follows them), what is measured along the way (held-out states, validation episodes), the contraction's
precision, or how the tensors are formed from the accumulated sums (normalization, ridge, locality mask,
Remark 3, centring, the motion saturation they are calibrated with: a complete run resumed with another
of them re-forms its tensors from the very same sums, without flying an episode), not the statistics
gathered so far: they may change when named in ``--allow_changes``."""


def _flat(cfg: Config) -> dict[str, object]:
    sections = config_to_dict(cfg).items()
    return {f"{section}.{key}": value for section, keys in sections for key, value in keys.items()}


def _matches(key: str, patterns) -> bool:
    return any(fnmatch.fnmatchcase(key, p) for p in patterns)


def config_differences(stored: Config, current: Config) -> dict[str, tuple[object, object]]:
    """``section.key`` -> (stored value, current value) for every key that differs."""
    a, b = _flat(stored), _flat(current)
    return {k: (a[k], b[k]) for k in a if a[k] != b[k]}


def check_resume(path: str | os.PathLike, cfg: Config, allow_changes=()) -> dict:
    """The checkpoint's metadata if ``cfg`` may resume it (see the module docstring); ConfigError naming
    each key that may not differ, or CheckpointError for a checkpoint that cannot be resumed at all."""
    allow_changes = list(allow_changes)
    for key in allow_changes:
        if not _matches(key, ALLOWED_WITH_FLAG):
            raise ConfigError(
                f"--allow_changes {key}: not a key that may change on resume (those that define what is "
                f"learned never may; start a new run); it takes: {', '.join(ALLOWED_WITH_FLAG)}"
            )
    meta = read_meta(path)
    require_meta(path, meta, {"kind": str, "next_batch": int, "episodes": int, "eye_identity": str})
    # the eval section only says how a later evaluation runs (EXECUTION_ONLY): an older checkpoint's may
    # not pass the current checks, so it is not read
    stored = checkpoint_config(path, meta, tuple(k for k in config_to_dict(cfg) if k != "eval"))
    changed = {k: v for k, v in config_differences(stored, cfg).items() if not _matches(k, EXECUTION_ONLY)}
    defining = {k: v for k, v in changed.items() if not _matches(k, ALLOWED_WITH_FLAG)}
    unflagged = {k: v for k, v in changed.items() if k in ALLOWED_WITH_FLAG and k not in allow_changes}
    if defining:
        raise ConfigError(
            f"--resume {path}: this run's config differs from the one the checkpoint was learned with in "
            f"what defines the learned statistics: {_listing(defining)}; resume with the checkpoint's own "
            f"config (its run directory's config.yaml), or start a new run"
        )
    if unflagged:
        keys, several = ", ".join(unflagged), len(unflagged) > 1
        raise ConfigError(
            f"--resume {path}: {_listing(unflagged)} differ{'' if several else 's'} from the checkpoint's; "
            f'to continue with the new value{"s" if several else ""}, add --allow_changes "[{keys}]"'
        )
    return meta


def _listing(differences: dict[str, tuple[object, object]]) -> str:
    return ", ".join(f"{k} ({a!r} in the checkpoint, {b!r} now)" for k, (a, b) in differences.items())
