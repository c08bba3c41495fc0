"""Every wrong input a message: exit status 2 and one line ``PROG: error: ...`` naming the key or file and
the fix, no traceback (unless --debug), nothing written. The programs' entry points (``train_main`` ...:
what the console scripts and ./train call) are run in this process where nothing but their output
matters, through subprocess where the process itself does (the exit status, --debug)."""

import subprocess
import sys
from pathlib import Path

import pytest

from hebbvision.config import ConfigError, load_config
from hebbvision.programs.cli import eval_main, train_main, view_main

ROOT = Path(__file__).resolve().parents[1]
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
    """Run program ``name`` with ``args`` into tmp_path/out: exit 2, one line, nothing written."""
    out = tmp_path / "out"
    quiet = [] if name == "view" else ["--progress", "false"]
    assert MAINS[name]([*args, *quiet, "--out", str(out)]) == 2
    line = one_line_error(capsys.readouterr().err, *needles)
    assert not out.exists(), sorted(out.rglob("*"))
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


def test_debug_shows_the_traceback_and_the_exit_status_is_real(tmp_path):
    args = [sys.executable, "train.py", *SMALL, "--control.k_p", ".inf", "--out", str(tmp_path / "o")]
    plain = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert plain.returncode == 2
    one_line_error(plain.stderr, "hebbvision-train: error: control.k_p = inf")
    debug = subprocess.run([*args, "--debug"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert debug.returncode != 0 and "Traceback" in debug.stderr and "ConfigError" in debug.stderr
