"""Pictures of what an eye sees: per-ommatidium values on cylindrical and Mollweide maps (PNG).

The paper's Fig. 1 draws the 1,398 ommatidia on a cylindrical projection. Each ommatidium is drawn
as a filled cell of the Delaunay triangulation of the projected directions (``tripcolor``), so the
picture works for any eye: the fly's, a geodesic lattice, or a pinhole camera.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: figures go to files and TensorBoard, never to a window
import matplotlib.pyplot as plt
import matplotlib.tri as mtri
import numpy as np
import torch

__all__ = ["PROJECTIONS", "azimuth_elevation", "eye_figure", "save_eye_image"]

PROJECTIONS = ("cylindrical", "mollweide")


def azimuth_elevation(directions) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) body-frame unit directions -> azimuth (+ = left of the nose), elevation; radians."""
    d = torch.as_tensor(directions).detach().cpu().double().numpy()
    return np.arctan2(d[:, 1], d[:, 0]), np.arcsin(np.clip(d[:, 2], -1.0, 1.0))


def _draw(ax, lon, lat, values, cmap, vmin, vmax, max_edge):
    """Gouraud-free cells: triangles longer than ``max_edge`` (the blind spot, the seam) are masked."""
    tri = mtri.Triangulation(lon, lat)
    pts = np.stack([lon, lat], 1)[tri.triangles]
    edges = np.linalg.norm(pts - np.roll(pts, 1, axis=1), axis=-1).max(1)
    tri.set_mask(edges > max_edge)
    return ax.tripcolor(tri, values, shading="gouraud", cmap=cmap, vmin=vmin, vmax=vmax)


def eye_figure(
    eye,
    values,
    projection: str = "cylindrical",
    title: str | None = None,
    cmap: str = "gray",
    vmin: float | None = 0.0,
    vmax: float | None = 1.0,
    colorbar_label: str = "luminance",
):
    """(n,) values of ``eye``'s ommatidia -> a matplotlib Figure in the given projection."""
    if projection not in PROJECTIONS:
        raise ValueError(f"projection = {projection!r}: choose one of {PROJECTIONS}")
    values = torch.as_tensor(values).detach().cpu().double().numpy().reshape(-1)
    if values.shape[0] != eye.n:
        raise ValueError(f"got {values.shape[0]} values for an eye of {eye.n} ommatidia")
    az, el = azimuth_elevation(eye.directions)
    spacing = float(np.median(eye.neighbor_angles().numpy()))
    if projection == "mollweide":
        fig = plt.figure(figsize=(8, 4.4))
        ax = fig.add_subplot(projection="mollweide")
        # Mollweide's longitude grows to the right; negate so the fly's left is drawn on the left.
        art = _draw(ax, -az, el, values, cmap, vmin, vmax, 4 * spacing)
        ax.set_xticklabels([f"{-t:.0f}°" for t in np.arange(-150, 151, 30)], fontsize=7)
        ax.grid(True, alpha=0.3)
    else:
        fig, ax = plt.subplots(figsize=(9, 3.6))
        art = _draw(ax, np.degrees(az), np.degrees(el), values, cmap, vmin, vmax, np.degrees(4 * spacing))
        ax.set_xlim(180, -180)  # the fly's left on the left
        ax.set_ylim(-90, 90)
        ax.set_xlabel("azimuth (deg, + = left)")
        ax.set_ylabel("elevation (deg)")
        ax.set_aspect("equal")
        ax.set_facecolor("#c03030")  # blind spots stand out from any gray level
    fig.colorbar(art, ax=ax, shrink=0.8, label=colorbar_label)
    ax.set_title(title or f"{eye.name} ({eye.n} ommatidia), {projection}")
    fig.tight_layout()
    return fig


def save_eye_image(eye, values, path, projection: str = "cylindrical", **kwargs) -> Path:
    """Render ``eye_figure`` to a PNG at ``path``; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = eye_figure(eye, values, projection, **kwargs)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
