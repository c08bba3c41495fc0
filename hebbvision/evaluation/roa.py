"""Monte Carlo region of attraction: error levels, their initial conditions, success statistics.

Levels (``eval`` config section): initial rotation errors alone (exact geodesic angle about a uniformly
random axis, at the goal position), translation errors alone (exact distance in a uniformly random
direction, goal attitude) and joint pairs. Every level has ``eval.trials`` runs; a level's initial
conditions come from a generator seeded by ``run.seed`` and the level itself (its kind and values, not
its place in the list), so every controller, every process count and every edit of the *other* levels
sees exactly the same poses. A translation offset that would start the body outside the world's flight
box (its declared open space: in the forest it ends 0.3 m above the ground) or within ``sim.clearance``
of a surface is redrawn in another random direction: the distance stays exact, the directions are
uniform over the free ones.

Success statistics (``stats.py``): the success rate of a level with its Wilson 95 % interval, medians of
the settled final errors over *all* its runs (a failed run counts with its final error, a diverged one
as +inf) and the median settling time of its successful runs (a failed run has none).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np
import torch

from ..body.geometry import DEG, random_poses_around, random_unit_vectors
from .controllers import EvalSetupError
from .stats import median_all, wilson_interval

__all__ = ["KINDS", "Level", "initial_poses", "level_stats", "levels_from_config", "wilson_interval"]

KINDS = ("rotation", "translation", "joint")


@dataclass(frozen=True)
class Level:
    """One initial-error level: ``kind`` in KINDS (or "example"), rotation error deg, translation m."""

    kind: str
    rot_deg: float
    trans_m: float

    @property
    def value(self):
        """What the level sweeps: deg (rotation), m (translation) or [deg, m] (joint)."""
        return {"rotation": self.rot_deg, "translation": self.trans_m}.get(
            self.kind, [self.rot_deg, self.trans_m]
        )

    def seed(self, run_seed: int) -> int:
        """A stable seed from the run seed and this level (crc32: the same in every process/version)."""
        key = f"{self.kind}:{float(self.rot_deg)!r}:{float(self.trans_m)!r}".encode()
        return (int(run_seed) * 1_000_003 + zlib.crc32(key)) % (2**63 - 1)


def levels_from_config(ev) -> list[Level]:
    """The ``eval`` section's levels, rotation then translation then joint."""
    return (
        [Level("rotation", float(x), 0.0) for x in ev.rot_levels_deg]
        + [Level("translation", 0.0, float(x)) for x in ev.trans_levels_m]
        + [Level("joint", float(r), float(t)) for r, t in ev.joint_levels]
    )


def initial_poses(sim, goal, level: Level, n: int, run_seed: int, max_tries: int = 50):
    """-> (n, 3, 3), (n, 3): world poses at exactly ``level``'s errors from the goal, clear of surfaces.

    The rotation offset is in the goal's body frame (``r = r_goal Exp(phi)``, |phi| = rot_deg).
    """
    gen = torch.Generator().manual_seed(level.seed(run_seed))
    r_goal, p_goal = goal.rotation.cpu(), goal.position.cpu()
    r, p = random_poses_around(r_goal, p_goal, n, level.rot_deg * DEG, level.trans_m, generator=gen)
    if level.trans_m == 0:
        return r, p
    lo, hi = (torch.as_tensor(b, dtype=p.dtype) for b in sim.world.flight_box)

    def free(p):
        inside = ((p >= lo) & (p <= hi)).all(-1)
        return inside & sim.clear_of_surfaces(r.to(sim.device), p.to(sim.device)).cpu()

    todo = ~free(p)
    for _ in range(max_tries):
        if not bool(todo.any()):
            return r, p
        # one draw for every run, used only where needed: the draw count never depends on the renderer
        dirs = random_unit_vectors((n,), gen, p.dtype)
        p = torch.where(todo[:, None], p_goal + level.trans_m * dirs, p)
        todo = todo & ~free(p)
    raise EvalSetupError(
        f"{int(todo.sum())} of {n} starts {level.trans_m} m from the goal found no direction inside the "
        f"flight box {sim.world.flight_box.tolist()} and {sim.cfg.sim.clearance} m clear of surfaces in "
        f"{max_tries} tries: lower that translation level (eval.trans_levels_m / eval.joint_levels)"
    )


def _median(values: torch.Tensor) -> float | None:
    """Median of the finite values (the mean of the two middle values for an even count); None if none."""
    v = values.double().cpu().numpy()
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else None


def level_stats(ok: torch.Tensor, rot: torch.Tensor, trans: torch.Tensor, settle: torch.Tensor) -> dict:
    """(N,) success flags, settled final errors (deg, m; +inf diverged) and settling times (s; NaN for
    failures) of one group of runs -> counts, success rate with its Wilson 95 % interval, medians of the
    final errors over all runs and of the settling time over the successful ones."""
    k, n = int(ok.sum()), int(ok.numel())
    low, high = wilson_interval(k, n)
    return {
        "trials": n,
        "successes": k,
        "success_rate": k / n if n else None,
        "ci_low": low,
        "ci_high": high,
        "median_final_rot_err_deg": median_all(rot),
        "median_final_trans_err_m": median_all(trans),
        "median_settling_time_s": _median(settle[ok]),
    }
