"""The renderer against slow references: the torch shader vs World.luminance_at, the whole pipeline vs
a per-ray loop on trimesh's intersector, nearness vs geometry, mip pyramids vs box filters."""

import numpy as np
import pytest
import torch
from conftest import sphere_world

from hebbvision.body.geometry import random_rotations, random_unit_vectors
from hebbvision.eye.acceptance import acceptance_subrays
from hebbvision.eye.registry import get_eye
from hebbvision.render.raycast import make_raycaster
from hebbvision.render.renderer import make_renderer
from hebbvision.render.shade_kernel import fast_log2, shade_hits
from hebbvision.render.shader import LuminanceShader, _fast_log2, _mip_pyramid
from hebbvision.scenes import get_world

WORLDS = ["forest", "house", "random"]


@pytest.fixture(scope="module", params=WORLDS)
def world(request):
    return get_world(request.param, seed=0)


def random_hits(world, n=20000, seed=0):
    gen = torch.Generator().manual_seed(seed)
    caster = make_raycaster("embree", world.vertices, world.faces)
    origins = torch.as_tensor(world.goal_position, dtype=torch.float32).expand(n, 3)
    dirs = random_unit_vectors((n,), gen)
    return caster.cast(origins, dirs), dirs


def test_shader_matches_reference_shader(world):
    hits, _ = random_hits(world)
    fast = LuminanceShader(world, dtype=torch.float64)(hits).numpy()
    slow = world.luminance_at(hits.face.numpy(), hits.bary.numpy())
    assert hits.hit.float().mean() > 0.3
    np.testing.assert_allclose(fast, slow, atol=2e-6)


def test_mipmapping_blurs_toward_the_texture_mean(world):
    """Zero footprint = level 0 = the reference; a huge footprint reads the 1x1 top of each pyramid."""
    hits, dirs = random_hits(world, 5000)
    shader = LuminanceShader(world, dtype=torch.float64)
    np.testing.assert_allclose(shader(hits, dirs, torch.tensor(0.0)).numpy(), shader(hits).numpy(), atol=1e-9)
    blurred = shader(hits, dirs, torch.tensor(10.0))
    assert blurred.std() < shader(hits).std()
    face = hits.face.clamp(min=0)
    tex = torch.as_tensor(world.face_texture)[face]
    means = torch.tensor([float(np.mean(t)) for t in world.textures], dtype=torch.float64)
    w = torch.stack([1 - hits.bary[:, 0] - hits.bary[:, 1], hits.bary[:, 0], hits.bary[:, 1]], -1).double()
    vlum = (w * torch.as_tensor(world.vertex_luminance)[torch.as_tensor(world.faces).long()[face]]).sum(-1)
    expected = torch.where(tex >= 0, vlum * means[tex.clamp(min=0)], vlum)
    expected = torch.where(hits.hit, expected, torch.full_like(expected, world.sky_luminance))
    np.testing.assert_allclose(blurred.numpy(), expected.numpy(), atol=1e-6)


def test_mip_pyramid_levels_are_box_averages():
    img = torch.rand(16, 8, dtype=torch.float64)
    levels = _mip_pyramid(img)
    assert [tuple(m.shape) for m in levels] == [(16, 8), (8, 4), (4, 2), (2, 1), (1, 1)]
    torch.testing.assert_close(levels[1], img.reshape(8, 2, 4, 2).mean((1, 3)))
    torch.testing.assert_close(levels[-1][0, 0], img.mean())


@pytest.mark.parametrize("shader", ["fused", "torch"])
def test_renderer_matches_a_per_ray_loop_on_trimesh(shader):
    """Whole pipeline (embree, K = 3, no mipmap) vs trimesh's own intersector + the numpy shader."""
    world, eye = get_world("house"), get_eye("icosphere", subdivisions=2)
    gen = torch.Generator().manual_seed(3)
    r = random_rotations(2, gen, torch.float64)
    p = torch.as_tensor(world.goal_position, dtype=torch.float64).expand(2, 3)
    with make_renderer(
        world, eye, subrays=3, backend="embree", dtype=torch.float64, mipmap=False, shader=shader
    ) as rend:
        view = rend.render(r, p)
    rays, weights = acceptance_subrays(eye, 3, 0)
    ref = make_raycaster("trimesh", world.vertices, world.faces)
    for b in range(2):
        d = torch.einsum("ij,rj->ri", r[b], rays.reshape(-1, 3))
        hits = ref.cast(p[b].expand_as(d), d)
        lum = world.luminance_at(hits.face.numpy(), hits.bary.numpy()).reshape(eye.n, 3)
        y = (lum * weights.numpy()).sum(-1)
        # a handful of rays graze triangle edges, where the two engines may pick different faces
        close = np.abs(view.y[b].numpy() - y) < 1e-4
        assert close.mean() > 0.99
        axes = torch.einsum("ij,rj->ri", r[b], eye.directions)
        t_ref = ref.cast(p[b].expand_as(axes), axes).t.double()
        both = torch.isfinite(t_ref) & torch.isfinite(view.distance[b])
        torch.testing.assert_close(view.distance[b][both], t_ref[both], rtol=1e-4, atol=1e-4)
        assert (torch.isfinite(t_ref) == torch.isfinite(view.distance[b])).double().mean() > 0.99


