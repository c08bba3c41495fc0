"""Ommatidial optics and photoreceptors: Gaussian acceptance sub-rays, temporal filters, 8-bit
quantisation and photon noise. Filters are small stateful torch modules on batches (B, n)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from scipy.special import erf

from hebbvision.eye.registry import Eye

__all__ = [
    "DivisiveAdaptation",
    "IdentityFilter",
    "Lighting",
    "LogNormalFilter",
    "LowPassFilter",
    "acceptance_subrays",
    "available_filters",
    "exp_map",
    "make_filter",
    "quantize_8bit",
    "shot_noise",
]

FWHM_TO_SIGMA = 1.0 / (2.0 * math.sqrt(2.0 * math.log(2.0)))
"""σ = FWHM / (2 √(2 ln 2)) for a Gaussian."""


def _tangent_basis(axes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Two (n, 3) orthonormal tangent vectors at each of the (n, 3) unit axes."""
    helper = torch.zeros_like(axes)
    use_x = axes[:, 2].abs() > 0.9
    helper[:, 2] = (~use_x).to(axes.dtype)
    helper[:, 0] = use_x.to(axes.dtype)
    e1 = torch.linalg.cross(helper, axes)
    e1 = e1 / e1.norm(dim=-1, keepdim=True)
    return e1, torch.linalg.cross(axes, e1)


