"""Ray casting against triangle meshes: one `RayCaster` interface, several backends, by name.

    caster = make_raycaster("embree", vertices, faces)   # or "embree-mp", "warp", "trimesh", ...
    hits = caster.cast(origins, directions)              # Hits(t, face, bary), -1 / inf for a miss

Backends register themselves on import; `available_raycasters()` lists the ones usable here.
"""

from .raycast import Hits, RayCaster, RayCasterBase, available_raycasters, make_raycaster, register_raycaster

__all__ = [
    "Hits",
    "RayCaster",
    "RayCasterBase",
    "available_raycasters",
    "make_raycaster",
    "register_raycaster",
]
