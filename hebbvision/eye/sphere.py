"""Geometry on the unit sphere of viewing directions, shared by the eye's operators, its acceptance
sub-rays and its faults: a tangent basis at each direction, projection on the tangent plane, and the
exponential and logarithm maps between tangent vectors and directions.

``tangent_basis`` takes numpy arrays (the operators, built once per eye in numpy) or torch tensors (the
acceptance sub-rays) and computes with each library's own cross product and norm, so either caller gets
the bits it always got. ``exp_map`` takes the form of sin(r)/r as an argument: ``sinc`` (a guarded
division) for the acceptance sub-rays, ``sinc_pi`` (torch's ``sinc`` at r/π) for the faults. The two
differ in the last bit on about one value in a hundred, and each keeps what was computed with it
unchanged: the rendered images, and the faulty eyes (their identities are stored in checkpoints).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

__all__ = ["exp_map", "log_map", "sinc", "sinc_pi", "tangent_basis", "tangent_part"]


def tangent_basis(directions):
    """(n, 3) unit directions (numpy or torch) -> e1, e2 (n, 3) of the same kind: an orthonormal basis
    of the tangent plane at each direction (e1 ⟂ z, or ⟂ x near the poles; e2 = d × e1)."""
    if isinstance(directions, torch.Tensor):
        xp, cross = torch, torch.linalg.cross

        def norm(v):
            return v.norm(dim=-1, keepdim=True)
    else:
        xp, cross = np, np.cross

        def norm(v):
            return np.linalg.norm(v, axis=-1, keepdims=True)

    helper = xp.zeros_like(directions)
    use_x = abs(directions[:, 2]) > 0.9
    helper[~use_x, 2] = 1.0
    helper[use_x, 0] = 1.0
    e1 = cross(helper, directions)
    e1 = e1 / norm(e1)
    return e1, cross(directions, e1)


def tangent_part(d: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """(n, 3) v projected on the tangent planes of the unit directions d."""
    return v - (v * d).sum(-1, keepdim=True) * d


def sinc(r: torch.Tensor) -> torch.Tensor:
    """sin(r)/r, 1 at r = 0 (the division guarded below 1e-12)."""
    return torch.where(r > 1e-12, torch.sin(r) / r.clamp_min(1e-12), torch.ones_like(r))


def sinc_pi(r: torch.Tensor) -> torch.Tensor:
    """sin(r)/r as torch's normalized sinc at r/π."""
    return torch.sinc(r / torch.pi)


def exp_map(
    base: torch.Tensor,
    tangent: torch.Tensor,
    angle: torch.Tensor | None = None,
    sinc: Callable[[torch.Tensor], torch.Tensor] = sinc,
) -> torch.Tensor:
    """(..., 3) the directions at geodesic distance ``angle`` (default |tangent|, radians, (..., 1)) from
    the unit directions ``base`` along the tangent vectors ``tangent`` (broadcast against each other)."""
    r = tangent.norm(dim=-1, keepdim=True) if angle is None else angle
    return torch.cos(r) * base + sinc(r) * tangent


def log_map(base: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(E, 3) tangent vectors at `base` pointing to `target` (both (E, 3)) with length = the angle."""
    cos = np.sum(base * target, axis=1, keepdims=True)
    perp = target - cos * base
    norm = np.linalg.norm(perp, axis=1, keepdims=True)
    angle = np.arctan2(norm, cos)
    return perp * (angle / np.maximum(norm, 1e-300))
