"""Lemma 1, the key integration check of renderer + eye operators + SE(3) motion:
y_dot = mu (grad y) . v + (S y) . omega, with the discrete operators and the renderer's own mu."""

import pytest
import torch
from conftest import sphere_world

from hebbvision.body.geometry import random_rotations
from hebbvision.eye.registry import get_eye
from hebbvision.render.renderer import EyeRenderer
from hebbvision.scenes import get_world
from hebbvision.sim.lemma1 import lemma1_check

F64 = torch.float64


def motions(n, seed=0, speed=1.0):
    gen = torch.Generator().manual_seed(seed)
    r = random_rotations(n, gen, F64)
    w = speed * torch.randn(n, 3, generator=gen, dtype=F64)
    v = 0.3 * speed * torch.randn(n, 3, generator=gen, dtype=F64)
    return r, w, v


def test_lemma1_holds_tightly_in_a_smooth_world():
    """Inside a sphere with smooth luminance the image is well sampled: the discrete operators must
    reproduce the rendered image motion to a few percent (sign, index and frame errors show as O(1))."""
    world, eye = sphere_world(), get_eye("buchner71")
    r, w, v = motions(6)
    p = 0.5 * torch.randn(6, 3, generator=torch.Generator().manual_seed(1), dtype=F64)
    with EyeRenderer(world, eye, subrays=1, backend="embree", dtype=F64) as renderer:
        res = lemma1_check(renderer, r, p, w, v, h=1e-3, depth_ratio=10.0)
    assert res.valid_fraction > 0.9
    assert res.cosine > 0.995, res.summary()
    assert res.aggregate_relative_error < 0.05, res.summary()
    assert res.median_relative_error < 0.05, res.summary()


@pytest.mark.parametrize(
    ("world_name", "max_median", "min_cosine"), [("forest", 0.5, 0.85), ("house", 0.8, 0.55)]
)
def test_lemma1_in_forest_and_house(world_name, max_median, min_cosine):
    """The fly's eye in the procedural worlds at random attitudes at the goal, K = 64 sub-rays.

    Measured (B = 4, h = 5 ms): forest median relative error 0.39, cosine 0.90; house 0.66, 0.62.
    The house has sharp luminance edges at one depth (window frames, bars, siding), whose Monte Carlo
    sub-ray noise in y_dot adds to the operator error.
    The residual is the discrete operators' truncation error, not a wiring error: the fly's eye is
    undersampled (acceptance FWHM = 1.1 x the spacing), and a 1-ring least-squares gradient misses
    ~40% of a sinusoid 4 spacings long; it falls when the same scene is blurred more (next test).
    """
    world, eye = get_world(world_name), get_eye("buchner71")
    r, w, v = motions(4)
    p = torch.as_tensor(world.goal_position, dtype=F64).expand(4, 3)
    with EyeRenderer(world, eye, subrays=64, backend="embree", dtype=F64) as renderer:
        res = lemma1_check(renderer, r, p, w, v, h=0.005)
    print(world_name, res.summary())
    assert res.valid_fraction > 0.05
    assert res.median_relative_error < max_median, res.summary()
    assert res.cosine > min_cosine, res.summary()


def test_lemma1_error_falls_when_the_image_is_better_sampled():
    """Same forest views; tripling the acceptance width band-limits the image relative to the
    ommatidial spacing, and the discrete operators' error drops (0.38 -> 0.17 measured, K = 256)."""
    import dataclasses

    world, eye = get_world("forest"), get_eye("buchner71")
    wide = dataclasses.replace(eye, acceptance_fwhm=3.0 * eye.acceptance_fwhm)
    r, w, v = motions(4)
    p = torch.as_tensor(world.goal_position, dtype=F64).expand(4, 3)
    errors = []
    for e in (eye, wide):
        with EyeRenderer(world, e, subrays=256, backend="embree", dtype=F64) as renderer:
            errors.append(lemma1_check(renderer, r, p, w, v, h=0.005).median_relative_error)
    assert errors[1] < 0.75 * errors[0], errors
