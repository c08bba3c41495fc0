"""The fused renderer's kernels: whole views of bodies from poses (B, 12) -> y, distance, mu (B, n).

One process renders a chunk of bodies (``render_bodies``) through an Embree scene: it makes that
chunk's world rays and casts them (``_cast_bodies``: both at once, through Embree's C API on a
``NativeScene``; or through embreex where that library does not load), shades every hit and reduces
each ommatidium's K sub-rays with their weights, all in cache-sized pieces with numba loops, and writes
only the finished views. The eye's body-frame geometry and the shading tables travel as one
``EyeRays``. ``fused.FusedEyeRenderer`` spreads the chunks over processes.

The rule is the torch path's (``renderer.EyeRenderer``), which it is tested against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np
from numba import types
from numba.extending import intrinsic

from . import embree_native as rh
from .embree_native import FAR, NativeScene, rayhit_buffer, trace
from .shade_kernel import _U, ShadingTables
from .shade_kernel import shade_reduce as _shade

__all__ = ["EyeRays", "ViewArrays", "pose_rows", "render_bodies", "render_views", "shade_reduce"]

CHUNK_RAYS = 32768  # rays cast per chunk of bodies: Embree's outputs and the shading stay in cache


@dataclass(frozen=True)
class EyeRays:
    """One eye's rays in its body frame, and the world's shading tables (numpy, float32, C order).

    directions: (n, K, 3) unit sub-ray directions;  weights: (n, K) acceptance weights (rows sum to 1)
    footprint: (n,) mip prefilter width of each sub-ray, radians, or None (level 0: no mipmapping)
    axes: (n, 3) ommatidial axes, for the distance when K > 1;  tables: the shading tables
    with_axes: (n, K + 1, 3) each ommatidium's sub-rays, then its axis (made from the above): with
    nearness at K > 1 they are cast together, the axis right after the sub-rays it lies among, so it
    finds the scene's data still in cache (cast apart, axis rays cost ~1.3x a sub-ray each)
    """

    directions: np.ndarray
    weights: np.ndarray
    footprint: np.ndarray | None
    axes: np.ndarray
    tables: ShadingTables
    with_axes: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        both = np.concatenate([self.directions, self.axes[:, None]], axis=1)
        object.__setattr__(self, "with_axes", np.ascontiguousarray(both, np.float32))

    @property
    def n(self) -> int:
        return self.weights.shape[0]

    @property
    def subrays(self) -> int:
        return self.weights.shape[1]

    def chunk_bodies(self, bodies: int, processes: int = 1) -> int:
        """Bodies per chunk: about CHUNK_RAYS rays, and at least 4 chunks per process when B allows
        (dynamic scheduling balances the hit-heavy and the sky-heavy chunks only if there are some)."""
        per_cache = max(1, CHUNK_RAYS // (self.n * self.subrays))
        return max(1, min(per_cache, math.ceil(bodies / (4 * processes))))


@dataclass(frozen=True)
class ViewArrays:
    """y (B, n) luminance, distance (B, n) along each axis (+inf sky, NaN not rendered) and
    mu (B, n) = 1 / distance, all float32."""

    y: np.ndarray
    distance: np.ndarray
    mu: np.ndarray

    @staticmethod
    def empty(bodies: int, n: int) -> ViewArrays:
        return ViewArrays(*(np.empty((bodies, n), np.float32) for _ in range(3)))


def pose_rows(rotation: np.ndarray, position: np.ndarray) -> np.ndarray:
    """(B, 3, 3) r_world_body, (B, 3) world positions -> (B, 12) float32 rows R (row-major), p."""
    b = len(rotation)
    rows = np.empty((b, 12), np.float32)
    rows[:, :9] = rotation.reshape(b, 9)
    rows[:, 9:] = position
    return rows


@intrinsic
def _fma(typingctx, a, b, c):
    """float32 a·b + c with one rounding (LLVM's fma)."""

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return types.float32(types.float32, types.float32, types.float32), codegen


@numba.njit(cache=True, nogil=True, inline="always")
def _dot3(r0, r1, r2, x, y, z):
    # torch's CPU einsum (MKL sgemm) rounds R·d as fma(r2, z, fma(r1, y, r0·x)); the same rounding here
    # gives bit-identical rays, so the fused path and the torch path see the same texels at level 0
    return _fma(r2, z, _fma(r1, y, r0 * x))


@numba.njit(cache=True, nogil=True, inline="always")
def _pose(poses, b):
    """Row b of (B, 12) poses -> (the 9 entries of R, row-major), px, py, pz."""
    p = poses[_U(b)]
    return (p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8]), p[9], p[10], p[11]


