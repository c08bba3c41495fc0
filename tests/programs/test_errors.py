"""Every wrong input a message: exit status 2 and one line ``PROG: error: ...`` naming the key or file and
the fix, no traceback (unless --debug), and an earlier run in --out byte-identical. The programs' entry
points (``train_main`` ...: what the console scripts and ./train call) run in this process: what is
checked is their output and files; tests/runs/test_rundir.py runs the programs through subprocess where the
process itself matters (exit statuses, two runs at once, signals, SIGKILL)."""

import math
import os
from pathlib import Path

import pytest
import torch
from safetensors.torch import save_file

from hebbvision.config import ConfigError, config_yaml, load_config
from hebbvision.programs.cli import eval_main, train_main, view_main
from hebbvision.runs.checkpoint import FORMAT, save_checkpoint
from hebbvision.runs.rundir import LOCK_FILE

ROOT = Path(__file__).resolve().parents[2]
SMOKE = str(ROOT / "configs" / "smoke.yaml")
SMALL = ["--config", SMOKE, "--eye.name", "icosphere", "--eye.subdivisions", "1"]
MAINS = {"train": train_main, "eval": eval_main, "view": view_main}


def one_line_error(err: str, *needles: str) -> str:
    """``err`` is one line ``PROG: error: ...`` holding every needle, and no traceback."""
    lines = [line for line in err.strip().splitlines() if "Warning" not in line and line.strip()]
    assert "Traceback" not in err, err
    assert len(lines) == 1 and ": error: " in lines[0], err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def refused(capsys, tmp_path, name: str, args: list[str], *needles: str) -> str:
    """Run program ``name`` with ``args`` and ``--overwrite`` into a directory holding an earlier run of
    that program: exit 2, one line, and the earlier run's files byte-identical, nothing added (a run
    that fails before it starts replaces nothing)."""
    out = tmp_path / "earlier"
    out.mkdir(exist_ok=True)
    program = {"train": "hebbvision-train", "eval": "hebbvision-eval", "view": "hebbvision-view"}[name]
    for file, text in (
        ("run.json", f'{{"program": "{program}"}}'),
        ("config.yaml", "sim: {}\n"),
        ("summary.json", '{"earlier": true}'),
    ):
        (out / file).write_text(text)
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.name != LOCK_FILE}
    quiet = [] if name == "view" else ["--progress", "false"]
    assert MAINS[name]([*args, *quiet, "--out", str(out), "--overwrite"]) == 2
    line = one_line_error(capsys.readouterr().err, *needles)
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.name != LOCK_FILE} == before
    return line


@pytest.fixture
def yaml_file(tmp_path):
    def write(text: str) -> str:
        path = tmp_path / "config.yaml"
        path.write_text(text)
        return str(path)

    return write


# ---- the config: values, YAML files, the command line ---------------------------------------------
@pytest.mark.parametrize(
    ("name", "args", "needles"),
    [
        ("eval", ["--control.k_p", ".inf"], ["control.k_p = inf", "finite"]),
        ("eval", ["--control.k_d", ".nan"], ["control.k_d = nan", "finite"]),
        ("train", ["--bootstrap.duration", ".inf"], ["bootstrap.duration = inf", "finite"]),
        ("train", ["--bootstrap.torque_std", ".inf"], ["bootstrap.torque_std = inf", "finite"]),
        ("eval", ["--eval.goal_position", "[.nan, 0, 1]"], ["eval.goal_position = [nan, 0.0, 1.0]"]),
        ("eval", ["--eval.rot_levels_deg", "[10, .inf]"], ["eval.rot_levels_deg", "finite"]),
        ("view", ["--world.default_luminance", "7"], ["world.default_luminance = 7.0", "[0, 1]"]),
        ("train", ["--dynamics.mass", "-1e-6"], ["dynamics.mass = -1e-06 is not allowed: a mass > 0 kg"]),
        ("train", ["--dynamics.mass", "heavy"], ["dynamics.mass: Expected a float", "heavy", "--help"]),
        ("train", ["--dynamics.mas", "1"], ["unrecognized arguments: --dynamics.mas", "--help"]),
        ("train", ["--render.backend", "bogus"], ["render.backend = 'bogus'", "embree-mp"]),
        ("view", ["--eye.name", "bogus"], ["eye.name = 'bogus'", "buchner71"]),
        ("view", ["--world.name", "bogus"], ["world.name = 'bogus'", "forest", "mesh"]),
    ],
)
def test_impossible_values_are_refused_by_name(capsys, tmp_path, name, args, needles):
    refused(capsys, tmp_path, name, [*SMALL, *args], *needles)


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        ("", ["empty", "a config is a YAML mapping of sections", "configs/smoke.yaml"]),
        ("# nothing but a comment\n", ["empty"]),
        ("- a\n- b\n", ["a YAML list at the top level", "mapping of sections"]),
        ("sim:\n  batch_size: 8\nsim:\n  batch_size: 16\n", ["line 3: 'sim' is given twice (first on line"]),
        ("sim:\n  batch_size: 8\n  batch_size: 16\n", ["line 3: 'batch_size' is given twice", "keep one"]),
        ("sim: [1, 2\n", ["not valid YAML"]),
        ("sim: 5\n", ["sim"]),
        ("dynamics:\n  mass: .inf\n", ["dynamics.mass = inf", "finite"]),
    ],
)
def test_bad_config_files_name_the_file_and_line(capsys, tmp_path, yaml_file, text, needles):
    path = yaml_file(text)
    line = refused(capsys, tmp_path, "train", ["--config", path], *needles)
    if "sim: 5" not in text and "mass" not in text:
        assert path in line
    with pytest.raises(ConfigError):
        load_config(path)  # the Python API refuses it the same way


