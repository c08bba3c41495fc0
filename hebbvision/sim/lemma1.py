"""Numerical checks of the paper's formulas in the simulator (usable from tests, notebooks and the CLI).

``lemma1_check``: Lemma 1 says the image moves as ``y_dot = mu (grad y) . v + (S y) . omega``. We render
the eye at ``g Exp(-h xi)`` and ``g Exp(+h xi)`` (no filter, no quantization), take the central finite
difference, and compare it with the right-hand side built from the renderer's own ``mu`` and the eye's
discrete ``grad`` and ``S`` operators, on the ommatidia away from occlusion edges.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..body.geometry import quat_to_matrix, se3_exp

__all__ = ["Lemma1Result", "lemma1_check"]


@dataclass(frozen=True)
class Lemma1Result:
    """Per-ommatidium finite difference and prediction (B, n), the mask of ommatidia away from
    occlusion edges, and summary numbers over that mask."""

    finite_difference: torch.Tensor
    predicted: torch.Tensor
    valid: torch.Tensor
    median_relative_error: float
    """median over valid ommatidia (with |y_dot| above 10% of its median) of |pred - fd| / |fd|."""
    aggregate_relative_error: float
    """||pred - fd|| / ||fd|| over the valid ommatidia."""
    cosine: float
    """cosine similarity of pred and fd over the valid ommatidia."""
    valid_fraction: float

    def summary(self) -> dict:
        return {
            k: getattr(self, k)
            for k in ("median_relative_error", "aggregate_relative_error", "cosine", "valid_fraction")
        }


def _smooth_depth(renderer, rotation, position, depth_ratio: float) -> torch.Tensor:
    """(B, n) bool: every sub-ray of the ommatidium and of all its neighbours hits a surface, at
    distances within a factor ``depth_ratio`` of each other (so no occlusion edge inside)."""
    t = renderer.cast(rotation, position, renderer.subray_directions).t  # (B, n, K)
    hit_all = torch.isfinite(t).all(-1)
    ok = hit_all & (t.amax(-1) <= depth_ratio * t.amin(-1))
    src, dst = renderer.eye.neighbors.to(ok.device)
    bad_neighbours = torch.zeros(ok.shape, dtype=torch.float64, device=ok.device)
    bad_neighbours.index_add_(1, src, (~ok).double()[:, dst])
    return ok & (bad_neighbours == 0)


def lemma1_check(
    renderer,
    rotation: torch.Tensor,
    position: torch.Tensor,
    omega: torch.Tensor,
    v: torch.Tensor,
    h: float = 0.005,
    depth_ratio: float = 1.25,
) -> Lemma1Result:
    """(B, 3, 3) r_world_body, (B, 3) positions, (B, 3) body omega (rad/s), (B, 3) body v (m/s), step
    h (s) -> Lemma1Result. Use a float64 renderer; the finite difference is central, O(h^2)."""
    dtype = renderer.dtype
    rotation, position = rotation.to(dtype), position.to(dtype)
    xi = torch.cat([omega, v], -1).to(dtype)

    def moved(sign: float):
        dq, dp = se3_exp(sign * h * xi)
        return rotation @ quat_to_matrix(dq), position + (rotation @ dp.unsqueeze(-1)).squeeze(-1)

    view = renderer.render(rotation, position)
    fd = (renderer.render(*moved(1.0)).y - renderer.render(*moved(-1.0)).y) / (2 * h)
    eye = renderer.eye
    grad, rot = eye.gradient(view.y.double()), eye.rotation(view.y.double())
    pred = (rot * omega[:, None].double()).sum(-1) + view.mu.double() * (grad * v[:, None].double()).sum(-1)
    fd = fd.double()
    valid = _smooth_depth(renderer, rotation, position, depth_ratio)
    moving = fd.abs() > 0.1 * fd.abs().median()
    rel = ((pred - fd).abs() / fd.abs())[valid & moving]
    f, p = fd[valid], pred[valid]
    return Lemma1Result(
        finite_difference=fd,
        predicted=pred,
        valid=valid,
        median_relative_error=float(rel.median()) if rel.numel() else float("nan"),
        aggregate_relative_error=float((p - f).norm() / f.norm()),
        cosine=float(torch.nn.functional.cosine_similarity(p, f, dim=0)),
        valid_fraction=float(valid.double().mean()),
    )
