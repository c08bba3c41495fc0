"""Textured mesh primitives and the builder that assembles them into a :class:`World`.

Every primitive returns a :class:`Part`: (n, 3) float64 vertices, (m, 3) int64 faces, (n, 2) float64 uv
in tile units. uv conventions (so textures keep a physical scale): cylinders (arc length, height) / tile
with a whole number of repeats around so the seam is invisible; ground (x, y) / tile; blobs and boxes
box-projected per face (the two coordinates across the face's dominant normal axis, vertical → v).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import trimesh

from .world import SceneObject, World

__all__ = [
    "MeshBuilder",
    "Part",
    "blob",
    "box",
    "box_project",
    "cylinder",
    "disc_ground",
    "distance_to",
    "merge_parts",
    "quad",
    "rotate_z",
]


@dataclass(frozen=True, eq=False)
class Part:
    """A textured piece of mesh: vertices (n, 3), faces (m, 3), uv (n, 2), in world metres / tile units."""

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray

    def moved(self, offset: np.ndarray, yaw: float = 0.0) -> Part:
        """The part rotated by ``yaw`` about +Z, then translated by ``offset`` (uv stays attached)."""
        return Part(rotate_z(self.vertices, yaw) + np.asarray(offset, dtype=np.float64), self.faces, self.uv)


def rotate_z(points: np.ndarray, angle: float) -> np.ndarray:
    """(n, 3) points rotated by ``angle`` radians about +Z."""
    c, s = np.cos(angle), np.sin(angle)
    return points @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T


def box_project(vertices: np.ndarray, faces: np.ndarray, tile: float) -> Part:
    """Part with one vertex triple per face and uv from the plane across each face's dominant axis.

    Unmerging the vertices lets neighbouring faces that project on different planes keep their own uv.
    """
    corners = vertices[faces]  # (m, 3, 3)
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    axis = np.argmax(np.abs(normal), axis=1)
    # (u, v) axes per dominant axis: x-facing → (y, z), y-facing → (x, z), z-facing → (x, y)
    plane = np.array([[1, 2], [0, 2], [0, 1]])[axis]  # (m, 2)
    uv = np.take_along_axis(corners, plane[:, None, :].repeat(3, axis=1), axis=2) / tile
    flat = np.arange(3 * len(faces)).reshape(-1, 3)
    return Part(corners.reshape(-1, 3), flat, uv.reshape(-1, 2))


def cylinder(
    r_bottom: float,
    r_top: float,
    height: float,
    tile: float,
    segments: int = 16,
    rings: int = 4,
    caps: bool = False,
) -> Part:
    """Tapered open (or capped) cylinder on z ∈ [0, height] around the +Z axis, uv (arc, height) / tile."""
    repeats = max(1, round(np.pi * (r_bottom + r_top) / tile))  # whole repeats: no seam in the texture
    angle = np.linspace(0.0, 2.0 * np.pi, segments + 1)  # seam column duplicated for its own u
    z = np.linspace(0.0, height, rings + 1)
    radius = np.interp(z, [0.0, height], [r_bottom, r_top])
    aa, zz = np.meshgrid(angle, z)
    rr = np.broadcast_to(radius[:, None], aa.shape)
    vertices = np.stack([rr * np.cos(aa), rr * np.sin(aa), zz], axis=-1).reshape(-1, 3)
    uv = np.stack([aa / (2 * np.pi) * repeats, zz / tile], axis=-1).reshape(-1, 2)
    cols = segments + 1
    i, j = np.meshgrid(np.arange(rings), np.arange(segments), indexing="ij")
    a = (i * cols + j).ravel()
    faces = np.concatenate([np.stack([a, a + 1, a + cols + 1], 1), np.stack([a, a + cols + 1, a + cols], 1)])
    part = Part(vertices, faces, uv)
    if caps:
        bottom, top = _cap(r_bottom, 0.0, segments, tile, flip=True), _cap(r_top, height, segments, tile)
        part = merge_parts([part, bottom, top])
    return part


def _cap(radius: float, z: float, segments: int, tile: float, flip: bool = False) -> Part:
    """Triangle fan closing a cylinder end, uv = (x, y) / tile."""
    angle = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    ring = np.stack([radius * np.cos(angle), radius * np.sin(angle), np.full(segments, z)], axis=1)
    vertices = np.vstack([[0.0, 0.0, z], ring])
    j = np.arange(segments)
    faces = np.stack([np.zeros(segments, dtype=np.int64), 1 + j, 1 + (j + 1) % segments], axis=1)
    if flip:
        faces = faces[:, ::-1]
    return Part(vertices, faces, vertices[:, :2] / tile)


def blob(
    radii: np.ndarray,
    rng: np.random.Generator,
    tile: float,
    subdivisions: int = 2,
    roughness: float = 0.15,
) -> Part:
    """Lumpy ellipsoid centred at the origin with semi-axes ``radii`` (3,), box-projected uv.

    The radial perturbation is a sum of a few random low-order waves over the sphere, so the outline is
    irregular like a crown or a rock but smooth at the ommatidium scale.
    """
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    unit = np.asarray(sphere.vertices, dtype=np.float64)
    bump = np.zeros(len(unit))
    for _ in range(6):
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        bump += np.cos(rng.uniform(1.5, 4.0) * unit @ direction + rng.uniform(0, 2 * np.pi))
    scale = 1.0 + roughness * bump / np.sqrt(6.0)
    vertices = unit * scale[:, None] * np.asarray(radii, dtype=np.float64)
    return box_project(vertices, np.asarray(sphere.faces, dtype=np.int64), tile)


def box(size: np.ndarray, tile: float, bottom_at_zero: bool = True) -> Part:
    """Box with edge lengths ``size`` (3,), centred in x/y, on z = 0 (or centred), box-projected uv."""
    mesh = trimesh.creation.box(extents=np.asarray(size, dtype=np.float64))
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    if bottom_at_zero:
        vertices[:, 2] += size[2] / 2.0
    return box_project(vertices, np.asarray(mesh.faces, dtype=np.int64), tile)


def quad(origin: np.ndarray, edge_u: np.ndarray, edge_v: np.ndarray, tile: float) -> Part:
    """Parallelogram ``origin + s·edge_u + t·edge_v`` (s, t ∈ [0, 1]), uv along its edges / tile.

    The face normal is edge_u × edge_v (rays hit both sides, so this only matters for export).
    """
    origin, edge_u, edge_v = (np.asarray(a, dtype=np.float64) for a in (origin, edge_u, edge_v))
    vertices = np.stack([origin, origin + edge_u, origin + edge_u + edge_v, origin + edge_v])
    lu, lv = np.linalg.norm(edge_u) / tile, np.linalg.norm(edge_v) / tile
    uv = np.array([[0.0, 0.0], [lu, 0.0], [lu, lv], [0.0, lv]])
    return Part(vertices, np.array([[0, 1, 2], [0, 2, 3]]), uv)


def disc_ground(radius: float, tile: float, rings: int = 16, segments: int = 48) -> Part:
    """Flat ground disc at z = 0, rings spaced quadratically (finer near the centre), uv = (x, y) / tile."""
    r = radius * (np.arange(1, rings + 1) / rings) ** 2
    angle = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    rr, aa = np.meshgrid(r, angle, indexing="ij")
    ring_pts = np.stack([rr * np.cos(aa), rr * np.sin(aa), np.zeros_like(rr)], axis=-1).reshape(-1, 3)
    vertices = np.vstack([[0.0, 0.0, 0.0], ring_pts])
    j = np.arange(segments)
    fan = np.stack([np.zeros(segments, dtype=np.int64), 1 + (j + 1) % segments, 1 + j], axis=1)
    i, j = np.meshgrid(np.arange(rings - 1), np.arange(segments), indexing="ij")
    a = 1 + i * segments + j
    b = 1 + i * segments + (j + 1) % segments
    quads = [np.stack([a, b, b + segments], -1).reshape(-1, 3), np.stack([a, b + segments, a + segments], -1)]
    faces = np.vstack([fan, quads[0], quads[1].reshape(-1, 3)])
    return Part(vertices, faces, vertices[:, :2] / tile)


def distance_to(part: Part, point: np.ndarray) -> float:
    """Smallest distance (metres) from ``point`` (3,) to the triangles of ``part`` (not just its vertices)."""
    triangles = part.vertices[part.faces]
    points = np.broadcast_to(np.asarray(point, dtype=np.float64), (len(triangles), 3))
    closest = trimesh.triangles.closest_point(triangles, points)
    return float(np.min(np.linalg.norm(closest - points, axis=1)))


def merge_parts(parts: list[Part]) -> Part:
    """One Part holding all of ``parts`` (faces re-indexed)."""
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    return Part(
        np.vstack([p.vertices for p in parts]),
        np.vstack([p.faces + o for p, o in zip(parts, offsets)]),
        np.vstack([p.uv for p in parts]),
    )


class MeshBuilder:
    """Accumulates textured parts and named objects, then freezes them into a :class:`World`."""

    def __init__(self) -> None:
        self._parts: list[tuple[Part, int, np.ndarray]] = []
        self._textures: list[np.ndarray] = []
        self._texture_ids: dict[str, int] = {}
        self._objects: list[SceneObject] = []
        self._n_faces = 0
        self._grouping = False

    def texture(self, key: str, image: np.ndarray) -> int:
        """Index of texture ``key``, registering ``image`` the first time the key is seen."""
        if key not in self._texture_ids:
            self._texture_ids[key] = len(self._textures)
            self._textures.append(np.asarray(image, dtype=np.float32))
        return self._texture_ids[key]

    @contextlib.contextmanager
    def object(self, kind: str) -> Iterator[None]:
        """Group every part added inside the ``with`` block into one :class:`SceneObject`."""
        start, self._grouping = self._n_faces, True
        try:
            yield
        finally:
            self._grouping = False
            self._close(kind, start)

    def add(
        self, part: Part, texture: int = -1, luminance: float | np.ndarray = 1.0, kind: str = "part"
    ) -> None:
        """Add ``part`` with texture index ``texture`` (−1: none) times ``luminance`` (scalar or (n,)).

        Outside an :meth:`object` block the part becomes an object of its own, named ``kind``.
        """
        lum = np.broadcast_to(np.asarray(luminance, dtype=np.float64), (len(part.vertices),))
        self._parts.append((part, texture, np.clip(lum, 0.0, 1.0)))
        start = self._n_faces
        self._n_faces += len(part.faces)
        if not self._grouping:
            self._close(kind, start)

    def _close(self, kind: str, start: int) -> None:
        """Record faces [start, now) as one object with their bounding box."""
        if self._n_faces == start:
            return
        verts = _vertices_of_faces(self._parts, start, self._n_faces)
        self._objects.append(SceneObject(kind, start, self._n_faces, verts.min(0), verts.max(0)))

    @property
    def n_faces(self) -> int:
        """Faces added so far."""
        return self._n_faces

    def build(
        self, name: str, sky_luminance: float, goal_position: np.ndarray, flight_box: np.ndarray
    ) -> World:
        """Freeze everything added into a World (float32 / int32 arrays)."""
        merged = merge_parts([p for p, _, _ in self._parts])
        face_texture = np.concatenate([np.full(len(p.faces), t, dtype=np.int32) for p, t, _ in self._parts])
        return World(
            name=name,
            vertices=merged.vertices.astype(np.float32),
            faces=merged.faces.astype(np.int32),
            vertex_luminance=np.concatenate([lum for _, _, lum in self._parts]).astype(np.float32),
            uv=merged.uv.astype(np.float32),
            face_texture=face_texture,
            textures=tuple(self._textures),
            sky_luminance=float(sky_luminance),
            goal_position=np.asarray(goal_position, dtype=np.float64),
            flight_box=np.asarray(flight_box, dtype=np.float64),
            objects=tuple(self._objects),
        )


def _vertices_of_faces(parts: list[tuple[Part, int, np.ndarray]], start: int, stop: int) -> np.ndarray:
    """(k, 3) vertices of the parts whose faces lie in [start, stop) (parts never straddle a boundary)."""
    out, seen = [], 0
    for part, _, _ in parts:
        if start <= seen < stop:
            out.append(part.vertices)
        seen += len(part.faces)
    return np.vstack(out)
