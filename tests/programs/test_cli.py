"""The real programs, run through subprocess as a user would, at tiny sizes."""

import subprocess
import sys
from pathlib import Path

import yaml
from conftest import config_path

ROOT = Path(__file__).resolve().parents[2]


def run(args, **kw):
    return subprocess.run(
        [sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=300, **kw
    )


def test_train_saves_resolved_config(tmp_path):
    out = tmp_path / "run"
    fewer = ["--bootstrap.episodes", "16", "--bootstrap.force_episodes", "16"]
    args = ["--config", config_path("smoke"), "--dynamics.dt", "0.03", *fewer, "--out", str(out)]
    proc = run(["train.py", *args])
    assert proc.returncode == 0, proc.stderr
    saved = yaml.safe_load((out / "config.yaml").read_text())
    assert saved["dynamics"]["dt"] == 0.03


def test_eval_saves_resolved_config(tmp_path):
    """The cheapest real eval (no control: nothing rendered after the goal); tests/evaluation/ does
    more."""
    args = ["eval.py", "--config", config_path("smoke"), "--eval.controllers", "[none]", "--eval.trials", "2"]
    proc = run([*args, "--out", str(tmp_path / "ev")])
    assert proc.returncode == 0, proc.stderr
    saved = yaml.safe_load((tmp_path / "ev" / "config.yaml").read_text())
    assert saved["eval"]["trials"] == 2 and (tmp_path / "ev" / "summary.json").exists()


def test_bad_value_fails_before_any_work(tmp_path):
    out = tmp_path / "never"
    proc = run(["train.py", "--config", config_path("smoke"), "--dynamics.mass", "-1", "--out", str(out)])
    assert proc.returncode == 2
    assert "dynamics.mass = -1.0 is not allowed" in proc.stderr
    assert not out.exists()


def test_help_lists_documented_fields():
    proc = run(["train.py", "--help"])
    assert proc.returncode == 0
    assert "--dynamics.mass" in proc.stdout and "Body mass m, kg" in proc.stdout
