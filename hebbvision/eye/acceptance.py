"""The eye's optical front end: the Gaussian acceptance of each ommatidium as sub-rays for the renderer
(a Monte Carlo quadrature of the acceptance cone on the sphere)."""

from __future__ import annotations

import math

import torch

from .map import Eye
from .sphere import exp_map, tangent_basis

__all__ = ["FWHM_TO_SIGMA", "acceptance_subrays", "offset_directions"]

FWHM_TO_SIGMA = 1.0 / (2.0 * math.sqrt(2.0 * math.log(2.0)))
"""σ = FWHM / (2 √(2 ln 2)) for a Gaussian."""


def offset_directions(axes: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """(n, k, 3) unit directions at geodesic distance |offset| from each axis (n, 3) along the
    tangent offsets (n, k, 2) expressed in the tangent basis of ``sphere.tangent_basis`` (radians)."""
    e1, e2 = tangent_basis(axes)
    tangent = offsets[..., :1] * e1[:, None] + offsets[..., 1:] * e2[:, None]  # (n, k, 3)
    return exp_map(axes[:, None], tangent, angle=offsets.norm(dim=-1, keepdim=True))


def acceptance_subrays(
    eye: Eye, k: int, seed: int = 0, pattern: str = "random"
) -> tuple[torch.Tensor, torch.Tensor]:
    """(n, k, 3) sub-ray directions and (n, k) weights (sum 1 per ommatidium) for Gaussian acceptance.

    Each ommatidium i integrates an isotropic 2D Gaussian of FWHM Δρ_i around its axis: tangent offsets
    (x, y) ~ N(0, σ_i² I) (so the angular radius is Rayleigh distributed), mapped onto the sphere with
    the exponential map, equal weights (a Monte Carlo quadrature). k = 1 is the axis alone. The draws
    come from a CPU generator seeded with `seed`, so the same eye and seed give the same rays on any
    device; results are float64 on the eye's device.

    ``pattern`` ``ring``: the k offsets evenly spaced on the circle of radius sqrt(2) σ_i at a random
    phase per ommatidium instead: the quadrature's mean is the axis and its second moment is the
    Gaussian's, σ_i² I, exactly for k >= 3 (k = 2: a symmetric pair, 2 σ_i² along its line), so every
    ommatidium is blurred alike; random draws of few sub-rays leave some ommatidia nearly unblurred.
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    if pattern not in ("random", "ring"):
        raise ValueError(f"pattern = {pattern!r}: choose random or ring")
    axes = eye.directions.detach().cpu().double()
    weights = torch.full((eye.n, k), 1.0 / k, dtype=torch.float64)
    if k == 1:
        return axes[:, None].clone().to(eye.directions.device), weights.to(eye.directions.device)
    generator = torch.Generator().manual_seed(seed)
    sigma = eye.acceptance_fwhm.detach().cpu().double() * FWHM_TO_SIGMA
    if pattern == "ring":
        phase = torch.rand(eye.n, 1, generator=generator, dtype=torch.float64) * (2 * math.pi / k)
        angle = phase + torch.arange(k, dtype=torch.float64) * (2 * math.pi / k)  # (n, k)
        offsets = torch.stack([angle.cos(), angle.sin()], -1) * (math.sqrt(2.0) * sigma)[:, None, None]
    else:
        offsets = torch.randn(eye.n, k, 2, generator=generator, dtype=torch.float64) * sigma[:, None, None]
    rays = offset_directions(axes, offsets)
    return rays.to(eye.directions.device), weights.to(eye.directions.device)