def test_nearness_inside_a_sphere_is_one_over_radius():
    world, eye = sphere_world(radius=20.0), get_eye("buchner71")
    with make_renderer(world, eye, subrays=1, backend="embree") as rend:
        view = rend.render(random_rotations(3, torch.Generator().manual_seed(0)), torch.zeros(3, 3))
    # the icosphere's flat faces are at most 0.06% closer than its vertices (subdivision 6)
    torch.testing.assert_close(view.mu, torch.full_like(view.mu, 1 / 20.0), rtol=1e-3, atol=0)
    assert view.y.min() >= 0 and view.y.max() <= 1


def test_sky_has_zero_nearness():
    world, eye = get_world("house"), get_eye("buchner71")
    with make_renderer(world, eye, subrays=1, backend="embree") as rend:
        up = torch.tensor([[[0.0, 0, -1], [0, 1, 0], [1, 0, 0]]])  # body +X looks straight up
        view = rend.render(up, torch.as_tensor(world.goal_position)[None])
    sky = torch.isinf(view.distance)
    assert sky.any() and (view.mu[sky] == 0).all() and (view.mu[~sky] > 0).all()
    assert torch.allclose(view.y[0, eye.directions[:, 0] > 0.99], torch.tensor(world.sky_luminance))


@pytest.mark.parametrize("shader", ["fused", "torch"])
def test_batch_equals_single_renders(shader):
    world, eye = get_world("forest"), get_eye("buchner71")
    gen = torch.Generator().manual_seed(5)
    r = random_rotations(4, gen)
    p = torch.as_tensor(world.goal_position).expand(4, 3) + 0.3 * torch.randn(4, 3, generator=gen)
    with make_renderer(world, eye, subrays=4, backend="embree", shader=shader) as rend:
        batch = rend.render(r, p)
        for b in range(4):
            single = rend.render(r[b : b + 1], p[b : b + 1])
            torch.testing.assert_close(single.y[0], batch.y[b])
            torch.testing.assert_close(single.mu[0], batch.mu[b])


def test_fast_log2_is_the_same_in_the_kernel_and_in_torch():
    """The mip level's cheap log2: one rule in numba and in torch, within 0.008 of log2, exact at 2^k."""
    gen = torch.Generator().manual_seed(0)
    x = torch.exp(torch.empty(100_000).uniform_(0, 20, generator=gen))
    x = torch.cat([x, 2.0 ** torch.arange(24)]).float()
    kernel = np.array([fast_log2(np.float32(v)) for v in x.numpy()], np.float32)
    np.testing.assert_allclose(kernel, _fast_log2(x).numpy(), rtol=0, atol=4e-6)
    np.testing.assert_allclose(kernel, np.log2(x.double().numpy()), rtol=0, atol=0.008)
    assert (kernel[-24:] == np.arange(24)).all()
    increasing = kernel[:-24][np.argsort(x[:-24].numpy())]  # so x >= 2^k gives fast_log2(x) >= k
    assert (np.diff(increasing) >= 0).all()


@pytest.mark.parametrize("footprints", ["mip", "mip-spread", "level0"])
def test_kernel_shade_hits_matches_the_torch_shader(world, footprints):
    """ "mip-spread": footprints from far below a texel to far above a texture, so that hits land on every
    level and many on the 1x1 top, which the kernel takes without a lookup (the torch shader does one)."""
    hits, dirs = random_hits(world, 5000)
    gen = torch.Generator().manual_seed(1)
    footprint = {
        "mip": torch.full((5000,), 0.02),
        "level0": None,
        "mip-spread": torch.exp(torch.empty(5000).uniform_(-10, 3, generator=gen)),
    }[footprints]
    mipmap = footprint is not None
    shader = LuminanceShader(world)
    ref = shader(hits, dirs if mipmap else None, footprint).numpy()
    fp = footprint.numpy() if mipmap else None
    out = shade_hits(
        shader.tables(),
        hits.face.numpy(),
        hits.bary.numpy(),
        hits.t.numpy(),
        dirs.numpy() if mipmap else None,
        fp,
    )
    np.testing.assert_allclose(out, ref, rtol=0, atol=5e-5)
