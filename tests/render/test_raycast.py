"""Every ray-cast backend against trimesh's own numpy intersector, on the same scene and rays."""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys

import numpy as np
import pytest
import torch
import trimesh

from hebbvision.render import Hits, available_raycasters, make_raycaster
from hebbvision.render.raycast import RayCaster

# fewer than 0.1 % of rays may flip between hit and miss: those that graze a silhouette edge, where
# float32 and float64 arithmetic legitimately disagree
MAX_FLIP_FRACTION = 1e-3
T_RTOL, BARY_ATOL, POINT_ATOL = 1e-4, 1e-4, 1e-4
# a hit this close (in barycentrics) to a triangle edge may report either neighbour of that edge
EDGE_BARY = 1e-4
MP_OPTIONS = {"num_workers": 2, "min_parallel_rays": 0, "chunk_rays": 512}
FAST_BACKENDS = ["embree", "embree-mp", "warp"]


@pytest.fixture(scope="module")
def scene() -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float32, (F, 3) int32: a ground slab, an icosphere, boxes and a cylinder, ~2.3k triangles."""
    parts = [
        trimesh.creation.box((16.0, 16.0, 0.1)).subdivide().subdivide().subdivide(),
        trimesh.creation.icosphere(subdivisions=3, radius=1.0).apply_translation([0.0, 0.0, 1.5]),
        trimesh.creation.cylinder(radius=0.3, height=3.0, sections=24).apply_translation([3.0, 2.0, 1.5]),
    ]
    for x, y, s in [(-3.0, 1.0, 1.0), (2.5, -2.5, 0.7), (-2.0, -3.0, 1.5), (4.0, 4.0, 0.5)]:
        parts.append(trimesh.creation.box((s, s, 2 * s)).apply_translation([x, y, s + 0.05]))
    mesh = trimesh.util.concatenate(parts)
    return mesh.vertices.astype(np.float32), mesh.faces.astype(np.int32)


@pytest.fixture(scope="module")
def rays() -> tuple[torch.Tensor, torch.Tensor]:
    """(R, 3), (R, 3) float32: 8 origins in free space × 1000 random unit directions (about half miss)."""
    g = torch.Generator().manual_seed(0)
    centres = torch.tensor(
        [
            [0.0, -2.5, 1.0],
            [1.8, 0.0, 0.5],
            [-1.0, 2.0, 2.5],
            [0.0, 0.0, 4.0],
            [5.0, -1.0, 0.3],
            [-4.5, -1.0, 1.2],
            [1.0, 3.5, 0.8],
            [-6.0, 6.0, 6.0],
        ]
    )
    origins = centres.repeat_interleave(1000, dim=0)
    directions = torch.randn(len(origins), 3, generator=g)
    return origins, directions / directions.norm(dim=1, keepdim=True)


@pytest.fixture(scope="module")
def reference(scene, rays) -> Hits:
    return make_raycaster("trimesh", *scene).cast(*rays)


def _make(name: str, scene) -> RayCaster:
    if name == "warp" and name not in available_raycasters():
        pytest.skip("warp-lang is not installed")
    return make_raycaster(name, *scene, **(MP_OPTIONS if name == "embree-mp" else {}))


def _assert_matches(hits: Hits, ref: Hits, origins, directions, scene) -> None:
    """`hits` agrees with the reference `ref` up to edge-grazing rays, and is self-consistent."""
    n = len(ref.t)
    assert hits.t.shape == (n,) and hits.face.shape == (n,) and hits.bary.shape == (n, 2)
    assert (hits.t.dtype, hits.face.dtype, hits.bary.dtype) == (torch.float32, torch.int64, torch.float32)
    flips = (hits.hit != ref.hit).sum().item()
    assert flips <= MAX_FLIP_FRACTION * n, f"{flips} of {n} rays disagree on hit/miss"
    assert 0.2 * n < ref.hit.sum() < 0.9 * n, "the scene should give both hits and misses"
    both = hits.hit & ref.hit
    torch.testing.assert_close(hits.t[both], ref.t[both], rtol=T_RTOL, atol=0.0)
    w = torch.cat([1 - ref.bary.sum(-1, keepdim=True), ref.bary], dim=-1)
    inner = both & (w.min(dim=-1).values > EDGE_BARY)
    assert inner.sum() > 0.9 * both.sum()
    assert torch.equal(hits.face[inner], ref.face[inner])
    torch.testing.assert_close(hits.bary[inner], ref.bary[inner], rtol=0.0, atol=BARY_ATOL)
    miss = ~hits.hit
    assert torch.isinf(hits.t[miss]).all() and (hits.face[miss] == -1).all() and (hits.bary[miss] == 0).all()
    # the hit point rebuilt from (face, bary) lies on the ray at distance t
    v, f = torch.from_numpy(scene[0]), torch.from_numpy(scene[1])
    h = hits.hit
    on_ray = origins[h] + hits.t[h, None] * directions[h]
    torch.testing.assert_close(hits.points(v, f)[h], on_ray, rtol=0.0, atol=POINT_ATOL)


@pytest.mark.parametrize("name", FAST_BACKENDS)
def test_backend_matches_trimesh(name, scene, rays, reference):
    caster = _make(name, scene)
    try:
        _assert_matches(caster.cast(*rays), reference, *rays, scene)
    finally:
        caster.close()


@pytest.mark.parametrize("name", [*FAST_BACKENDS, "trimesh"])
def test_max_distance_makes_farther_hits_misses_and_keeps_the_rest(name, scene, rays):
    caster = _make(name, scene)
    try:
        full, short = caster.cast(*rays), caster.cast(*rays, max_distance=2.0)
    finally:
        caster.close()
    near = full.hit & (full.t <= 2.0)
    assert 0.1 * len(near) < near.sum() < full.hit.sum()  # some hits kept, some dropped
    assert torch.equal(short.hit, near)  # Embree stops at 2 m and finds exactly the nearer hits
    assert torch.equal(short.t[near], full.t[near]) and torch.equal(short.face[near], full.face[near])
    assert torch.isinf(short.t[~near]).all() and (short.face[~near] == -1).all()
    assert (short.bary[~near] == 0).all()


def test_bruteforce_matches_trimesh(scene, rays, reference):
    # R × F work: a fifth of the rays keeps this reference of the reference at about a second
    keep = torch.arange(0, len(rays[0]), 5)
    o, d = rays[0][keep], rays[1][keep]
    ref = Hits(reference.t[keep], reference.face[keep], reference.bary[keep])
    _assert_matches(make_raycaster("torch-bruteforce", *scene).cast(o, d), ref, o, d, scene)


def test_reference_agrees_with_itself_on_the_ray(scene, rays, reference):
    """The reference's own (face, bary) must rebuild the point at distance t, or nothing above means much."""
    v, f = torch.from_numpy(scene[0]), torch.from_numpy(scene[1])
    h = reference.hit
    on_ray = rays[0][h] + reference.t[h, None] * rays[1][h]
    torch.testing.assert_close(reference.points(v, f)[h], on_ray, rtol=0.0, atol=POINT_ATOL)


