"""The fast torch shader: ray hits (face, barycentrics) -> luminance, the same rule as
``World.luminance_at`` (the numpy reference it is tested against).

luminance = (barycentric mix of vertex luminance) x (bilinear, wrap-around texture lookup at the
barycentric mix of uv), sky luminance for misses.

Mipmapping (optional, per call): given each ray's angular footprint, the lookup is trilinear in a
box-filtered pyramid at the level whose texel matches the footprint on the surface, as a rasterizer
does. Why: a compound eye integrates over ~6 degrees, and texture detail finer than a sub-ray's share
of that is not signal but Monte Carlo noise -- worst in finite-difference image derivatives, where
each sub-ray crossing a fine texel edge adds a spike. Without a footprint the lookup is level 0,
exactly the reference rule.

Speed (the renderer must cost little next to the ray caster): everything a hit needs from its face
is one row of a per-face table (corner luminance, tile-local corner uv, normal, texels per metre,
top mip level), fetched with a single ``index_select``; all textures and all their mip levels live
in one atlas, each level padded by one wrapped texel on every side so a bilinear lookup never needs
wrap logic, and each mip level of a lookup is a single ``grid_sample`` over all rays.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from .raycast import Hits

__all__ = ["LuminanceShader"]

# rows of the per-face table (stored transposed, one contiguous row per quantity, so gathering the
# hits' faces gives contiguous vectors): corner quantities q are stored as q0, q1 - q0, q2 - q0 so
# that the barycentric mix is q0 + u (q1 - q0) + v (q2 - q0), two fused multiply-adds
_LUM, _U, _V, _NORMAL, _TPM, _TOP = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), 12, 13


def _corner_rows(q: torch.Tensor) -> torch.Tensor:
    """(F, 3) per-corner values -> (F, 3) q0, q1 - q0, q2 - q0."""
    return torch.stack([q[:, 0], q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]], -1)


def _mix(rows: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """(3, R) q0, dq1, dq2 rows and (R,) barycentrics -> (R,) q0 + u dq1 + v dq2."""
    return torch.addcmul(torch.addcmul(rows[0], u, rows[1]), v, rows[2])


class LuminanceShader:
    """Shades hits on one world; tensors live on ``device`` in ``dtype`` (float32 by default)."""

    def __init__(self, world, device="cpu", dtype=torch.float32):
        self.sky = float(world.sky_luminance)
        self.device, self.dtype = torch.device(device), dtype
        self.textured = world.uv is not None and world.face_texture is not None and len(world.textures) > 0
        faces = torch.as_tensor(world.faces).long()
        v = torch.as_tensor(world.vertices, dtype=torch.float64)
        table = torch.zeros(faces.shape[0], 14, dtype=torch.float64)
        table[:, _LUM] = _corner_rows(torch.as_tensor(world.vertex_luminance, dtype=torch.float64)[faces])
        normal = torch.linalg.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
        table[:, _NORMAL] = normal / normal.norm(dim=-1, keepdim=True).clamp(min=1e-30)
        self.face_texture = torch.full((faces.shape[0],), -1, dtype=torch.int64)
        if self.textured:
            self.face_texture = torch.as_tensor(world.face_texture).long()
            tex = self.face_texture.clamp(min=0)
            uv = torch.as_tensor(world.uv, dtype=torch.float64)[faces]  # (F, 3, 2)
            # tile-local uv: textures wrap, so shifting a face's uv by whole tiles changes nothing,
            # and it keeps float32 exact to a thousandth of a texel however far the uv run
            uv = uv - torch.floor(uv.min(dim=1, keepdim=True).values)
            table[:, _U], table[:, _V] = _corner_rows(uv[..., 0]), _corner_rows(uv[..., 1])
            atlas, rects, tops = _build_atlas(world.textures)
            self.atlas = atlas.to(device=self.device, dtype=dtype)[None, None]  # (1, 1, AH, AW)
            self.levels = rects.shape[1]
            # (T * L, 4): x0 + 1, y0 + 1, width, height in texels; row tex * L + level
            rects[..., :2] += 1.0  # skip the wrapped border column/row
            self.rects = rects.reshape(-1, 4).to(self.device, dtype)
            texels_per_uv = (rects[:, 0, 2] * rects[:, 0, 3]).sqrt()  # (T,) at level 0
            table[:, _TPM] = _uv_per_metre(v, faces, uv) * texels_per_uv[tex]
            table[:, _TOP] = tops[tex]
        self.table = table.T.contiguous().to(self.device, dtype)  # (14, F)
        self.face_texture = self.face_texture.to(self.device)

    def tables(self):
        """The same shading data as numpy arrays for the fused CPU kernel (``shade_kernel``)."""
        from .shade_kernel import ShadingTables  # here: start-up time (numba), which the GPU path never needs

        def np32(x):
            return np.ascontiguousarray(x.detach().cpu().numpy(), dtype=np.float32)

        return ShadingTables(
            face_rows=np32(self.table.T),
            face_texture=np.ascontiguousarray(self.face_texture.cpu().numpy(), dtype=np.int64),
            atlas=np32(self.atlas[0, 0]) if self.textured else np.zeros((1, 1), np.float32),
            rects=np32(self.rects) if self.textured else np.zeros((1, 4), np.float32),
            levels=self.levels if self.textured else 1,
            sky=self.sky,
            textured=self.textured,
        )

    def __call__(
        self, hits: Hits, directions: torch.Tensor | None = None, footprint: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Hits (...,) -> (...,) luminance in [0, 1] (``dtype``, on ``device``).

        directions: (..., 3) unit ray directions and footprint: (...,) or broadcastable angular
        footprint of each ray, radians; both given -> mipmapped lookup, else level 0.
        """
        shape = hits.face.shape
        face = hits.face.to(self.device).reshape(-1)
        hit = face >= 0
        f = face.clamp(min=0)
        rows = self.table.index_select(1, f)  # (14, R), each row contiguous
        bary = hits.bary.to(self.device, self.dtype).reshape(-1, 2).T
        u, v = bary[0].contiguous(), bary[1].contiguous()
        lum = _mix(rows[_LUM], u, v)
        if self.textured:
            tex = self.face_texture.index_select(0, f)
            uv = (_mix(rows[_U], u, v), _mix(rows[_V], u, v))
            t = tex.clamp(min=0)
            if footprint is None or directions is None:
                sample = self._sample(t, torch.zeros_like(t), uv)
            else:
                level = self._level(
                    hits.t.to(self.device, self.dtype).reshape(-1),
                    rows,
                    directions.to(self.device, self.dtype).reshape(-1, 3),
                    footprint.to(self.device, self.dtype).expand(shape).reshape(-1),
                )
                low = torch.floor(level)
                frac = level - low
                low = low.long()
                high = torch.minimum(low + 1, rows[_TOP].long())
                sample = torch.lerp(self._sample(t, low, uv), self._sample(t, high, uv), frac)
            lum = torch.where(tex >= 0, lum * sample, lum)
        return torch.where(hit, lum, torch.full_like(lum, self.sky)).reshape(shape)

    def _level(self, t, rows, directions, footprint) -> torch.Tensor:
        """(R,) mip level: (fast) log2 of the footprint in texels, in [0, top level of the face's texture]."""
        n = rows[_NORMAL]
        d = directions.T
        cos = torch.addcmul(torch.addcmul(n[0] * d[0], n[1], d[1]), n[2], d[2])
        cos = cos.abs().clamp(min=0.1)  # grazing rays smear, to a limit
        texels = t.clamp(max=1e6) * footprint / cos * rows[_TPM]
        return torch.minimum(_fast_log2(texels.clamp(min=1.0)), rows[_TOP])

    def _sample(self, tex: torch.Tensor, level: torch.Tensor, uv: tuple) -> torch.Tensor:
        """(R,) bilinear wrap-around lookup at tile uv; texel (row, col) centred at ((c+.5)/W, (r+.5)/H)."""
        rect = self.rects.index_select(0, tex * self.levels + level)  # (R, 4)
        frac = torch.frac(torch.stack(uv, -1))  # uv >= 0 (tile-local), so frac is the wrap into [0, 1)
        # atlas pixel coordinate (pixel i centred at i) x = x0 + 1 + u W - 1/2, normalized for
        # grid_sample (align_corners=False) as (2 x + 1) / AW - 1
        size = torch.tensor(self.atlas.shape[-1:-3:-1], dtype=frac.dtype, device=frac.device)  # (AW, AH)
        grid = (2.0 * torch.addcmul(rect[:, :2], frac, rect[:, 2:])) / size - 1.0
        out = F.grid_sample(
            self.atlas, grid[None, None], mode="bilinear", padding_mode="border", align_corners=False
        )
        return out.reshape(-1)