@numba.njit(cache=True, nogil=True, inline="always")
def _rotate(rot, x, y, z):
    """R (9 entries, row-major) times the body-frame direction (x, y, z), with torch's rounding."""
    return (
        _dot3(rot[0], rot[1], rot[2], x, y, z),
        _dot3(rot[3], rot[4], rot[5], x, y, z),
        _dot3(rot[6], rot[7], rot[8], x, y, z),
    )


@numba.njit(cache=True, nogil=True)
def _world_rays(poses, b0, b1, body_dirs, origins, dirs):
    """Rays of bodies [b0, b1) along the (m, 3) body-frame directions -> origins, dirs ((b1-b0)·m, 3).
    Indices unsigned (``shade_kernel._U``): no negative-index wraparound."""
    m = body_dirs.shape[0]
    r = _U(0)
    for b in range(b0, b1):
        rot, px, py, pz = _pose(poses, b)
        for jj in range(m):
            j = _U(jj)
            x, y, z = _rotate(rot, body_dirs[j, 0], body_dirs[j, 1], body_dirs[j, 2])
            dirs[r, 0], dirs[r, 1], dirs[r, 2] = x, y, z
            origins[r, 0], origins[r, 1], origins[r, 2] = px, py, pz
            r += _U(1)


@numba.njit(cache=True, nogil=True)
def _cast_bodies(fn, scene, rayhit, poses, b0, b1, body_dirs, prim, tfar, u, v, dirs):
    """Cast the rays of bodies [b0, b1) along the (m, 3) body-frame ``body_dirs`` (body-major, rays made
    as ``_world_rays`` makes them) through a ``NativeScene`` (``fn``, ``scene``: its ``intersect1`` and
    ``handle``; ``rayhit``: ``rayhit_buffer()``) -> prim (r,) int32 (-1 miss), tfar, u, v (r,) and
    dirs (r, 3) float32 world directions, r = (b1 - b0)·m. Each ray as embreex's ``run`` sets it up."""
    words = rayhit.view(np.uint32)
    address = _U(rayhit.ctypes.data)
    m = body_dirs.shape[0]
    r = _U(0)
    for b in range(b0, b1):
        rot, px, py, pz = _pose(poses, b)
        for jj in range(m):
            j = _U(jj)
            dx, dy, dz = _rotate(rot, body_dirs[j, 0], body_dirs[j, 1], body_dirs[j, 2])
            prim[r] = trace(fn, scene, address, rayhit, words, px, py, pz, dx, dy, dz, FAR)
            tfar[r], u[r], v[r] = rayhit[rh.RH_TFAR], rayhit[rh.RH_U], rayhit[rh.RH_V]
            dirs[r, 0], dirs[r, 1], dirs[r, 2] = dx, dy, dz
            r += _U(1)


