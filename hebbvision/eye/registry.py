"""Eye maps: the registry of ommatidial direction maps (body frame +X front, +Y left, +Z up) and the eye
files (CSV, CompoundRay).

`get_eye(name, **kwargs)` builds an immutable `Eye` (``map.py``: its geometry, neighbours, solid
angles and the lazily built ∇ and S operators) from the registry.
"""

from __future__ import annotations

import importlib.resources
from collections.abc import Callable
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import Delaunay

from ..config import EyeConfig
from . import operators as ops
from .map import FSEE_FWHM_FACTOR, Eye, EyeError, SensorFaults, make_eye, same_direction
from .sphere import tangent_basis

__all__ = [
    "FSEE_FWHM_FACTOR",
    "Eye",
    "EyeError",
    "SensorFaults",
    "available_eyes",
    "get_eye",
    "make_eye",
    "map_from_config",
    "register_eye",
    "write_compoundray",
]

_REGISTRY: dict[str, Callable[..., Eye]] = {}


def register_eye(name: str) -> Callable[[Callable[..., Eye]], Callable[..., Eye]]:
    """Decorator: register an eye factory under `name` for `get_eye`."""

    def decorate(factory: Callable[..., Eye]) -> Callable[..., Eye]:
        _REGISTRY[name] = factory
        return factory

    return decorate


def available_eyes() -> list[str]:
    """Sorted names accepted by `get_eye`."""
    return sorted(_REGISTRY)


def get_eye(name: str, **kwargs) -> Eye:
    """An Eye from the registry, e.g. get_eye("buchner71") or get_eye("icosphere", subdivisions=3)."""
    if name not in _REGISTRY:
        raise EyeError(f"unknown eye {name!r}; available: {', '.join(available_eyes())}")
    return _REGISTRY[name](**kwargs)


def map_from_config(eye: EyeConfig) -> Eye:
    """The registered eye map of an ``eye`` config section with its options, in its own order and
    without faults (``hebbvision.eye.faults.eye_from_config`` applies both)."""
    options = {
        "icosphere": {"subdivisions": eye.subdivisions},
        "fibonacci": {"n": eye.n},
        "pinhole": {"width": eye.width, "height": eye.height, "fov_deg": eye.fov_deg},
        "csv": {"path": eye.path},
        "compoundray": {"path": eye.path},
        "irregular": {"n": eye.n, "seed": eye.map_seed},
    }.get(eye.name, {})
    return get_eye(eye.name, **options)


# ---------------------------------------------------------------------------------------------------
# Registry entries
# ---------------------------------------------------------------------------------------------------
_DATA = "data/receptor_directions_buchner71.csv"
_DATA_STEREO = "data/buchner71_stereographic_xy_left_eye.csv"


def _data_text(relative: str) -> str:
    return importlib.resources.files("hebbvision").joinpath(relative).read_text()


def _fsee_acceptance(left_eye: np.ndarray) -> np.ndarray:
    """(699,) fsee's Δρ for the left eye: 1.1 × mean angle to planar Delaunay neighbours in the
    stereographic plane of the raw digitisation, all edges kept (as fsee's precompute does)."""
    xy = np.loadtxt(_data_text(_DATA_STEREO).splitlines(), delimiter=",", comments="#")
    simplices = Delaunay(xy).simplices
    pairs = np.concatenate([simplices[:, [0, 1]], simplices[:, [1, 2]], simplices[:, [2, 0]]])
    edges = ops.symmetric_edges(pairs)
    return FSEE_FWHM_FACTOR * ops.mean_neighbor_angles(left_eye, edges)


@register_eye("buchner71")
def buchner71() -> Eye:
    """Drosophila, both eyes, 1,398 ommatidia (Buchner 1971 via fsee; see data/PROVENANCE.md).

    Neighbours span both eyes (the midline overlap joins them); the acceptance FWHM follows fsee exactly
    (per eye, stereographic Delaunay, mean 6.54°), mirrored to the right eye.
    """
    d = np.loadtxt(_data_text(_DATA).splitlines(), delimiter=",")
    left = _fsee_acceptance(d[:699])
    return make_eye("buchner71", d, acceptance_fwhm=np.concatenate([left, left]))


