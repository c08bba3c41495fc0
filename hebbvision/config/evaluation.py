"""Config section of the eval program."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from .base import require

__all__ = ["EvalConfig"]


@dataclass
class EvalConfig:
    """The eval program: convergent examples and the Monte Carlo region of attraction (see
    hebbvision.evaluation). Every controller sees the same initial conditions (seeded by run.seed).

    A run succeeds when it did not diverge, stayed in the world's flight box, and its settled errors (the
    largest over the last settle_window s) are at most max(success_rot_deg, success_fraction * theta_0)
    and max(success_trans_m, success_fraction * d_0), theta_0 and d_0 its initial errors: small in
    absolute terms *and* most of the way back, judged on both errors whatever the level's kind."""

    controllers: list[str] = field(default_factory=lambda: ["checkpoint", "pd", "none"])
    """Controllers to compare: checkpoint (every --checkpoint given) and law names (hebbvision.control):
    by default the learned laws against the known-geometry PD law and no control (the paper-grade
    configs/eval-paper.yaml adds the photometric servo)."""
    duration: float = 30.0
    """Length of every run, s, from rest (the paper's 30 s; runs decided earlier stop: stop_settled)."""
    rot_levels_deg: list[float] = field(default_factory=lambda: [10.0, 20.0, 30.0, 45.0, 60.0])
    """Region of attraction: initial rotation errors, deg (exact geodesic angle, random axis; p = goal)."""
    trans_levels_m: list[float] = field(default_factory=lambda: [0.25, 0.5, 1.0, 1.5])
    """Region of attraction: initial translation errors, m (exact distance, random clear direction)."""
    joint_levels: list[list[float]] = field(default_factory=lambda: [[10.0, 0.5], [20.0, 1.0], [30.0, 1.5]])
    """Region of attraction: joint initial errors, pairs [rotation deg, translation m]."""
    trials: int = 15
    """Monte Carlo runs per level (12 levels x 15 + the example = 181 runs: one batch of 256; the
    paper-grade configs/eval-paper.yaml flies 50)."""
    success_rot_deg: float = 1.0
    """Success, absolute part: settled rotation error at most this, deg (Censi's servo criterion, the
    paper's ~1 deg; a sixth of the fly eye's 5.6 deg mean angle between neighbouring ommatidia)."""
    success_trans_m: float = 0.1
    """Success, absolute part: settled translation error at most this, m (Censi's servo criterion; 0.1 m
    turns the line of sight to the goal's median distance, 4.5 m (forest) and 4.3 m (house), by 1.3 deg)."""
    success_fraction: float = 0.2
    """Success, relative part: or at most this fraction of the run's initial error (80 % of the way back)."""
    settle_window: float = 1.0
    """Final error = the largest error over the last settle_window s (settled, not a lucky crossing)."""
    subrays: int | None = 4
    """Sub-rays per ommatidium during evaluation (None: optics.subrays). At 1, silhouette aliasing keeps
    every law above the 1 deg / 0.1 m criteria; 4 is the paper-grade evaluation's optics (2 and 3, random
    or in a ring, change the verdict significantly: reproduce/subray_agreement.py)."""
    subray_pattern: Literal["random", "ring"] | None = None
    """The sub-rays' pattern during evaluation (None: optics.subray_pattern)."""
    example_rot_deg: float = 10.0
    """Convergent example: initial rotation error, deg (the same initial pose for every controller)."""
    example_trans_m: float = 0.25
    """Convergent example: initial translation error, m."""
    gains: Literal["matched", "checkpoint", "config"] = "matched"
    """matched: every law's rotation and translation outputs scaled so that its linearized stiffness and
    damping at the goal are control.k_p (s^-2) and control.k_d (s^-1) (hebbvision.evaluation.certificate);
    checkpoint: a learned law keeps the gains it was learned with, known laws control.k_p, k_d; config:
    control.k_p, k_d for every law (the learned ones too)."""
    gain_sweep: list[float] = field(default_factory=list)
    """Matched-gain sweep: stiffness targets k_p (s^-2) to repeat the region of attraction at (damping
    control.k_d * sqrt(k_p / control.k_p): the same damping ratio); empty: no sweep."""
    certificate: bool = True
    """Linearize every law at the goal: gain blocks, closed-loop eigenvalues (needed by gains: matched)."""
    stop_outside: bool = True
    """Stop a run when the body leaves the world's flight box (a failure; no further simulation needed)."""
    stop_settled: bool = True
    """Stop a run once its success is decided: both errors within settle_tube x its success thresholds
    for settle_hold s (a success; the same bit as the full-length run, measured by
    reproduce/settle_rule.py). false: every run flies its whole duration."""
    settle_tube: float = 0.5
    """The settled stop's tube, a fraction of the run's success thresholds (both errors)."""
    settle_hold: float = 3.0
    """The settled stop's hold, s: how long both errors stay inside the tube (at least settle_window)."""
    queue_slots: int | None = None
    """Fly each batch's runs (sim.batch_size of them) through this many simulator bodies: a run that ends
    frees its body for the next run's start, so the renderer's batch stays full while runs stop at
    different times (null: the whole batch at once). A body's flight does not depend on its batch: the
    same verdict up to the batch's floating-point order (bit for bit in float64). Not with a lighting
    ramp or light adaptation (their clock is the batch's)."""
    save_trajectories: bool = False
    """Also write DIR/trajectories.npz: every run's rotation (deg) and translation (m) error at every step,
    per controller (T, N) float32, for analyses of the runs themselves (reproduce/settle_rule.py)."""
    goal_position: list[float] | None = None
    """World-frame goal [x, y, z], m (default: the world's own; a mesh's is its bounding-box centre)."""
    known_geometry_eye: Literal["nominal", "true"] = "nominal"
    """Which map the known-geometry laws (pd, photometric, ...) are built from when eye.faults are set:
    nominal (what an uncalibrated engineer believes the eye is) or true (the calibrated oracle: the true
    axes and acceptance, dead and stuck ommatidia left out, gains and offsets undone)."""
    allow_other_faults: bool = False
    """Fly a checkpoint through an eye of its nominal map with other faults than it was learned with
    (damage after learning); otherwise such a checkpoint is refused."""
    light_gain: float = 1.0
    """Flight lighting: global illumination gain (luminance x gain; 1: the world as learned in)."""
    light_offset: float = 0.0
    """Flight lighting: added to every luminance (clamped at 0)."""
    light_ramp: float = 0.0
    """Flight lighting: change of the gain per second during each run (a slow ramp; 0: constant)."""
    sky_luminance: float | None = None
    """Flight lighting: luminance of the sky (rays that hit nothing); None: the world's own."""

    def __post_init__(self):
        require("controllers", self.controllers, len(self.controllers) >= 1, "at least one controller")
        require(
            "duration", self.duration, math.isfinite(self.duration) and self.duration > 0, "a duration > 0 s"
        )
        require("trials", self.trials, self.trials >= 1, "an integer >= 1")
        for key in ("success_rot_deg", "success_trans_m"):
            value = getattr(self, key)
            require(key, value, math.isfinite(value) and value > 0, "a finite threshold > 0")
        require(
            "success_fraction", self.success_fraction, 0 <= self.success_fraction < 1, "a fraction in [0, 1)"
        )
        require(
            "settle_window",
            self.settle_window,
            0 <= self.settle_window < self.duration,
            f"a window in [0, duration = {self.duration}) s",
        )
        require("settle_tube", self.settle_tube, 0 < self.settle_tube < 1, "a fraction in (0, 1)")
        require(
            "settle_hold",
            self.settle_hold,
            math.isfinite(self.settle_hold) and self.settle_hold >= self.settle_window,
            f"a hold >= settle_window = {self.settle_window} s",
        )
        require("subrays", self.subrays, self.subrays is None or self.subrays >= 1, "None or an integer >= 1")
        require(
            "queue_slots",
            self.queue_slots,
            self.queue_slots is None or self.queue_slots >= 1,
            "null or an integer >= 1",
        )
        # every level at least twice the absolute threshold, so that success needs real convergence
        rot_min, trans_min = 2 * self.success_rot_deg, 2 * self.success_trans_m
        require(
            "rot_levels_deg",
            self.rot_levels_deg,
            all(rot_min <= x <= 180 for x in self.rot_levels_deg),
            f"angles in [2 x success_rot_deg = {rot_min}, 180] deg",
        )
        require(
            "trans_levels_m",
            self.trans_levels_m,
            all(trans_min <= x < 1e3 for x in self.trans_levels_m),
            f"distances in [2 x success_trans_m = {trans_min}, 1000) m",
        )
        require(
            "joint_levels",
            self.joint_levels,
            all(
                len(x) == 2 and rot_min <= x[0] <= 180 and trans_min <= x[1] < 1e3 for x in self.joint_levels
            ),
            f"pairs [deg, m], each at least twice its success threshold ({rot_min} deg, {trans_min} m)",
        )
        require(
            "rot_levels_deg",
            "all empty",
            bool(self.rot_levels_deg or self.trans_levels_m or self.joint_levels),
            "at least one level among rot_levels_deg, trans_levels_m, joint_levels",
        )
        require("example_rot_deg", self.example_rot_deg, 0 <= self.example_rot_deg <= 180, "[0, 180] deg")
        require(
            "example_trans_m",
            self.example_trans_m,
            math.isfinite(self.example_trans_m) and self.example_trans_m >= 0,
            "a distance >= 0 m",
        )
        require(
            "gain_sweep",
            self.gain_sweep,
            all(math.isfinite(k) and k > 0 for k in self.gain_sweep),
            "stiffness targets k_p > 0 (s^-2)",
        )
        require(
            "gain_sweep",
            self.gain_sweep,
            not self.gain_sweep or self.gains == "matched",
            "a sweep of matched gains: set eval.gains matched",
        )
        require(
            "certificate",
            self.certificate,
            self.certificate or self.gains != "matched",
            "true when eval.gains = matched (matching needs the linearization)",
        )
        require("light_gain", self.light_gain, self.light_gain > 0, "a gain > 0")
        require("light_offset", self.light_offset, -1 <= self.light_offset <= 1, "an offset in [-1, 1]")
        end = self.light_gain + self.light_ramp * self.duration
        allowed = f"a ramp that keeps the gain > 0 over the run (it ends at {end:g})"
        require("light_ramp", self.light_ramp, end > 0, allowed)
        require(
            "sky_luminance",
            self.sky_luminance,
            self.sky_luminance is None or 0 <= self.sky_luminance <= 1,
            "None or a luminance in [0, 1]",
        )
        require(
            "goal_position",
            self.goal_position,
            self.goal_position is None
            or (len(self.goal_position) == 3 and all(math.isfinite(x) for x in self.goal_position)),
            "None or finite [x, y, z] in m",
        )
