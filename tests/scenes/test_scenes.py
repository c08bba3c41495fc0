"""Scenes: the World record and its reference shader, procedural worlds, textures, and mesh loading."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import trimesh
from scipy.ndimage import gaussian_filter, map_coordinates

from hebbvision.scenes import (
    NoLuminanceError,
    World,
    WorldCollection,
    WorldLoadError,
    available_worlds,
    get_world,
    load_world,
    random_world,
    random_world_collection,
    sample_texture,
)
from hebbvision.scenes import textures as tx
from hebbvision.scenes.primitives import box

GENERATORS = (tx.bark, tx.leaves, tx.grass, tx.gravel, tx.bricks, tx.siding, tx.roof_tiles)
QUANT = 1.0 / 255.0  # 8-bit colour in files: round trips agree to half of this, we allow one step


@pytest.fixture(scope="module")
def forest() -> World:
    return get_world("forest", seed=0)


@pytest.fixture(scope="module")
def house() -> World:
    return get_world("house", seed=0)


@pytest.fixture(scope="module")
def randoms() -> list[World]:
    return [
        random_world(seed, kind) for seed, kind in enumerate(("field", "clutter", "room", "mixed", "room"))
    ]


def _triangle_world(uv: np.ndarray, texture: np.ndarray | None, lum=(1.0, 1.0, 1.0)) -> World:
    """One triangle (0,0,0), (1,0,0), (0,1,0) with the given per-vertex uv, luminance and texture."""
    return World(
        name="triangle",
        vertices=np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.float32),
        faces=np.array([[0, 1, 2]], dtype=np.int32),
        vertex_luminance=np.asarray(lum, dtype=np.float32),
        uv=None if texture is None else np.asarray(uv, dtype=np.float32),
        face_texture=None if texture is None else np.zeros(1, dtype=np.int32),
        textures=() if texture is None else (np.asarray(texture, dtype=np.float32),),
        sky_luminance=0.7,
        goal_position=np.zeros(3),
        flight_box=np.zeros((2, 3)),
    )


def _box_world(textured: bool, seed: int = 0) -> World:
    """A 1 × 2 × 0.5 m box: random 16 × 16 texture (uv beyond 1, so wrapping) or random vertex luminance."""
    rng = np.random.default_rng(seed)
    part = box(np.array([1.0, 2.0, 0.5]), 0.4)
    n_v, n_f = len(part.vertices), len(part.faces)
    return World(
        name="box",
        vertices=part.vertices.astype(np.float32),
        faces=part.faces.astype(np.int32),
        vertex_luminance=np.ones(n_v, np.float32) if textured else rng.random(n_v).astype(np.float32),
        uv=part.uv.astype(np.float32) if textured else None,
        face_texture=np.zeros(n_f, np.int32) if textured else None,
        textures=(rng.random((16, 16)).astype(np.float32),) if textured else (),
        sky_luminance=0.9,
        goal_position=np.zeros(3),
        flight_box=np.zeros((2, 3)),
    )


def _random_hits(world: World, n: int = 400, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    bary = rng.random((n, 2))
    bary = np.where(bary.sum(1, keepdims=True) > 1, 1 - bary, bary)  # fold into the triangle
    return rng.integers(0, world.n_faces, n), bary


def _object_distance(world: World, point: np.ndarray) -> float:
    """Distance from ``point`` to the nearest triangle of any non-ground object."""
    faces = np.concatenate(
        [np.arange(o.face_start, o.face_stop) for o in world.objects if o.kind != "ground"]
    )
    triangles = world.vertices[world.faces[faces]].astype(np.float64)
    points = np.broadcast_to(point, (len(triangles), 3))
    return float(np.linalg.norm(trimesh.triangles.closest_point(triangles, points) - points, axis=1).min())


def _horizontal_ranges(world: World, n: int = 72) -> tuple[np.ndarray, np.ndarray]:
    """(azimuths, distances) of horizontal rays from the goal; inf where a ray hits nothing."""
    azimuth = np.linspace(0, 2 * np.pi, n, endpoint=False)
    directions = np.stack([np.cos(azimuth), np.sin(azimuth), np.zeros(n)], axis=1)
    origins = np.tile(world.goal_position, (n, 1))
    caster = world.to_trimesh().ray  # Embree when embreex is installed
    locations, index, _ = caster.intersects_location(origins, directions, multiple_hits=False)
    distance = np.full(n, np.inf)
    distance[index] = np.linalg.norm(locations - origins[index], axis=1)
    return azimuth, distance


# ------------------------------------------------------------------------------------- reference shader


def test_luminance_at_interpolates_vertex_luminance_and_misses_get_sky():
    world = _triangle_world(None, None, lum=(0.2, 0.6, 1.0))
    got = world.luminance_at(np.array([0, 0, 0, -1]), np.array([[0, 0], [1, 0], [0.25, 0.5], [0.3, 0.3]]))
    expected = [0.2, 0.6, 0.25 * 0.2 + 0.25 * 0.6 + 0.5 * 1.0, 0.7]
    np.testing.assert_allclose(got, expected, rtol=1e-6)
    assert got.dtype == np.float32


def test_luminance_at_bilinear_texture_with_wraparound():
    a, b, c, d = 0.1, 0.3, 0.5, 0.9
    texture = [[a, b], [c, d]]  # row 0 is v ∈ [0, 0.5), column 0 is u ∈ [0, 0.5)
    # uv = (1, 0) + (u_bary, v_bary) · 1: shifted by a whole tile, so every lookup also tests the wrap
    world = _triangle_world([[1, 0], [2, 0], [1, 1]], texture, lum=(0.5, 0.5, 0.5))
    bary = np.array([[0.25, 0.25], [0.5, 0.25], [0.0, 0.25], [0.25, 0.75], [0.75, 0.0]])
    # texel centres at 0.25 / 0.75: u = 1.0 ≡ 0 sits halfway between column 1 (wrapped) and column 0;
    # (u, v) = (1.75, 0): exactly column 1, halfway between row 1 (wrapped) and row 0
    expected = np.array([a, (a + b) / 2, (a + b) / 2, c, (b + d) / 2])
    np.testing.assert_allclose(world.luminance_at(np.zeros(5, int), bary), 0.5 * expected, rtol=1e-6)


def test_sample_texture_matches_scipy_periodic_bilinear():
    rng = np.random.default_rng(0)
    image = rng.random((7, 11))
    uv = rng.uniform(-3, 3, size=(500, 2))
    rows, cols = uv[:, 1] * 7 - 0.5, uv[:, 0] * 11 - 0.5  # texel centres at +0.5
    reference = map_coordinates(image, [rows, cols], order=1, mode="grid-wrap")
    np.testing.assert_allclose(sample_texture(image, uv), reference, atol=1e-12)


def test_world_rejects_bad_arrays():
    world = _triangle_world(None, None)
    with pytest.raises(ValueError, match="float32"):
        World(**{**world.__dict__, "vertices": world.vertices.astype(np.float64)})
    with pytest.raises(ValueError, match="out of range"):
        World(**{**world.__dict__, "faces": np.array([[0, 1, 3]], np.int32)})
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        World(**{**world.__dict__, "vertex_luminance": np.array([0, 1, 2], np.float32)})


def test_to_trimesh_vertex_colours_hold_shaded_vertex_luminance(house):
    mesh = house.to_trimesh()
    corner = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    faces = np.arange(0, house.n_faces, 37)
    for k in range(3):
        shaded = house.luminance_at(faces, np.tile(corner[k], (len(faces), 1)))
        stored = mesh.visual.vertex_colors[house.faces[faces, k], 0] / 255.0
        np.testing.assert_allclose(stored, shaded, atol=QUANT)


# ------------------------------------------------------------------------------------------- registry


def test_registry_lists_worlds_and_rejects_unknown_names():
    assert {"forest", "house", "random"} <= set(available_worlds())
    with pytest.raises(ValueError, match=r"forest.*house"):
        get_world("jungle")


@pytest.mark.parametrize("name", ["forest", "house", "random"])
def test_worlds_are_seeded(name):
    a, b, c = get_world(name, seed=3), get_world(name, seed=3), get_world(name, seed=4)
    for field in ("vertices", "faces", "vertex_luminance", "uv", "face_texture"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert all(np.array_equal(x, y) for x, y in zip(a.textures, b.textures))
    assert a.vertices.shape != c.vertices.shape or not np.array_equal(a.vertices, c.vertices)


# ------------------------------------------------------------------------------------ procedural worlds


def test_forest_trees_are_10_to_15_m_tall(forest):
    trees = [o for o in forest.objects if o.kind == "tree"]
    assert 40 <= len(trees) <= 80
    heights = np.array([o.hi[2] - o.lo[2] for o in trees])
    assert heights.min() >= 10.0 and heights.max() <= 15.0
    np.testing.assert_allclose([o.lo[2] for o in trees], 0.0, atol=1e-6)  # rooted on the ground


def test_forest_has_a_clearing_and_structure_all_around(forest):
    assert _object_distance(forest, forest.goal_position) >= 3.5
    azimuth, distance = _horizontal_ranges(forest)
    assert np.mean(distance < 20.0) > 0.3  # trunks, saplings, bushes at eye level
    # every 90° sector has something within 20 m: structure all around, not on one side
    sector = (azimuth // (np.pi / 2)).astype(int)
    assert all(np.any(distance[sector == k] < 20.0) for k in range(4))


def test_house_goal_faces_the_facade_and_one_side_is_open(house):
    azimuth, distance = _horizontal_ranges(house)
    assert 4.0 <= distance[0] <= 6.0  # straight ahead (+X): the main facade
    behind = np.abs(np.angle(np.exp(1j * (azimuth - np.pi)))) < np.pi / 3
    assert np.mean(np.isinf(distance[behind])) > 0.9  # open lawn behind the goal
    assert np.mean(distance[~behind] < 30.0) > 0.6
    assert _object_distance(house, house.goal_position) >= 2.5
    kinds = {o.kind for o in house.objects}
    assert {"wall", "roof", "window", "door", "tree", "car", "shed", "fence", "hedge"} <= kinds


def test_worlds_stay_small_and_flight_boxes_are_clear(forest, house, randoms):
    for world in (forest, house, *randoms):
        assert world.n_faces <= 100_000, world.name
        lo, hi = world.flight_box
        assert np.all(lo < world.goal_position) and np.all(world.goal_position < hi) and lo[2] > 0.1
        corners = np.array(np.meshgrid(*world.flight_box.T)).reshape(3, -1).T
        reach = np.linalg.norm(corners - world.goal_position, axis=1).max()
        assert _object_distance(world, world.goal_position) >= max(1.5, reach), world.name


def test_random_worlds_vary_in_layout_and_nearness(randoms):
    kinds = {w.name.split("_")[1] for w in randoms}
    assert kinds == {"field", "clutter", "room"}
    near = [np.mean(_horizontal_ranges(w, 36)[1] < 10.0) for w in randoms]
    assert max(near) - min(near) > 0.5  # open fields and enclosing rooms both occur
    assert len({round(w.sky_luminance, 6) for w in randoms}) == len(randoms)
    with pytest.raises(ValueError, match="field"):
        random_world(0, kind="cave")


def test_world_collection_is_deterministic_and_lazy():
    collection = WorldCollection(seed=5, size=4, cache_size=2)
    assert len(collection) == 4
    first = collection[0]
    assert collection[0] is first  # cached
    assert np.array_equal(WorldCollection(seed=5, size=4)[2].vertices, collection[2].vertices)
    assert not np.array_equal(collection[1].vertices, collection[2].vertices)
    assert [w.name for w in random_world_collection(3, seed=5)] == [w.name for w in collection[:3]]
    with pytest.raises(IndexError):
        collection[4]


# ------------------------------------------------------------------------------------------- textures


@pytest.mark.parametrize("generator", GENERATORS, ids=lambda g: g.__name__)
def test_textures_have_contrast_at_the_resolved_scales(generator):
    image = generator(0)
    assert image.shape == (128, 128) and image.dtype == np.float32
    assert 0.0 <= image.min() and image.max() <= 1.0
    assert tx.rms_contrast(image) > 0.1
    # most variance between 1 and 16 cycles per tile: 0.06–1 m features at a 1 m tile
    power = np.abs(np.fft.fft2(image - image.mean())) ** 2
    k = np.hypot(*np.meshgrid(np.fft.fftfreq(128) * 128, np.fft.fftfreq(128) * 128))
    assert power[(k >= 1) & (k <= 16)].sum() / power.sum() > 0.5
    # a 5° ommatidium at ~1.5 m blurs a 1 m tile by σ ≈ 4 px and keeps contrast
    assert tx.rms_contrast(gaussian_filter(image.astype(np.float64), 4, mode="wrap")) > 0.08
    # tileable: the jump across the wrap seam is no bigger than the sharpest interior edge (mortar, laps)
    for axis in (0, 1):
        steps = np.abs(np.diff(image, axis=axis)).mean(axis=1 - axis)
        seam = np.abs(np.take(image, 0, axis=axis) - np.take(image, -1, axis=axis)).mean()
        assert seam <= 1.2 * steps.max()
    np.testing.assert_array_equal(image, generator(0))
    assert not np.array_equal(image, generator(1))


def test_normalize_contrast_sets_mean_and_rms_contrast():
    noise = tx.fractal_noise((64, 64), 4, seed=2)
    image = tx.normalize_contrast(noise, mean=0.5, contrast=0.2)
    assert image.mean() == pytest.approx(0.5, abs=1e-3)
    assert tx.rms_contrast(image) == pytest.approx(0.2, rel=0.02)


# -------------------------------------------------------------------------------------------- loading


@pytest.mark.parametrize("suffix", ["glb", "obj"])
def test_textured_round_trip(tmp_path, suffix):
    world = _box_world(textured=True)
    path = tmp_path / f"box.{suffix}"
    world.to_trimesh(textured=True).export(path)
    loaded = load_world(path, up_axis="+Z")  # trimesh writes the coordinates as given, not glTF's +Y up
    np.testing.assert_allclose(loaded.vertices[loaded.faces], world.vertices[world.faces], atol=1e-6)
    face, bary = _random_hits(world)
    np.testing.assert_allclose(loaded.luminance_at(face, bary), world.luminance_at(face, bary), atol=QUANT)


def test_vertex_colour_ply_round_trip(tmp_path):
    world = _box_world(textured=False)
    world.to_trimesh().export(tmp_path / "box.ply")
    loaded = load_world(tmp_path / "box.ply")
    face, bary = _random_hits(world)
    np.testing.assert_allclose(loaded.luminance_at(face, bary), world.luminance_at(face, bary), atol=QUANT)


def test_procedural_world_ply_round_trip_at_vertices(tmp_path, house):
    house.to_trimesh().export(tmp_path / "house.ply")
    loaded = load_world(tmp_path / "house.ply", goal_position=house.goal_position)
    assert loaded.n_faces == house.n_faces
    corner = np.tile([1.0, 0.0], (house.n_faces, 1))  # vertex 1 of every face
    faces = np.arange(house.n_faces)
    np.testing.assert_allclose(
        loaded.luminance_at(faces, corner), house.luminance_at(faces, corner), atol=QUANT
    )


def test_face_colours_give_each_face_its_own_luminance(tmp_path):
    mesh = trimesh.creation.box(extents=[1, 1, 1])
    mesh.visual.face_colors = np.tile([[255, 0, 0, 255], [0, 0, 255, 255]], (6, 1))
    mesh.export(tmp_path / "faces.ply")
    world = load_world(tmp_path / "faces.ply")
    expected = np.tile([0.2126, 0.0722], 6)  # BT.709 luma of pure red, pure blue
    for k in range(3):
        corner = np.tile(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])[k], (12, 1))
        np.testing.assert_allclose(world.luminance_at(np.arange(12), corner), expected, atol=QUANT)


def test_scene_geometries_are_concatenated_with_their_transforms(tmp_path):
    scene = trimesh.Scene()
    for grey, x in ((60, 10.0), (200, 0.0)):
        mesh = trimesh.creation.box(extents=[1, 1, 1])
        mesh.visual.vertex_colors = [grey, grey, grey, 255]
        scene.add_geometry(mesh, transform=trimesh.transformations.translation_matrix([x, 0, 0]))
    scene.export(tmp_path / "two.glb")
    world = load_world(tmp_path / "two.glb")
    np.testing.assert_allclose(world.vertices.min(axis=0), [-0.5, -0.5, -0.5], atol=1e-6)
    np.testing.assert_allclose(world.vertices.max(axis=0), [10.5, 0.5, 0.5], atol=1e-6)
    np.testing.assert_allclose(world.goal_position, [5.0, 0.0, 0.0], atol=1e-6)  # bounding-box centre
    far = world.vertices[:, 0] > 5
    np.testing.assert_allclose(world.vertex_luminance[far], 60 / 255, atol=1e-6)
    np.testing.assert_allclose(world.vertex_luminance[~far], 200 / 255, atol=1e-6)


def test_load_errors_name_the_file_and_the_fix(tmp_path):
    with pytest.raises(WorldLoadError, match=r"nothing\.obj.*no such file.*ply"):
        load_world(tmp_path / "nothing.obj")
    corrupt = tmp_path / "corrupt.ply"
    corrupt.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 9\n\x00\x01garbage")
    with pytest.raises(WorldLoadError, match=r"corrupt\.ply.*could not be loaded"):
        load_world(corrupt)
    unknown = tmp_path / "mesh.unknownformat"
    unknown.write_text("hello")
    with pytest.raises(WorldLoadError, match=r"unknownformat.*Supported formats"):
        load_world(unknown)
    assert issubclass(WorldLoadError, ValueError)


def test_bare_stl_needs_default_luminance_and_warns(tmp_path):
    trimesh.creation.box(extents=[2, 2, 2]).export(tmp_path / "bare.stl")
    with pytest.raises(NoLuminanceError, match=r"default_luminance=0\.5"):
        load_world(tmp_path / "bare.stl")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        world = load_world(tmp_path / "bare.stl", default_luminance=0.5)
    assert any("no contrast" in str(w.message) for w in caught)
    np.testing.assert_allclose(world.vertex_luminance, 0.5)
    np.testing.assert_allclose(world.flight_box, [[-0.5] * 3, [0.5] * 3], atol=1e-6)