def test_a_missing_config_file_is_named(capsys, tmp_path):
    refused(capsys, tmp_path, "view", ["--config", str(tmp_path / "none.yaml")], "none.yaml: no such file")


def test_python_tags_in_a_config_never_run(capsys, tmp_path, yaml_file):
    marker = tmp_path / "pwned"
    path = yaml_file(f'sim: !!python/object/apply:os.system ["touch {marker}"]\n')
    refused(capsys, tmp_path, "train", ["--config", path], path, "line 1", "plain values only")
    assert not marker.exists()


def test_debug_or_the_environment_variable_shows_the_traceback(capsys, tmp_path, monkeypatch):
    """(The real exit statuses, 2 and 130, are those of the subprocess runs in tests/runs/test_rundir.py.)"""
    args = [*SMALL, "--control.k_p", ".inf", "--out", str(tmp_path / "o")]
    with pytest.raises(ConfigError, match=r"control\.k_p = inf"):
        train_main([*args, "--debug"])
    monkeypatch.setenv("HEBBVISION_DEBUG", "1")
    with pytest.raises(ConfigError):
        train_main(args)
    monkeypatch.setenv("HEBBVISION_DEBUG", "0")
    assert train_main(args) == 2
    one_line_error(capsys.readouterr().err, "hebbvision-train: error: control.k_p = inf")


# ---- eye files, meshes, worlds without room -------------------------------------------------------
EYE_FILES = {
    "cols.csv": ("x,y,z\n1,0,0\n1,0\n0,0,1\n-1,0,0\n0,1,0\n", ["line 3: expected 3 finite numbers (x y z)"]),
    "nan.csv": ("1,0,0\nnan,1,0\n0,0,1\n-1,0,0\n0,1,0\n", ["line 2: expected 3 finite numbers"]),
    "zero.csv": ("1,0,0\n0,0,0\n0,0,1\n-1,0,0\n0,1,0\n", ["line 2: zero-length direction"]),
    "dup.csv": ("1,0,0\n0,1,0\n0,0,1\n-1,0,0\n2,0,0\n", ["lines 1 and 5 are the same direction: remove one"]),
    "few.csv": ("1,0,0\n0,1,0\n", ["2 directions; an eye needs at least 4"]),
    "cols.eye": ("0 0 0 1 0 0 0.1\n", ["line 1: expected 8 finite numbers", "acceptance_angle"]),
    "nan.eye": ("0 0 0 1 0 0 0.1 0\n0 0 0 nan 1 0 0.1 0\n", ["line 2: expected 8 finite numbers"]),
    "zero.eye": ("0 0 0 1 0 0 0.1 0\n0 0 0 0 0 0 0.1 0\n", ["line 2: zero-length direction"]),
}


@pytest.mark.parametrize("name", sorted(EYE_FILES))
def test_bad_eye_files_name_file_line_and_fix(capsys, tmp_path, name):
    text, needles = EYE_FILES[name]
    path = tmp_path / name
    path.write_text(text)
    kind = "csv" if name.endswith(".csv") else "compoundray"
    refused(capsys, tmp_path, "view", ["--eye.name", kind, "--eye.path", str(path)], str(path), *needles)


