"""Bringing one's own world: each format's up axis honoured (glTF is +Y up), and the observability check
(Prop. 1: the contrast matrix at the goal) that train and eval run before they fly."""

import warnings

import numpy as np
import pytest
import trimesh

from hebbvision import load_config, load_world
from hebbvision.control import OBSERVABLE_EIGENVALUE, ObservabilityWarning, observability
from hebbvision.sim.simulator import Simulator


def _coloured(mesh: trimesh.Trimesh, grey) -> trimesh.Trimesh:
    mesh.visual.vertex_colors = np.column_stack([grey, grey, grey, np.full_like(grey, 255)])
    return mesh


def _upright_scene_y_up() -> trimesh.Scene:
    """A 10 m x 10 m floor and a 3 m pole standing on it, written +Y up as glTF requires."""
    floor = trimesh.creation.box(extents=[10.0, 0.1, 10.0])  # thin in y: the floor lies in x-z
    floor.apply_translation([0.0, -0.05, 0.0])
    pole = trimesh.creation.box(extents=[0.2, 3.0, 0.2])
    pole.apply_translation([2.0, 1.5, -1.0])  # up +Y; -1 along +Z is +1 along -Z
    scene = trimesh.Scene()
    for mesh, grey in ((floor, 80), (pole, 200)):
        scene.add_geometry(_coloured(mesh, np.full(len(mesh.vertices), grey, dtype=np.uint8)))
    return scene


def test_a_y_up_gltf_world_loads_upright(tmp_path, capsys):
    path = tmp_path / "yup.glb"
    _upright_scene_y_up().export(path)
    world = load_world(path)
    lo, hi = world.vertices.min(axis=0), world.vertices.max(axis=0)
    np.testing.assert_allclose([lo[2], hi[2]], [-0.1, 3.0], atol=1e-5)  # the floor below, the pole up +Z
    np.testing.assert_allclose([lo[0], hi[0], lo[1], hi[1]], [-5, 5, -5, 5], atol=1e-5)
    pole = world.vertices[world.vertices[:, 2] > 0.5]
    np.testing.assert_allclose(pole[:, :2].mean(axis=0), [2.0, 1.0], atol=1e-5)  # glTF -Z is world +Y
    assert "+Y up (the .glb convention" in capsys.readouterr().err

    sideways = load_world(path, up_axis="+Z")  # the override: the file's coordinates as they are
    np.testing.assert_allclose(sideways.vertices[:, 1].max(), 3.0, atol=1e-5)
    assert "+Z up (given" in capsys.readouterr().err


def test_up_axis_from_the_config_and_a_bad_one(tmp_path):
    path = tmp_path / "yup.glb"
    _upright_scene_y_up().export(path)
    cfg = load_config("smoke", ["--world.name", "mesh", "--world.path", str(path), "--world.up_axis", "+Z"])
    assert cfg.world.up_axis == "+Z"
    with pytest.raises(ValueError, match="up_axis"):
        load_config("smoke", ["--world.name", "mesh", "--world.path", str(path), "--world.up_axis", "+X"])


def _room(path, textured: bool):
    """A closed 10 x 10 x 4 m room of uniform grey; ``textured``: random greys on a floor grid of 25 cm."""
    room = trimesh.creation.box(extents=[10.0, 10.0, 4.0])
    parts = [_coloured(room, np.full(len(room.vertices), 128, dtype=np.uint8))]
    if textured:
        n = 41
        x, y = np.meshgrid(np.linspace(-4.9, 4.9, n), np.linspace(-4.9, 4.9, n))
        vertices = np.column_stack([x.ravel(), y.ravel(), np.full(n * n, -1.98)])
        cells = [
            (i * n + j, i * n + j + 1, (i + 1) * n + j, (i + 1) * n + j + 1)
            for i in range(n - 1)
            for j in range(n - 1)
        ]
        quads = [(a, b, c) for a, b, c, _ in cells] + [(b, d, c) for _, b, c, d in cells]
        floor = trimesh.Trimesh(vertices=vertices, faces=np.array(quads), process=False)
        grey = np.random.default_rng(0).integers(20, 235, n * n).astype(np.uint8)
        parts.append(_coloured(floor, grey))
    trimesh.util.concatenate(parts).export(path)
    return path


def _room_config(tmp_path, textured: bool):
    path = _room(tmp_path / f"room-{textured}.ply", textured)
    return load_config(
        "smoke",
        [
            "--world.name",
            "mesh",
            "--world.path",
            str(path),
            "--eval.controllers",
            "[pd]",
            "--eval.certificate",
            "false",
            "--eval.gains",
            "config",
            "--sim.clearance",
            "0.2",
        ],
    )


@pytest.mark.parametrize("textured", [False, True])
def test_contrast_at_the_goal_of_a_room(tmp_path, textured):
    cfg = _room_config(tmp_path, textured)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the uniform room: "uniformly shaded"
        with Simulator(cfg) as sim:
            goal = sim.goal()
            rot, trans = observability(sim.eye, goal.y, goal.mu)
    if textured:  # the floor 2 m below shows every motion (the default worlds: 3-6 and 0.07-0.14)
        assert rot > 10 * OBSERVABLE_EIGENVALUE and trans > 10 * OBSERVABLE_EIGENVALUE
    else:  # one luminance everywhere: no image gradient, C = 0
        assert rot < OBSERVABLE_EIGENVALUE and trans < OBSERVABLE_EIGENVALUE


class _Flown(Exception):
    """Raised where the program would fly its first run or episode."""


def _fail(*args, **kwargs):
    raise _Flown


@pytest.mark.parametrize("program", ["eval", "train"])
@pytest.mark.parametrize("textured", [False, True])
def test_observability_warning_before_any_run_is_flown(tmp_path, monkeypatch, program, textured):
    from hebbvision.programs import evaluate, train

    cfg = _room_config(tmp_path, textured)
    if program == "eval":
        monkeypatch.setattr(evaluate._Flights, "__call__", _fail)
        run = lambda: evaluate.evaluate(cfg, tmp_path / "eval", progress=False)  # noqa: E731
    else:
        monkeypatch.setattr(train, "make_learner", _fail)
        run = lambda: train.train(cfg, tmp_path / "train", progress=False)  # noqa: E731
    with warnings.catch_warnings(record=True) as caught, pytest.raises(_Flown):
        warnings.simplefilter("always")
        run()
    messages = [str(w.message) for w in caught if issubclass(w.category, ObservabilityWarning)]
    if textured:
        assert messages == []
    else:
        assert len(messages) == 1
        assert "rotation and translation cannot be observed at the goal" in messages[0]
        assert "room-False.ply" in messages[0] and "smallest eigenvalue is " in messages[0]
