"""Ray-cast interface: the `Hits` record, the `RayCaster` protocol, the backend registry, two references.

Every backend answers the same question — the first triangle along each ray — and returns a `Hits`
record on the rays' device. Backends register themselves by name; `make_raycaster("embree", V, F)` builds
one. The `trimesh` and `torch-bruteforce` backends here are slow, obviously-correct references for tests.
"""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import torch

__all__ = [
    "Hits",
    "RayCaster",
    "RayCasterBase",
    "available_raycasters",
    "make_raycaster",
    "register_raycaster",
]


@dataclass(frozen=True)
class Hits:
    """Ray-cast result for R rays (any leading shape `...` matching the rays)."""

    t: torch.Tensor
    """(...,) float32 ray parameter of the hit, the distance for unit directions; +inf for a miss."""
    face: torch.Tensor
    """(...,) int64 triangle index, -1 for a miss."""
    bary: torch.Tensor
    """(..., 2) float32 (u, v): point = (1-u-v)·v0 + u·v1 + v·v2 (Embree's convention); 0 for a miss."""

    @property
    def hit(self) -> torch.Tensor:
        """(...,) bool, True where the ray hit a triangle."""
        return self.face >= 0

    @staticmethod
    def empty(shape: tuple[int, ...], device: torch.device | str = "cpu") -> Hits:
        """(*shape,) all-miss record, used for R = 0 and as a fill value."""
        return Hits(
            t=torch.full(shape, float("inf"), dtype=torch.float32, device=device),
            face=torch.full(shape, -1, dtype=torch.int64, device=device),
            bary=torch.zeros((*shape, 2), dtype=torch.float32, device=device),
        )

    def within(self, max_distance: float) -> Hits:
        """The same hits with those farther than ``max_distance`` made misses (t = inf, face = -1, bary 0)."""
        far = self.t > max_distance
        keep = ~far
        return Hits(
            torch.where(far, torch.full_like(self.t, torch.inf), self.t),
            torch.where(far, torch.full_like(self.face, -1), self.face),
            self.bary * keep[..., None].to(self.bary.dtype),
        )

    def reshape(self, shape: tuple[int, ...]) -> Hits:
        """(*shape,) view of the same hits with new leading dimensions."""
        return Hits(self.t.reshape(shape), self.face.reshape(shape), self.bary.reshape((*shape, 2)))

    def points(self, vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
        """(..., 3) hit points rebuilt from (face, bary) on the mesh (V, 3), (F, 3); 0 on a miss."""
        tri = vertices[faces[self.face.clamp(min=0)].long()]  # (..., 3, 3)
        u, v = self.bary[..., 0:1], self.bary[..., 1:2]
        p = (1 - u - v) * tri[..., 0, :] + u * tri[..., 1, :] + v * tri[..., 2, :]
        return torch.where(self.hit[..., None], p, torch.zeros_like(p))


@runtime_checkable
class RayCaster(Protocol):
    """Anything that casts rays against a fixed triangle mesh."""

    def cast(
        self, origins: torch.Tensor, directions: torch.Tensor, max_distance: float | None = None
    ) -> Hits:
        """(..., 3), (..., 3) float32 world-frame rays → `Hits` (...,) on the same device; hits farther
        than ``max_distance`` (if given) are misses."""
        ...


class RayCasterBase:
    """Shared checks for backends: validation, flattening of leading dims, R = 0; subclasses do (R, 3).

    ``max_distance``: a backend whose ``_cast_flat`` takes it (``casts_max_distance``) stops looking
    beyond it, which makes short rays cheap; every backend's farther hits are then dropped (``within``),
    so the limit is exact whatever rounding a backend applies to it."""

    casts_max_distance = False

    def cast(
        self, origins: torch.Tensor, directions: torch.Tensor, max_distance: float | None = None
    ) -> Hits:
        """(..., 3), (..., 3) float32 world-frame rays → `Hits` (...,) on the same device; hits farther
        than ``max_distance`` (if given) are misses."""
        if origins.shape != directions.shape or origins.shape[-1:] != (3,):
            raise ValueError(
                f"origins {tuple(origins.shape)} and directions {tuple(directions.shape)}"
                " must both be (..., 3)"
            )
        lead = tuple(origins.shape[:-1])
        if origins.numel() == 0:
            return Hits.empty(lead, origins.device)
        # float32 and contiguous once here, so every backend can hand raw buffers to native code
        o = origins.reshape(-1, 3).to(torch.float32).contiguous()
        d = directions.reshape(-1, 3).to(device=o.device, dtype=torch.float32).contiguous()
        if max_distance is None:
            return self._cast_flat(o, d).reshape(lead)
        hits = self._cast_flat(o, d, max_distance) if self.casts_max_distance else self._cast_flat(o, d)
        return hits.within(max_distance).reshape(lead)

    def _cast_flat(self, origins: torch.Tensor, directions: torch.Tensor) -> Hits:
        """(R, 3), (R, 3) contiguous float32, R > 0 → `Hits` (R,)."""
        raise NotImplementedError

    def close(self) -> None:
        """Release native resources (worker processes, device memory); a no-op for most backends."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --- registry -------------------------------------------------------------------------------------------

Factory = Callable[..., RayCaster]
_REGISTRY: dict[str, tuple[Factory, str | None]] = {}
# imported on first use so that `import hebbvision.render.raycast` stays light and optional backends
# (warp) cost nothing until asked for
_BUILTIN_MODULES = (
    "hebbvision.render.embree_backend",
    "hebbvision.render.warp_backend",
)


def register_raycaster(name: str, *, requires: str | None = None) -> Callable[[Factory], Factory]:
    """Decorator registering `factory(vertices, faces, **options) -> RayCaster` under `name`.

    `requires` names the top-level module the backend needs, so `available_raycasters` can tell.
    """

    def deco(factory: Factory) -> Factory:
        _REGISTRY[name] = (factory, requires)
        return factory

    return deco


def _load_builtins() -> None:
    for module in _BUILTIN_MODULES:
        importlib.import_module(module)


def available_raycasters() -> list[str]:
    """Names of registered backends whose dependencies are importable here, sorted."""
    _load_builtins()
    return sorted(
        n for n, (_, req) in _REGISTRY.items() if req is None or importlib.util.find_spec(req) is not None
    )


def make_raycaster(name: str, vertices: np.ndarray, faces: np.ndarray, **options) -> RayCaster:
    """Backend `name` built on the mesh `vertices` (V, 3) float32 and `faces` (F, 3) int32 (world frame)."""
    _load_builtins()
    if name not in _REGISTRY:
        raise KeyError(f"unknown ray caster {name!r}; registered: {sorted(_REGISTRY)}")
    vertices = np.ascontiguousarray(vertices, dtype=np.float32)
    faces = np.ascontiguousarray(faces, dtype=np.int32)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"vertices {vertices.shape} and faces {faces.shape} must be (V, 3) and (F, 3)")
    return _REGISTRY[name][0](vertices, faces, **options)


# --- references -----------------------------------------------------------------------------------------


class _BoundsIndex:
    """The two calls trimesh's broad phase makes on an rtree index, done by brute force in numpy.

    trimesh's pure-numpy intersector only needs `.bounds` and `.intersection(box)`; this stands in for the
    optional `rtree` dependency, which the reference should not require.
    """

    def __init__(self, triangles: np.ndarray):
        self._lo, self._hi = triangles.min(axis=1), triangles.max(axis=1)  # (F, 3) each
        self.bounds = np.concatenate([self._lo.min(axis=0), self._hi.max(axis=0)])

    def intersection(self, box: np.ndarray) -> np.ndarray:
        """(k,) indices of triangles whose AABB overlaps `box` = (min xyz, max xyz)."""
        ok = (self._lo <= box[3:]).all(axis=1) & (self._hi >= box[:3]).all(axis=1)
        return np.flatnonzero(ok)


class TrimeshRayCaster(RayCasterBase):
    """Reference: trimesh's own numpy intersector (`trimesh.ray.ray_triangle`), nearest hit per ray."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        import trimesh  # here: optional for the registry (requires="trimesh"), and slow to import

        self._mesh = trimesh.Trimesh(vertices.astype(np.float64), faces, process=False)
        self._tree = _BoundsIndex(self._mesh.triangles)

    def _cast_flat(self, origins: torch.Tensor, directions: torch.Tensor) -> Hits:
        from trimesh.ray.ray_triangle import ray_triangle_id  # optional, as above
        from trimesh.triangles import points_to_barycentric

        o = origins.detach().cpu().double().numpy()
        d = directions.detach().cpu().double().numpy()
        tri, ray, loc = ray_triangle_id(
            self._mesh.triangles,
            o,
            d,
            triangles_normal=self._mesh.face_normals,
            tree=self._tree,
            multiple_hits=True,
        )
        t = np.einsum("ij,ij->i", loc - o[ray], d[ray]) / np.einsum("ij,ij->i", d[ray], d[ray])
        first = np.lexsort((t, ray))  # sorted by ray, then by t: the nearest hit leads each ray's run
        first = first[np.r_[True, ray[first][1:] != ray[first][:-1]]] if len(first) else first
        ray, tri, t, loc = ray[first], tri[first], t[first], loc[first]
        w = points_to_barycentric(self._mesh.triangles[tri], loc) if len(tri) else np.zeros((0, 3))
        return _hits_from_arrays(len(o), ray, tri, t, w[:, 1:], origins.device)


class BruteForceRayCaster(RayCasterBase):
    """Reference: Möller–Trumbore of every ray against every triangle in float64 torch, (R × F) work.

    Only for tests with a few hundred to a few thousand triangles; never a renderer.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, *, chunk_elements: int = 2**22):
        tri = torch.from_numpy(vertices.astype(np.float64))[torch.from_numpy(faces).long()]  # (F, 3, 3)
        self._v0, self._e1, self._e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        self._chunk = max(1, chunk_elements // max(1, len(faces)))

    def _cast_flat(self, origins: torch.Tensor, directions: torch.Tensor) -> Hits:
        dev = origins.device
        parts = [
            self._cast_chunk(o, d)
            for o, d in zip(
                origins.cpu().double().split(self._chunk), directions.cpu().double().split(self._chunk)
            )
        ]
        t, face, bary = (torch.cat(x) for x in zip(*parts))
        return Hits(t.float().to(dev), face.to(dev), bary.float().to(dev))

    def _cast_chunk(self, o: torch.Tensor, d: torch.Tensor):
        """(r, 3), (r, 3) float64 → t (r,), face (r,), bary (r, 2) of the nearest hit."""
        p = torch.linalg.cross(d[:, None], self._e2[None], dim=-1)  # (r, F, 3)
        det = (p * self._e1[None]).sum(-1)
        inv = 1.0 / torch.where(det == 0, torch.ones_like(det), det)
        s = o[:, None] - self._v0[None]
        u = (s * p).sum(-1) * inv
        q = torch.linalg.cross(s, self._e1[None].expand_as(s), dim=-1)
        v = (d[:, None] * q).sum(-1) * inv
        t = (self._e2[None] * q).sum(-1) * inv
        ok = (det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
        t = torch.where(ok, t, torch.full_like(t, float("inf")))
        t_min, face = t.min(dim=1)
        hit = torch.isfinite(t_min)
        bary = torch.stack([u.gather(1, face[:, None])[:, 0], v.gather(1, face[:, None])[:, 0]], dim=-1)
        return t_min, torch.where(hit, face, -1), torch.where(hit[:, None], bary, 0.0)


def _hits_from_arrays(
    n: int, ray: np.ndarray, tri: np.ndarray, t: np.ndarray, uv: np.ndarray, device: torch.device
) -> Hits:
    """(n,) `Hits` from sparse hit lists: ray index (h,), face (h,), t (h,), uv (h, 2); the rest miss."""
    out = Hits.empty((n,))
    idx = torch.from_numpy(ray).long()
    out.t[idx] = torch.from_numpy(t).float()
    out.face[idx] = torch.from_numpy(tri).long()
    out.bary[idx] = torch.from_numpy(np.ascontiguousarray(uv)).float()
    return Hits(out.t.to(device), out.face.to(device), out.bary.to(device))


@register_raycaster("trimesh", requires="trimesh")
def _make_trimesh(vertices: np.ndarray, faces: np.ndarray) -> RayCaster:
    return TrimeshRayCaster(vertices, faces)


@register_raycaster("torch-bruteforce")
def _make_bruteforce(vertices: np.ndarray, faces: np.ndarray, **options) -> RayCaster:
    return BruteForceRayCaster(vertices, faces, **options)