def exp_map(axes: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """(n, k, 3) unit directions at geodesic distance |offset| from each axis (n, 3) along the
    tangent offsets (n, k, 2) expressed in a fixed orthonormal tangent basis (radians)."""
    e1, e2 = _tangent_basis(axes)
    tangent = offsets[..., :1] * e1[:, None] + offsets[..., 1:] * e2[:, None]  # (n, k, 3)
    r = offsets.norm(dim=-1, keepdim=True)
    # sin(r)/r → 1 as r → 0: guard the division so the axis itself maps to itself.
    sinc = torch.where(r > 1e-12, torch.sin(r) / r.clamp_min(1e-12), torch.ones_like(r))
    return torch.cos(r) * axes[:, None] + sinc * tangent


def acceptance_subrays(eye: Eye, k: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """(n, k, 3) sub-ray directions and (n, k) weights (sum 1 per ommatidium) for Gaussian acceptance.

    Each ommatidium i integrates an isotropic 2D Gaussian of FWHM Δρ_i around its axis: tangent offsets
    (x, y) ~ N(0, σ_i² I) (so the angular radius is Rayleigh distributed), mapped onto the sphere with
    the exponential map, equal weights (a Monte Carlo quadrature). k = 1 is the axis alone. The draws
    come from a CPU generator seeded with `seed`, so the same eye and seed give the same rays on any
    device; results are float64 on the eye's device.
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    axes = eye.directions.detach().cpu().double()
    weights = torch.full((eye.n, k), 1.0 / k, dtype=torch.float64)
    if k == 1:
        return axes[:, None].clone().to(eye.directions.device), weights.to(eye.directions.device)
    generator = torch.Generator().manual_seed(seed)
    sigma = eye.acceptance_fwhm.detach().cpu().double() * FWHM_TO_SIGMA
    offsets = torch.randn(eye.n, k, 2, generator=generator, dtype=torch.float64) * sigma[:, None, None]
    rays = exp_map(axes, offsets)
    return rays.to(eye.directions.device), weights.to(eye.directions.device)


# ---------------------------------------------------------------------------------------------------
# Photoreceptor temporal filters
# ---------------------------------------------------------------------------------------------------
class IdentityFilter(torch.nn.Module):
    """(B, n) -> (B, n) no temporal filtering (kind "none")."""

    def reset(self, y0: torch.Tensor) -> None:
        """No state to fill."""

    def reset_rows(self, rows: torch.Tensor, y0: torch.Tensor) -> None:
        """No state to fill."""

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        """(B, n) the input unchanged."""
        return y


def lognormal_taps(dt: float, peak_time: float, sigma: float, length: int | None = None) -> np.ndarray:
    """(L,) FIR taps of h(t) ∝ exp(−ln²(t/t_peak) / (2σ²)), t > 0, unit sum (unit DC gain).

    Tap m is the exact integral of h over the bin [(m − ½)dt, (m + ½)dt] (clipped at t = 0), so tap m
    stands for a lag of m·dt and a coarse dt still keeps the filter's mass and mean delay. With
    u = ln(t/t_p): ∫h dt = t_p e^{σ²/2} σ √(π/2) erf((u − σ²)/(σ√2)) + const. The default length
    covers all but 1e-6 of the mass.
    """
    if length is None:
        # The mass sits at u = ln(t/t_p) ~ N(σ², σ²); its 1 − 1e-6 quantile is σ² + 4.75σ.
        length = math.ceil(peak_time * math.exp(sigma**2 + 4.75 * sigma) / dt) + 1
    edges = np.clip((np.arange(length + 1) - 0.5) * dt, 0.0, None)
    with np.errstate(divide="ignore"):
        u = np.log(edges / peak_time)  # −inf at t = 0 is fine for erf
    cdf = erf((u - sigma**2) / (sigma * math.sqrt(2.0)))
    taps = np.diff(cdf)
    return taps / taps.sum()


class LogNormalFilter(torch.nn.Module):
    """(B, n) -> (B, n) fsee's log-normal photoreceptor impulse response as a causal FIR filter.

    `reset(y0)` fills the history with y0 (the steady state); calling the module pushes one sample and
    returns the filtered output. The first call without a reset starts from that sample's steady state.
    """

    taps: torch.Tensor

    def __init__(self, dt: float, peak_time: float = 0.020, sigma: float = 0.355, length: int | None = None):
        super().__init__()
        self.dt = dt
        self.register_buffer("taps", torch.from_numpy(lognormal_taps(dt, peak_time, sigma, length)))
        self._history: torch.Tensor | None = None  # (L, B, n) ring buffer
        self._pos = 0

    def reset(self, y0: torch.Tensor) -> None:
        """Fill the history with y0 (B, n)."""
        self._history = y0.detach().unsqueeze(0).repeat(len(self.taps), *([1] * y0.dim())).clone()
        self._pos = 0

    def reset_rows(self, rows: torch.Tensor, y0: torch.Tensor) -> None:
        """Fill the history of the bodies ``rows`` (k,) with y0 (k, n); the others keep theirs."""
        self._history[:, rows] = y0.detach().to(self._history.dtype)

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        """(B, n) output Σ_m taps[m] y(t − m dt) after pushing y (B, n)."""
        if self._history is None or self._history.shape[1:] != y.shape:
            self.reset(y)
        self._pos = (self._pos + 1) % len(self.taps)
        if y.requires_grad:  # out of place, so autograd can see through several steps
            index = torch.tensor([self._pos], device=y.device)
            self._history = self._history.index_copy(0, index, y.unsqueeze(0))
        else:
            self._history[self._pos] = y
        # weights[l] = taps[(pos − l) mod L]: flip, then roll by pos + 1 (no host round trip).
        weights = self.taps.flip(0).roll(self._pos + 1).to(device=y.device, dtype=y.dtype)
        return torch.tensordot(weights, self._history, dims=1)


class LowPassFilter(torch.nn.Module):
    """(B, n) -> (B, n) first-order low-pass, exact discretisation x ← a x + (1 − a) y, a = e^{−dt/τ}."""

    def __init__(self, dt: float, tau: float):
        super().__init__()
        self.dt, self.tau = dt, tau
        self.a = math.exp(-dt / tau)
        self._state: torch.Tensor | None = None

    def reset(self, y0: torch.Tensor) -> None:
        """Set the state to y0 (B, n) (the steady state)."""
        self._state = y0.detach().clone()

    def reset_rows(self, rows: torch.Tensor, y0: torch.Tensor) -> None:
        """Set the state of the bodies ``rows`` (k,) to y0 (k, n); the others keep theirs."""
        self._state = self._state.index_copy(0, rows, y0.detach().to(self._state.dtype))

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        """(B, n) the state after one step driven by y (B, n)."""
        if self._state is None or self._state.shape != y.shape:
            self.reset(y)
        self._state = self.a * self._state + (1.0 - self.a) * y
        return self._state


_FILTERS: dict[str, Callable[..., torch.nn.Module]] = {
    "none": lambda dt: IdentityFilter(),
    "lognormal": LogNormalFilter,
    "lowpass": LowPassFilter,
}


def available_filters() -> list[str]:
    """Sorted kinds accepted by `make_filter`."""
    return sorted(_FILTERS)


def make_filter(kind: str, dt: float, **params) -> torch.nn.Module:
    """A photoreceptor filter: "none", "lognormal" (peak_time, sigma, length) or "lowpass" (tau)."""
    if kind not in _FILTERS:
        raise ValueError(f"unknown filter {kind!r}; available: {', '.join(available_filters())}")
    return _FILTERS[kind](dt, **params)


# ---------------------------------------------------------------------------------------------------
# Light adaptation
# ---------------------------------------------------------------------------------------------------
class DivisiveAdaptation(torch.nn.Module):
    """(B, n) -> (B, n) divisive normalization by a running mean luminance (photoreceptor light
    adaptation): ``level * y / m``, m the low-pass (time constant ``tau``, exact discretisation) of each
    image's mean over the ommatidia. A global illumination gain g scales y and m alike, so once adapted
    (a few tau) the output does not depend on g. ``reset(y0)`` starts adapted to y0."""

    def __init__(self, dt: float, tau: float, level: float):
        super().__init__()
        self.a, self.level = math.exp(-dt / tau), level
        self._mean: torch.Tensor | None = None  # (B, 1)

    @staticmethod
    def _image_mean(y: torch.Tensor) -> torch.Tensor:
        return y.mean(-1, keepdim=True).clamp_min(1e-6)  # a black view: no division by zero

    def reset(self, y0: torch.Tensor) -> None:
        """Adapted to y0 (B, n): the running mean is its mean."""
        self._mean = self._image_mean(y0.detach()).clone()

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        """(B, n) the adapted image after one step driven by y (B, n)."""
        if self._mean is None or self._mean.shape[0] != y.shape[0]:
            self.reset(y)
        self._mean = self.a * self._mean + (1.0 - self.a) * self._image_mean(y)
        return self.level * y / self._mean


@dataclass(frozen=True)
class Lighting:
    """A global change of the scene's illumination: luminance ``(gain + ramp t) y + offset`` (clamped at
    0), t the time since the bodies' reset, s. The default is the world as rendered."""

    gain: float = 1.0
    offset: float = 0.0
    ramp: float = 0.0
    """Change of the gain per second during a run (a slow change of the light in flight)."""

    def apply(self, y: torch.Tensor, t: float) -> torch.Tensor:
        if (self.gain, self.offset, self.ramp) == (1.0, 0.0, 0.0):
            return y
        return ((self.gain + self.ramp * t) * y + self.offset).clamp_min(0.0)


# ---------------------------------------------------------------------------------------------------
# Sensor non-idealities
# ---------------------------------------------------------------------------------------------------
def quantize_8bit(y: torch.Tensor) -> torch.Tensor:
    """(...) luminance in [0, 1] rounded to the 8-bit grid k/255 (clamped first); y is not modified."""
    # in place on clamp's fresh copy: one allocation instead of four (the same ops, the same bits); each
    # (256, 1398) temporary freed back to the OS page-faults on the next, measured 10x this function's time
    return y.clamp(0.0, 1.0).mul_(255.0).round_().div_(255.0)


def shot_noise(
    y: torch.Tensor, photons_per_unit: float, generator: torch.Generator | None = None
) -> torch.Tensor:
    """(...) y plus photon shot noise, clamped to [0, 1].

    A luminance y collects y · photons_per_unit photons; Poisson noise in luminance units then has
    variance y / photons_per_unit. The Gaussian approximation N(y, y / photons) is used: accurate above
    ~10 photons per ommatidium, cheap on any device, and free of integer sampling. `generator` must
    live on y's device.
    """
    std = (y.clamp_min(0.0) / photons_per_unit).sqrt()
    noise = torch.randn(y.shape, generator=generator, device=y.device, dtype=y.dtype)
    return (y + std * noise).clamp(0.0, 1.0)
