"""Geometry behind an eye map: neighbours, solid angles and the sparse ∇ / S operators (MATH.md).

Everything here is plain numpy/scipy on float64 and runs once per eye; `hebbvision.eye.registry` wraps the
results in torch tensors. Angles are in radians, directions are unit vectors in the body frame.
"""

from __future__ import annotations

import warnings

import numpy as np
import torch
from scipy.spatial import ConvexHull, SphericalVoronoi, cKDTree

from .sphere import log_map, tangent_basis

__all__ = [
    "apply_operator",
    "clipped_voronoi_areas",
    "delaunay_edges",
    "edge_angles",
    "fibonacci_sphere",
    "flatten_operator",
    "gradient_coefficients",
    "mean_neighbor_angles",
    "sparse_operator",
]

MAX_EDGE_RATIO = 2.5
"""Delaunay edges longer than this times the median edge are dropped (blind spots, camera borders)."""

CELL_CLIP_RATIO = 1.5
"""A solid-angle cell is clipped to a cap of this many local mean neighbour angles around its axis."""

QUADRATURE_POINTS = 200_000
"""Fibonacci quadrature size used to measure how much of each Voronoi cell survives the clip."""


def fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) near-uniform unit directions (golden-angle spiral, equal-area z bands)."""
    k = np.arange(n, dtype=np.float64) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (3.0 - np.sqrt(5.0)) * k
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def edge_angles(directions: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(E,) great-circle angle of each edge; `edges` is (2, E) or (E, 2) int indices."""
    i, j = edges if edges.shape[0] == 2 else edges.T
    a, b = directions[i], directions[j]
    # atan2 of |a×b| and a·b stays accurate for tiny and for near-antipodal angles, unlike arccos.
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, axis=1))


def symmetric_edges(pairs: np.ndarray) -> np.ndarray:
    """(2, 2E) directed i->j edges, both directions, sorted by (i, j), from (E, 2) undirected pairs."""
    pairs = np.unique(np.sort(pairs, axis=1), axis=0)
    both = np.concatenate([pairs, pairs[:, ::-1]], axis=0)
    order = np.lexsort((both[:, 1], both[:, 0]))
    return np.ascontiguousarray(both[order].T).astype(np.int64)


def delaunay_edges(directions: np.ndarray, max_ratio: float = MAX_EDGE_RATIO) -> np.ndarray:
    """(2, E) symmetric directed edges of the spherical Delaunay triangulation, long edges dropped.

    The convex hull of unit vectors is the spherical Delaunay triangulation. Where the directions leave
    a hole (the blind spot behind a fly), the hull still spans it with long edges; dropping edges longer
    than `max_ratio` × the median edge keeps far-apart ommatidia from being treated as neighbours.
    """
    simplices = ConvexHull(directions).simplices
    pairs = np.concatenate([simplices[:, [0, 1]], simplices[:, [1, 2]], simplices[:, [2, 0]]])
    pairs = np.unique(np.sort(pairs, axis=1), axis=0)
    angles = edge_angles(directions, pairs)
    return symmetric_edges(pairs[angles <= max_ratio * np.median(angles)])


