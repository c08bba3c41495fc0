"""The base of every config section: the error type and the value check that names key, value and what
is allowed."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["ConfigError", "finite", "require", "symmetric_positive_definite"]


class ConfigError(ValueError):
    """A configuration value that is impossible; the message names key, value and what is allowed."""


def require(key: str, value, ok: bool, allowed: str) -> None:
    """Raise ConfigError ``key = value: allowed`` unless ``ok`` and every number in ``value`` is finite."""
    if not finite(value):
        raise ConfigError(f"{key} = {value!r} is not allowed: a finite number ({allowed})")
    if not ok:
        raise ConfigError(f"{key} = {value!r} is not allowed: {allowed}")


def finite(value) -> bool:
    """False if ``value`` is, or (in lists) holds, an infinite or NaN float: no setting takes one."""
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, (list, tuple)):
        return all(finite(v) for v in value)
    return True


def symmetric_positive_definite(values: list[float]) -> bool:
    """3 values (a diagonal) or 9 (row-major): finite, symmetric and positive definite."""
    m = np.diag(values) if len(values) == 3 else np.asarray(values, dtype=float).reshape(3, 3)
    return bool(np.all(np.isfinite(m)) and np.allclose(m, m.T) and np.all(np.linalg.eigvalsh(m) > 0))
