"""The photoreceptor stage, between the renderer and the controller: what the eye reports of the luminance
rendered along its ommatidia. ``Photoreceptors`` runs the stage on batches (B, n), in this order: the
scene's lighting (``Lighting``), the true eye's sensor faults (``SensorFaults``), the light adaptation
(``DivisiveAdaptation``), the temporal filter (``make_filter``: log-normal, low-pass or none), 8-bit
quantization and photon shot noise; ``y_dot`` is the finite difference of what it reports, as in the
paper. The filters are small stateful torch modules.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from scipy.special import erf

from ..config import OpticsConfig
from .map import SensorFaults

__all__ = [
    "DivisiveAdaptation",
    "IdentityFilter",
    "Lighting",
    "LogNormalFilter",
    "LowPassFilter",
    "Photoreceptors",
    "available_filters",
    "make_filter",
    "quantize_8bit",
    "shot_noise",
]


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
    # (256, 1398) temporary freed back to the OS page-faults on the next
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


# ---------------------------------------------------------------------------------------------------
# The stage
# ---------------------------------------------------------------------------------------------------
class Photoreceptors:
    """The photoreceptors of B bodies: rendered luminance (B, n) -> what the eye reports, and its
    ``y_dot``. ``reset`` starts every body's filter and adaptation at the steady state of its view,
    ``step`` advances one ``dt``; the lighting's ramp runs on the time since the last ``reset``."""

    def __init__(
        self,
        optics: OpticsConfig,
        dt: float,
        sensor: SensorFaults | None = None,
        lighting: Lighting | None = None,
    ):
        self.optics, self.dt, self.sensor = optics, dt, sensor
        self.lighting = lighting or Lighting()
        self._filter = None
        self._adaptation: DivisiveAdaptation | None = None
        self._steps = 0  # since the last reset: the lighting ramp's clock
        self.y: torch.Tensor | None = None
        """(B, n) what the eye reported last (None before the first reset)."""

    def require_row_resets(self) -> None:
        """Raise ValueError unless ``reset_rows`` can be used: not with the light adaptation on (its
        running mean belongs to the whole image stream, not to single bodies)."""
        if self._adaptation is not None:
            raise ValueError(
                "reset_bodies (the vector environment's autoreset) cannot restart the light adaptation of "
                "some bodies only: set optics.adaptation none, or reset all bodies with reset()"
            )

    def _received(self, y: torch.Tensor, adaptation, steps: int) -> torch.Tensor:
        """The photoreceptors' input ``steps`` dt after the reset: the rendered ``y`` lit, through the
        faulty sensor, adapted."""
        y = self.lighting.apply(y, steps * self.dt)
        if self.sensor is not None:
            y = self.sensor.apply(y)
        return y if adaptation is None else adaptation(y)

    def _report(self, y: torch.Tensor) -> torch.Tensor:
        """What the photoreceptors report: received, filtered, then quantized, then noisy."""
        return self._sense(self._filter(self._received(y, self._adaptation, self._steps)))

    def _sense(self, out: torch.Tensor) -> torch.Tensor:
        """Quantized, then noisy, as configured."""
        if self.optics.quantize:
            out = quantize_8bit(out)
        if self.optics.shot_noise_photons > 0:
            out = shot_noise(out, self.optics.shot_noise_photons)
        return out

    def _new_filter(self) -> torch.nn.Module:
        o = self.optics
        params = {
            "lognormal": {"peak_time": o.peak_time, "sigma": o.sigma},
            "lowpass": {"tau": o.lowpass_tau},
        }.get(o.filter, {})
        return make_filter(o.filter, self.dt, **params)

    def _new_adaptation(self) -> DivisiveAdaptation | None:
        o = self.optics
        if o.adaptation == "none":
            return None
        return DivisiveAdaptation(self.dt, o.adaptation_tau, o.adaptation_level)

    def steady(self, rendered: torch.Tensor) -> torch.Tensor:
        """(B, n) -> what the eye reports after resting in front of ``rendered`` in the light at the
        start of a run (adapted, the filter's steady state is its input); quantized, no noise. The
        stage's state is left as it is (the goal image)."""
        y = self._received(rendered, self._new_adaptation(), 0)
        return quantize_8bit(y) if self.optics.quantize else y

    def reset(self, rendered: torch.Tensor) -> torch.Tensor:
        """(B, n) the view at a reset -> what the eye reports; filters and adaptation start at their
        steady state, the lighting's clock at 0."""
        self._steps = 0
        self._filter, self._adaptation = self._new_filter(), self._new_adaptation()
        self.y = self._report(rendered)
        return self.y

    def step(self, rendered: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, n) the view one dt later -> y, y_dot (B, n): what the eye reports, and the finite
        difference ``(y(t) - y(t - dt)) / dt``."""
        self._steps += 1
        y = self._report(rendered)
        y_dot = (y - self.y) / self.dt
        self.y = y
        return y, y_dot

    def reset_rows(self, rows: torch.Tensor, rendered: torch.Tensor) -> torch.Tensor:
        """Restart the bodies ``rows`` (k,) at the steady state of their views (k, n) -> what they report
        (their next ``y_dot`` starts from it); the other bodies keep their filter history and last
        report (``require_row_resets``)."""
        self.require_row_resets()
        received = self._received(rendered, None, self._steps)
        self._filter.reset_rows(rows, received)
        y = self._sense(received)  # a unit-gain filter's steady-state output is its input
        self.y = self.y.index_copy(0, rows, y)
        return y
