"""The chase camera: the world seen from behind and above a body, through the project's own pinhole eye
and renderer, with the body's axes, the goal and the trajectory so far drawn in.

    cam = ChaseCamera(world, AnimationConfig(), goal_rotation, goal_position)
    frames = cam.frames(rotations, positions)       # (T, 3, 3), (T, 3) world poses -> (T, H, W, 3) uint8

The camera is an ``EyeRenderer`` of its own on the same world with a ``pinhole`` eye (K = 1; mipmapped
textures keep it free of aliasing). Its pose, for a body at ``p`` with heading ``psi`` (the goal's yaw,
or the body's, ``chase_heading``): at ``p + R_z(psi) (-chase_distance, 0, chase_height)``, looking at
``p``, horizon level. The fly (~2.5 mm) is far below a pixel, so it is drawn as its body axes, x (nose)
red, y (left) green, z (up) blue, ``glyph_m`` long; the goal pose's axes are drawn dimmer and the
trajectory so far as a yellow line. Overlays are not occluded by the world.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from PIL import Image, ImageDraw

from ..eye.registry import get_eye
from ..render.renderer import EyeRenderer

__all__ = ["ChaseCamera", "look_at"]

_AXES_RGB = ((230, 40, 40), (40, 200, 60), (60, 110, 255))
_GOAL_RGB = ((140, 70, 70), (70, 130, 80), (80, 100, 160))
_TRAIL_RGB = (255, 210, 0)


def look_at(eye_position: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(T, 3) camera positions, (T, 3) points looked at -> (T, 3, 3) r_world_camera: camera +X towards
    the target, +Y left, +Z up, horizon level (the world's +Z in the camera's x-z plane)."""
    x = target - eye_position
    x = x / x.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    up = torch.tensor([0.0, 0.0, 1.0], dtype=x.dtype).expand_as(x)
    y = torch.linalg.cross(up, x)
    y = y / y.norm(dim=-1, keepdim=True).clamp_min(1e-12)  # looking straight down: y = 0, degenerate
    return torch.stack([x, y, torch.linalg.cross(x, y)], dim=-1)


def _yaw_matrix(psi: torch.Tensor) -> torch.Tensor:
    c, s, zero, one = torch.cos(psi), torch.sin(psi), torch.zeros_like(psi), torch.ones_like(psi)
    return torch.stack([c, -s, zero, s, c, zero, zero, zero, one], -1).reshape(*psi.shape, 3, 3)


class ChaseCamera:
    """Chase-camera frames of body poses in ``world`` (see the module docstring); ``anim`` is an
    ``AnimationConfig``; frames are ``4/3 * panel_height`` by ``panel_height`` pixels."""

    def __init__(
        self, world, anim, goal_rotation: torch.Tensor, goal_position: torch.Tensor, backend: str = "embree"
    ):
        self.anim = anim
        self.height = anim.panel_height
        self.width = 2 * round(2 * self.height / 3)  # 4:3, even (video encoders want even sizes)
        self.eye = get_eye("pinhole", width=self.width, height=self.height, fov_deg=anim.chase_fov_deg)
        self.renderer = EyeRenderer(world, self.eye, 1, backend)
        self.focal = (self.width / 2) / math.tan(math.radians(anim.chase_fov_deg) / 2)
        self.goal_rotation = goal_rotation.detach().cpu().double()
        self.goal_position = goal_position.detach().cpu().double()

    def poses(self, rotations: torch.Tensor, positions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(T, 3, 3), (T, 3) body poses (world) -> camera r_world_camera (T, 3, 3), positions (T, 3)."""
        r, p = rotations.detach().cpu().double(), positions.detach().cpu().double()
        heading = r if self.anim.chase_heading == "body" else self.goal_rotation.expand_as(r)
        psi = torch.atan2(heading[:, 1, 0], heading[:, 0, 0])
        offset = torch.tensor([-self.anim.chase_distance, 0.0, self.anim.chase_height], dtype=p.dtype)
        camera = p + _yaw_matrix(psi) @ offset
        return look_at(camera, p), camera

    def luminance(self, rotations: torch.Tensor, positions: torch.Tensor) -> np.ndarray:
        """(T, 3, 3), (T, 3) body poses -> (T, H, W) float32 luminance the camera sees (no overlays)."""
        r_cam, p_cam = self.poses(rotations, positions)
        view = self.renderer.render(r_cam.float(), p_cam.float(), nearness=False)
        return view.y.cpu().numpy().reshape(-1, self.height, self.width)

    def project(self, r_cam: torch.Tensor, p_cam: torch.Tensor, points: np.ndarray) -> np.ndarray:
        """(3, 3), (3,) one camera pose, (..., 3) world points -> (..., 2) image coordinates in pixels
        (column, row; integers are pixel centres, as PIL draws); NaN for points less than 1 cm in front
        of the camera."""
        q = (np.asarray(points, dtype=np.float64) - p_cam.numpy()) @ r_cam.numpy()  # camera frame
        ahead = q[..., 0] > 0.01
        depth = np.where(ahead, q[..., 0], 1.0)
        uv = np.stack(
            [
                self.width / 2 - 0.5 - self.focal * q[..., 1] / depth,
                self.height / 2 - 0.5 - self.focal * q[..., 2] / depth,
            ],
            -1,
        )
        return np.where(ahead[..., None], uv, np.nan)

    def frames(self, rotations: torch.Tensor, positions: torch.Tensor, trails=None) -> np.ndarray:
        """(T, 3, 3), (T, 3) body poses of one flight -> (T, H, W, 3) uint8 chase-camera frames, frame t
        with the trajectory up to t drawn in; or, with ``trails`` (T arrays (k_t, 3) of world points),
        frame t with trail t (T bodies at one instant, each with its own path)."""
        r = rotations.detach().cpu().double()
        p = positions.detach().cpu().double().numpy()
        gray = np.clip(self.luminance(rotations, positions) * 255, 0, 255).astype(np.uint8)
        r_cam, p_cam = self.poses(rotations, positions)
        length = self.anim.glyph_m
        goal_tips = self.goal_position.numpy() + length * self.goal_rotation.numpy().T  # (3 axes, 3)
        out = np.empty((*gray.shape, 3), np.uint8)
        for t in range(len(gray)):
            image = Image.fromarray(gray[t]).convert("RGB")
            draw = ImageDraw.Draw(image)
            project = lambda x, t=t: self.project(r_cam[t], p_cam[t], x)  # noqa: E731
            self._axes(draw, project(self.goal_position.numpy()), project(goal_tips), _GOAL_RGB)
            self._polyline(draw, project(p[: t + 1] if trails is None else trails[t]))
            self._axes(draw, project(p[t]), project(p[t] + length * r[t].numpy().T), _AXES_RGB, width=2)
            out[t] = np.asarray(image)
        return out

    @staticmethod
    def _axes(draw, origin, tips, colours, width: int = 1) -> None:
        for tip, colour in zip(tips, colours):
            if np.isfinite(origin).all() and np.isfinite(tip).all():
                draw.line([tuple(origin), tuple(tip)], fill=colour, width=width)

    @staticmethod
    def _polyline(draw, points) -> None:
        finite = np.isfinite(points).all(-1)
        for a, b, ok in zip(points[:-1], points[1:], finite[:-1] & finite[1:]):
            if ok:
                draw.line([tuple(a), tuple(b)], fill=_TRAIL_RGB, width=1)

    def close(self) -> None:
        self.renderer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
