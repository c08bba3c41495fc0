"""Rendering: ray casters against triangle meshes, and the compound-eye renderers built on them.

    caster = make_raycaster("embree", vertices, faces)   # or "embree-mp", "warp", "trimesh", ...
    hits = caster.cast(origins, directions)              # Hits(t, face, bary), -1 / inf for a miss
    renderer = make_renderer(world, eye, subrays=7, backend="embree-mp")
    view = renderer.render(rotation, position)           # View(y, mu, distance), (B, n) each

Backends register themselves on import; `available_raycasters()` lists the ones usable here.

Layers, bottom up: `raycast` (Hits, the RayCaster protocol, the registry, reference casters) and
`pool` (worker processes with shared memory, one job protocol); the casters `embree_backend`
(embree, embree-mp on a pool) and `warp_backend`, which know nothing of views or shading; the
shading (`shader` in torch, `shade_kernel` in numba) and the fused view kernels (`views`); the
renderers `renderer.EyeRenderer` (torch, any device) and `fused.FusedEyeRenderer` (whole views in
the Embree casters' processes), sharing `base.RendererBase`, and `renderer.make_renderer`.
"""

import importlib

from .raycast import Hits, RayCaster, RayCasterBase, available_raycasters, make_raycaster, register_raycaster

__all__ = [
    "EyeRenderer",
    "FusedEyeRenderer",
    "Hits",
    "RayCaster",
    "RayCasterBase",
    "View",
    "available_raycasters",
    "make_raycaster",
    "make_renderer",
    "register_raycaster",
]

# the renderers are imported on first use of their names (start-up time: they import numba and the
# shaders, and `hebbvision.render.raycast` users such as benchmarks/raycast.py need neither)
_LAZY = {
    "EyeRenderer": "renderer",
    "FusedEyeRenderer": "fused",
    "View": "base",
    "make_renderer": "renderer",
}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'hebbvision.render' has no attribute {name!r}")
