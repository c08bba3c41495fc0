"""Other eyes through the same programs: an irregular CompoundRay eye of a few hundred ommatidia
with non-uniform density, with dead ommatidia, bootstrapped and evaluated through the CLIs at test size;
its checkpoint refuses a true eye with other faults unless told otherwise."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hebbvision import load_config
from hebbvision.eye.faults import eye_from_config
from hebbvision.eye.registry import get_eye, write_compoundray
from hebbvision.programs.cli import eval_main
from hebbvision.runs.checkpoint import CheckpointError, load_controller

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "configs" / "smoke.yaml"
DEAD = "[{kind: dead, level: 0.1, seed: 1}]"


def run(args):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, *args]
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def irregular(tmp_path_factory):
    """A CompoundRay file of 240 irregular directions, about 9x denser in front than behind."""
    eye = get_eye("irregular", n=240, seed=3)
    spacing = eye.neighbor_angles().numpy()
    front = eye.directions[:, 0].numpy()
    assert np.median(spacing[front < -0.8]) > 2.5 * np.median(spacing[front > 0.8])
    return write_compoundray(eye, tmp_path_factory.mktemp("eye") / "irregular240.eye")


@pytest.fixture(scope="module")
def trained(irregular, tmp_path_factory):
    out = tmp_path_factory.mktemp("boot") / "irregular"
    eye = ["--eye.name", "compoundray", "--eye.path", str(irregular), "--eye.faults", DEAD]
    proc = run(
        [
            "train.py",
            "--config",
            str(SMOKE),
            *eye,
            "--bootstrap.log_every",
            "100",
            "--bootstrap.checkpoint_every",
            "100",
            "--bootstrap.force_worlds",
            "main",
            "--progress",
            "false",
            "--out",
            str(out),
        ]
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out / "checkpoint.safetensors", eye


def test_an_irregular_compoundray_eye_bootstraps_and_evaluates_through_the_clis(trained, tmp_path):
    checkpoint, _ = trained
    out = tmp_path / "eval"
    proc = run(
        [
            "eval.py",
            "--checkpoint",
            str(checkpoint),
            "--eval.controllers",
            "[checkpoint, pd, pd@true]",
            "--sim.batch_size",
            "13",
            "--progress",
            "false",
            "--out",
            str(out),
        ]
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["eye"]["n"] == 240 and summary["eye"]["faults"] == [["dead", 0.1, 1]]
    assert set(summary["controllers"]) == {"hebbian", "pd", "pd@true"}
    ident = summary["controllers"]["hebbian"]["checkpoint"]
    assert ident["eye_identity"] == summary["eye"]["identity"] != summary["eye"]["nominal_identity"]
    for label in ("hebbian", "pd", "pd@true"):
        assert len(summary["controllers"][label]["runs"]["success"]) == 13
        assert np.isfinite(summary["controllers"][label]["certificate"]["max_real_eigenvalue"])


def test_a_checkpoint_refuses_other_faults_unless_told(trained, tmp_path):
    checkpoint, eye = trained
    other = [*eye[:-1], "[{kind: dead, level: 0.1, seed: 2}]"]
    true = eye_from_config(load_config(SMOKE, other).eye)
    message = r"dead 0.1 \(seed 1\).*dead 0.1 \(seed 2\).*allow_other_faults"
    with pytest.raises(CheckpointError, match=message):
        load_controller(checkpoint, eye=true)
    assert load_controller(checkpoint, eye=true, allow_other_faults=True).n == 240  # damage after learning
    plain = eye_from_config(load_config(SMOKE, eye[:-2]).eye)  # the same map without faults
    with pytest.raises(CheckpointError, match="no faults"):
        load_controller(checkpoint, eye=plain)
    # the eval program refuses it before any simulation, and says how to fly it anyway
    argv = ["--config", str(SMOKE), *other, "--checkpoint", str(checkpoint), "--out", str(tmp_path / "e")]
    assert eval_main(argv) == 2 and not (tmp_path / "e" / "summary.json").exists()
    with pytest.raises(CheckpointError, match="another nominal map"):  # another map is never allowed
        load_controller(checkpoint, eye=get_eye("icosphere", subdivisions=2), allow_other_faults=True)
