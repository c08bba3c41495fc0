"""Seeded, tileable luminance textures, (H, W) float32 in [0, 1].

Every texture wraps around seamlessly (the shader tiles them), so every generator works on a periodic
lattice. Layout: rows run along ``v`` and columns along ``u`` (see ``world.py``); "vertical" in a texture
(bark furrows, the height of a brick row) means along rows, which is world +Z on walls and trunks.

Contrast scales: one tile is typically 1–2 m; the fly's ~5° ommatidia resolve ~0.1 m at 1 m and ~1 m
at 10 m, so each texture carries energy from the tile scale down to about 1/16 of it, with a structured
component (bricks, boards, furrows) on top of multi-octave value noise.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "bark",
    "bricks",
    "fractal_noise",
    "grass",
    "gravel",
    "leaves",
    "macro_variation",
    "normalize_contrast",
    "rms_contrast",
    "roof_tiles",
    "siding",
    "value_noise",
]

Shape = tuple[int, int]
DEFAULT_SHAPE: Shape = (128, 128)


def _rng(seed: int | np.random.Generator) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def _periodic_interp(lattice: np.ndarray, n: int, axis: int) -> np.ndarray:
    """Resample a periodic lattice to ``n`` samples along ``axis`` with smoothstep interpolation."""
    cells = lattice.shape[axis]
    pos = (np.arange(n) + 0.5) / n * cells
    i0 = np.floor(pos).astype(np.int64)
    t = pos - i0
    t = t * t * (3.0 - 2.0 * t)  # smoothstep: continuous slope, so no visible lattice creases
    a = np.take(lattice, i0 % cells, axis=axis)
    b = np.take(lattice, (i0 + 1) % cells, axis=axis)
    shape = [1, 1]
    shape[axis] = n
    return a * (1.0 - t.reshape(shape)) + b * t.reshape(shape)


def value_noise(shape: Shape, cells: tuple[int, int], seed: int | np.random.Generator = 0) -> np.ndarray:
    """(H, W) float64 periodic value noise in [0, 1] on a (rows, cols) = ``cells`` lattice."""
    lattice = _rng(seed).random(cells)
    return _periodic_interp(_periodic_interp(lattice, shape[1], axis=1), shape[0], axis=0)


def fractal_noise(
    shape: Shape = DEFAULT_SHAPE,
    octaves: int = 5,
    seed: int | np.random.Generator = 0,
    base_cells: int | tuple[int, int] = 2,
    persistence: float = 0.55,
) -> np.ndarray:
    """(H, W) float32 tileable multi-octave value noise, rescaled to [0, 1].

    Octave k has ``base_cells · 2^k`` lattice cells per tile (capped at the pixel count) and amplitude
    ``persistence^k``; a (rows, cols) ``base_cells`` makes anisotropic (stretched) noise.
    """
    rng = _rng(seed)
    base = np.broadcast_to(np.asarray(base_cells, dtype=np.int64), (2,))
    total = np.zeros(shape)
    for k in range(octaves):
        cells = (int(min(base[0] << k, shape[0])), int(min(base[1] << k, shape[1])))
        total += persistence**k * value_noise(shape, cells, rng)
    return _rescale(total)


def _rescale(image: np.ndarray) -> np.ndarray:
    lo, hi = float(image.min()), float(image.max())
    return ((image - lo) / max(hi - lo, 1e-12)).astype(np.float32)


def rms_contrast(image: np.ndarray) -> float:
    """RMS contrast: standard deviation over mean luminance (dimensionless)."""
    return float(np.std(image) / max(float(np.mean(image)), 1e-12))


def normalize_contrast(image: np.ndarray, mean: float = 0.5, contrast: float = 0.3) -> np.ndarray:
    """(H, W) float32 image with the given mean and RMS contrast (std = contrast · mean), clipped to [0, 1].

    Clipping can lower the contrast slightly when ``mean · (1 ± 2·contrast)`` leaves [0, 1].
    """
    image = np.asarray(image, dtype=np.float64)
    std = float(image.std())
    z = (image - image.mean()) / std if std > 0 else np.zeros_like(image)
    return np.clip(mean + contrast * mean * z, 0.0, 1.0).astype(np.float32)


def bark(seed: int | np.random.Generator = 0, shape: Shape = DEFAULT_SHAPE) -> np.ndarray:
    """(H, W) bark: vertical furrows (stretched along rows = height) over fine noise; dark, high contrast."""
    rng = _rng(seed)
    furrows = fractal_noise(shape, 4, rng, base_cells=(2, 10), persistence=0.5)
    ridges = 1.0 - np.abs(2.0 * furrows - 1.0)  # sharp crests like bark plates
    fine = fractal_noise(shape, 5, rng, base_cells=(4, 8), persistence=0.6)
    return normalize_contrast(ridges**2 + 0.5 * fine, mean=0.3, contrast=0.45)


def leaves(seed: int | np.random.Generator = 0, shape: Shape = DEFAULT_SHAPE) -> np.ndarray:
    """(H, W) foliage: sharp dark/bright leaf-cluster blotches with fine speckle."""
    rng = _rng(seed)
    clusters = fractal_noise(shape, 4, rng, base_cells=4, persistence=0.5)
    blotches = 1.0 / (1.0 + np.exp(-12.0 * (clusters - 0.5)))  # threshold → discrete clumps with gaps
    speckle = fractal_noise(shape, 3, rng, base_cells=16, persistence=0.6)
    return normalize_contrast(blotches + 0.4 * speckle, mean=0.3, contrast=0.5)


def grass(seed: int | np.random.Generator = 0, shape: Shape = DEFAULT_SHAPE) -> np.ndarray:
    """(H, W) grass / forest floor: patchy fractal noise with fine blades, moderately dark."""
    rng = _rng(seed)
    patches = fractal_noise(shape, 3, rng, base_cells=2, persistence=0.5)
    blades = fractal_noise(shape, 3, rng, base_cells=16, persistence=0.6)
    return normalize_contrast(patches + 0.6 * blades, mean=0.35, contrast=0.35)


def gravel(seed: int | np.random.Generator = 0, shape: Shape = DEFAULT_SHAPE) -> np.ndarray:
    """(H, W) gravel, paving or car paint grime: isotropic fine noise, mid-grey."""
    return normalize_contrast(fractal_noise(shape, 6, seed, base_cells=4, persistence=0.7), 0.5, 0.3)


def _brick_layout(shape: Shape, rows: int, cols: int, mortar: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel unit id and inside-mask of a running-bond pattern (odd rows shifted half a unit)."""
    y = (np.arange(shape[0]) + 0.5) / shape[0] * rows
    x = (np.arange(shape[1]) + 0.5) / shape[1] * cols
    row = np.floor(y).astype(np.int64)
    shifted = x[None, :] + 0.5 * (row[:, None] % 2)
    col = np.floor(shifted).astype(np.int64) % cols
    fy = (y - row)[:, None]
    fx = shifted - np.floor(shifted)
    inside = (fy > mortar) & (fx > mortar * rows / cols * shape[1] / shape[0])
    return row[:, None] * cols + col, inside