@register_eye("icosphere")
def icosphere(subdivisions: int = 3) -> Eye:
    """Vertices of trimesh's icosphere: 12, 42, 162, 642, 2562, ... near-uniform directions."""
    return make_eye(f"icosphere{subdivisions}", trimesh.creation.icosphere(subdivisions).vertices)


@register_eye("fibonacci")
def fibonacci(n: int = 1398) -> Eye:
    """n near-uniform directions on a golden-angle (Fibonacci) spiral."""
    return make_eye(f"fibonacci{n}", ops.fibonacci_sphere(n))


@register_eye("irregular")
def irregular(n: int = 300, seed: int = 0, squeeze: float = 0.5) -> Eye:
    """n irregular directions, denser in front: a Fibonacci spiral whose polar angle from +X is warped to
    theta - squeeze sin(theta) (about 9x the density in front as behind for squeeze 0.5) and jittered by
    0.3 of the local spacing (seeded); the FWHM follows the local spacing (fsee's 1.1x)."""
    d = ops.fibonacci_sphere(n)[:, [2, 0, 1]]  # the spiral's pole on +X
    theta = np.arccos(np.clip(d[:, 0], -1.0, 1.0))
    warped = theta - squeeze * np.sin(theta)
    side = d[:, 1:] / np.maximum(np.linalg.norm(d[:, 1:], axis=1, keepdims=True), 1e-12)
    d = np.concatenate([np.cos(warped)[:, None], np.sin(warped)[:, None] * side], axis=1)
    spacing = ops.mean_neighbor_angles(d, ops.delaunay_edges(d))
    e1, e2 = tangent_basis(d)
    offsets = np.random.default_rng(seed).normal(size=(n, 2)) * 0.3 * spacing[:, None]
    d = d + offsets[:, :1] * e1 + offsets[:, 1:] * e2
    return make_eye(f"irregular{n}", d / np.linalg.norm(d, axis=1, keepdims=True))


def write_compoundray(eye: Eye, path: str | Path) -> Path:
    """Write ``eye`` as a CompoundRay ``.eye`` file (position 0, direction, acceptance FWHM in radians,
    focal offset 0; one ommatidium per line), the format ``compoundray_eye`` reads."""
    d = eye.directions.detach().cpu().double().numpy()
    fwhm = eye.acceptance_fwhm.detach().cpu().double().numpy()
    lines = [f"0 0 0 {x:.12g} {y:.12g} {z:.12g} {a:.12g} 0" for (x, y, z), a in zip(d, fwhm)]
    Path(path).write_text("\n".join(lines) + "\n")
    return Path(path)


def _rectangle_solid_angle(f: float, y0, y1, z0, z1):
    """Solid angle of the plane rectangle [y0, y1] × [z0, z1] at distance f (exact, elementwise)."""

    def corner(y, z):
        return np.arctan(y * z / (f * np.sqrt(f * f + y * y + z * z)))

    return corner(y1, z1) - corner(y0, z1) - corner(y1, z0) + corner(y0, z0)


@register_eye("pinhole")
def pinhole(width: int = 64, height: int = 48, fov_deg: float = 90.0) -> Eye:
    """An ordinary camera looking along +X; image +Y left, +Z up; row-major, row 0 at the top.

    Pixel centres on the image plane x = f (pixel units); 4-connected grid neighbours; exact pixel
    solid angles. `fov_deg` is the horizontal field of view.
    """
    if not 0.0 < fov_deg < 180.0:
        raise EyeError(f"pinhole: fov_deg must be in (0, 180), got {fov_deg}")
    f = (width / 2.0) / np.tan(np.radians(fov_deg) / 2.0)
    rows, cols = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    y = width / 2.0 - (cols + 0.5)  # column 0 is the leftmost, i.e. the largest +Y
    z = height / 2.0 - (rows + 0.5)
    d = np.stack([np.full(y.shape, f), y, z], axis=-1).reshape(-1, 3)
    index = np.arange(width * height).reshape(height, width)
    pairs = np.concatenate(
        [
            np.stack([index[:, :-1].ravel(), index[:, 1:].ravel()], axis=1),
            np.stack([index[:-1, :].ravel(), index[1:, :].ravel()], axis=1),
        ]
    )
    omega = _rectangle_solid_angle(f, y - 0.5, y + 0.5, z - 0.5, z + 0.5).ravel()
    return make_eye(f"pinhole{width}x{height}", d, neighbors=ops.symmetric_edges(pairs), solid_angles=omega)