@pytest.mark.parametrize("name", [*FAST_BACKENDS, "torch-bruteforce", "trimesh"])
def test_empty_and_batched_shapes(name, scene, rays):
    caster = _make(name, scene)
    try:
        empty = caster.cast(torch.zeros(0, 3), torch.zeros(0, 3))
        assert empty.t.shape == (0,) and empty.face.shape == (0,) and empty.bary.shape == (0, 2)
        o, d = rays[0][:60].reshape(3, 20, 3), rays[1][:60].reshape(3, 20, 3)
        batched, flat = caster.cast(o, d), caster.cast(rays[0][:60], rays[1][:60])
        assert batched.t.shape == (3, 20) and batched.bary.shape == (3, 20, 2)
        assert torch.equal(batched.face.reshape(-1), flat.face)
        # float64 rays are accepted and cast in float32, so they give the float32 answer
        assert torch.equal(caster.cast(rays[0][:60].double(), rays[1][:60].double()).face, flat.face)
    finally:
        caster.close()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("name", FAST_BACKENDS)
def test_cuda_rays_give_cuda_hits(name, scene, rays, reference):
    caster = _make(name, scene)
    try:
        hits = caster.cast(rays[0].cuda(), rays[1].cuda())
        assert hits.t.is_cuda and hits.face.is_cuda and hits.bary.is_cuda
        _assert_matches(Hits(hits.t.cpu(), hits.face.cpu(), hits.bary.cpu()), reference, *rays, scene)
    finally:
        caster.close()


