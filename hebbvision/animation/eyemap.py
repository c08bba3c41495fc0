"""Per-ommatidium values as pictures on the paper's cylindrical eye map, fast enough for every frame.

``runs.plotting.eye_figure`` draws one figure with matplotlib (~0.2 s); an animation needs hundreds. Here
the same picture -- the Delaunay triangulation of the projected axes, values interpolated linearly in
each triangle (matplotlib's Gouraud shading), triangles longer than 4 ommatidial spacings masked as
blind spots -- is precomputed once per eye as 3 ommatidia and 3 weights per pixel, so a frame is a
gather and a sum. Azimuth runs from +180 deg (the fly's left) on the left to -180 deg on the right,
elevation +90 deg at the top, as in ``plotting``; the axes are repeated across the +-180 deg seam, so
an eye that sees all around leaves no gap there.
"""

from __future__ import annotations

import functools

import matplotlib
import matplotlib.tri as mtri
import numpy as np

from ..runs.plotting import azimuth_elevation

__all__ = ["BLIND_RGB", "EyeMapRaster", "colorize"]

BLIND_RGB = (40, 36, 56)
"""Pixels no ommatidium covers: a dark violet, apart from every gray level and the error colormap."""


class EyeMapRaster:
    """``eye``'s values (..., n) -> (..., height, 2 * height) pictures, NaN where the eye is blind."""

    def __init__(self, eye, height: int = 120):
        self.height, self.width, self.n = height, 2 * height, eye.n
        az, el = (np.degrees(a) for a in azimuth_elevation(eye.directions))
        left, right = az > 90, az < -90  # copies across the seam: +-360 deg
        lon = np.concatenate([az, az[left] - 360, az[right] + 360])
        lat = np.concatenate([el, el[left], el[right]])
        owner = np.concatenate([np.arange(eye.n), np.flatnonzero(left), np.flatnonzero(right)])
        tri = mtri.Triangulation(lon, lat)  # Delaunay, as plotting's tripcolor
        spacing = float(np.degrees(np.median(eye.neighbor_angles().numpy())))
        corners = np.stack([lon, lat], 1)[tri.triangles]  # (S, 3, 2)
        longest = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=-1).max(1)
        cols, rows = np.meshgrid(np.arange(self.width), np.arange(height))
        x = 180.0 - (cols.ravel() + 0.5) * 360.0 / self.width
        y = 90.0 - (rows.ravel() + 0.5) * 180.0 / height
        found = tri.get_trifinder()(x, y)  # a trapezoid map: fast, where scipy's walk is not
        inside = (found >= 0) & (longest[found] <= 4 * spacing)
        s = np.where(inside, found, 0)
        a, b, c = (corners[s, k] for k in range(3))  # barycentric weights of each pixel centre
        v0, v1, v2 = b - a, c - a, np.stack([x, y], 1) - a
        det = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
        w1 = (v2[:, 0] * v1[:, 1] - v2[:, 1] * v1[:, 0]) / det
        w2 = (v0[:, 0] * v2[:, 1] - v0[:, 1] * v2[:, 0]) / det
        weights = np.stack([1.0 - w1 - w2, w1, w2], 1)
        self.index = owner[tri.triangles[s]]  # (P, 3) ommatidia of each pixel's triangle
        self.weights = np.where(inside[:, None], weights, np.nan).astype(np.float32)  # (P, 3)

    def __call__(self, values) -> np.ndarray:
        """(..., n) values -> (..., height, width) float32, NaN at blind spots."""
        v = np.asarray(values, dtype=np.float32)
        if v.shape[-1] != self.n:
            raise ValueError(f"got {v.shape[-1]} values for an eye of {self.n} ommatidia")
        picture = (v[..., self.index] * self.weights).sum(-1)
        return picture.reshape(*v.shape[:-1], self.height, self.width)


def colorize(picture: np.ndarray, cmap: str = "gray", vmin: float = 0.0, vmax: float = 1.0) -> np.ndarray:
    """(..., H, W) float picture -> (..., H, W, 3) uint8 through a matplotlib colormap (256 levels);
    NaN pixels get ``BLIND_RGB``."""
    blind = np.isnan(picture)
    scaled = (np.where(blind, vmin, picture) - vmin) * (255 / max(vmax - vmin, 1e-12))
    rgb = np.take(_lut(cmap), np.clip(scaled + 0.5, 0, 255).astype(np.uint8), axis=0)  # faster than []
    rgb[blind] = BLIND_RGB
    return rgb


@functools.lru_cache(maxsize=8)
def _lut(cmap: str) -> np.ndarray:
    """(256, 3) uint8 colours of a matplotlib colormap."""
    return (matplotlib.colormaps[cmap](np.linspace(0.0, 1.0, 256))[:, :3] * 255).round().astype(np.uint8)
