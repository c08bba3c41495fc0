"""Whole views rendered inside the ray casters' processes (``fused.FusedEyeRenderer``) against the torch
path (``EyeRenderer``), and `embree` against `embree-mp` bit for bit.

The fused path makes its world rays with the same rounding as torch's einsum, so both cast the same
rays: distance and mu agree to float32 rounding (in fact bit for bit). y differs by the shading
arithmetic alone: both shaders read float32 tables, and on the house's fine level-0 textures each is
3.3e-5 off the float64 reference (``World.luminance_at``) on identical hits, so y gets 5e-5 (forest:
within 1e-5)."""

import multiprocessing

import numpy as np
import pytest
import torch

from hebbvision.body.geometry import random_rotations
from hebbvision.eye.registry import get_eye
from hebbvision.render.fused import FusedEyeRenderer
from hebbvision.render.renderer import EyeRenderer, make_renderer
from hebbvision.scenes import get_world

B = 29  # not a multiple of any chunk size below
BACKENDS = {"embree": {}, "embree-mp": {"num_workers": 2, "min_parallel_rays": 0}}


@pytest.fixture(scope="module", params=["forest", "house"])
def world(request):
    return get_world(request.param, seed=0)


@pytest.fixture(scope="module")
def eye():
    return get_eye("buchner71")


@pytest.fixture(scope="module")
def poses(world):
    gen = torch.Generator().manual_seed(7)
    p = torch.as_tensor(world.goal_position).expand(B, 3) + 0.5 * torch.randn(B, 3, generator=gen)
    return random_rotations(B, gen), p


Y_ATOL = 5e-5


def assert_views_close(fused, ref):
    assert fused.y.dtype == ref.y.dtype and fused.y.shape == ref.y.shape
    np.testing.assert_allclose(fused.y.numpy(), ref.y.numpy(), rtol=0, atol=Y_ATOL)
    np.testing.assert_allclose(fused.distance.numpy(), ref.distance.numpy(), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(fused.mu.numpy(), ref.mu.numpy(), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("mipmap", [True, False], ids=["mip", "level0"])
@pytest.mark.parametrize("k", [1, 4])
def test_fused_views_match_the_torch_path(world, eye, poses, k, mipmap):
    with EyeRenderer(world, eye, subrays=k, mipmap=mipmap) as rend:
        ref = rend.render(*poses)
    assert torch.isinf(ref.distance).any() and torch.isfinite(ref.distance).mean(dtype=torch.float64) > 0.3
    views = {}
    for backend, options in BACKENDS.items():
        with make_renderer(world, eye, subrays=k, backend=backend, mipmap=mipmap, **options) as rend:
            assert isinstance(rend, FusedEyeRenderer)
            views[backend] = rend.render(*poses)
            assert_views_close(views[backend], ref)
            # a second, smaller batch on the same (already started) workers and shared blocks
            small = rend.render(poses[0][:3], poses[1][:3])
            np.testing.assert_allclose(small.y.numpy(), ref.y[:3].numpy(), rtol=0, atol=Y_ATOL)
    # every process renders a chunk with the same kernels on the same scene data: bit for bit
    for field in ("y", "distance", "mu"):
        assert torch.equal(getattr(views["embree"], field), getattr(views["embree-mp"], field)), field


@pytest.mark.parametrize("backend", list(BACKENDS))
def test_without_nearness(world, eye, poses, backend):
    with EyeRenderer(world, eye, subrays=4) as rend:
        ref = rend.render(*poses)
    with make_renderer(world, eye, subrays=4, backend=backend, **BACKENDS[backend]) as rend:
        view = rend.render(*poses, nearness=False)
    np.testing.assert_allclose(view.y.numpy(), ref.y.numpy(), rtol=0, atol=Y_ATOL)
    assert torch.isnan(view.distance).all() and torch.isnan(view.mu).all()


def test_worker_death_raises_then_recovers(world, eye, poses):
    if world.name != "forest":
        pytest.skip("one world is enough")
    with make_renderer(
        world, eye, subrays=1, backend="embree-mp", num_workers=2, min_parallel_rays=0, timeout=20.0
    ) as rend:
        expected = rend.render(*poses)
        victim = multiprocessing.active_children()[0]
        victim.kill()
        victim.join(timeout=5.0)
        with pytest.raises(RuntimeError, match="died"):
            rend.render(*poses)
        assert multiprocessing.active_children() == []
        assert torch.equal(rend.render(*poses).y, expected.y)
    assert multiprocessing.active_children() == []


def test_factory_picks_the_renderer():
    world, eye = get_world("house"), get_eye("icosphere", subdivisions=1)
    cases = [
        ("embree", "auto", FusedEyeRenderer),
        ("embree-mp", "fused", FusedEyeRenderer),
        ("embree", "torch", EyeRenderer),
        ("torch-bruteforce", "auto", EyeRenderer),
    ]
    for backend, shader, cls in cases:
        with make_renderer(world, eye, backend=backend, shader=shader) as rend:
            assert type(rend) is cls, (backend, shader)
    with pytest.raises(ValueError, match="shader = 'fused' needs"):
        make_renderer(world, eye, backend="torch-bruteforce", shader="fused")
    with pytest.raises(ValueError, match="choose auto, torch or fused"):
        make_renderer(world, eye, shader="numba")
    with pytest.raises(ValueError, match="use EyeRenderer"):
        FusedEyeRenderer(world, eye, backend="trimesh")