def _parse_rows(path: str | Path, kind: str, columns: str, allow_header: bool) -> tuple[np.ndarray, list]:
    """(n, len(columns.split())) floats from a text file split on commas/whitespace, and each row's line
    number; ``columns`` names them for the messages."""
    width = len(columns.split())
    try:
        lines = Path(path).read_text().splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise EyeError(f"{kind} eye file {path}: cannot be read ({err}): check eye.path") from None
    rows, numbers = [], []
    for number, line in enumerate(lines, start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        fields = text.replace(",", " ").split()
        try:
            values = [float(v) for v in fields]
        except ValueError:
            if allow_header and not rows and number == _first_content_line(lines):
                continue  # a header row such as "x,y,z"
            raise EyeError(f"{kind} eye file {path}: line {number}: not numbers: {line!r}") from None
        if len(values) != width or not np.all(np.isfinite(values)):
            raise EyeError(
                f"{kind} eye file {path}: line {number}: expected {width} finite numbers ({columns}), got "
                f"{line!r}: fix or remove that line"
            )
        rows.append(values)
        numbers.append(number)
    if not rows:
        raise EyeError(f"{kind} eye file {path}: no data rows (one ommatidium per line: {columns})")
    return np.asarray(rows, dtype=np.float64), numbers


def _first_content_line(lines: list[str]) -> int:
    return next(i for i, line in enumerate(lines, start=1) if line.split("#", 1)[0].strip())


def _check_rows(bad: np.ndarray, numbers: list, kind: str, path, what: str) -> None:
    if np.any(bad):
        raise EyeError(f"{kind} eye file {path}: line {numbers[int(np.argmax(bad))]}: {what}")


def _directions_from_file(d: np.ndarray, numbers: list, kind: str, path) -> np.ndarray:
    """The rows' directions, refused by line when zero-length or repeated."""
    norms = np.linalg.norm(d, axis=1)
    _check_rows(norms < 1e-12, numbers, kind, path, "zero-length direction: fix or remove that line")
    same = same_direction(d / norms[:, None])
    if same is not None:
        first, second = (numbers[i] for i in same)
        raise EyeError(
            f"{kind} eye file {path}: lines {first} and {second} are the same direction: remove one of them"
        )
    if len(d) < 4:
        raise EyeError(f"{kind} eye file {path}: {len(d)} directions; an eye needs at least 4")
    return d


@register_eye("csv")
def csv_eye(path: str | Path) -> Eye:
    """Directions x,y,z one per line (optional header, '#' comments), body frame; normalised."""
    d, numbers = _parse_rows(path, "csv", "x y z", allow_header=True)
    return make_eye(Path(path).stem, _directions_from_file(d, numbers, "csv", path))


@register_eye("compoundray")
def compoundray_eye(path: str | Path) -> Eye:
    """CompoundRay `.eye` file: per row position xyz, direction xyz, acceptance angle (rad), focal offset.

    Positions and focal offsets are not used (ommatidia are treated as co-located, far scenes); the
    acceptance angle is used as the FWHM. Directions are taken as given in the body frame.
    """
    columns = "x y z dx dy dz acceptance_angle focal_offset"
    rows, numbers = _parse_rows(path, "compoundray", columns, allow_header=False)
    _check_rows(rows[:, 6] <= 0, numbers, "compoundray", path, "acceptance angle must be > 0")
    directions = _directions_from_file(rows[:, 3:6], numbers, "compoundray", path)
    return make_eye(Path(path).stem, directions, acceptance_fwhm=rows[:, 6])
