"""The native Embree cast (``render.embree_native`` + ``views._cast_bodies``) against embreex's
``scene.run`` on the same rays: the same library and scene build, so hits and views agree bit for bit;
the fused renderer uses it where it loads and falls back to embreex where it does not."""

import pickle

import numpy as np
import pytest
import torch

from hebbvision.body.geometry import random_rotations
from hebbvision.eye.registry import get_eye
from hebbvision.render import embree_backend, embree_native, views
from hebbvision.render.embree_backend import build_scene
from hebbvision.render.embree_native import EmbreeNotFound, NativeScene
from hebbvision.render.fused import FusedEyeRenderer
from hebbvision.scenes import get_world


@pytest.fixture(scope="module")
def world():
    return get_world("forest", seed=0)


@pytest.fixture(scope="module")
def poses(world):
    gen = torch.Generator().manual_seed(3)
    b = 9
    p = torch.as_tensor(world.goal_position).expand(b, 3) + 2.0 * torch.randn(b, 3, generator=gen)
    return views.pose_rows(random_rotations(b, gen).numpy(), p.numpy())


@pytest.mark.parametrize("robust", [False, True], ids=["fast", "robust"])
def test_native_hits_equal_embreex_on_the_same_rays(world, poses, robust):
    body = np.random.default_rng(0).normal(size=(500, 3)).astype(np.float32)
    body /= np.linalg.norm(body, axis=1, keepdims=True)
    n = len(poses) * len(body)
    origins, dirs = np.empty((n, 3), np.float32), np.empty((n, 3), np.float32)
    views._world_rays(poses, 0, len(poses), body, origins, dirs)
    ref = build_scene(world.vertices, world.faces, robust=robust).run(origins, dirs, output=1)
    scene, scratch = NativeScene(world.vertices, world.faces, robust=robust), views.Scratch()
    hits, native_dirs = scratch.hits(n)
    views._cast_bodies(
        scene.intersect1,
        scene.handle,
        scratch.rayhit,
        poses,
        0,
        len(poses),
        body,
        hits["primID"],
        hits["tfar"],
        hits["u"],
        hits["v"],
        native_dirs,
    )
    hit = ref["primID"] >= 0
    assert 0.2 < hit.mean() < 0.95  # both hits and sky, or the test proves little
    np.testing.assert_array_equal(native_dirs, dirs)
    np.testing.assert_array_equal(hits["primID"], ref["primID"])
    for key in ("tfar", "u", "v"):
        np.testing.assert_array_equal(hits[key][hit], ref[key][hit])
    scene.close()
    scene.close()  # idempotent


@pytest.mark.parametrize("k", [1, 4])
def test_native_views_equal_embreex_views_bit_for_bit(world, poses, k):
    eye = get_eye("buchner71")
    with FusedEyeRenderer(world, eye, subrays=k, backend="embree") as rend:
        assert isinstance(rend._local["native"], NativeScene)  # the fused renderer casts natively
        native = views.render_views(rend._local["native"], rend.eye_rays, poses)
        ref = views.render_views(rend.caster.scene, rend.eye_rays, poses)
    for name in ("y", "distance", "mu"):
        np.testing.assert_array_equal(getattr(native, name), getattr(ref, name))


def test_without_a_native_library_the_fused_renderer_casts_through_embreex(world, poses, monkeypatch):
    monkeypatch.setattr(embree_native, "_candidates", lambda: [])
    embree_native.embree_library.cache_clear()
    try:
        with pytest.raises(EmbreeNotFound, match="pip install embreex"):
            NativeScene(world.vertices, world.faces)
        assert embree_backend.native_scene_or_none(world.vertices, world.faces) is None
        with FusedEyeRenderer(world, get_eye("buchner71"), subrays=1, backend="embree") as rend:
            assert rend._local["native"] is None
            rot = torch.as_tensor(poses[:, :9]).reshape(-1, 3, 3)
            view = rend.render(rot, torch.as_tensor(poses[:, 9:]))
        ref = views.render_views(build_scene(world.vertices, world.faces), rend.eye_rays, poses)
        np.testing.assert_array_equal(view.y.numpy(), ref.y)
    finally:
        embree_native.embree_library.cache_clear()


def test_bad_meshes_and_pickling_are_refused_with_the_reason(world):
    with pytest.raises(ValueError, match=r"names vertex 3, but the mesh has vertices 0\.\.2"):
        NativeScene(np.zeros((3, 3), np.float32), np.array([[0, 1, 3]]))
    with pytest.raises(ValueError, match=r"\(V, 3\) vertices"):
        NativeScene(np.zeros((3, 2), np.float32), np.array([[0, 1, 2]]))
    scene = NativeScene(world.vertices[:3], np.array([[0, 1, 2]]))
    with pytest.raises(TypeError, match="does not pickle"):
        pickle.dumps(scene)


def test_plain_casts_through_the_native_scene_equal_embreex_and_build_no_second_scene(world, poses):
    body = np.random.default_rng(1).normal(size=(300, 3)).astype(np.float32)
    body /= np.linalg.norm(body, axis=1, keepdims=True)
    n = len(poses) * len(body)
    origins, dirs = np.empty((n, 3), np.float32), np.empty((n, 3), np.float32)
    views._world_rays(poses, 0, len(poses), body, origins, dirs)
    outs = []
    for scene in (NativeScene(world.vertices, world.faces), build_scene(world.vertices, world.faces)):
        t, face, bary = np.empty(n, np.float32), np.empty(n, np.int64), np.empty((n, 2), np.float32)
        embree_backend.cast_into(scene, origins, dirs, t, face, bary)
        outs.append((t, face, bary))
    for native, ref in zip(*outs, strict=True):
        np.testing.assert_array_equal(native, ref)  # misses too: t = inf, face = -1, bary = 0
    assert np.isinf(outs[0][0]).any() and (outs[0][1] >= 0).any()
    caster = embree_backend.EmbreeRayCaster(world.vertices, world.faces)
    assert caster.state["scene"] is None  # one BVH per process: embreex's is built only when asked for
    hits = caster.cast(torch.from_numpy(origins), torch.from_numpy(dirs))
    np.testing.assert_array_equal(hits.face.numpy(), outs[1][1])
    assert caster.scene is not None and caster.state["scene"] is caster.scene