# log2 ~ exponent + m + c m (1 - m) of the mantissa fraction m: the CPU kernel's cheap log2
# (``shade_kernel.fast_log2``, to 0.008), here the same arithmetic, so that both pick the same mip level
_LOG2_C = 0.3466


def _fast_log2(x: torch.Tensor) -> torch.Tensor:
    """(R,) positive normal floats -> their fast_log2 (x = mantissa 2^exponent, mantissa in [0.5, 1))."""
    mantissa, exponent = torch.frexp(x)
    m = 2.0 * mantissa - 1.0  # x = 2^(exponent - 1) (1 + m), m in [0, 1), exact
    return (exponent - 1).to(x.dtype) + (m + _LOG2_C * m * (1.0 - m))


def _mip_pyramid(image: torch.Tensor) -> list[torch.Tensor]:
    """(H, W) -> [level 0, level 1, ..., 1x1]: each level the 2x2 box average of the one below
    (area resampling where a side is odd), which keeps a tiling texture tiling."""
    levels = [image]
    while max(levels[-1].shape) > 1:
        img = levels[-1][None, None]
        size = (max(1, img.shape[-2] // 2), max(1, img.shape[-1] // 2))
        levels.append(F.interpolate(img, size=size, mode="area")[0, 0])
    return levels


def _build_atlas(textures) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """All textures' mip levels in one float64 image: texture k's levels side by side in strip k,
    each level wrap-padded by one texel. Returns (atlas (AH, AW), rects (T, L, 4) = x0, y0, W, H of
    each level's padded rect (levels past a texture's top repeat its 1x1 top), top level (T,))."""
    pyramids = [_mip_pyramid(torch.as_tensor(t, dtype=torch.float64)) for t in textures]
    depth = max(len(p) for p in pyramids)
    strip_w = [sum(m.shape[1] + 2 for m in p) for p in pyramids]
    strip_h = [p[0].shape[0] + 2 for p in pyramids]
    atlas = torch.zeros(sum(strip_h), max(strip_w), dtype=torch.float64)
    rects = torch.zeros(len(pyramids), depth, 4, dtype=torch.float64)
    y0 = 0
    for k, pyramid in enumerate(pyramids):
        x0 = 0
        for lvl, m in enumerate(pyramid):
            h, w = m.shape
            padded = F.pad(m[None, None], (1, 1, 1, 1), mode="circular")[0, 0]
            atlas[y0 : y0 + h + 2, x0 : x0 + w + 2] = padded
            rects[k, lvl] = torch.tensor([x0, y0, w, h], dtype=torch.float64)
            x0 += w + 2
        rects[k, len(pyramid) :] = rects[k, len(pyramid) - 1]
        y0 += strip_h[k]
    tops = torch.tensor([len(p) - 1 for p in pyramids], dtype=torch.float64)
    return atlas, rects, tops


def _uv_per_metre(v: torch.Tensor, faces: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """(F,) float64 sqrt(uv area / surface area) of each face: uv units per metre (0 if degenerate)."""
    area = torch.linalg.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]]).norm(dim=-1)
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    uv_area = (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).abs()
    return torch.where(area > 0, (uv_area / area.clamp(min=1e-30)).sqrt(), torch.zeros_like(area))
