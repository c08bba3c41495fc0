"""The World record (the contract between scene generators and the renderer) and the scene registry.

A world is a triangle mesh plus what a shader needs to turn a ray hit (face index, barycentrics) into a
luminance in [0, 1]. Frames: everything is in the world frame, metres, +Z up; procedural worlds put the
ground at z = 0.

Texture convention (shared with the fast torch shader): ``textures[k][row, col]`` with ``col`` along
``u`` and ``row`` along ``v``; texel ``(row, col)`` has its centre at ``((col + 0.5) / W, (row + 0.5) / H)``
in uv units; sampling is bilinear and wraps around in both directions (textures tile). Note that row 0 is
``v ≈ 0``, i.e. the image is stored bottom-up relative to the usual top-down image files (the loader and
the exporter flip at the IO boundary).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import trimesh
from PIL import Image

__all__ = [
    "SceneObject",
    "World",
    "available_worlds",
    "get_world",
    "register_world",
    "sample_texture",
]


@dataclass(frozen=True, eq=False)
class SceneObject:
    """One named part of a procedural world: faces ``[face_start, face_stop)`` and their bounding box.

    Kept so tests and experiments can ask per-object questions (tree heights, what is ground) without
    re-segmenting the mesh.
    """

    kind: str
    face_start: int
    face_stop: int
    lo: np.ndarray  # (3,) bounding-box low corner, world frame, metres
    hi: np.ndarray  # (3,) bounding-box high corner


@dataclass(frozen=True, eq=False)
class World:
    """A shaded triangle mesh in the world frame (metres, +Z up).

    Fields (V vertices, F faces):
      vertices: (V, 3) float32 positions.
      faces: (F, 3) int32 vertex indices.
      vertex_luminance: (V,) float32 in [0, 1], multiplied into the texture (1.0 where only a texture).
      uv: (V, 2) float32 texture coordinates in tile units (may exceed 1; textures wrap), or None.
      face_texture: (F,) int32 index into ``textures`` per face, −1 = untextured, or None.
      textures: tuple of (H, W) float32 luminance images in [0, 1] (see module docstring for layout).
      sky_luminance: luminance of rays that hit nothing.
      goal_position: (3,) default goal for servoing (a clear spot with structure all around); the goal
        attitude is the identity, i.e. body +X looks along world +X (the house faces its facade so).
      flight_box: (2, 3) low/high corners of the region where random poses may be drawn.
      objects: per-object face ranges and bounding boxes (empty for loaded meshes).
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    vertex_luminance: np.ndarray
    uv: np.ndarray | None
    face_texture: np.ndarray | None
    textures: tuple[np.ndarray, ...]
    sky_luminance: float
    goal_position: np.ndarray
    flight_box: np.ndarray
    objects: tuple[SceneObject, ...] = field(default=())

    def __post_init__(self) -> None:
        _validate(self)

    def __repr__(self) -> str:
        return (
            f"World({self.name!r}, {self.n_vertices} vertices, {self.n_faces} faces, "
            f"{len(self.textures)} textures, {len(self.objects)} objects, goal={self.goal_position.tolist()})"
        )

    @property
    def n_faces(self) -> int:
        """Number of triangles F."""
        return int(self.faces.shape[0])

    @property
    def n_vertices(self) -> int:
        """Number of vertices V."""
        return int(self.vertices.shape[0])

    def luminance_at(self, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """(R,) float32 luminance of R ray hits: the slow, obviously-correct reference shader.

        face: (R,) int face index per hit, −1 for a miss (gets ``sky_luminance``).
        bary: (R, 2) Embree barycentrics (u, v): point = (1−u−v)·v0 + u·v1 + v·v2.
        """
        face = np.asarray(face, dtype=np.int64).reshape(-1)
        bary = np.asarray(bary, dtype=np.float64).reshape(-1, 2)
        out = np.full(face.shape, self.sky_luminance, dtype=np.float64)
        hit = face >= 0
        f = face[hit]
        corners = self.faces[f]  # (h, 3)
        w = np.stack([1.0 - bary[hit, 0] - bary[hit, 1], bary[hit, 0], bary[hit, 1]], axis=1)
        lum = np.einsum("hc,hc->h", w, self.vertex_luminance[corners].astype(np.float64))
        if self.uv is not None and self.face_texture is not None:
            uv = np.einsum("hc,hcd->hd", w, self.uv[corners].astype(np.float64))
            tex_id = self.face_texture[f]
            for k, image in enumerate(self.textures):
                sel = tex_id == k
                if np.any(sel):
                    lum[sel] *= sample_texture(image, uv[sel])
        out[hit] = lum
        return out.astype(np.float32)

    def to_trimesh(self, textured: bool = False) -> trimesh.Trimesh:
        """A trimesh copy of the mesh, for ray casting with trimesh/Embree and for export.

        textured=False: grey vertex colours holding the shaded luminance at each vertex (exact at the
        vertices, linear in between: textures are lost, which is fine for a PLY preview).
        textured=True: a single-texture world exported with its uv and image (glTF/OBJ), so a loader
        sees the same luminance everywhere; needs one texture on every face and vertex_luminance ≡ 1.
        """
        mesh = trimesh.Trimesh(self.vertices.astype(np.float64), self.faces, process=False)
        if textured:
            mesh.visual = _texture_visual(self)
            return mesh
        lum = _vertex_shaded_luminance(self)
        grey = np.clip(np.round(lum * 255.0), 0, 255).astype(np.uint8)
        mesh.visual = trimesh.visual.ColorVisuals(
            mesh, vertex_colors=np.column_stack([grey, grey, grey, np.full_like(grey, 255)])
        )
        return mesh


def sample_texture(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(R,) float64 bilinear, wrap-around lookup of an (H, W) image at (R, 2) uv (texel centres at +0.5)."""
    height, width = image.shape
    x = uv[:, 0] * width - 0.5
    y = uv[:, 1] * height - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = x - x0
    fy = y - y0
    c0 = x0.astype(np.int64) % width
    r0 = y0.astype(np.int64) % height
    c1 = (c0 + 1) % width
    r1 = (r0 + 1) % height
    img = image.astype(np.float64)
    top = img[r0, c0] * (1.0 - fx) + img[r0, c1] * fx
    bottom = img[r1, c0] * (1.0 - fx) + img[r1, c1] * fx
    return top * (1.0 - fy) + bottom * fy


def _vertex_shaded_luminance(world: World) -> np.ndarray:
    """(V,) luminance the reference shader gives at each vertex (via one face that uses it)."""
    n_faces = world.n_faces
    face_of_vertex = np.zeros(world.n_vertices, dtype=np.int64)
    corner_of_vertex = np.zeros(world.n_vertices, dtype=np.int64)
    for corner in range(3):
        face_of_vertex[world.faces[:, corner]] = np.arange(n_faces)
        corner_of_vertex[world.faces[:, corner]] = corner
    corner_bary = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    lum = world.luminance_at(face_of_vertex, corner_bary[corner_of_vertex])
    used = np.zeros(world.n_vertices, dtype=bool)
    used[world.faces.reshape(-1)] = True
    return np.where(used, lum, world.vertex_luminance)


def _texture_visual(world: World) -> trimesh.visual.TextureVisuals:
    """TextureVisuals for a world with one texture on every face; flips rows to image (top-down) order."""
    single = world.face_texture is not None and np.all(world.face_texture == 0) and len(world.textures) == 1
    if not single or world.uv is None:
        raise ValueError(f"World {world.name!r}: textured export needs exactly one texture on every face.")
    if not np.allclose(world.vertex_luminance, 1.0):
        raise ValueError(f"World {world.name!r}: textured export drops vertex_luminance, which is not ≡ 1.")
    grey = np.clip(np.round(world.textures[0][::-1] * 255.0), 0, 255).astype(np.uint8)
    image = Image.fromarray(grey, mode="L").convert("RGB")
    # uv is written unchanged: texel-centre uv is the glTF/OpenGL meaning, so other viewers agree with us.
    # an explicit white base colour: trimesh's default material would darken the texture to 40 % in glTF
    material = trimesh.visual.material.PBRMaterial(
        baseColorTexture=image, baseColorFactor=[255, 255, 255, 255]
    )
    return trimesh.visual.TextureVisuals(uv=world.uv.astype(np.float64), material=material)


def _validate(world: World) -> None:
    """Check shapes, dtypes and ranges once, so the renderer can trust the record."""
    v, f = world.vertices, world.faces
    if v.ndim != 2 or v.shape[1] != 3 or v.dtype != np.float32:
        raise ValueError(f"vertices must be (V, 3) float32, got {v.shape} {v.dtype}")
    if f.ndim != 2 or f.shape[1] != 3 or f.dtype != np.int32:
        raise ValueError(f"faces must be (F, 3) int32, got {f.shape} {f.dtype}")
    if f.size and (f.min() < 0 or f.max() >= v.shape[0]):
        raise ValueError("faces index vertices out of range")
    lum = world.vertex_luminance
    in_range = lum.min(initial=0) >= 0 and lum.max(initial=0) <= 1
    if lum.shape != (v.shape[0],) or lum.dtype != np.float32 or not in_range:
        raise ValueError("vertex_luminance must be (V,) float32 in [0, 1]")
    if (world.uv is None) != (world.face_texture is None):
        raise ValueError("uv and face_texture must both be given or both be None")
    if world.uv is not None and world.face_texture is not None:
        if world.uv.shape != (v.shape[0], 2) or world.face_texture.shape != (f.shape[0],):
            raise ValueError("uv must be (V, 2) and face_texture (F,)")
        if world.face_texture.max(initial=-1) >= len(world.textures):
            raise ValueError("face_texture indexes a texture that does not exist")
    for image in world.textures:
        if image.ndim != 2 or image.dtype != np.float32 or image.min() < 0 or image.max() > 1:
            raise ValueError("each texture must be an (H, W) float32 image in [0, 1]")
    if np.shape(world.goal_position) != (3,) or np.shape(world.flight_box) != (2, 3):
        raise ValueError("goal_position must be (3,) and flight_box (2, 3)")


# ---------------------------------------------------------------------------------------------- registry

WorldFactory = Callable[..., World]
_REGISTRY: dict[str, WorldFactory] = {}
_BUILTIN_MODULES = ("forest", "house", "random_worlds")


def register_world(name: str) -> Callable[[WorldFactory], WorldFactory]:
    """Decorator: register ``factory(seed=0, **kwargs) -> World`` under ``name``."""

    def decorator(factory: WorldFactory) -> WorldFactory:
        if name in _REGISTRY and _REGISTRY[name] is not factory:
            raise ValueError(f"a world named {name!r} is already registered")
        _REGISTRY[name] = factory
        return factory

    return decorator


def _ensure_builtins() -> None:
    """Import the built-in generators so the registry is filled even if only this module was imported."""
    for module in _BUILTIN_MODULES:
        importlib.import_module(f"{__package__}.{module}")


def available_worlds() -> list[str]:
    """Sorted names accepted by :func:`get_world`."""
    _ensure_builtins()
    return sorted(_REGISTRY)


def get_world(name: str, seed: int = 0, **kwargs) -> World:
    """Build the registered world ``name`` with ``seed`` (same seed → identical arrays)."""
    _ensure_builtins()
    if name not in _REGISTRY:
        raise ValueError(f"unknown world {name!r}; available worlds: {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[name](seed=seed, **kwargs)
