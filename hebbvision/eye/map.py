"""The eye map type: ommatidial directions (body frame +X front, +Y left, +Z up) with their geometry.

An `Eye` is immutable (`hebbvision.eye.registry` builds them: the registry, the eye files). Neighbours
come from the spherical Delaunay triangulation (long edges dropped), solid angles from clipped spherical
Voronoi cells, and the sparse ∇ and S = s × ∇ operators of MATH.md are built lazily and cached. A faulty
true eye (`hebbvision.eye.faults`) carries its photoreceptor faults (`SensorFaults`) and its nominal map.
"""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np
import torch
from scipy.spatial import cKDTree

from . import operators as ops

__all__ = ["FSEE_FWHM_FACTOR", "Eye", "EyeError", "SensorFaults", "make_eye", "same_direction"]


class EyeError(ValueError):
    """An eye that cannot be built (an unknown name, an eye file that is missing or malformed, directions
    that are not distinct unit vectors); the message names the file and line and what to do."""


FSEE_FWHM_FACTOR = 1.1
"""fsee: Gaussian acceptance FWHM Δρ = 1.1 × the mean interommatidial angle."""


@dataclasses.dataclass(frozen=True, eq=False)
class SensorFaults:
    """Per-ommatidium photoreceptor faults of a true eye (``hebbvision.eye.faults``), applied where the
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
    """(kind, level, seed) of each fault applied to the nominal map (``faults.apply_faults``)."""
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
    same = same_direction(d)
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


def same_direction(d: np.ndarray) -> tuple[int, int] | None:
    """Two rows of the unit directions ``d`` that point the same way (first, second), or None."""
    gap, nearest = cKDTree(d).query(d, k=2)
    if not np.any(gap[:, 1] < 1e-12):
        return None
    i = int(np.argmin(gap[:, 1]))
    other = sorted(set(nearest[i].tolist()) - {i}) or [i]  # a tie may list i itself second
    return min(i, other[0]), max(i, other[0])