@pytest.mark.parametrize("name", ["train", "eval", "view"])
def test_a_missing_eye_file_is_named(capsys, tmp_path, name):
    missing = str(tmp_path / "none.csv")
    eye = ["--eye.name", "csv", "--eye.path", missing]
    refused(capsys, tmp_path, name, ["--config", SMOKE, *eye], missing, "check eye.path")


MESHES = {
    "empty.obj": ("o nothing\n", ["contains no triangles"]),
    "garbage.glb": (bytes(range(256)) * 8, ["could not be loaded as a mesh", "Supported formats"]),
    "nan.obj": (
        "v 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv nan 1 0 0 0 1\nv 0 0 1 1 1 1\nf 1 2 3\nf 1 2 4\n",
        ["1 vertices with NaN or infinite coordinates", "fix or remove them"],
    ),
    "far.obj": (
        "v 1e9 0 0 1 0 0\nv 1000000001 0 0 0 1 0\nv 1e9 1 0 0 0 1\nv 1e9 0 1 1 1 1\nf 1 2 3\nf 1 2 4\n",
        ["reach 1e+09 m from the origin", "resolves only 64 m", "recentre the mesh"],
    ),
}


@pytest.mark.parametrize("name", sorted(MESHES))
def test_meshes_that_would_render_wrong_are_refused_at_load(capsys, tmp_path, name):
    data, needles = MESHES[name]
    path = tmp_path / name
    path.write_bytes(data if isinstance(data, bytes) else data.encode())
    refused(capsys, tmp_path, "view", [*SMALL, "--world.name", "mesh", "--world.path", str(path)], *needles)


@pytest.mark.parametrize("name", ["train", "view"])
def test_a_missing_mesh_is_named(capsys, tmp_path, name):
    missing = str(tmp_path / "scene.glb")
    world = ["--world.name", "mesh", "--world.path", missing]
    refused(capsys, tmp_path, name, [*SMALL, *world], f"{missing}: no such file")


def test_a_world_without_room_fails_before_the_run_starts(capsys, tmp_path):
    tiny = ["--bootstrap.episodes", "8", "--bootstrap.force_episodes", "8", "--sim.batch_size", "8"]
    refused(capsys, tmp_path, "train", [*SMALL, *tiny, "--sim.clearance", "1e6"], "lower sim.clearance")


# ---- checkpoints: edited, foreign, malicious; resume against another config -----------------------
TRAIN = [*SMALL, "--bootstrap.episodes", "16", "--bootstrap.force_episodes", "16", "--sim.batch_size", "8"]


def checkpoint(path: Path, **changes) -> str:
    """A checkpoint as hebbvision-train writes one (of TRAIN's config), its metadata changed as given
    (None: the entry removed)."""
    meta = {
        "kind": "hebbian",
        "law": "bootstrapped",
        "n": 42,
        "eye_name": "icosphere1",
        "eye_identity": "0" * 64,
        "config": config_yaml(load_config(SMOKE, TRAIN[2:])),
        "next_batch": 4,
        "episodes": 32,
        "seconds": 1.0,
    }
    meta = {k: v for k, v in {**meta, **changes}.items() if v is not None}
    save_checkpoint(path, {"A": torch.zeros(42, 3, 42), "B": torch.zeros(42, 3, 42)}, meta)
    return str(path)


