"""The photoreceptor stage on its own, against its formulas: lighting, sensor faults, the log-normal
and low-pass filters, 8-bit quantization, y_dot as a finite difference, per-body restarts."""

from __future__ import annotations

import math

import pytest
import torch

from hebbvision.config import OpticsConfig
from hebbvision.eye.map import SensorFaults
from hebbvision.eye.photoreceptors import Lighting, Photoreceptors, lognormal_taps

DT = 0.01


def _views(b: int = 4, n: int = 50, seed: int = 0) -> torch.Tensor:
    return torch.rand(b, n, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def _stage(lighting=None, sensor=None, **optics) -> Photoreceptors:
    options = {"filter": "none", "quantize": False, **optics}
    return Photoreceptors(OpticsConfig(**options), DT, sensor, lighting)


def test_lighting_gain_offset_and_ramp():
    g, o, r = 0.7, 0.05, 2.0
    stage = _stage(Lighting(gain=g, offset=o, ramp=r))
    y0, y1 = _views(), _views(seed=1)
    torch.testing.assert_close(stage.reset(y0), (g * y0 + o).clamp_min(0.0), rtol=0, atol=1e-15)
    y, _ = stage.step(y1)
    torch.testing.assert_close(y, ((g + r * DT) * y1 + o).clamp_min(0.0), rtol=0, atol=1e-15)


def test_sensor_faults_then_stuck_value():
    n = 50
    stuck = torch.zeros(n, dtype=torch.bool)
    stuck[3] = True
    sensor = SensorFaults(
        gain=torch.full((n,), 0.5, dtype=torch.float64),
        offset=torch.full((n,), 0.1, dtype=torch.float64),
        stuck=stuck,
        stuck_value=torch.full((n,), 0.25, dtype=torch.float64),
    )
    y0 = _views(n=n)
    y = _stage(sensor=sensor).reset(y0)
    expected = 0.5 * y0 + 0.1
    expected[:, 3] = 0.25
    torch.testing.assert_close(y, expected, rtol=0, atol=1e-15)


def test_y_dot_is_the_finite_difference_of_the_reports():
    stage = _stage()
    y0, y1, y2 = _views(), _views(seed=1), _views(seed=2)
    assert torch.equal(stage.reset(y0), y0)
    _, y_dot = stage.step(y1)
    assert torch.equal(y_dot, (y1 - y0) / DT)
    _, y_dot = stage.step(y2)
    assert torch.equal(y_dot, (y2 - y1) / DT) and torch.equal(stage.y, y2)


def test_lognormal_filter_starts_at_the_steady_state_then_weighs_by_its_taps():
    optics = OpticsConfig(filter="lognormal", quantize=False)
    taps = lognormal_taps(DT, optics.peak_time, optics.sigma)
    assert math.isclose(taps.sum(), 1.0) and (taps >= 0).all()
    stage = Photoreceptors(optics, DT)
    y0, y1 = _views(), _views(seed=1)
    torch.testing.assert_close(stage.reset(y0), y0, rtol=0, atol=1e-12)  # unit DC gain
    y, _ = stage.step(y1)
    torch.testing.assert_close(y, taps[0] * y1 + (1 - taps[0]) * y0, rtol=0, atol=1e-12)
    y, _ = stage.step(y1)
    torch.testing.assert_close(y, (taps[0] + taps[1]) * y1 + (1 - taps[0] - taps[1]) * y0, rtol=0, atol=1e-12)


def test_lowpass_filter_exact_discretisation():
    stage = _stage(filter="lowpass", lowpass_tau=0.05)
    a = math.exp(-DT / 0.05)
    y0, y1 = _views(), _views(seed=1)
    stage.reset(y0)
    y, _ = stage.step(y1)
    torch.testing.assert_close(y, a * y0 + (1 - a) * y1, rtol=0, atol=1e-15)


def test_quantization_to_256_levels():
    stage = _stage(quantize=True)
    y = stage.reset(torch.linspace(-0.2, 1.2, 5000, dtype=torch.float64)[None])
    levels = y * 255
    assert torch.equal(levels, levels.round()) and y.min() == 0 and y.max() == 1
    assert len(torch.unique(y)) == 256


def test_steady_is_the_goal_image_and_leaves_the_state():
    stage = _stage(Lighting(gain=1.5, ramp=3.0), filter="lognormal", quantize=True)
    y0, y1 = _views(), _views(seed=1)
    first = stage.reset(y0)
    stage.step(y1)
    last = stage.y.clone()
    assert torch.equal(stage.steady(y0), first)  # the light at the start of a run, steady filter
    assert torch.equal(stage.y, last)


def test_reset_rows_restarts_only_those_bodies():
    stage = _stage(filter="lognormal")
    y0, y1, fresh = _views(), _views(seed=1), _views(b=2, seed=3)
    stage.reset(y0)
    stage.step(y1)
    rows = torch.tensor([1, 3])
    before = stage.y.clone()
    torch.testing.assert_close(stage.reset_rows(rows, fresh), fresh, rtol=0, atol=1e-12)
    assert torch.equal(stage.y[[0, 2]], before[[0, 2]])
    y, y_dot = stage.step(y1.index_copy(0, rows, fresh))
    torch.testing.assert_close(y[rows], fresh, rtol=0, atol=1e-12)  # steady: no change, no y_dot
    torch.testing.assert_close(y_dot[rows], torch.zeros_like(fresh), rtol=0, atol=1e-8)


def test_reset_rows_is_refused_with_light_adaptation():
    stage = _stage(adaptation="divisive")
    stage.reset(_views())
    with pytest.raises(ValueError, match="cannot restart the light adaptation"):
        stage.reset_rows(torch.tensor([0]), _views(b=1))
