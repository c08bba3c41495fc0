"""Eye maps: ommatidial directions (body frame +X front, +Y left, +Z up) with their geometry.

An `Eye` is immutable; `get_eye(name, **kwargs)` builds one from the registry. Neighbours come from
the spherical Delaunay triangulation (long edges dropped), solid angles from clipped spherical Voronoi
cells, and the sparse ∇ and S = s × ∇ operators of MATH.md are built lazily and cached.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.resources
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
import trimesh
from scipy.spatial import Delaunay, cKDTree

from . import eye_operators as ops
from .config import EyeConfig

__all__ = [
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

class EyeError(ValueError):
    """An eye that cannot be built (an unknown name, an eye file that is missing or malformed, directions
    that are not distinct unit vectors); the message names the file and line and what to do."""


FSEE_FWHM_FACTOR = 1.1
"""fsee: Gaussian acceptance FWHM Δρ = 1.1 × the mean interommatidial angle."""


@dataclasses.dataclass(frozen=True, eq=False)
class SensorFaults:
    """Per-ommatidium photoreceptor faults of a true eye (``hebbvision.eye_faults``), applied where the
    photoreceptor output is formed: ``y -> gain y + offset``, then ``stuck_value`` where ``stuck``."""

    gain: torch.Tensor
    """(n,) float64 multiplicative gain (vignetting; 1 = none)."""
    offset: torch.Tensor
    """(n,) float64 additive offset, luminance (fixed-pattern noise; 0 = none)."""
    stuck: torch.Tensor
    """(n,) bool: the ommatidium reports ``stuck_value`` whatever it sees (dead: 0)."""
    stuck_value: torch.Tensor
    """(n,) float64 the constant a stuck ommatidium reports."""

    def apply(self, y: torch.Tensor) -> torch.Tensor:
        """(..., n) luminance -> what the faulty photoreceptors make of it, in y's dtype and device."""
        gain, offset = self.gain.to(y), self.offset.to(y)
        out = y * gain + offset
        return torch.where(self.stuck.to(y.device), self.stuck_value.to(y), out)

    def select(self, index: torch.Tensor) -> SensorFaults:
        """The faults of the ommatidia ``index`` (n,) in that order (a permuted eye)."""
        return SensorFaults(*(t[index.to(t.device)] for t in self.tensors()))

    def tensors(self) -> tuple[torch.Tensor, ...]:
        return self.gain, self.offset, self.stuck, self.stuck_value

    def to(self, device=None, dtype=None) -> SensorFaults:
        gain, offset, stuck, value = self.tensors()
        return SensorFaults(
            gain.to(device, dtype), offset.to(device, dtype), stuck.to(device), value.to(device, dtype)
        )


