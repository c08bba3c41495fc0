"""Writing frames: MP4 through imageio's ffmpeg plugin (imageio-ffmpeg ships a static ffmpeg), GIF
through Pillow (the fallback, needs nothing else), and GIFs into TensorBoard.

    with open_video(Path("out/pd"), "mp4", fps=10) as video:    # -> out/pd.mp4 (or out/pd.gif)
        for frame in frames:                                    # (H, W, 3) uint8, all the same size
            video.append(frame)
    video.path

GIF frames are mapped onto one fixed palette (gray levels, the error colormap, the overlay colours),
which is fast and keeps colours steady from frame to frame.
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import matplotlib
import numpy as np
from PIL import Image

__all__ = ["GifFrames", "Video", "add_gif_summary", "mp4_available", "open_video"]


def _palette() -> Image.Image:
    """A 'P' image holding the fixed 256-colour palette of every GIF."""
    grays = np.repeat(np.linspace(0, 255, 160).round()[:, None], 3, 1)
    rdbu = matplotlib.colormaps["RdBu_r"](np.linspace(0, 1, 80))[:, :3] * 255
    extra = [
        (40, 36, 56),
        (230, 40, 40),
        (40, 200, 60),
        (60, 110, 255),
        (140, 70, 70),
        (70, 130, 80),
        (80, 100, 160),
        (255, 210, 0),
        (255, 255, 255),
        (0, 0, 0),
    ]
    colours = np.concatenate([grays, rdbu, np.asarray(extra, float)]).round().astype(np.uint8)
    colours = np.concatenate([colours, np.zeros((256 - len(colours), 3), np.uint8)])
    image = Image.new("P", (1, 1))
    image.putpalette(colours.ravel().tolist())
    return image


_PALETTE: Image.Image | None = None


def _to_palette(frame: np.ndarray) -> Image.Image:
    global _PALETTE
    if _PALETTE is None:
        _PALETTE = _palette()
    return Image.fromarray(frame).quantize(palette=_PALETTE, dither=Image.Dither.NONE)


class GifFrames:
    """Frames collected for one GIF (a GIF is written whole)."""

    def __init__(self, fps: int):
        self.fps, self.images = fps, []

    def append(self, frame: np.ndarray) -> None:
        self.images.append(_to_palette(frame))

    def encode(self) -> bytes:
        """The animated GIF, looping forever."""
        buffer = io.BytesIO()
        first, *rest = self.images
        first.save(buffer, "GIF", save_all=True, append_images=rest, duration=round(1000 / self.fps), loop=0)
        return buffer.getvalue()


def mp4_available() -> bool:
    """Whether imageio and its ffmpeg binary load (both are dependencies; a broken install falls back)."""
    try:
        import imageio_ffmpeg  # the static binary imageio's FFMPEG plugin runs

        imageio_ffmpeg.get_ffmpeg_exe()
        import imageio.v2  # noqa: F401
    except Exception:  # ImportError, or RuntimeError when the binary is missing: fall back to GIF
        return False
    return True


class Video:
    """One video being written; ``path`` is where it goes (suffix .mp4 or .gif)."""

    def __init__(self, stem: Path, fmt: str, fps: int):
        if fmt == "mp4" and not mp4_available():
            warnings.warn("no MP4 encoder (imageio-ffmpeg) loads: writing a GIF instead", stacklevel=3)
            fmt = "gif"
        self.path = Path(stem).with_suffix("." + fmt)
        self.fps, self.frames = fps, 0
        self._gif = GifFrames(fps) if fmt == "gif" else None
        self._mp4 = None

    def append(self, frame: np.ndarray) -> None:
        self.frames += 1
        if self._gif is not None:
            self._gif.append(frame)
            return
        if self._mp4 is None:
            import imageio.v2 as imageio  # imported here: only MP4 writing needs it

            # yuv420p plays everywhere; sizes are kept even by the callers, so nothing is rescaled
            # veryfast: ~4x less encoding time than x264's default preset, for a slightly larger file
            self._mp4 = imageio.get_writer(
                self.path,
                format="FFMPEG",
                fps=self.fps,
                codec="libx264",
                pixelformat="yuv420p",
                macro_block_size=2,
                quality=7,
                output_params=["-preset", "veryfast"],
            )
        self._mp4.append_data(_even(frame))

    def close(self) -> Path:
        if self._gif is not None and self._gif.images:
            self.path.write_bytes(self._gif.encode())
        if self._mp4 is not None:
            self._mp4.close()
        return self.path

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_video(stem: str | Path, fmt: str = "mp4", fps: int = 10) -> Video:
    """A ``Video`` at ``stem`` + .mp4 or .gif (see the module docstring)."""
    return Video(Path(stem), fmt, fps)


def _even(frame: np.ndarray) -> np.ndarray:
    """Pad an odd height or width with one black row / column (yuv420p halves both)."""
    h, w = frame.shape[:2]
    if h % 2 == 0 and w % 2 == 0:
        return frame
    return np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)))


def add_gif_summary(writer, tag: str, gif: bytes, step: int = 0) -> None:
    """An animated GIF into TensorBoard's images tab under ``tag``: an image summary whose encoded bytes
    are a GIF is what ``SummaryWriter.add_video`` writes too (through moviepy, which this avoids)."""
    from tensorboard.compat.proto.summary_pb2 import Summary

    width, height = Image.open(io.BytesIO(gif)).size
    image = Summary.Image(height=height, width=width, colorspace=3, encoded_image_string=gif)
    # SummaryWriter has no public method for a ready-made summary; add_video itself goes this way
    writer._get_file_writer().add_summary(Summary(value=[Summary.Value(tag=tag, image=image)]), step)
