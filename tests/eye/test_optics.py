"""Acceptance sub-rays, photoreceptor filters and sensor noise, checked against analytic references."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from hebbvision.eye.acceptance import FWHM_TO_SIGMA, acceptance_subrays, offset_directions
from hebbvision.eye.photoreceptors import (
    LogNormalFilter,
    LowPassFilter,
    make_filter,
    quantize_8bit,
    shot_noise,
)
from hebbvision.eye.registry import get_eye, make_eye


@pytest.fixture(scope="module")
def small_eye():
    """12 icosahedron axes with FWHM from 3° to 20° (a few ommatidia, realistic and wide blur)."""
    base = get_eye("icosphere", subdivisions=0)
    return make_eye("test12", base.directions.numpy(), acceptance_fwhm=np.radians(np.linspace(3, 20, 12)))


def _fwhm_from_median(axes: torch.Tensor, rays: torch.Tensor) -> torch.Tensor:
    """(n,) 2 × median angle to the axis: for an isotropic 2D Gaussian half the mass lies in FWHM/2."""
    cos = torch.einsum("nc,nkc->nk", axes, rays).clamp(-1, 1)
    return 2 * torch.arccos(cos).median(dim=1).values


def test_subrays_shape_weights_and_seeding(small_eye):
    rays, weights = acceptance_subrays(small_eye, k=16, seed=3)
    assert rays.shape == (12, 16, 3) and weights.shape == (12, 16)
    assert torch.allclose(weights.sum(dim=1), torch.ones(12, dtype=torch.float64))
    assert torch.allclose(rays.norm(dim=-1), torch.ones(12, 16, dtype=torch.float64))
    assert torch.equal(rays, acceptance_subrays(small_eye, k=16, seed=3)[0])
    assert not torch.equal(rays, acceptance_subrays(small_eye, k=16, seed=4)[0])
    axis, w1 = acceptance_subrays(small_eye, k=1)
    assert torch.equal(axis[:, 0], small_eye.directions) and torch.equal(w1, torch.ones(12, 1).double())


def test_point_spread_fwhm_matches_acceptance(small_eye):
    rays, _ = acceptance_subrays(small_eye, k=20_000, seed=0)
    fwhm = _fwhm_from_median(small_eye.directions, rays)
    assert torch.allclose(fwhm, small_eye.acceptance_fwhm, rtol=0.05)
    # Negative control: a half-normal radial offset (|N(0, σ)| in a random direction), the common
    # mistake, gives a point spread far too narrow (2 × 0.674σ instead of 2.355σ) and fails the check.
    gen = torch.Generator().manual_seed(0)
    sigma = small_eye.acceptance_fwhm * FWHM_TO_SIGMA
    radius = torch.randn(12, 20_000, generator=gen, dtype=torch.float64).abs() * sigma[:, None]
    theta = torch.rand(12, 20_000, generator=gen, dtype=torch.float64) * 2 * math.pi
    offsets = torch.stack([radius * theta.cos(), radius * theta.sin()], dim=-1)
    wrong = _fwhm_from_median(small_eye.directions, offset_directions(small_eye.directions, offsets))
    assert not torch.allclose(wrong, small_eye.acceptance_fwhm, rtol=0.05)
    assert torch.allclose(wrong / small_eye.acceptance_fwhm, torch.tensor(0.573).double(), atol=0.02)


def test_subray_offsets_are_an_isotropic_gaussian(small_eye):
    """Tangent offsets recovered with the log map have covariance σ² I (no preferred direction)."""
    rays, _ = acceptance_subrays(small_eye, k=20_000, seed=1)
    axis, ray = small_eye.directions[5], rays[5]
    cos = ray @ axis
    perp = ray - cos[:, None] * axis
    log = perp * (torch.arccos(cos.clamp(-1, 1)) / perp.norm(dim=1))[:, None]
    cov = torch.cov(log.T)
    sigma2 = float(small_eye.acceptance_fwhm[5] * FWHM_TO_SIGMA) ** 2
    projector = torch.eye(3, dtype=torch.float64) - torch.outer(axis, axis)
    assert torch.allclose(cov, sigma2 * projector, atol=0.04 * sigma2)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_lognormal_unit_dc_gain(dtype):
    filt = LogNormalFilter(dt=0.001)
    y = torch.full((3, 7), 0.42, dtype=dtype)
    filt.reset(y)
    assert torch.allclose(filt(y), y)
    filt.reset(torch.zeros_like(y))
    for _ in range(len(filt.taps)):
        out = filt(torch.ones_like(y))
    assert torch.allclose(out, torch.ones_like(y))  # the step response settles at exactly 1
    assert out.dtype == dtype


def test_lognormal_impulse_response_peaks_at_20ms_and_matches_h():
    dt, peak, sigma = 0.001, 0.020, 0.355
    filt = LogNormalFilter(dt=dt, peak_time=peak, sigma=sigma)
    filt.reset(torch.zeros(1, 1, dtype=torch.float64))
    response = [float(filt(torch.full((1, 1), 1.0 if m == 0 else 0.0).double())) for m in range(150)]
    response = np.asarray(response)
    assert abs(np.argmax(response) * dt - peak) <= dt
    t = np.arange(1, 150) * dt
    h = np.exp(-(np.log(t / peak) ** 2) / (2 * sigma**2))
    h = h / (h.sum() * dt)
    assert np.allclose(response[1:] / dt, h, atol=0.01 * h.max())  # bin integrals ≈ h(t)·dt


def test_lowpass_step_response_and_dc_gain():
    dt, tau = 0.001, 0.020
    filt = make_filter("lowpass", dt, tau=tau)
    filt.reset(torch.zeros(2, 5, dtype=torch.float64))
    for _ in range(round(tau / dt)):
        out = filt(torch.ones(2, 5, dtype=torch.float64))
    assert torch.allclose(out, torch.full((2, 5), 1 - math.exp(-1), dtype=torch.float64), atol=1e-12)
    steady = LowPassFilter(dt, tau)
    steady.reset(torch.full((2, 5), 0.3))
    assert torch.allclose(steady(torch.full((2, 5), 0.3)), torch.full((2, 5), 0.3))


def test_make_filter_kinds():
    y = torch.rand(2, 4)
    assert torch.equal(make_filter("none", 0.01)(y), y)
    assert isinstance(make_filter("lognormal", 0.01), LogNormalFilter)
    with pytest.raises(ValueError, match="available"):
        make_filter("bessel", 0.01)


def test_quantize_8bit_grid_and_error():
    y = torch.linspace(-0.1, 1.1, 10_001, dtype=torch.float64)
    q = quantize_8bit(y)
    assert torch.allclose(q * 255, (q * 255).round(), atol=1e-9)
    inside = (y >= 0) & (y <= 1)
    assert float((q[inside] - y[inside]).abs().max()) <= 1 / 510 + 1e-12
    assert float(q.min()) == 0.0 and float(q.max()) == 1.0
    x = torch.rand(64, 100, generator=torch.Generator().manual_seed(0)) * 1.2 - 0.1
    before = x.clone()
    assert torch.equal(quantize_8bit(x), torch.round(x.clamp(0.0, 1.0) * 255.0) / 255.0)
    assert torch.equal(x, before)  # the input is left as it was


def test_shot_noise_variance_and_range():
    photons = 1000.0
    y = torch.full((200_000,), 0.5, dtype=torch.float64)
    noisy = shot_noise(y, photons, torch.Generator().manual_seed(0))
    assert float(noisy.var()) == pytest.approx(0.5 / photons, rel=0.02)
    assert float(noisy.mean()) == pytest.approx(0.5, abs=1e-3)
    again = shot_noise(y, photons, torch.Generator().manual_seed(0))
    assert torch.equal(noisy, again)
    extreme = shot_noise(torch.tensor([0.0, 1.0, 0.999]), 5.0, torch.Generator().manual_seed(1))
    assert float(extreme.min()) >= 0.0 and float(extreme.max()) <= 1.0 and float(extreme[0]) == 0.0


def test_lognormal_is_differentiable_through_steps():
    filt = LogNormalFilter(dt=0.005)
    filt.reset(torch.zeros(1, 2, dtype=torch.float64))
    x = torch.ones(1, 2, dtype=torch.float64, requires_grad=True)
    total = sum(filt(x * (m == 0)).sum() for m in range(len(filt.taps)))
    total.backward()
    # Σ_m out_m = Σ_m taps[m] x = x (unit DC gain), so d/dx = 1 per element.
    assert torch.allclose(x.grad, torch.ones_like(x))


@pytest.mark.parametrize("k", [2, 3, 4])
def test_ring_subrays_are_centred_and_blur_every_ommatidium_alike(small_eye, k):
    """The ring pattern: k offsets at radius sqrt(2) sigma, evenly spaced (mean zero), second moment
    sigma^2 I for k >= 3 (2 sigma^2 in all for k = 2); a random draw of few is neither."""
    rays, weights = acceptance_subrays(small_eye, k=k, seed=2, pattern="ring")
    assert torch.allclose(weights.sum(dim=1), torch.ones(12, dtype=torch.float64))
    sigma = (small_eye.acceptance_fwhm * FWHM_TO_SIGMA).double()
    axes = small_eye.directions.double()
    angle = torch.arccos(torch.einsum("nc,nkc->nk", axes, rays).clamp(-1, 1))
    torch.testing.assert_close(angle, (math.sqrt(2) * sigma)[:, None].expand(12, k))
    centroid = rays.mean(1)
    assert float(torch.linalg.cross(centroid, axes).norm(dim=-1).max()) < 1e-3 * float(sigma.min())
    random_centroid = acceptance_subrays(small_eye, k=k, seed=2)[0].mean(1)
    assert float(torch.linalg.cross(random_centroid, axes).norm(dim=-1).max()) > 0.1 * float(sigma.min())
    if k >= 3:  # isotropic: the tangent offsets' second moment is sigma^2 I
        i = 5
        e1, e2 = torch.linalg.svd(torch.eye(3, dtype=torch.float64) - torch.outer(axes[i], axes[i]))[0][
            :, :2
        ].T
        xy = torch.stack([rays[i] @ e1, rays[i] @ e2], -1) / float(sigma[i])  # sin r ~ r: 1 % here
        torch.testing.assert_close(xy.T @ xy / k, torch.eye(2, dtype=torch.float64), atol=1e-2, rtol=0)
    with pytest.raises(ValueError, match="ring"):
        acceptance_subrays(small_eye, k=2, pattern="grid")