def test_rejects_mismatched_shapes(scene):
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        make_raycaster("embree", *scene).cast(torch.zeros(4, 3), torch.zeros(5, 3))


def test_registry(scene):
    assert {"embree", "embree-mp", "trimesh", "torch-bruteforce"} <= set(available_raycasters())
    with pytest.raises(KeyError, match="unknown ray caster"):
        make_raycaster("no-such-backend", *scene)


@pytest.mark.parametrize("share_scene", [True, False], ids=["inherited-scene", "own-scene"])
def test_embree_mp_is_bit_identical_to_embree(scene, rays, share_scene):
    single = make_raycaster("embree", *scene)
    with make_raycaster("embree-mp", *scene, **MP_OPTIONS, share_scene=share_scene) as mp_caster:
        # a small cast then a larger one: the second grows the shared ray buffer under the workers
        for n in (1500, len(rays[0])):
            a, b = single.cast(rays[0][:n], rays[1][:n]), mp_caster.cast(rays[0][:n], rays[1][:n])
            assert torch.equal(a.face, b.face) and torch.equal(a.t, b.t) and torch.equal(a.bary, b.bary)


def test_embree_mp_close_leaves_no_children(scene, rays):
    caster = make_raycaster("embree-mp", *scene, **MP_OPTIONS)
    assert multiprocessing.active_children() == [], "workers must start lazily"
    caster.cast(*rays)
    assert len(multiprocessing.active_children()) == 2
    caster.close()
    assert multiprocessing.active_children() == []
    caster.close()  # idempotent
    with make_raycaster("embree-mp", *scene, **MP_OPTIONS) as c:
        c.cast(*rays)
    assert multiprocessing.active_children() == []


def test_embree_mp_takes_over_another_casters_workers_for_its_mesh(scene, rays):
    other_mesh = (scene[0] + np.float32(0.25), scene[1][::2].copy())  # another world
    single = make_raycaster("embree", *other_mesh)
    with make_raycaster("embree-mp", *scene, **MP_OPTIONS) as first:
        first.cast(*rays)
        workers = sorted(c.pid for c in multiprocessing.active_children())
        with make_raycaster("embree-mp", *other_mesh, **MP_OPTIONS) as second:
            assert second.take_workers(first)  # no fork: the same processes load the other mesh
            assert sorted(c.pid for c in multiprocessing.active_children()) == workers
            assert first.pool_for(10**9) is not second.pool_for(10**9)  # first starts afresh
            first.close()
            a, b = single.cast(*rays), second.cast(*rays)
            assert torch.equal(a.face, b.face) and torch.equal(a.t, b.t) and torch.equal(a.bary, b.bary)
            assert not second.take_workers(first)  # it has workers already
            assert not make_raycaster("embree-mp", *scene, num_workers=1).take_workers(second)  # other kind
            assert not make_raycaster("embree-mp", *scene, **MP_OPTIONS).take_workers(single)  # none to take
    assert multiprocessing.active_children() == []


def test_embree_mp_worker_crash_raises_then_recovers(scene, rays):
    with make_raycaster("embree-mp", *scene, **MP_OPTIONS, timeout=20.0) as caster:
        expected = caster.cast(*rays)
        victim = multiprocessing.active_children()[0]
        os.kill(victim.pid, signal.SIGKILL)
        victim.join(timeout=5.0)
        with pytest.raises(RuntimeError, match="died"):
            caster.cast(*rays)
        assert multiprocessing.active_children() == []
        assert torch.equal(caster.cast(*rays).face, expected.face)


def test_warp_without_warp_says_how_to_install(scene, monkeypatch):
    monkeypatch.setitem(sys.modules, "warp", None)  # makes `import warp` raise ImportError
    with pytest.raises(ImportError, match="pip install warp-lang"):
        make_raycaster("warp", *scene)
