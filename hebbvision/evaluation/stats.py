"""Statistics of an evaluation that cannot flatter: success intervals, medians over *all* runs, and
paired tests between controllers flown on the same initial conditions.

- ``wilson_interval``: the Wilson score interval of a success rate (better than the normal approximation
  at the 0 % and 100 % rates a region of attraction is made of).
- ``median_all``: the median of a level's settled errors over all its runs, failures included (a
  diverged run counts as +inf), so two controllers' medians describe the same runs, not each one's
  survivors.
- ``mcnemar_exact``: McNemar's exact test on paired successes: every controller flies the very same
  initial conditions, so the runs where exactly one of two controllers succeeds decide between them
  (two-sided binomial test of those discordant pairs at p = 1/2).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.stats import binomtest

__all__ = ["Z95", "mcnemar_exact", "median_all", "paired_tests", "wilson_interval"]

Z95 = 1.959963984540054
"""The standard normal 97.5 % quantile: two-sided 95 %."""


def wilson_interval(successes: int, trials: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion -> (low, high) in [0, 1].

    ``(p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)`` with p = successes / trials.
    """
    if trials <= 0:
        return 0.0, 1.0
    p, n, z2 = successes / trials, trials, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    # at 0 and n successes the bound is exactly 0 or 1; rounding would leave 1e-17 there
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return low, high


def median_all(values: torch.Tensor) -> float | None:
    """Median over all runs (the mean of the two middle values for an even count), +inf counted as the
    largest; None when there are no runs or the median itself is infinite (most runs diverged)."""
    v = values.double().cpu().numpy()
    v = np.where(np.isnan(v), np.inf, v)
    if v.size == 0:
        return None
    m = float(np.median(v))
    return m if math.isfinite(m) else None


def mcnemar_exact(a: torch.Tensor, b: torch.Tensor) -> dict:
    """(N,) bool successes of two controllers on the same runs -> McNemar's exact test.

    Returns ``only_a`` and ``only_b`` (the discordant pairs: runs where just that controller succeeded)
    and the two-sided exact ``p_value`` (1.0 when no run is discordant).
    """
    if a.shape != b.shape:
        raise ValueError(f"paired outcomes need the same runs; got {tuple(a.shape)} and {tuple(b.shape)}")
    only_a, only_b = int((a & ~b).sum()), int((~a & b).sum())
    n = only_a + only_b
    p = 1.0 if n == 0 else float(binomtest(only_a, n, 0.5, alternative="two-sided").pvalue)
    return {"only_a": only_a, "only_b": only_b, "p_value": p}


def paired_tests(successes: dict[str, torch.Tensor], groups: dict[str, torch.Tensor]) -> dict:
    """Every pair of controllers (in the given order), per group of runs and over all of them.

    ``successes``: label -> (N,) bool over the same N runs; ``groups``: group name -> (N,) bool mask of
    the runs in it (e.g. each level, and "all"). Returns {"A vs B": {group: mcnemar_exact(...)}}.
    """
    labels = list(successes)
    out = {}
    for i, first in enumerate(labels):
        for second in labels[i + 1 :]:
            out[f"{first} vs {second}"] = {
                group: mcnemar_exact(successes[first][mask], successes[second][mask])
                for group, mask in groups.items()
            }
    return out
