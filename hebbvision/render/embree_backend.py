"""Intel Embree through `embreex`, one core: the CPU ray caster.

embreex takes float32 (R, 3) numpy rays and returns, with `output=1`, per-ray `primID` (−1 on a miss),
`tfar` (the ray parameter, 1e37 on a miss) and Embree's (u, v). The numpy↔torch conversion and the
miss clean-up live in `write_hits`, which `parallel.py` reuses so both backends agree bit for bit.
"""

from __future__ import annotations

import numpy as np
import torch

from .raycast import Hits, RayCaster, RayCasterBase, register_raycaster

__all__ = ["EmbreeRayCaster", "build_scene", "cast_into", "hits_from_numpy", "write_hits"]

_INF_BITS = np.array(np.inf, np.float32).view(np.int32)


def build_scene(vertices: np.ndarray, faces: np.ndarray, *, robust: bool = False):
    """Committed `EmbreeScene` over `vertices` (V, 3) float32 and `faces` (F, 3) int32."""
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    scene = rtcore_scene.EmbreeScene(robust=robust)
    TriangleMesh(
        scene=scene,
        vertices=np.ascontiguousarray(vertices, dtype=np.float32),
        indices=np.ascontiguousarray(faces, dtype=np.int32),
    )
    # embreex commits (builds the BVH) lazily on the first run; do it now so timing and forking see a
    # finished scene, and a degenerate mesh fails here rather than in the first frame
    scene.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32))
    return scene


def write_hits(result: dict, t_out: np.ndarray, face_out: np.ndarray, bary_out: np.ndarray) -> None:
    """Embree's `run(..., output=1)` dict for r rays → t (r,) f32, face (r,) i64, bary (r, 2) f32, in place.

    Misses get t = +inf, face = −1, bary = 0: embreex leaves `tfar` at its 1e37 sentinel and u, v
    unspecified there. The clean-up is done on the float bits with a 0 / all-ones mask because masked
    writes (`t[miss] = inf`) on scattered misses cost ~10 % of the Embree time itself; this costs ~4 %.
    """
    prim = result["primID"]
    keep = (prim >= 0).astype(np.int32)
    np.negative(keep, out=keep)  # hit → −1 (all bits set), miss → 0
    np.copyto(face_out, prim, casting="unsafe")
    t_bits = t_out.view(np.int32)
    np.bitwise_and(result["tfar"].view(np.int32), keep, out=t_bits)
    np.bitwise_or(t_bits, np.bitwise_and(~keep, _INF_BITS), out=t_bits)
    np.stack([result["u"], result["v"]], axis=1, out=bary_out)
    bary_bits = bary_out.view(np.int32)
    np.bitwise_and(bary_bits, keep[:, None], out=bary_bits)


def cast_into(
    scene,
    origins: np.ndarray,
    directions: np.ndarray,
    t_out: np.ndarray,
    face_out: np.ndarray,
    bary_out: np.ndarray,
) -> None:
    """(r, 3), (r, 3) float32 C-contiguous rays through `scene` → the (r,) output slices, in place."""
    write_hits(scene.run(origins, directions, output=1), t_out, face_out, bary_out)


def hits_from_numpy(t: np.ndarray, face: np.ndarray, bary: np.ndarray, device: torch.device) -> Hits:
    """t (R,) f32, face (R,) i64, bary (R, 2) f32 numpy → `Hits` on `device`, sharing memory on the CPU."""
    return Hits(
        torch.from_numpy(t).to(device), torch.from_numpy(face).to(device), torch.from_numpy(bary).to(device)
    )


class EmbreeRayCaster(RayCasterBase):
    """(R, 3) rays → `Hits` on one CPU core; CUDA rays round-trip through host memory.

    Rays go to Embree `chunk_rays` at a time: embreex allocates its own output arrays on every call, and
    at cache-sized chunks those (and the clean-up's temporaries) are recycled memory, not fresh pages;
    one 2.5M-ray call spends ~15 % over raw `scene.run` on page faults and memory traffic, chunks ~2 %.
    """

    def __init__(
        self, vertices: np.ndarray, faces: np.ndarray, *, robust: bool = False, chunk_rays: int = 32768
    ):
        self.chunk_rays = chunk_rays
        self._scratch = None  # ray arrays for render_views, made on its first call
        self.scene = build_scene(vertices, faces, robust=robust)
        """The committed `embreex.rtcore_scene.EmbreeScene`, for callers that cast numpy rays directly."""

    def _cast_flat(self, origins: torch.Tensor, directions: torch.Tensor) -> Hits:
        # .numpy() of a contiguous float32 CPU tensor is a view, so the only copies are Embree's own
        o = origins.detach().cpu().numpy()
        d = directions.detach().cpu().numpy()
        n = len(o)
        t, face, bary = np.empty(n, np.float32), np.empty(n, np.int64), np.empty((n, 2), np.float32)
        for lo in range(0, n, self.chunk_rays):
            s = slice(lo, lo + self.chunk_rays)
            cast_into(self.scene, o[s], d[s], t[s], face[s], bary[s])
        return hits_from_numpy(t, face, bary, origins.device)

    def render_views(self, eye, poses: np.ndarray, nearness: bool = True):
        """(B, 12) float32 poses (``views.pose_rows``) -> ``views.ViewArrays`` (B, n) of ``eye``
        (``views.EyeRays``): rays, cast, shading and K-reduction chunk by chunk, all in this process."""
        from .views import Scratch, render_views

        if self._scratch is None:
            self._scratch = Scratch()
        return render_views(self.scene, eye, poses, nearness, self._scratch)


@register_raycaster("embree", requires="embreex")
def _make_embree(vertices: np.ndarray, faces: np.ndarray, **options) -> RayCaster:
    return EmbreeRayCaster(vertices, faces, **options)
