"""What a new user meets first: configs by name from any directory, the Gymnasium id after ``import
hebbvision`` (without importing gymnasium or torch there), one version in the package, pyproject.toml,
CHANGELOG.md and CITATION.cff."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

import hebbvision
from hebbvision import load_config
from hebbvision.config import ConfigError
from hebbvision.config.yamlfile import resolve_config, shipped_configs

ROOT = Path(__file__).resolve().parents[2]


def test_shipped_configs_are_the_checkouts_configs_folder():
    assert {n: p.resolve() for n, p in shipped_configs().items()} == {
        p.stem: p.resolve() for p in (ROOT / "configs").glob("*.yaml")
    }


def test_a_config_by_name_from_any_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no configs/ here
    by_name = load_config("forest", ["--sim.batch_size", "8"])
    by_path = load_config(ROOT / "configs" / "forest.yaml", ["--sim.batch_size", "8"])
    assert by_name == by_path
    assert load_config("configs/eval-paper.yaml").eval.trials == 50  # the checkout's spelling still works
    assert load_config("smoke.yaml").sim.batch_size == 16


def test_a_file_of_that_name_wins_over_a_shipped_config(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "forest").write_text("sim:\n  batch_size: 3\n")
    assert resolve_config("forest") == "forest"
    assert load_config("forest").sim.batch_size == 3


def test_an_unknown_config_name_lists_the_shipped_ones(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError, match=r"--config forrest: no such file; .*forest, house"):
        load_config("forrest")


def test_import_hebbvision_registers_the_gymnasium_id_lazily():
    code = (
        "import sys, hebbvision\n"
        "assert 'gymnasium' not in sys.modules and 'torch' not in sys.modules, sorted(sys.modules)\n"
        "import gymnasium\n"
        "spec = gymnasium.spec('hebbvision/PoseStabilization-v0')\n"
        "assert spec.entry_point == 'hebbvision.envs.gym:PoseStabilizationEnv', spec\n"
        "assert 'hebbvision.envs' not in sys.modules\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    # and the other order: gymnasium first
    code = "import gymnasium, hebbvision\nassert 'hebbvision/PoseStabilization-v0' in gymnasium.registry\n"
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def test_one_version_everywhere():
    version = re.search(r'^version = "(.+)"$', (ROOT / "pyproject.toml").read_text(), re.MULTILINE)[1]
    assert hebbvision.__version__ == version
    releases = re.findall(r"^## \[?(\d+\.\d+\.\d+)\]?", (ROOT / "CHANGELOG.md").read_text(), re.MULTILINE)
    assert releases[0] == version, "CHANGELOG.md's newest release is the package version"
    assert releases == sorted(releases, key=lambda v: tuple(map(int, v.split("."))), reverse=True)
    assert re.search(rf"^version: {re.escape(version)}$", (ROOT / "CITATION.cff").read_text(), re.MULTILINE)