def mean_neighbor_angles(directions: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(n,) mean angle from each ommatidium to its neighbours; the global mean where it has none."""
    n = len(directions)
    angles = edge_angles(directions, edges)
    total = np.bincount(edges[0], weights=angles, minlength=n)
    count = np.bincount(edges[0], minlength=n)
    fallback = angles.mean() if len(angles) else np.pi
    return np.where(count > 0, total / np.maximum(count, 1), fallback)


def clipped_voronoi_areas(
    directions: np.ndarray, r_max: np.ndarray, quadrature_points: int = QUADRATURE_POINTS
) -> np.ndarray:
    """(n,) steradians: spherical Voronoi cell of each axis, clipped to the cap of radius r_max[i].

    Exact `SphericalVoronoi` areas are multiplied by the fraction of a fixed Fibonacci quadrature of
    the sphere that falls in the cell *and* within r_max of its axis. Interior cells lie wholly inside
    their cap, so they keep their exact area (full spheres sum to 4π to round-off); a cell bordering a
    blind spot keeps only the part the ommatidium plausibly covers instead of swallowing the hole.
    Falls back to pure quadrature counts if scipy rejects the point set (e.g. a half-space of points).
    """
    quad = fibonacci_sphere(quadrature_points)
    dist, owner = cKDTree(directions).query(quad)
    n = len(directions)
    # Chord length -> angle, so the cap test is in radians like r_max.
    inside = 2.0 * np.arcsin(np.clip(dist / 2.0, 0.0, 1.0)) <= r_max[owner]
    kept = np.bincount(owner[inside], minlength=n).astype(np.float64)
    total = np.bincount(owner, minlength=n).astype(np.float64)
    try:
        exact = SphericalVoronoi(directions, radius=1.0, threshold=1e-8).calculate_areas()
    except (ValueError, RuntimeError):
        return kept * (4.0 * np.pi / quadrature_points)
    fraction = np.where(total > 0, kept / np.maximum(total, 1.0), 1.0)
    return exact * fraction


def _second_ring(edges: np.ndarray, n: int, min_neighbors: int) -> np.ndarray:
    """(2, E') the edges plus neighbours-of-neighbours for nodes with fewer than `min_neighbors`."""
    count = np.bincount(edges[0], minlength=n)
    sparse_nodes = np.flatnonzero(count < min_neighbors)
    if len(sparse_nodes) == 0:
        return edges
    adjacency = np.split(edges[1], np.cumsum(count)[:-1])  # edges are sorted by source node
    extra = []
    for i in sparse_nodes:
        ring = set(np.concatenate([adjacency[j] for j in adjacency[i]] + [adjacency[i]]).tolist())
        ring.discard(int(i))
        extra.extend((int(i), j) for j in sorted(ring))
    extra = np.asarray(extra, dtype=np.int64).reshape(-1, 2).T
    keep = ~np.isin(edges[0], sparse_nodes)
    merged = np.concatenate([edges[:, keep], extra], axis=1)
    order = np.lexsort((merged[1], merged[0]))
    return merged[:, order]


def gradient_coefficients(
    directions: np.ndarray, edges: np.ndarray, min_neighbors: int = 3
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows, cols (nnz,) and (nnz, 3) values of ∇: (∇y)_i = Σ_j values · y_j, tangent at s_i.

    Local least squares in the tangent plane: with t_ij = log map of s_j at s_i, expressed as u_ij in a
    2D orthonormal basis, fit y_j − y_i ≈ g·u_ij over the neighbours j (unweighted; a node with fewer
    than `min_neighbors` neighbours also uses its second ring). g = N⁻¹ Σ_j u_ij (y_j − y_i) with
    N = Σ_j u_ij u_ijᵀ (pseudo-inverse, so a degenerate stencil gives the minimum-norm gradient
    instead of a blow-up). The diagonal is minus the row sum, so constants map to exactly zero.
    """
    n = len(directions)
    edges = _second_ring(edges, n, min_neighbors)
    i, j = edges
    e1, e2 = tangent_basis(directions)
    t = log_map(directions[i], directions[j])
    u = np.stack([np.sum(t * e1[i], axis=1), np.sum(t * e2[i], axis=1)], axis=1)  # (E, 2)
    normal = np.zeros((n, 2, 2))
    np.add.at(normal, i, u[:, :, None] * u[:, None, :])
    coef2 = np.einsum("eab,eb->ea", np.linalg.pinv(normal, rcond=1e-10)[i], u)  # (E, 2)
    coef3 = coef2[:, :1] * e1[i] + coef2[:, 1:] * e2[i]  # (E, 3) back to R³, still tangent at s_i
    diag = np.zeros((n, 3))
    np.add.at(diag, i, -coef3)
    rows = np.concatenate([i, np.arange(n)])
    cols = np.concatenate([j, np.arange(n)])
    return rows, cols, np.concatenate([coef3, diag], axis=0)


def sparse_operator(rows: np.ndarray, cols: np.ndarray, values: np.ndarray, n: int) -> torch.Tensor:
    """(3, n, n) sparse COO float64 operator from (nnz,) rows/cols and (nnz, 3) per-axis values."""
    k = np.repeat(np.arange(3), len(rows))
    indices = np.stack([k, np.tile(rows, 3), np.tile(cols, 3)])
    values = torch.from_numpy(np.ascontiguousarray(values.T).ravel())
    op = torch.sparse_coo_tensor(torch.from_numpy(indices), values, (3, n, n), check_invariants=True)
    return op.coalesce()


def flatten_operator(op: torch.Tensor) -> torch.Tensor:
    """(3n, n) sparse CSR form of a (3, n, n) COO operator, row k·n + i = component k at ommatidium i."""
    three, n, _ = op.shape
    idx = op.indices()
    flat_idx = torch.stack([idx[0] * n + idx[1], idx[2]])
    flat = torch.sparse_coo_tensor(flat_idx, op.values(), (three * n, n), check_invariants=True)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
        # CSR: the fastest sparse × dense product on both CPU and CUDA.
        return flat.coalesce().to_sparse_csr()


def apply_operator(op: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """(..., n, 3) operator applied to images y (..., n); `op` is (3, n, n) COO or its (3n, n) flat form.

    The operator is cast to y's dtype and device (pass a pre-flattened, pre-cast one in loops).
    """
    flat = flatten_operator(op) if op.dim() == 3 else op
    flat = flat.to(device=y.device, dtype=y.dtype)
    n = flat.shape[1]
    out = flat @ y.reshape(-1, n).T.contiguous()  # (3n, B)
    return out.T.reshape(*y.shape[:-1], 3, n).transpose(-1, -2)
