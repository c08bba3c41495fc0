"""Turn any mesh file trimesh can read (OBJ, PLY, GLB/glTF, STL, OFF, 3MF…) into a :class:`World`.

Luminance comes from, per geometry, in this order: a texture image (its ITU-R BT.709 luma, times the
glTF baseColorFactor when one is set; an OBJ's Kd is ignored when a map_Kd is present, since exporters
write arbitrary Kd values next to textures), vertex colours, face colours, or a plain material colour.
Units are taken as metres. Up is the format's own convention: +Y for glTF / GLB (the glTF 2.0
specification), +Z for every other format (most have none; Z-up is the world frame here). ``up_axis``
overrides it; a +Y-up file is turned upright by (x, y, z) -> (x, -z, y), as Blender's glTF importer does,
and the loader says on stderr which convention it used.
"""

from __future__ import annotations

import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from .world import World

__all__ = [
    "RENDER_RESOLUTION_M",
    "UP_AXES",
    "NoLuminanceError",
    "WorldLoadError",
    "format_up_axis",
    "load_world",
    "luma",
]

_LUMA = np.array([0.2126, 0.7152, 0.0722])  # ITU-R BT.709
RENDER_RESOLUTION_M = 1e-3
"""The coarsest float32 spacing of vertex coordinates accepted, m: the ray casters hold the mesh in
float32, which resolves 1 mm only within 16,384 m of the origin (a fly moves ~2 mm per 10 ms step)."""


UP_AXES = {
    "+Z": np.eye(3),
    "+Y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
}
"""Up axis of a file -> the rotation (3, 3) that takes its coordinates to the world frame (+Z up)."""
_FORMAT_UP = {".gltf": "+Y", ".glb": "+Y"}
"""File suffix -> the up axis its format specifies; the rest: +Z."""


def format_up_axis(path: str | Path) -> str:
    """The up axis a mesh file's format specifies: "+Y" for glTF / GLB, "+Z" otherwise."""
    return _FORMAT_UP.get(Path(path).suffix.lower(), "+Z")


class WorldLoadError(ValueError):
    """A mesh file could not be turned into a World (missing, unreadable, unsupported, or empty)."""


class NoLuminanceError(WorldLoadError):
    """The mesh loaded but carries no colours or textures to derive luminance from."""


def luma(rgb: np.ndarray) -> np.ndarray:
    """(..., ≥3) uint8 or 0–255 colours → (...) float64 BT.709 luminance in [0, 1] (alpha ignored)."""
    return np.asarray(rgb, dtype=np.float64)[..., :3] @ _LUMA / 255.0


@dataclass
class _Piece:
    """One geometry, transformed into the world frame, with its luminance source resolved."""

    vertices: np.ndarray  # (n, 3)
    faces: np.ndarray  # (m, 3)
    luminance: np.ndarray | None  # (n,) or None when the geometry has no colour
    uv: np.ndarray | None = None  # (n, 2)
    texture: np.ndarray | None = None  # (H, W) float32, rows bottom-up (world.py convention)


def _formats() -> str:
    return ", ".join(sorted(trimesh.available_formats()))


def _texture_piece(mesh: trimesh.Trimesh, vertices: np.ndarray) -> _Piece:
    """Piece from TextureVisuals: the material image as a luminance texture, or its flat colour."""
    visual = mesh.visual
    material = visual.material
    image = getattr(material, "baseColorTexture", None) or getattr(material, "image", None)
    factor = getattr(material, "baseColorFactor", None)
    scale = 1.0 if factor is None else float(luma(factor))
    if image is not None and visual.uv is not None and len(visual.uv) == len(vertices):
        rgb = np.asarray(image.convert("RGB"))
        # trimesh's uv has v = 0 at the image bottom; our texture rows grow with v, hence the flip
        texture = np.ascontiguousarray(luma(rgb)[::-1]).astype(np.float32)
        lum = np.full(len(vertices), scale)
        return _Piece(vertices, mesh.faces, lum, np.asarray(visual.uv, dtype=np.float64), texture)
    colour = getattr(material, "main_color", None)
    lum = None if colour is None else np.full(len(vertices), float(luma(colour)) if factor is None else scale)
    return _Piece(vertices, mesh.faces, lum)


