"""The CPU shading kernel: the torch shader's rule, fused into one native loop with numba.

Why a second implementation: on the CPU, eager torch makes one pass over memory per operation, and
the ~40 passes of the shader cost a third of the ray cast; a fused loop costs a tenth of it, and it
runs inside the ray caster's worker processes right after each chunk is cast, so shading is spread
over every core with the casting. The torch ``LuminanceShader`` stays the device-agnostic path (GPU)
and the two are tested against each other and against ``World.luminance_at``.

The kernel reads the shader's tables (``ShadingTables``, plain numpy arrays, picklable and cheap to
put in shared memory): per-face rows, the mip atlas and its level rectangles.

How it is written, and why (what each choice gains: benchmarks/README.md):
- One kernel call shades and reduces a whole chunk, and no helper it calls takes an array: numba
  increfs/decrefs every array argument of an inlined or called jit function, two atomic operations
  per array per hit.
- All float32: Python float literals would promote every expression to float64, hence the ``_F*``
  constants; floors of the (non-negative) texel coordinates are integer truncations.
- Everything a hit needs from its face is in one 64-byte row (``kernel_rows``), texture index included.
- Each atlas texel is stored with its right, lower and lower-right neighbours (``quad_atlas``): a
  bilinear lookup is one 16-byte read in one cache line, not two rows' reads.
- The mip level uses ``fast_log2``, which the torch shader computes identically.
- A hit whose footprint covers >= 2^top texels is at its texture's 1x1 top level (fast_log2 is exact at
  powers of two and increasing): its sample is that texel, kept in the face row, with no level, texel
  index or lookup computed.
- Array indices are unsigned (``_U``): numba wraps negative signed indices around.
- The face row of the hit ``PREFETCH`` rays ahead is prefetched (``_prefetch``): neighbouring rays hit
  different faces, and the cast between chunks evicts the rows from the core's caches.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

__all__ = ["ShadingTables", "fast_log2", "kernel_rows", "quad_atlas", "shade_hits", "shade_reduce"]

ROW = 16  # floats per kernel face row: the shader's 14, texture row base in ``rects`` (-1: none), top texel
_TEX, _TOP_TEXEL = 14, 15


@dataclass(frozen=True)
class ShadingTables:
    """Everything the kernel needs to shade hits on one world (numpy, float32 unless noted).

    face_rows: (F, 14) q0, dq1, dq2 of luminance, u, v; unit normal; texels per metre; top level
    face_texture: (F,) int64, -1 = untextured
    atlas: (AH, AW) all textures' mip levels, each wrap-padded by one texel
    rects: (T * L, 4) x0 + 1, y0 + 1, width, height of each (texture, level), row tex * L + level
    levels: L;  sky: luminance of misses;  textured: whether any face is textured
    rows: (F, 16) the kernel's face rows (``kernel_rows``);  quad: (AH·AW, 4) ``quad_atlas``: both
    made from the above
    """

    face_rows: np.ndarray
    face_texture: np.ndarray
    atlas: np.ndarray
    rects: np.ndarray
    levels: int
    sky: float
    textured: bool
    rows: np.ndarray = field(init=False, repr=False, compare=False)
    quad: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "rows", kernel_rows(self))
        object.__setattr__(self, "quad", quad_atlas(self.atlas))


def kernel_rows(tables: ShadingTables) -> np.ndarray:
    """(F, 16) float32, one 64-byte row per face: the 14 shader quantities, then the face's first row
    in ``rects`` (texture * levels, exact in float32; -1 if untextured or textures are off), then the
    texel of its texture's top level (0 if untextured). Every texture's top level is 1x1 (its mean),
    wrap-padded with itself, so any lookup there gives exactly that texel."""
    f = tables.face_rows.shape[0]
    rows = np.zeros((f, ROW), np.float32)
    rows[:, :14] = tables.face_rows
    tex = tables.face_texture if tables.textured else np.full(f, -1)
    rows[:, _TEX] = np.where(tex >= 0, tex * tables.levels, -1)
    textured = tex >= 0
    top = tables.rects[tex[textured] * tables.levels + tables.face_rows[textured, 13].astype(np.int64)]
    if len(top) and not (top[:, 2:] == 1).all():
        raise ValueError("a texture's top mip level is not 1x1, which the kernel's top-level shortcut needs")
    rows[textured, _TOP_TEXEL] = tables.atlas[top[:, 1].astype(np.int64), top[:, 0].astype(np.int64)]
    return rows


def quad_atlas(atlas: np.ndarray) -> np.ndarray:
    """(AH, AW) -> (AH·AW, 4) float32: texel j = (row, col) with its right, lower and lower-right
    neighbours (zeros past the edge, never read: every level rect is padded by a wrapped texel)."""
    a = np.pad(atlas, ((0, 1), (0, 1)))
    return np.ascontiguousarray(
        np.stack([a[:-1, :-1], a[:-1, 1:], a[1:, :-1], a[1:, 1:]], -1).reshape(-1, 4), np.float32
    )


@intrinsic
def _bits(typingctx, x):
    """The int32 bit pattern of a float32."""

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.int32))

    return types.int32(types.float32), codegen


@intrinsic
def _float(typingctx, i):
    """The float32 with an int32 bit pattern."""

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.float32))

    return types.float32(types.int32), codegen


_F0, _F1, _FHALF, _FMINCOS, _FMAXT = (np.float32(x) for x in (0.0, 1.0, 0.5, 0.1, 1e6))
_U = np.uintp  # array indices as unsigned ints: numba then skips the negative-index wraparound
PREFETCH = 8  # rays ahead whose face row is prefetched (benchmarks/README.md: the distance)
_LOG2_C = np.float32(0.3466)  # fast_log2's mantissa curvature: the minimax choice (see there)


@intrinsic
def _prefetch(typingctx, address):
    """Hint the CPU to bring the cache line at ``address`` (an integer) into all cache levels for
    reading (LLVM's llvm.prefetch; no effect on results)."""

    def codegen(context, builder, signature, args):
        from llvmlite import ir

        byte_ptr, i32 = ir.IntType(8).as_pointer(), ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [byte_ptr, i32, i32, i32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.prefetch.p0i8")
        builder.call(fn, [builder.inttoptr(args[0], byte_ptr), i32(0), i32(3), i32(1)])  # read, keep, data
        return context.get_dummy_value()

    return types.void(types.uintp), codegen


@numba.njit(cache=True, nogil=True, fastmath=True, inline="always")
def fast_log2(x):
    """log2 of a positive normal float32 to 0.008: exponent + m + c m (1 - m), m in [0, 1) the
    mantissa's fraction (exact at powers of two, continuous, increasing). Why: libm's log2 costs
    ~10 ns a hit, this ~1 ns, and a mip level needs no more accuracy. The torch shader computes the
    same with ``torch.frexp`` (``shader._fast_log2``), so both pick the same level to float rounding."""
    b = _bits(x)
    m = _float((b & 0x007FFFFF) | 0x3F800000) - _F1  # x = 2^e (1 + m)
    return np.float32((b >> 23) - 127) + (m + _LOG2_C * m * (_F1 - m))


@numba.njit(cache=True, nogil=True, fastmath=True, inline="always")
def _texel(x0, y0, width, height, u, v, stride):
    """Flat atlas index of the top-left texel of a bilinear lookup at tile uv (u, v >= 0, so that
    truncation is the floor: torch.frac wraps the same way) in a level rect, and the weights fx, fy."""
    x = x0 + (u - np.float32(int(u))) * width - _FHALF  # >= x0 - 1/2 > 0
    y = y0 + (v - np.float32(int(v))) * height - _FHALF
    c, r = int(x), int(y)
    return _U(r * stride + c), x - np.float32(c), y - np.float32(r)


@numba.njit(cache=True, nogil=True, fastmath=True, inline="always")
def _lerp2(a, b, c, d, fx, fy):
    """Bilinear mix of the 2x2 texels a b / c d."""
    top = a + fx * (b - a)
    return top + fy * (c + fx * (d - c) - top)


@numba.njit(cache=True, nogil=True, fastmath=True)
def shade_reduce(
    prim, tfar, u, v, dirs, footprint, weights, rows, quad, stride, rects, sky, mipmap, group, out
):
    """Shade R = G·n·S hits in groups of S = ``group`` >= K rays per ommatidium, the first K its
    sub-rays (ray r = (g·n + i)·S + k), and reduce each group's K sub-rays:
    out[g, i] = sum_k weights[i, k] · luminance of ray r.

    prim (R,) face (< 0 miss), tfar (R,), u, v (R,) barycentrics; dirs (R, 3) unit world directions
    and footprint (n,) radians, read only if ``mipmap``; rows (F, 16) ``kernel_rows``; quad (AH·AW, 4)
    ``quad_atlas`` of an atlas ``stride`` (AW) texels wide; rects (T·L, 4); weights (n, K); out (G, n)."""
    n, k_sub = weights.shape
    rows_at, last = _U(rows.ctypes.data), _U(prim.shape[0] - 1)
    for g in range(prim.shape[0] // (n * group)):
        for i in range(n):
            iu = _U(i)
            fp = footprint[iu] if mipmap else _F0
            acc = _F0
            r = _U((g * n + i) * group)
            for k in range(k_sub):
                ahead = prim[min(r + _U(PREFETCH), last)]
                if ahead >= 0:
                    _prefetch(rows_at + _U(ahead) * _U(4 * ROW))
                face = prim[r]
                lum = sky
                if face >= 0:
                    f = _U(face)
                    uu, vv = u[r], v[r]
                    lum = rows[f, 0] + uu * rows[f, 1] + vv * rows[f, 2]
                    base = int(rows[f, _TEX])
                    if base >= 0:
                        top = rows[f, 13]
                        texels = _F0
                        if mipmap:
                            cos = abs(
                                rows[f, 9] * dirs[r, 0] + rows[f, 10] * dirs[r, 1] + rows[f, 11] * dirs[r, 2]
                            )
                            texels = min(tfar[r], _FMAXT) * fp / max(cos, _FMINCOS) * rows[f, 12]
                        if texels >= _float((int(top) + 127) << 23):  # >= 2^top: the 1x1 top level
                            sample = rows[f, _TOP_TEXEL]
                        else:
                            tu = rows[f, 3] + uu * rows[f, 4] + vv * rows[f, 5]
                            tv = rows[f, 6] + uu * rows[f, 7] + vv * rows[f, 8]
                            level = min(fast_log2(max(texels, _F1)), top)  # 0 without mipmapping
                            low = int(level)  # level >= 0
                            frac = level - np.float32(low)
                            q = _U(base + low)
                            j, fx, fy = _texel(
                                rects[q, 0], rects[q, 1], rects[q, 2], rects[q, 3], tu, tv, stride
                            )
                            sample = _lerp2(quad[j, 0], quad[j, 1], quad[j, 2], quad[j, 3], fx, fy)
                            if frac > _F0:  # trilinear: mix in the next level (the top repeats itself)
                                q = _U(base + min(low + 1, int(top)))
                                j, fx, fy = _texel(
                                    rects[q, 0], rects[q, 1], rects[q, 2], rects[q, 3], tu, tv, stride
                                )
                                hi = _lerp2(quad[j, 0], quad[j, 1], quad[j, 2], quad[j, 3], fx, fy)
                                sample += frac * (hi - sample)
                        lum *= sample
                acc += weights[iu, _U(k)] * lum
                r += _U(1)
            out[g, i] = acc


def shade_hits(
    tables: ShadingTables,
    face: np.ndarray,
    bary: np.ndarray,
    t: np.ndarray,
    directions: np.ndarray | None = None,
    footprint: np.ndarray | None = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """(R,) int face (-1 miss), (R, 2) bary, (R,) t, optional (R, 3) directions and (R,) footprint
    (radians; both given -> mipmapped) -> (R,) float32 luminance, written into ``out`` if given."""
    n = face.shape[0]
    out = np.empty(n, np.float32) if out is None else out
    mipmap = directions is not None and footprint is not None
    f32 = lambda x: np.ascontiguousarray(x, np.float32)  # noqa: E731
    if mipmap:
        directions, footprint = f32(directions), f32(np.broadcast_to(footprint, (n,)))
    else:
        directions, footprint = np.zeros((1, 3), np.float32), np.zeros(n, np.float32)
    bary = f32(bary)
    # each hit its own group of one sub-ray of weight 1 (n = R, K = 1)
    shade_reduce(
        np.ascontiguousarray(face, np.int64),
        f32(t),
        bary[:, 0].copy(),
        bary[:, 1].copy(),
        directions,
        footprint,
        np.ones((n, 1), np.float32),
        tables.rows,
        tables.quad,
        tables.atlas.shape[1],
        tables.rects,
        np.float32(tables.sky),
        mipmap,
        1,
        out.reshape(1, n),
    )
    return out