@numba.njit(cache=True, nogil=True)  # no fastmath: it must keep inf
def _axis_hits(prim, tfar, b0, stride, offset, distance, mu):
    """Distance and nearness rows from b0 on, from hits in groups of ``stride`` rays per ommatidium
    (body-major), the axis ray at ``offset`` in each group."""
    n = distance.shape[1]
    r = _U(offset)
    for bb in range(b0, b0 + prim.shape[0] // (n * stride)):
        b = _U(bb)
        for ii in range(n):
            i = _U(ii)
            if prim[r] >= 0:
                distance[b, i] = tfar[r]
                mu[b, i] = 1.0 / tfar[r]
            else:
                distance[b, i] = np.inf
                mu[b, i] = 0.0
            r += _U(stride)


class Scratch:
    """One process's reusable arrays for chunks of up to ``count`` rays, grown on demand: the rays
    (``rays``) for embreex, the hits and world directions (``hits``) for a ``NativeScene``."""

    def __init__(self):
        self.origins = self.dirs = np.empty((0, 3), np.float32)
        floats = {k: np.empty(0, np.float32) for k in ("tfar", "u", "v")}
        self._hits = {"primID": np.empty(0, np.int32), **floats}
        self._hit_dirs = np.empty((0, 3), np.float32)
        self.rayhit = rayhit_buffer()

    def rays(self, count: int) -> tuple[np.ndarray, np.ndarray]:
        """(count, 3) origins and directions."""
        if count > len(self.dirs):
            self.origins, self.dirs = np.empty((count, 3), np.float32), np.empty((count, 3), np.float32)
        return self.origins[:count], self.dirs[:count]

    def hits(self, count: int) -> tuple[dict, np.ndarray]:
        """embreex-style hits {"primID", "tfar", "u", "v"} (count,) and (count, 3) directions."""
        if count > len(self._hits["tfar"]):
            self._hits = {k: np.empty(count, a.dtype) for k, a in self._hits.items()}
            self._hit_dirs = np.empty((count, 3), np.float32)
        return {k: a[:count] for k, a in self._hits.items()}, self._hit_dirs[:count]


def shade_reduce(eye: EyeRays, hits: dict, dirs: np.ndarray, b0: int, y: np.ndarray, stride: int = 0) -> None:
    """Shade one chunk's Embree ``hits`` (whole bodies from b0 on, rays body-major, then ommatidium,
    then sub-ray, ``stride`` >= K rays per ommatidium of which the first K are its sub-rays (0: K);
    world ``dirs``) and write y[b0 + body, i] = sum_k weights[i, k] · luminance."""
    t = eye.tables
    mipmap = eye.footprint is not None
    footprint = eye.footprint if mipmap else np.zeros(1, np.float32)
    stride = stride or eye.subrays
    bodies = len(hits["primID"]) // (eye.n * stride)
    _shade(
        hits["primID"],
        hits["tfar"],
        hits["u"],
        hits["v"],
        dirs,
        footprint,
        eye.weights,
        t.rows,
        t.quad,
        t.atlas.shape[1],
        t.rects,
        np.float32(t.sky),
        mipmap,
        stride,
        y[b0 : b0 + bodies],
    )


def render_bodies(
    scene,
    eye: EyeRays,
    poses: np.ndarray,
    b0: int,
    b1: int,
    out: ViewArrays,
    nearness: bool,
    scratch: Scratch,
) -> None:
    """Render bodies [b0, b1) of ``poses`` (B, 12) through the Embree ``scene`` (a ``NativeScene``, or
    embreex's ``EmbreeScene``: the same hits, the native cast ~5 % faster) into rows of ``out``.

    ``nearness``: also cast the axis ray of each ommatidium for distance and mu when K > 1 (K = 1
    reuses the sub-ray hits); without it they are NaN there."""
    k = eye.subrays
    axes = k > 1 and nearness  # each ommatidium's K sub-rays, then its axis, in one cast
    stride = k + 1 if axes else k
    body_dirs = (eye.with_axes if axes else eye.directions).reshape(-1, 3)
    count = (b1 - b0) * eye.n * stride
    if isinstance(scene, NativeScene):
        hits, dirs = scratch.hits(count)
        _cast_bodies(
            scene.intersect1,
            scene.handle,
            scratch.rayhit,
            poses,
            b0,
            b1,
            body_dirs,
            hits["primID"],
            hits["tfar"],
            hits["u"],
            hits["v"],
            dirs,
        )
    else:
        origins, dirs = scratch.rays(count)
        _world_rays(poses, b0, b1, body_dirs, origins, dirs)
        hits = scene.run(origins, dirs, output=1)
    shade_reduce(eye, hits, dirs, b0, out.y, stride)
    if k == 1 or axes:
        _axis_hits(hits["primID"], hits["tfar"], b0, stride, stride - 1, out.distance, out.mu)
    else:
        out.distance[b0:b1] = np.nan
        out.mu[b0:b1] = np.nan


def render_views(
    scene, eye: EyeRays, poses: np.ndarray, nearness: bool = True, scratch: Scratch | None = None
) -> ViewArrays:
    """All B views of ``poses`` (B, 12) in this process, chunk by chunk -> fresh ViewArrays (B, n)."""
    bodies = len(poses)
    out, scratch = ViewArrays.empty(bodies, eye.n), scratch or Scratch()
    step = eye.chunk_bodies(bodies)
    for b0 in range(0, bodies, step):
        render_bodies(scene, eye, poses, b0, min(b0 + step, bodies), out, nearness, scratch)
    return out