def _colour_piece(mesh: trimesh.Trimesh, vertices: np.ndarray) -> _Piece:
    """Piece from ColorVisuals: vertex colours as they are; face colours by unsharing the vertices."""
    visual = mesh.visual
    kind = visual.kind
    if kind == "vertex":
        return _Piece(vertices, mesh.faces, luma(visual.vertex_colors))
    if kind == "face":
        flat = np.arange(3 * len(mesh.faces)).reshape(-1, 3)
        lum = np.repeat(luma(visual.face_colors), 3)
        return _Piece(vertices[mesh.faces].reshape(-1, 3), flat, lum)
    return _Piece(vertices, mesh.faces, None)


def _pieces(scene: trimesh.Scene) -> list[tuple[str, _Piece]]:
    """(geometry name, piece) for every triangle mesh instance in the scene graph, transforms applied."""
    out = []
    for node in scene.graph.nodes_geometry:
        transform, geometry_name = scene.graph[node]
        mesh = scene.geometry[geometry_name]
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            continue  # point clouds and paths have no surfaces to hit
        vertices = trimesh.transform_points(np.asarray(mesh.vertices, dtype=np.float64), transform)
        if isinstance(mesh.visual, trimesh.visual.TextureVisuals):
            piece = _texture_piece(mesh, vertices)
        else:
            piece = _colour_piece(mesh, vertices)
        out.append((str(geometry_name), piece))
    return out


def _read_scene(path: Path) -> trimesh.Scene:
    """trimesh.load with every failure turned into a WorldLoadError that names the file and the fix."""
    if not path.is_file():
        raise WorldLoadError(f"{path}: no such file. load_world reads these mesh formats: {_formats()}")
    try:
        # process=False: merging vertices would drop per-corner colours and uv seams, and keeps file order
        scene = trimesh.load(str(path), force="scene", process=False)
    except ModuleNotFoundError as error:  # trimesh imports a format's helpers only when a file needs them
        package = (error.name or str(error)).split(".")[0]
        raise WorldLoadError(
            f"{path}: reading it needs the Python package {package!r}, which trimesh uses for this "
            f"format but which is not installed: pip install {package.replace('_', '-')} (hebbvision's "
            "own install declares the packages of the formats it lists)"
        ) from error
    except Exception as error:  # trimesh raises many types for corrupt input; report them all the same way
        raise WorldLoadError(
            f"{path}: could not be loaded as a mesh ({type(error).__name__}: {error}). "
            f"Supported formats: {_formats()}"
        ) from error
    return scene


def _check_coordinates(path: Path, pieces: list[tuple[str, _Piece]]) -> None:
    """WorldLoadError for non-finite vertices (they would render as sky and make the goal image NaN) and
    for coordinates too far from the origin for the renderer's float32 (the same, from rounding)."""
    for name, piece in pieces:
        bad = ~np.isfinite(piece.vertices).all(axis=1)
        if bad.any():
            raise WorldLoadError(
                f"{path}: geometry {name!r} has {int(bad.sum())} vertices with NaN or infinite coordinates "
                f"(the first is vertex {int(np.argmax(bad))}): fix or remove them in the file"
            )
    reach = max(float(np.abs(piece.vertices).max()) for _, piece in pieces)
    spacing = float(np.spacing(np.float32(reach)))
    if spacing > RENDER_RESOLUTION_M:
        raise WorldLoadError(
            f"{path}: vertex coordinates reach {reach:.3g} m from the origin, where the renderer's float32 "
            f"resolves only {spacing:.3g} m (1 mm needs |x| < 16384 m): recentre the mesh near the origin, "
            "e.g. trimesh: mesh.apply_translation(-mesh.bounds.mean(axis=0)), and give goal positions in "
            "the recentred frame"
        )


def _resolve_luminance(path: Path, pieces: list[tuple[str, _Piece]], default: float | None) -> None:
    """Fill in pieces without colour with ``default``, or explain how to, and warn about flat worlds."""
    bare = [name for name, piece in pieces if piece.luminance is None]
    if bare and default is None:
        which = "the mesh" if len(bare) == len(pieces) else f"geometries {', '.join(bare)}"
        raise NoLuminanceError(
            f"{path}: {which} has no vertex colours, face colours or texture to derive luminance from. "
            "Add colours or a texture to the file, or pass default_luminance=0.5 to shade it uniformly."
        )
    for _, piece in pieces:
        if piece.luminance is None:
            piece.luminance = np.full(len(piece.vertices), float(default))
    all_lum = np.concatenate([p.luminance for _, p in pieces])
    if all(p.texture is None for _, p in pieces) and np.ptp(all_lum) == 0:
        warnings.warn(
            f"{path}: the world is uniformly shaded; a uniform mesh has no contrast for the eye to see.",
            stacklevel=3,
        )


