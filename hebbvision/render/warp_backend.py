"""NVIDIA Warp BVH ray caster: CUDA when the rays are on a CUDA device, Warp's CPU backend otherwise.

Rays and results cross between torch and Warp without copies (`wp.from_torch`), one `wp.Mesh` is built
per device on first use, and on CUDA the kernel runs on torch's current stream so it orders correctly
with the surrounding torch work. Warp is optional: this module imports without it, and building the
backend without it raises an ImportError that says what to install.
"""

from __future__ import annotations

import functools

import numpy as np
import torch

from .raycast import Hits, RayCaster, RayCasterBase, register_raycaster

__all__ = ["WarpRayCaster"]

_INSTALL_HINT = "the 'warp' ray caster needs NVIDIA Warp: pip install warp-lang"


def _import_warp():
    try:
        import warp as wp
    except ImportError as e:
        raise ImportError(_INSTALL_HINT) from e
    return wp


@functools.cache
def _kernel():
    """The cast kernel, defined on first use so that importing this module never imports warp."""
    wp = _import_warp()

    @wp.kernel
    def cast_rays(
        mesh: wp.uint64,
        origins: wp.array(dtype=wp.vec3),
        directions: wp.array(dtype=wp.vec3),
        max_t: float,
        t_out: wp.array(dtype=float),
        face_out: wp.array(dtype=wp.int64),
        bary_out: wp.array(dtype=wp.vec2),
    ):
        i = wp.tid()
        q = wp.mesh_query_ray(mesh, origins[i], directions[i], max_t)
        if q.result:
            t_out[i] = q.t
            face_out[i] = wp.int64(q.face)
            # Warp weights (v0, v1, v2) by (u, v, 1-u-v); Embree by (1-u-v, u, v)
            bary_out[i] = wp.vec2(q.v, 1.0 - q.u - q.v)
        else:
            t_out[i] = wp.inf
            face_out[i] = wp.int64(-1)
            bary_out[i] = wp.vec2(0.0, 0.0)

    return cast_rays


class WarpRayCaster(RayCasterBase):
    """(R, 3) rays → `Hits` with Warp's BVH, on the rays' device (CUDA or CPU)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, *, max_t: float = 1.0e6):
        self._wp = _import_warp()
        self._wp.init()
        self._vertices = torch.from_numpy(np.ascontiguousarray(vertices, dtype=np.float32))
        self._faces = torch.from_numpy(np.ascontiguousarray(faces, dtype=np.int32).reshape(-1))
        self.max_t = max_t
        self._meshes: dict[str, object] = {}

    def _mesh(self, device: torch.device):
        """The `wp.Mesh` on `device`, built once; its point and index arrays are kept alive with it."""
        key = str(device)
        if key not in self._meshes:
            wp = self._wp
            points = wp.from_torch(self._vertices.to(device), dtype=wp.vec3)
            indices = wp.from_torch(self._faces.to(device), dtype=wp.int32)
            self._meshes[key] = wp.Mesh(points=points, indices=indices)
        return self._meshes[key]

    def _cast_flat(self, origins: torch.Tensor, directions: torch.Tensor) -> Hits:
        wp, dev, n = self._wp, origins.device, len(origins)
        mesh = self._mesh(dev)
        t = torch.empty(n, dtype=torch.float32, device=dev)
        face = torch.empty(n, dtype=torch.int64, device=dev)
        bary = torch.empty((n, 2), dtype=torch.float32, device=dev)
        args = [
            mesh.id,
            wp.from_torch(origins.detach(), dtype=wp.vec3),
            wp.from_torch(directions.detach(), dtype=wp.vec3),
            self.max_t,
            wp.from_torch(t),
            wp.from_torch(face),
            wp.from_torch(bary, dtype=wp.vec2),
        ]
        wp_dev = wp.device_from_torch(dev)
        if dev.type == "cuda":
            with wp.ScopedStream(wp.stream_from_torch(dev)):
                wp.launch(_kernel(), dim=n, inputs=args, device=wp_dev)
        else:
            wp.launch(_kernel(), dim=n, inputs=args, device=wp_dev)
        return Hits(t, face, bary)

    def close(self) -> None:
        """Free the per-device BVHs."""
        self._meshes.clear()


@register_raycaster("warp", requires="warp")
def _make_warp(vertices: np.ndarray, faces: np.ndarray, **options) -> RayCaster:
    return WarpRayCaster(vertices, faces, **options)