@dataclasses.dataclass(frozen=True, eq=False)
class Eye:
    """An eye map; every per-ommatidium tensor shares the same order (see `permutation`)."""

    name: str
    directions: torch.Tensor
    """(n, 3) float64 unit viewing directions, body frame."""
    solid_angles: torch.Tensor
    """(n,) float64 steradians: Voronoi cells clipped to the covered region (sum = covered area)."""
    neighbors: torch.Tensor
    """(2, E) int64 directed edges i -> j, symmetric, sorted by (i, j)."""
    acceptance_fwhm: torch.Tensor
    """(n,) float64 radians, full width at half maximum of the Gaussian acceptance."""
    permutation: torch.Tensor | None = None
    """(n,) int64 for a permuted copy: new[i] = original[permutation[i]]; None for the original order."""
    sensor: SensorFaults | None = None
    """Photoreceptor faults (gain, offset, dead or stuck ommatidia) of a faulty true eye; None: none."""
    faults: tuple[tuple[str, float, int], ...] = ()
    """(kind, level, seed) of each fault applied to the nominal map (``eye_faults.apply_faults``)."""
    nominal: Eye | None = None
    """A faulty true eye's nominal map (what an uncalibrated engineer believes the eye is); None for an
    eye without faults, which is its own nominal map."""
    _cache: dict = dataclasses.field(default_factory=dict, init=False, repr=False)

    @property
    def n(self) -> int:
        """Number of ommatidia."""
        return self.directions.shape[0]

    def identity(self) -> str:
        """sha256 hex of n and the float64 direction bytes in order: "which eye map, in which order".

        Computed from the directions as stored, so a float32 copy (`to(dtype=...)`) has its own identity.
        """
        digest = hashlib.sha256(str(self.n).encode())
        digest.update(_bytes(self.directions))
        if self.faults:  # the faults change what the eye reports, not only where it looks
            digest.update(repr(self.faults).encode())
            digest.update(_bytes(self.acceptance_fwhm))
            for t in self.sensor.tensors() if self.sensor is not None else ():
                digest.update(_bytes(t))
        return digest.hexdigest()

    def nominal_identity(self) -> str:
        """The identity of the nominal map (this eye's own for an eye without faults)."""
        return (self.nominal or self).identity()

    def nominal_map(self) -> Eye:
        """The nominal map: what the known-geometry laws of an uncalibrated engineer are built from."""
        return self.nominal or self

    def identity_set(self) -> str:
        """sha256 hex of the directions sorted lexicographically: the same for every ordering."""
        d = self.directions.detach().to("cpu", torch.float64).numpy()
        d = d[np.lexsort(d.T[::-1])]
        return hashlib.sha256(str(self.n).encode() + np.ascontiguousarray(d).tobytes()).hexdigest()

    def permuted(self, seed: int) -> Eye:
        """The same ommatidia in a seeded random order (an uncalibrated eye); operators follow (P ∇ Pᵀ)."""
        perm = torch.randperm(self.n, generator=torch.Generator().manual_seed(seed))
        inverse = torch.empty_like(perm)
        inverse[perm] = torch.arange(self.n)
        edges = inverse[self.neighbors.cpu()].numpy()
        edges = edges[:, np.lexsort((edges[1], edges[0]))]
        composed = perm if self.permutation is None else self.permutation.cpu()[perm]
        device = self.directions.device
        return Eye(
            name=self.name,
            directions=self.directions[perm.to(device)],
            solid_angles=self.solid_angles[perm.to(device)],
            neighbors=torch.from_numpy(edges).to(device),
            acceptance_fwhm=self.acceptance_fwhm[perm.to(device)],
            permutation=composed.to(device),
            sensor=None if self.sensor is None else self.sensor.select(perm),
            faults=self.faults,
            nominal=None if self.nominal is None else self.nominal.permuted(seed),  # the same order
        )

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> Eye:
        """A copy on `device`, float fields cast to `dtype`; operators are rebuilt (cached) on demand."""

        def move(t: torch.Tensor | None, cast: bool) -> torch.Tensor | None:
            if t is None:
                return None
            return t.to(device=device, dtype=dtype if cast else None)

        return dataclasses.replace(
            self,
            directions=move(self.directions, True),
            solid_angles=move(self.solid_angles, True),
            neighbors=move(self.neighbors, False),
            acceptance_fwhm=move(self.acceptance_fwhm, True),
            permutation=move(self.permutation, False),
            sensor=None if self.sensor is None else self.sensor.to(device, dtype),
            nominal=None if self.nominal is None else self.nominal.to(device, dtype),
        )

    def neighbor_angles(self) -> torch.Tensor:
        """(n,) mean angle (radians) from each ommatidium to its neighbours."""
        d = self.directions.detach().cpu().double().numpy()
        return torch.from_numpy(ops.mean_neighbor_angles(d, self.neighbors.cpu().numpy()))

    def _coefficients(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if "coef" not in self._cache:
            d = self.directions.detach().cpu().double().numpy()
            self._cache["coef"] = ops.gradient_coefficients(d, self.neighbors.cpu().numpy())
        return self._cache["coef"]

    def _operator(self, key: str) -> torch.Tensor:
        if key not in self._cache:
            rows, cols, values = self._coefficients()
            if key == "rot":
                # (Sy)_i = s_i × Σ_u ∇_iu y_u = Σ_u (s_i × ∇_iu) y_u: cross each coefficient vector.
                values = np.cross(self.directions.detach().cpu().double().numpy()[rows], values)
            op = ops.sparse_operator(rows, cols, values, self.n)
            self._cache[key] = op.to(device=self.directions.device, dtype=self.directions.dtype)
        return self._cache[key]

    def gradient_operator(self) -> torch.Tensor:
        """(3, n, n) sparse COO ∇: (∇y)_i = Σ_u ∇[:, i, u] y_u, tangent to the sphere at s_i."""
        return self._operator("grad")

    def rotation_operator(self) -> torch.Tensor:
        """(3, n, n) sparse COO S = s × ∇: (Sy)_i = s_i × (∇y)_i."""
        return self._operator("rot")

    def _flat(self, key: str, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
        cache_key = (key, dtype, str(device))
        if cache_key not in self._cache:
            flat = ops.flatten_operator(self._operator(key).cpu())
            self._cache[cache_key] = flat.to(device=device, dtype=dtype)
        return self._cache[cache_key]

    def gradient(self, y: torch.Tensor) -> torch.Tensor:
        """(..., n, 3) ∇y for images y (..., n), in y's dtype and device."""
        return ops.apply_operator(self._flat("grad", y.dtype, y.device), y)

    def rotation(self, y: torch.Tensor) -> torch.Tensor:
        """(..., n, 3) Sy = s × ∇y for images y (..., n), in y's dtype and device."""
        return ops.apply_operator(self._flat("rot", y.dtype, y.device), y)


def _bytes(t: torch.Tensor) -> bytes:
    """The float64 (bool: uint8) bytes of a tensor on the CPU: what identities hash."""
    t = t.detach().cpu()
    t = t.to(torch.uint8) if t.dtype == torch.bool else t.to(torch.float64)
    return t.contiguous().numpy().tobytes()


def make_eye(
    name: str,
    directions: np.ndarray,
    acceptance_fwhm: np.ndarray | None = None,
    neighbors: np.ndarray | None = None,
    solid_angles: np.ndarray | None = None,
) -> Eye:
    """An Eye from (n, 3) directions (normalised here); missing geometry is derived as documented above.

    Defaults: Delaunay neighbours with long edges dropped; FWHM = 1.1 × mean neighbour angle (fsee);
    solid angles = Voronoi cells clipped to a cap of 1.5 × the local mean neighbour angle.
    """
    d = np.asarray(directions, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 3 or len(d) < 4:
        raise EyeError(f"eye {name!r}: need (n >= 4, 3) directions, got shape {d.shape}")
    if not np.all(np.isfinite(d)):
        raise EyeError(f"eye {name!r}: non-finite direction at row {int(np.argmin(np.isfinite(d).all(1)))}")
    norms = np.linalg.norm(d, axis=1, keepdims=True)
    if np.any(norms < 1e-12):
        raise EyeError(f"eye {name!r}: zero-length direction at row {int(np.argmin(norms))}")
    d = d / norms
    same = _same_direction(d)
    if same is not None:
        raise EyeError(f"eye {name!r}: rows {same[0]} and {same[1]} are the same direction")
    edges = ops.delaunay_edges(d) if neighbors is None else np.asarray(neighbors, dtype=np.int64)
    spacing = ops.mean_neighbor_angles(d, edges)
    if acceptance_fwhm is None:
        acceptance_fwhm = FSEE_FWHM_FACTOR * spacing
    if solid_angles is None:
        solid_angles = ops.clipped_voronoi_areas(d, ops.CELL_CLIP_RATIO * spacing)
    return Eye(
        name=name,
        directions=torch.from_numpy(d),
        solid_angles=torch.as_tensor(solid_angles, dtype=torch.float64),
        neighbors=torch.from_numpy(np.ascontiguousarray(edges)),
        acceptance_fwhm=torch.as_tensor(acceptance_fwhm, dtype=torch.float64),
    )


def _same_direction(d: np.ndarray) -> tuple[int, int] | None:
    """Two rows of the unit directions ``d`` that point the same way (first, second), or None."""
    gap, nearest = cKDTree(d).query(d, k=2)
    if not np.any(gap[:, 1] < 1e-12):
        return None
    i = int(np.argmin(gap[:, 1]))
    other = sorted(set(nearest[i].tolist()) - {i}) or [i]  # a tie may list i itself second
    return min(i, other[0]), max(i, other[0])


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
    without faults (``hebbvision.eye_faults.eye_from_config`` applies both)."""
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
    e1, e2 = ops.tangent_basis(d)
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
    same = _same_direction(d / norms[:, None])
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
