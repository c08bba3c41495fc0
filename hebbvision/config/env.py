"""Config section of the Gymnasium environment (``hebbvision.envs``): episodes, actions, reward and
termination. The world, eye, optics and dynamics are the config's other sections."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from .base import require

__all__ = ["EnvConfig"]


@dataclass
class EnvConfig:
    """Pose stabilization as a Gymnasium environment: bodies start near the goal and are rewarded for
    getting back to it, seeing only their eye (unless ``state`` is asked for).

    Reward per step: -(rot_weight * angle + trans_weight * distance) - action_weight * |a|^2, the pose
    error after the step (geodesic angle to the goal attitude in rad, distance to the goal in m; a in
    normalized units), plus termination_reward on the step a body terminates."""

    duration: float = 10.0
    """Episode length, s (then truncated): duration / dynamics.dt steps."""
    max_rot_deg: float = 30.0
    """Reset: initial rotation error uniform in [0, this] deg about a uniformly random axis."""
    max_trans_m: float = 0.5
    """Reset: initial position uniform in the ball of this radius, m, around the goal (inside the flight
    box and sim.clearance from surfaces; redrawn until it is)."""
    actions: Literal["normalized", "units"] = "normalized"
    """normalized: 6 values in [-1, 1] (clipped) scaled by max_angular and max_linear; units: torque (N m)
    and force (N), or angular (rad/s) and linear (m/s) velocity for the first-order system, unbounded."""
    max_angular: float = 10.0
    """normalized: an action of 1 is this angular acceleration, rad/s^2 (torque = |I| times it), or
    angular velocity, rad/s (first order). Default: twice the largest the known-geometry PD law commands
    from 10-30 deg and 0.25-0.5 m in the forest (5.0 rad/s^2 per axis, measured)."""
    max_linear: float = 2.0
    """normalized: an action of 1 is this linear acceleration, m/s^2 (force = m times it), or linear
    velocity, m/s (first order). Default: twice the PD law's largest there (1.05 m/s^2 per axis)."""
    rot_weight: float = 1.0
    """Reward: weight of the rotation error, per rad."""
    trans_weight: float = 1.0
    """Reward: weight of the translation error, per m."""
    action_weight: float = 0.0
    """Reward: weight of the squared normalized action |a|^2 / 6 (0: no action cost)."""
    termination_reward: float = -1000.0
    """Reward added on the step a body diverges, collides or leaves the flight box (<= 0). Negative
    rewards per step would otherwise make ending an episode early pay; the default outweighs 1000 steps
    at 1 rad + 0 m of error."""
    collision_distance: float = 0.05
    """A body nearer than this to a surface (along 256 directions) has collided and terminates, m
    (0: no collision test)."""
    state: bool = False
    """Add the true state relative to the goal to observations (key state: phi, p_b, omega, v), for
    teachers and baselines."""
    nearness: bool = False
    """Add the true nearness mu (1/m) to observations (key mu; the oracle laws need it)."""

    def __post_init__(self):
        require("duration", self.duration, self.duration > 0, "a duration > 0 s")
        require("max_rot_deg", self.max_rot_deg, 0 <= self.max_rot_deg <= 180, "an angle in [0, 180] deg")
        require("max_trans_m", self.max_trans_m, self.max_trans_m >= 0, "a distance >= 0 m")
        for key in ("max_angular", "max_linear"):
            value = getattr(self, key)
            require(key, value, math.isfinite(value) and value > 0, "a scale > 0")
        for key in ("rot_weight", "trans_weight", "action_weight"):
            value = getattr(self, key)
            require(key, value, math.isfinite(value) and value >= 0, "a weight >= 0")
        require(
            "termination_reward",
            self.termination_reward,
            math.isfinite(self.termination_reward) and self.termination_reward <= 0,
            "a reward <= 0",
        )
        distance = self.collision_distance
        require("collision_distance", distance, distance >= 0, "a distance >= 0 m (0: no collision test)")
