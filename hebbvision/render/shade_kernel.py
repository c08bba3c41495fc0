"""The CPU shading kernel: the torch shader's rule, fused into one native loop with numba.

Why a second implementation: on the CPU, eager torch makes one pass over memory per operation, and
the ~40 passes of the shader cost a third of the ray cast; a fused loop costs a tenth of it, and it
runs inside the ray caster's worker processes right after each chunk is cast, so shading is spread
over every core with the casting. The torch ``LuminanceShader`` stays the device-agnostic path (GPU)
and the two are tested against each other and against ``World.luminance_at``.

The kernel reads the shader's tables (``ShadingTables``, plain numpy arrays, picklable and cheap to
put in shared memory): per-face rows, the mip atlas and its level rectangles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

__all__ = ["ShadingTables", "shade_hits", "shade_one"]


@dataclass(frozen=True)
class ShadingTables:
    """Everything the kernel needs to shade hits on one world (numpy, float32 unless noted).

    face_rows: (F, 14) q0, dq1, dq2 of luminance, u, v; unit normal; texels per metre; top level
    face_texture: (F,) int64, -1 = untextured
    atlas: (AH, AW) all textures' mip levels, each wrap-padded by one texel
    rects: (T * L, 4) x0 + 1, y0 + 1, width, height of each (texture, level), row tex * L + level
    levels: L;  sky: luminance of misses;  textured: whether any face is textured
    """

    face_rows: np.ndarray
    face_texture: np.ndarray
    atlas: np.ndarray
    rects: np.ndarray
    levels: int
    sky: float
    textured: bool


@numba.njit(cache=True, nogil=True, fastmath=True, inline="always")
def _bilinear(atlas, rects, index, u, v):
    x0, y0, width, height = rects[index, 0], rects[index, 1], rects[index, 2], rects[index, 3]
    x = x0 + (u - math.floor(u)) * width - 0.5
    y = y0 + (v - math.floor(v)) * height - 0.5
    c, r = math.floor(x), math.floor(y)
    fx, fy = x - c, y - r
    top = atlas[r, c] * (1.0 - fx) + atlas[r, c + 1] * fx
    bottom = atlas[r + 1, c] * (1.0 - fx) + atlas[r + 1, c + 1] * fx
    return top * (1.0 - fy) + bottom * fy


@numba.njit(cache=True, nogil=True, fastmath=True, inline="always")
def shade_one(f, u, v, t, dx, dy, dz, footprint, rows, face_texture, atlas, rects, levels, textured, mipmap):
    """Luminance of one hit: face f >= 0, barycentrics (u, v), distance t, unit world direction
    (dx, dy, dz), footprint (radians, read only if ``mipmap``). Inlined into every loop that shades."""
    lum = rows[f, 0] + u * rows[f, 1] + v * rows[f, 2]
    tex = face_texture[f] if textured else -1
    if tex >= 0:
        tu = rows[f, 3] + u * rows[f, 4] + v * rows[f, 5]
        tv = rows[f, 6] + u * rows[f, 7] + v * rows[f, 8]
        level = 0.0
        if mipmap:
            cos = abs(rows[f, 9] * dx + rows[f, 10] * dy + rows[f, 11] * dz)
            texels = min(t, 1e6) * footprint / max(cos, 0.1) * rows[f, 12]
            level = min(math.log2(max(texels, 1.0)), rows[f, 13])
        low = math.floor(level)
        frac = level - low
        base = tex * levels
        sample = _bilinear(atlas, rects, base + low, tu, tv)
        if frac > 0.0:
            high = min(low + 1, int(rows[f, 13]))
            sample += frac * (_bilinear(atlas, rects, base + high, tu, tv) - sample)
        lum *= sample
    return lum


@numba.njit(cache=True, nogil=True, fastmath=True)
def _shade(face, bary, t, directions, footprint, rows, face_texture, atlas, rects, levels, sky,
           textured, mipmap, out):
    for i in range(face.shape[0]):
        f = face[i]
        if f < 0:
            out[i] = sky
            continue
        j = i if mipmap else 0
        out[i] = shade_one(f, bary[i, 0], bary[i, 1], t[i], directions[j, 0], directions[j, 1],
                           directions[j, 2], footprint[j], rows, face_texture, atlas, rects, levels,
                           textured, mipmap)


def shade_hits(tables: ShadingTables, face: np.ndarray, bary: np.ndarray, t: np.ndarray,
               directions: np.ndarray | None = None, footprint: np.ndarray | None = None,
               out: np.ndarray | None = None) -> np.ndarray:
    """(R,) int face (-1 miss), (R, 2) bary, (R,) t, optional (R, 3) directions and (R,) footprint
    (radians; both given -> mipmapped) -> (R,) float32 luminance, written into ``out`` if given."""
    n = face.shape[0]
    out = np.empty(n, np.float32) if out is None else out
    mipmap = directions is not None and footprint is not None
    if not mipmap:
        directions, footprint = np.zeros((1, 3), np.float32), np.zeros(1, np.float32)
    _shade(face, bary, t, directions, footprint, tables.face_rows, tables.face_texture, tables.atlas,
           tables.rects, tables.levels, np.float32(tables.sky), tables.textured, mipmap, out)
    return out