class Payload:
    """Pickled, it asks to run a command when unpickled."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def test_malicious_files_are_refused_and_never_run(capsys, tmp_path):
    marker = tmp_path / "pwned"
    pickle = tmp_path / "checkpoint.safetensors"
    torch.save({"A": Payload(marker)}, pickle)  # a torch pickle named like a checkpoint
    refused(capsys, tmp_path, "eval", ["--checkpoint", str(pickle)], str(pickle), "not a safetensors file")
    refused(capsys, tmp_path, "train", [*TRAIN, "--resume", str(pickle)], "not a safetensors file")
    tagged = checkpoint(
        tmp_path / "tagged.safetensors", config=f'sim: !!python/object/apply:os.system ["touch {marker}"]\n'
    )
    line = refused(
        capsys, tmp_path, "eval", ["--checkpoint", tagged], f"the config stored in {tagged}", "plain values"
    )
    assert "python/object/apply:os.system" in line
    refused(capsys, tmp_path, "train", [*TRAIN, "--resume", tagged], f"the config stored in {tagged}")
    assert not marker.exists()


@pytest.mark.parametrize(
    ("changes", "needles"),
    [
        ({"config": None}, ["lacks a valid 'config'", "edited?"]),
        ({"config": "sim: [1, 2\n"}, ["the config stored in", "line 2: not valid YAML"]),
        ({"config": "sim:\n  batch_size: 8\n  batch_size: 9\n"}, ["the config stored in", "given twice"]),
        ({"config": "dynamics:\n  masss: 1\n"}, ["the config stored in", "masss"]),
        ({"config": "- a list\n"}, ["the config stored in", "a YAML list"]),
        ({"eye_identity": None}, ["lacks a valid 'eye_identity'"]),
        ({"n": "42"}, ["its metadata 'n' = '42' is not a whole number >= 1", "edited?"]),
        ({"n": 41}, ["its metadata 'n' = 41 does not fit tensor A of shape (42, 3, 42)"]),
        ({"kind": "evil"}, ["its metadata 'kind' = 'evil' is not one of hebbian, backprop"]),
        ({"next_batch": -5}, ["its metadata 'next_batch' = -5 is not a whole number >= 0"]),
        ({"episodes": 2.5}, ["its metadata 'episodes' = 2.5 is not a whole number >= 0"]),
        ({"gains": {"k_p": math.nan, "k_d": 0.5}}, ["its metadata 'gains'", "to finite numbers"]),
        ({"calibration": {"c_a": 1.0}}, ["its metadata 'calibration'", "c_a, c_b"]),
        ({"eye_nominal_identity": "1" * 64, "eye_faults": []}, ["'eye_identity' differs from"]),
        ({"eye_identity": "zeros"}, ["its metadata 'eye_identity' = 'zeros' is not a sha256"]),
    ],
)
def test_edited_checkpoint_metadata_is_named(capsys, tmp_path, changes, needles):
    path = checkpoint(tmp_path / "edited.safetensors", **changes)
    refused(capsys, tmp_path, "eval", ["--checkpoint", path], path, *needles)  # its config as the base
    with_config = [*SMALL, "--eval.controllers", "[checkpoint]", "--checkpoint", path]
    refused(capsys, tmp_path, "eval", with_config, path, *needles)


@pytest.mark.parametrize(
    "metadata",
    [{"format": FORMAT}, {"format": FORMAT, "meta": "{not json"}, {"format": FORMAT, "meta": "[1]"}],
)
def test_checkpoint_metadata_that_is_not_ours_is_named(capsys, tmp_path, metadata):
    path = tmp_path / "foreign.safetensors"
    save_file({"A": torch.zeros(3)}, str(path), metadata=metadata)
    refused(capsys, tmp_path, "eval", ["--checkpoint", str(path)], str(path), "'meta'", "edited?")
    refused(capsys, tmp_path, "train", [*TRAIN, "--resume", str(path)], str(path), "'meta'")


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (
            ["--bootstrap.torque_std", "8e-12"],
            ["defines the learned statistics", "bootstrap.torque_std (4e-12 in the checkpoint, 8e-12 now)"],
        ),
        (
            ["--world.name", "house", "--run.seed", "5"],
            ["world.name ('forest' in the checkpoint, 'house' now)", "run.seed (0 in the checkpoint, 5 now)"],
        ),
        (["--eye.subdivisions", "2"], ["eye.subdivisions (1 in the checkpoint, 2 now)"]),
        (["--run.seed", "5"], ["run.seed (0 in the checkpoint, 5 now)"]),
        (
            ["--bootstrap.episodes", "64"],
            [
                "bootstrap.episodes (16 in the checkpoint, 64 now) differs",
                '--allow_changes "[bootstrap.episodes]"',
            ],
        ),
        (
            ["--allow_changes", "[world.name]"],
            ["--allow_changes world.name: not a key that may change on resume"],
        ),
    ],
)
def test_resume_refuses_another_experiment_naming_each_key(capsys, tmp_path, args, needles):
    path = checkpoint(tmp_path / "checkpoint.safetensors")
    refused(capsys, tmp_path, "train", [*TRAIN, *args, "--resume", path], *needles)


def test_resume_against_another_config_is_refused_in_python_too(tmp_path):
    from hebbvision.programs.train import train

    path = checkpoint(tmp_path / "run" / "checkpoint.safetensors")
    cfg = load_config(SMOKE, [*TRAIN[2:], "--control.k_p", "2"])
    with pytest.raises(ConfigError, match=r"control\.k_p \(1\.0 in the checkpoint, 2\.0 now\)"):
        train(cfg, resume=path, progress=False)
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["checkpoint.safetensors"]


def test_allow_changes_needs_resume(capsys, tmp_path):
    refused(
        capsys,
        tmp_path,
        "train",
        [*TRAIN, "--allow_changes", "[bootstrap.episodes]"],
        "applies to --resume only",
    )
