"""Config section of the flight animations (``hebbvision.animation``): what the eval program and
``hebbvision-fly`` write, and the chase camera the Gymnasium environment renders."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from .base import require

__all__ = ["AnimationConfig"]


@dataclass
class AnimationConfig:
    """Flight animations of the convergent example: per frame the eye's view y, the goal image g and the
    error g - y on the eye map (cylindrical projection), and a chase camera (the world seen from behind
    and above the body through a pinhole camera and the project's renderer, the trajectory drawn in)."""

    enabled: bool = True
    """eval: write one animation per controller of the convergent example (DIR/animations, TensorBoard)."""
    format: Literal["mp4", "gif"] = "mp4"
    """mp4 (H.264 through imageio-ffmpeg; falls back to gif, with a warning, if no encoder loads) or gif."""
    fps: int = 10
    """Video frames per second."""
    speed: float = 1.0
    """Simulated seconds per second of video (1: real time; a frame every speed / fps s of flight)."""
    duration: float | None = None
    """Seconds of flight shown from t = 0 (None: the whole run)."""
    side_by_side: bool = True
    """eval: also one video with every controller in a row of its own (the same initial condition)."""
    tensorboard: bool = True
    """eval: also put each controller's animation (as a GIF) into TensorBoard (tag animations/LABEL)."""
    panel_height: int = 120
    """Height of each panel, pixels (eye maps are twice as wide, the chase camera 4:3)."""
    chase_distance: float = 1.5
    """Chase camera: distance behind the body, m (horizontally, along the camera's heading)."""
    chase_height: float = 0.6
    """Chase camera: height above the body, m; it looks at the body."""
    chase_fov_deg: float = 70.0
    """Chase camera: horizontal field of view, degrees."""
    chase_heading: Literal["goal", "body"] = "goal"
    """Chase camera heading: the goal's (fixed, so the body's turning shows on its drawn axes) or the
    body's yaw (a camera that turns with it)."""
    glyph_m: float = 0.2
    """Length of the drawn body axes (x red = nose, y green = left, z blue = up), m: the fly itself
    (~2.5 mm) is far below a pixel."""

    def __post_init__(self):
        require("fps", self.fps, 1 <= self.fps <= 120, "an integer in [1, 120] frames per second")
        require("speed", self.speed, math.isfinite(self.speed) and self.speed > 0, "a speed > 0")
        require(
            "duration", self.duration, self.duration is None or self.duration > 0, "None or a duration > 0 s"
        )
        require("panel_height", self.panel_height, 32 <= self.panel_height <= 1080, "[32, 1080] pixels")
        require("chase_distance", self.chase_distance, self.chase_distance >= 0, "a distance >= 0 m")
        require("chase_height", self.chase_height, self.chase_height >= 0, "a height >= 0 m")
        require(
            "chase_distance",
            [self.chase_distance, self.chase_height],
            self.chase_distance > 0 or self.chase_height > 0,
            "chase_distance or chase_height > 0 (the camera cannot sit on the body)",
        )
        require("chase_fov_deg", self.chase_fov_deg, 0 < self.chase_fov_deg < 180, "(0, 180) degrees")
        require("glyph_m", self.glyph_m, self.glyph_m > 0, "a length > 0 m")