def bricks(
    seed: int | np.random.Generator = 0, shape: Shape = DEFAULT_SHAPE, rows: int = 12, cols: int = 4
) -> np.ndarray:
    """(H, W) brick wall: ``rows × cols`` staggered bricks per tile, per-brick shade, bright mortar."""
    rng = _rng(seed)
    unit, inside = _brick_layout(shape, rows, cols, 0.12)
    shade = rng.random(rows * cols)[unit]
    grain = fractal_noise(shape, 4, rng, base_cells=4, persistence=0.6)
    weathering = fractal_noise(shape, 2, rng, base_cells=1, persistence=0.5)
    image = np.where(inside, 0.45 + 0.35 * shade + 0.15 * grain, 0.9) * (0.8 + 0.4 * weathering)
    return normalize_contrast(image, mean=0.45, contrast=0.35)


def siding(seed: int | np.random.Generator = 0, shape: Shape = DEFAULT_SHAPE, boards: int = 8) -> np.ndarray:
    """(H, W) horizontal clapboard siding: ``boards`` boards per tile, each shadowed under its lap."""
    rng = _rng(seed)
    y = (np.arange(shape[0]) + 0.5) / shape[0] * boards
    frac = (y - np.floor(y))[:, None]
    # row index grows with v = height, so frac ≈ 0 is a board's lower edge, in the shadow of the lap above
    profile = 0.35 + 0.65 * np.clip(frac / 0.25, 0.0, 1.0)
    board_shade = rng.random(boards)[np.floor(y).astype(np.int64) % boards][:, None]
    grain = fractal_noise(shape, 4, rng, base_cells=(16, 2), persistence=0.6)
    image = profile * (0.85 + 0.15 * board_shade) * (0.85 + 0.3 * grain)
    return normalize_contrast(image, mean=0.6, contrast=0.25)


def roof_tiles(
    seed: int | np.random.Generator = 0, shape: Shape = DEFAULT_SHAPE, rows: int = 4, cols: int = 4
) -> np.ndarray:
    """(H, W) roof tiles: staggered rows, each tile darker toward its lower (overlapped) edge."""
    rng = _rng(seed)
    unit, inside = _brick_layout(shape, rows, cols, 0.06)
    y = (np.arange(shape[0]) + 0.5) / shape[0] * rows
    ramp = (y - np.floor(y))[:, None]  # 0 at a tile's lower edge (v grows up the roof)
    shade = rng.random(rows * cols)[unit]
    grain = fractal_noise(shape, 4, rng, base_cells=4, persistence=0.6)
    image = np.where(inside, (0.4 + 0.6 * ramp) * (0.7 + 0.3 * shade) + 0.1 * grain, 0.1)
    return normalize_contrast(image, mean=0.3, contrast=0.45)


def macro_variation(
    points: np.ndarray,
    seed: int | np.random.Generator = 0,
    wavelengths: tuple[float, float] = (4.0, 30.0),
    lo: float = 0.6,
    hi: float = 1.0,
    waves: int = 8,
) -> np.ndarray:
    """(n,) float64 smooth luminance multiplier in [lo, hi] at (n, 2 or 3) points, metres.

    A sum of random plane waves with the given wavelength range; applied as vertex luminance it gives
    large surfaces contrast at scales far beyond one texture tile (what far-away ommatidia resolve).
    """
    rng = _rng(seed)
    points = np.asarray(points, dtype=np.float64)
    total = np.zeros(len(points))
    for _ in range(waves):
        direction = rng.normal(size=points.shape[1])
        direction /= np.linalg.norm(direction)
        wavelength = np.exp(rng.uniform(np.log(wavelengths[0]), np.log(wavelengths[1])))
        total += np.cos(2 * np.pi * points @ direction / wavelength + rng.uniform(0, 2 * np.pi))
    unit = 0.5 + 0.5 * np.tanh(total / np.sqrt(waves))
    return lo + (hi - lo) * unit
