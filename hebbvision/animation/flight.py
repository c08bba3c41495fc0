"""Flight animations: per frame, what the eye sees y, the goal image g and the error g - y on the eye
map, and the chase camera, one row per controller.

    with FlightAnimator(world, eye, goal, cfg.animation) as animator:
        paths = animator.write(out / "animations", {"pd": flight_pd, "hebbian": flight_h}, writer=tb)

``write`` puts one video per controller (LABEL.mp4, or .gif) and, with ``animation.side_by_side``, one
with every controller in a row of its own (side_by_side.mp4) into the directory, and each controller's
GIF into TensorBoard (``animations/LABEL``) when a writer is given. The flights should share their
initial condition (the eval's convergent example does): the error colour scale, +-the 99th percentile
of |g - y| over the first frames, is then the same in every row.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw, ImageFont

from .chase import ChaseCamera
from .eyemap import EyeMapRaster, colorize
from .record import FlightRecord
from .video import GifFrames, add_gif_summary, open_video

__all__ = ["FlightAnimator"]

CAPTION = 14
"""Height of the caption strip above each row, pixels."""
GAP = 4
"""Space between panels and between rows, pixels."""
_BACKGROUND = (24, 24, 24)
_TEXT = (235, 235, 235)


class FlightAnimator:
    """Turns FlightRecords flown in ``world`` with ``eye`` towards ``goal`` (``.y`` (n,), ``.rotation``
    (3, 3), ``.position`` (3,)) into frames and videos, as ``anim`` (an AnimationConfig) says.
    ``backend``: the chase camera's ray caster."""

    def __init__(self, world, eye, goal, anim, backend: str = "embree"):
        self.anim = anim
        self.raster = EyeMapRaster(eye, anim.panel_height)
        self.camera = ChaseCamera(world, anim, goal.rotation, goal.position, backend)
        self.goal_y = np.asarray(torch.as_tensor(goal.y).detach().cpu().float())
        self.goal_rotation = self.camera.goal_rotation.numpy()
        self.goal_position = self.camera.goal_position.numpy()
        self._goal_panel = colorize(self.raster(self.goal_y))
        self._font = ImageFont.load_default()

    def error_range(self, flights) -> float:
        """The error colour scale: the 99th percentile of |g - y| over the flights' first frames."""
        first = [np.abs(self.goal_y - f.y[0]) for f in flights if len(f)]
        return max(float(np.percentile(np.concatenate(first), 99)) if first else 0.0, 0.05)

    def rows(self, flight: FlightRecord, label: str, error_range: float):
        """Yields the (H, W, 3) uint8 row of ``flight`` for every frame, ``label`` in its captions."""
        chase = self.camera.frames(torch.from_numpy(flight.rotation), torch.from_numpy(flight.position))
        rot, trans = self._errors(flight)
        captions = [f"{label}: eye view y", "goal g", f"error g - y (+-{error_range:.2f})"]
        panels = [self._goal_panel] * 3 + [chase[0]]  # sizes only: the row's static part
        background, offsets = self._background(panels, captions)
        for i in range(len(flight)):
            seen = colorize(self.raster(flight.y[i]))
            error = colorize(self.raster(self.goal_y - flight.y[i]), "RdBu_r", -error_range, error_range)
            image = background.copy()
            for x, panel in zip(offsets, (seen, self._goal_panel, error, chase[i])):
                image.paste(Image.fromarray(panel), (x, CAPTION))
            text = f"t {flight.t[i]:4.1f} s  {rot[i]:5.1f} deg  {trans[i]:.2f} m"
            ImageDraw.Draw(image).text((offsets[-1] + 2, 1), text, fill=_TEXT, font=self._font)
            yield np.asarray(image)

    def _background(self, panels, captions) -> tuple[Image.Image, list[int]]:
        """A row's captions drawn once (text is the slow part of a frame); -> image, panel x offsets."""
        offsets = list(np.cumsum([0] + [p.shape[1] + GAP for p in panels[:-1]]))
        width = offsets[-1] + panels[-1].shape[1]
        image = Image.new("RGB", (int(width), CAPTION + self.anim.panel_height), _BACKGROUND)
        draw = ImageDraw.Draw(image)
        for x, caption in zip(offsets, captions):
            draw.text((int(x) + 2, 1), caption, fill=_TEXT, font=self._font)
        return image, [int(x) for x in offsets]

    def _errors(self, flight: FlightRecord) -> tuple[np.ndarray, np.ndarray]:
        """(F,) rotation error (deg) and (F,) distance (m) to the goal pose."""
        relative = np.einsum("ji,fjk->fik", self.goal_rotation, flight.rotation)
        cos = np.clip((np.trace(relative, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
        return np.degrees(np.arccos(cos)), np.linalg.norm(flight.position - self.goal_position, axis=-1)

    def write(self, directory, flights: dict[str, FlightRecord], writer=None) -> dict[str, Path]:
        """Videos of ``flights`` (label -> FlightRecord) into ``directory`` (it must exist), GIFs into
        TensorBoard ``writer`` if given; -> label (and ``side_by_side``) -> path written. One pass over
        the frames: nothing but the GIFs' palette frames is held in memory."""
        directory, anim = Path(directory), self.anim
        scale = self.error_range(flights.values())
        labels = list(flights)
        videos = {label: open_video(directory / label, anim.format, anim.fps) for label in labels}
        if anim.side_by_side and len(labels) > 1:
            videos["side_by_side"] = open_video(directory / "side_by_side", anim.format, anim.fps)
        to_tb = writer is not None and anim.tensorboard
        gifs = {label: GifFrames(anim.fps) for label in labels} if to_tb else {}
        rows = [self.rows(flights[label], label, scale) for label in labels]
        last: list[np.ndarray | None] = [None] * len(labels)
        for _ in range(max(len(f) for f in flights.values())):
            for k, label in enumerate(labels):
                frame = next(rows[k], None)
                if frame is None:  # a shorter flight holds its last frame in the side-by-side video
                    continue
                last[k] = frame
                videos[label].append(frame)
                if label in gifs:
                    gifs[label].append(frame)
            if "side_by_side" in videos:
                videos["side_by_side"].append(_stacked(last))
        for label, gif in gifs.items():
            add_gif_summary(writer, f"animations/{label}", gif.encode())
        return {name: video.close() for name, video in videos.items()}

    def close(self) -> None:
        self.camera.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _stacked(frames: list[np.ndarray]) -> np.ndarray:
    """Rows stacked top to bottom, GAP apart, padded to the widest."""
    width = max(f.shape[1] for f in frames)
    parts = [np.pad(f, ((0, GAP), (0, width - f.shape[1]), (0, 0))) for f in frames]
    return np.concatenate(parts)[:-GAP]