def _assemble(pieces: list[_Piece]) -> dict[str, object]:
    """Concatenated World arrays; each textured piece gets its own texture index."""
    offsets = np.cumsum([0] + [len(p.vertices) for p in pieces[:-1]])
    textured = any(p.texture is not None for p in pieces)
    textures, face_texture = [], []
    for p in pieces:
        index = -1
        if p.texture is not None:
            index = len(textures)
            textures.append(p.texture)
        face_texture.append(np.full(len(p.faces), index, dtype=np.int32))
    uv = [p.uv if p.uv is not None else np.zeros((len(p.vertices), 2)) for p in pieces]
    return {
        "vertices": np.vstack([p.vertices for p in pieces]).astype(np.float32),
        "faces": np.vstack([p.faces + o for p, o in zip(pieces, offsets)]).astype(np.int32),
        "vertex_luminance": np.clip(np.concatenate([p.luminance for p in pieces]), 0, 1).astype(np.float32),
        "uv": np.vstack(uv).astype(np.float32) if textured else None,
        "face_texture": np.concatenate(face_texture) if textured else None,
        "textures": tuple(textures),
    }


def load_world(
    path: str | Path,
    sky_luminance: float = 0.9,
    goal_position: np.ndarray | None = None,
    flight_box: np.ndarray | None = None,
    default_luminance: float | None = None,
    name: str | None = None,
    up_axis: str | None = None,
) -> World:
    """A World from a mesh file (metres). All geometries are concatenated, transforms applied.

    up_axis: "+Z" or "+Y", the file's up direction; None: the format's (``format_up_axis``). A +Y-up
      file is rotated to the world's +Z up before anything else, so goal_position and flight_box are in
      the upright world frame. The axis used is printed on stderr.

    goal_position: (3,) defaults to the centre of the mesh's bounding box (override it for meshes whose
      centre is inside an object). flight_box: (2, 3) defaults to the goal ± a quarter of the bounding
      box extent (the central half of the box when the goal is the centre).
    default_luminance: uniform luminance for geometries without colours or texture (e.g. a bare STL);
      without it such a file raises NoLuminanceError.
    Raises WorldLoadError (a ValueError) for a missing, unreadable or empty file, non-finite vertices and
    coordinates too far from the origin for float32 rendering (``RENDER_RESOLUTION_M``).
    """
    path = Path(path)
    if up_axis is not None and up_axis.upper() not in UP_AXES:
        raise WorldLoadError(f"{path}: up_axis {up_axis!r} is not one of {', '.join(UP_AXES)}")
    up = format_up_axis(path) if up_axis is None else up_axis.upper()
    pieces = _pieces(_read_scene(path))
    for _, piece in pieces:
        piece.vertices = piece.vertices @ UP_AXES[up].T
    if not pieces:
        raise WorldLoadError(f"{path}: loaded, but contains no triangles (only points, lines or nothing)")
    _check_coordinates(path, pieces)
    _resolve_luminance(path, pieces, default_luminance)
    arrays = _assemble([p for _, p in pieces])
    vertices = arrays["vertices"]
    lo, hi = vertices.min(axis=0).astype(np.float64), vertices.max(axis=0).astype(np.float64)
    goal = (lo + hi) / 2.0 if goal_position is None else np.asarray(goal_position, dtype=np.float64)
    if flight_box is None:
        flight_box = np.stack([goal - 0.25 * (hi - lo), goal + 0.25 * (hi - lo)])
    why = "given" if up_axis is not None else f"the {path.suffix or 'file'} convention"
    print(f"load_world: {path}: {up} up ({why}; world.up_axis overrides it)", file=sys.stderr)
    return World(
        name=name or path.stem,
        sky_luminance=float(sky_luminance),
        goal_position=goal,
        flight_box=np.asarray(flight_box, dtype=np.float64),
        **arrays,
    )
