"""Config section of the eval program."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from .base import require

__all__ = ["EvalConfig"]


@dataclass
class EvalConfig:
    """The eval program: convergent examples and the Monte Carlo region of attraction (see
    hebbvision.evaluation). Every controller sees the same initial conditions (seeded by run.seed)."""

    controllers: list[str] = field(default_factory=lambda: ["checkpoint", "pd", "photometric", "none"])
    """Controllers to compare: checkpoint (every --checkpoint given) and law names (hebbvision.control)."""
    duration: float = 10.0
    """Length of every run, s, from rest (translation is slow: PD from 0.8 m is at ~0.25 m after 10 s)."""
    rot_levels_deg: list[float] = field(default_factory=lambda: [5.0, 10.0, 20.0, 30.0, 45.0, 60.0, 90.0])
    """Region of attraction: initial rotation errors, deg (exact geodesic angle, random axis; p = goal)."""
    trans_levels_m: list[float] = field(default_factory=lambda: [0.25, 0.5, 0.75, 1.0, 1.5])
    """Region of attraction: initial translation errors, m (exact distance, random clear direction)."""
    joint_levels: list[list[float]] = field(
        default_factory=lambda: [[5.0, 0.25], [10.0, 0.5], [20.0, 0.75], [30.0, 1.0]]
    )
    """Region of attraction: joint initial errors, pairs [rotation deg, translation m]."""
    trials: int = 15
    """Monte Carlo runs per level (16 levels x 15 + the example = 241 runs: one batch of 256)."""
    success_rot_deg: float = 2.0
    """Success: settled rotation error at most this, deg (2x the paper's ~1 deg; PD settles to 0.4-1.1)."""
    success_trans_m: float = 0.2
    """Success: settled translation error at most this, m (PD settles to 5-11 cm; see README)."""
    settle_window: float = 1.0
    """Final error = the largest error over the last settle_window s (settled, not a lucky crossing)."""
    subrays: int | None = 1
    """Sub-rays per ommatidium during evaluation (None: optics.subrays); K = 1 keeps the eval short."""
    example_rot_deg: float = 10.0
    """Convergent example: initial rotation error, deg (the same initial pose for every controller)."""
    example_trans_m: float = 0.25
    """Convergent example: initial translation error, m."""
    gains: Literal["checkpoint", "config"] = "checkpoint"
    """checkpoint: a learned controller keeps the gains it was learned with; config: control.k_p, k_d too."""
    goal_position: list[float] | None = None
    """World-frame goal [x, y, z], m (default: the world's own; a mesh's is its bounding-box centre)."""

    def __post_init__(self):
        require("controllers", self.controllers, len(self.controllers) >= 1, "at least one controller")
        require("duration", self.duration, self.duration > 0, "a duration > 0 s")
        require("trials", self.trials, self.trials >= 1, "an integer >= 1")
        require("success_rot_deg", self.success_rot_deg, self.success_rot_deg > 0, "an angle > 0 deg")
        require("success_trans_m", self.success_trans_m, self.success_trans_m > 0, "a distance > 0 m")
        require(
            "settle_window",
            self.settle_window,
            0 <= self.settle_window < self.duration,
            f"a window in [0, duration = {self.duration}) s",
        )
        require("subrays", self.subrays, self.subrays is None or self.subrays >= 1, "None or an integer >= 1")
        # a level inside the success region would count as a success with no control at all
        require(
            "rot_levels_deg",
            self.rot_levels_deg,
            all(self.success_rot_deg < x <= 180 for x in self.rot_levels_deg),
            f"angles in (success_rot_deg = {self.success_rot_deg}, 180] deg",
        )
        require(
            "trans_levels_m",
            self.trans_levels_m,
            all(x > self.success_trans_m for x in self.trans_levels_m),
            f"distances > success_trans_m = {self.success_trans_m} m",
        )
        require(
            "joint_levels",
            self.joint_levels,
            all(
                len(x) == 2 and self.success_rot_deg < x[0] <= 180 and x[1] > self.success_trans_m
                for x in self.joint_levels
            ),
            "pairs [deg, m] beyond both success thresholds",
        )
        require(
            "rot_levels_deg",
            "all empty",
            bool(self.rot_levels_deg or self.trans_levels_m or self.joint_levels),
            "at least one level among rot_levels_deg, trans_levels_m, joint_levels",
        )
        require("example_rot_deg", self.example_rot_deg, 0 <= self.example_rot_deg <= 180, "[0, 180] deg")
        require("example_trans_m", self.example_trans_m, self.example_trans_m >= 0, "a distance >= 0 m")
        require(
            "goal_position",
            self.goal_position,
            self.goal_position is None or len(self.goal_position) == 3,
            "None or [x, y, z] in m",
        )
