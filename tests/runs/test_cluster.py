"""Runs under a scheduler: SIGTERM and SIGUSR1 stop a training like Ctrl-C (checkpoint, resume command,
exit 143) and it resumes to the very tensors of an uninterrupted run; a full disk at the first or a later
checkpoint is one line and exit 1 with nothing lost; files in foreign text encodings load; and the
smaller messages (a directory passed as a checkpoint, ``--key inf``, an unknown key in a config file, a
refused run and the lock file). Killed checkpoint writes: tests/runs/test_rundir.py and reproduce/."""

import errno
import json
import os
import shlex
import signal
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np
import pytest
import torch

import hebbvision.util.atomic
from hebbvision.config import ConfigError, load_config
from hebbvision.programs import cli
from hebbvision.programs.cli import eval_main, train_main
from hebbvision.runs.checkpoint import CheckpointError, load_checkpoint, load_controller, save_checkpoint
from hebbvision.runs.rundir import LOCK_FILE
from hebbvision.scenes import WorldLoadError, load_world
from hebbvision.util.interrupts import Stopped, deferred_interrupts

ROOT = Path(__file__).resolve().parents[2]
SMOKE = str(ROOT / "configs" / "smoke.yaml")
TINY = ["--config", SMOKE, "--eye.name", "icosphere", "--eye.subdivisions", "1", "--bootstrap.episodes", "16",
        "--bootstrap.force_episodes", "16", "--sim.batch_size", "8", "--progress", "false"]

STOPPED_CHILD = """
import sys, time
from pathlib import Path
from hebbvision.learning import Bootstrapper
from hebbvision.programs.cli import train_main

learn, marker = Bootstrapper.learn, Path(sys.argv[1])

def slow(self, j, batch):
    if j == 2:  # batch 2 is flown: the stop lands while it is learned, and abandons it
        marker.touch()
        time.sleep(600)
    return learn(self, j, batch)

Bootstrapper.learn = slow
sys.exit(train_main(sys.argv[2:]))
"""


def lines(err: str) -> list[str]:
    return [line for line in err.strip().splitlines() if line.strip() and "Warning" not in line]


def one_line_error(err: str, *needles: str) -> str:
    """``err`` is one line ``PROG: error: ...`` holding every needle, and no traceback."""
    assert "Traceback" not in err, err
    (line,) = lines(err)
    assert ": error: " in line, err
    for needle in needles:
        assert needle in line, (needle, line)
    return line


def resume_argv(err: str) -> list[str]:
    """The arguments of the resume command a stopped or failed training printed."""
    command = next(line for line in lines(err) if "resume with: " in line).split("resume with: ", 1)[1]
    argv = shlex.split(command)
    assert argv[0] == "hebbvision-train", command
    return [*argv[1:], "--progress", "false"]


def test_sigterm_stops_a_training_that_resumes_to_the_tensors_of_an_uninterrupted_run(tmp_path, capsys):
    out, marker = tmp_path / "stopped run", tmp_path / "in-batch-2"  # a space: the hints quote it
    args = [sys.executable, "-c", STOPPED_CHILD, str(marker), *TINY, "--out", str(out)]
    child = subprocess.Popen(args, cwd=ROOT, text=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    while not marker.exists():
        assert child.poll() is None, child.stderr.read()
        time.sleep(0.05)
    child.send_signal(signal.SIGTERM)
    err = child.stderr.read()
    assert child.wait(timeout=300) == 143, err
    assert "Traceback" not in err and "interrupted after 16 episodes (SIGTERM): writing a checkpoint" in err
    assert f"tensorboard --logdir {shlex.quote(str(out / 'tb'))}" in err
    _, meta = load_checkpoint(out / "checkpoint.safetensors")
    assert meta["interrupted"] and meta["next_batch"] == 2  # batch 2 abandoned, flown again on resume
    assert train_main(resume_argv(err)) == 0  # the printed command, as a user would paste it
    assert train_main([*TINY, "--out", str(tmp_path / "straight")]) == 0
    capsys.readouterr()
    resumed, meta = load_checkpoint(out / "checkpoint.safetensors")
    straight, straight_meta = load_checkpoint(tmp_path / "straight" / "checkpoint.safetensors")
    assert sorted(resumed) == sorted(straight)
    different = [k for k in straight if not torch.equal(resumed[k], straight[k])]
    assert different == [] and meta["episodes"] == straight_meta["episodes"] == 32


@pytest.mark.parametrize("stop", [signal.SIGTERM, signal.SIGUSR1])
def test_a_scheduler_stop_is_held_back_while_a_file_is_written_and_exits_143(monkeypatch, capsys, stop):
    """SIGTERM, and SIGUSR1 that SLURM sends ahead of a time limit: held while the block writes, then
    raised as Stopped; the program exits 143 saying which signal stopped it."""
    written = []

    def program(argv):
        with deferred_interrupts():
            os.kill(os.getpid(), stop)
            written.append("whole")  # reached: the signal waits for the block
        return 0

    module = types.SimpleNamespace(main=program)
    monkeypatch.setattr(cli, "importlib", types.SimpleNamespace(import_module=lambda name: module))
    previous = signal.signal(stop, signal.SIG_DFL)  # as a fresh process has it
    try:
        with pytest.raises(Stopped):
            program([])
        assert cli.run_program("hebbvision-train", "train", []) == 143
        assert signal.getsignal(stop) == signal.SIG_DFL  # put back
    finally:
        signal.signal(stop, previous)
    assert written == ["whole", "whole"]
    assert f"hebbvision-train: stopped by {signal.Signals(stop).name}" in capsys.readouterr().err


class FullDisk:
    """A file on a disk that fills up: the first 4 KiB are written, then ENOSPC."""

    def __init__(self, fh):
        self.fh = fh

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.fh.close()

    def write(self, data):
        self.fh.write(data[:4096])
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def fill_disk_at(monkeypatch, nth: int, name: str = "checkpoint.safetensors") -> None:
    """The ``nth`` write (1-based) of file ``name`` and every later one find the disk full."""
    real_open, count = open, [0]

    def opened(file, mode="r", *args, **kwargs):
        fh = real_open(file, mode, *args, **kwargs)
        if mode == "wb" and f".{name}." in str(file):
            count[0] += 1
            return FullDisk(fh) if count[0] >= nth else fh
        return fh

    monkeypatch.setattr(hebbvision.util.atomic, "open", opened, raising=False)


@pytest.mark.parametrize("name", ["checkpoint.safetensors", "config.yaml"])  # the first checkpoint; the start
def test_a_full_disk_before_a_checkpoint_is_one_line_and_frees_the_directory(tmp_path, monkeypatch, capsys,
                                                                              name):
    out = tmp_path / "runs" / "full"
    fill_disk_at(monkeypatch, 1, name)
    assert train_main([*TINY, "--bootstrap.checkpoint_every", "1", "--out", str(out)]) == 1
    one_line_error(capsys.readouterr().err, f"{out / name}: cannot be written (No space left on device): "
                   "free space", "run the same command again")
    assert list(tmp_path.iterdir()) == []  # nothing to keep: the same command may simply run again


def test_a_full_disk_at_a_later_checkpoint_keeps_the_last_one_and_resumes(tmp_path, monkeypatch, capsys):
    out = tmp_path / "full"
    fill_disk_at(monkeypatch, 2)
    assert train_main([*TINY, "--bootstrap.checkpoint_every", "1", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    one_line_error(err, f"{out / 'checkpoint.safetensors'}: cannot be written (No space left on device)",
                   "then resume with: hebbvision-train --config")
    _, meta = load_checkpoint(out / "checkpoint.safetensors")  # the first checkpoint, whole
    assert meta["next_batch"] == 1 and meta["episodes"] == 8
    assert sorted(p.name for p in out.iterdir()) == [LOCK_FILE, "checkpoint.safetensors", "config.yaml",
                                                     "run.json", "tb"]
    monkeypatch.undo()  # space freed
    assert train_main(resume_argv(err)) == 0
    capsys.readouterr()
    assert load_checkpoint(out / "checkpoint.safetensors")[1]["episodes"] == 32


def test_a_full_disk_under_tensorboard_names_its_directory():
    """TensorBoard's writer raises OSErrors without a file name; the programs then name tb/."""
    from hebbvision.runs.tensorboard import raised_by_tensorboard

    def raised(filename: str) -> OSError:
        code = compile("raise OSError(28, 'No space left on device')", filename, "exec")
        try:
            exec(code)
        except OSError as err:
            return err
        raise AssertionError("not raised")

    writer = str(Path("site-packages", "tensorboard", "summary", "writer", "record_writer.py"))
    assert raised_by_tensorboard(raised(writer)) and not raised_by_tensorboard(raised("elsewhere.py"))


def test_a_full_disk_at_the_end_of_an_evaluation_keeps_its_work_items(tmp_path, monkeypatch, capsys):
    out = tmp_path / "eval"
    args = [*TINY, "--eval.controllers", "[pd, none]", "--eval.trials", "1", "--out", str(out)]
    fill_disk_at(monkeypatch, 1, "summary.json")
    assert eval_main(args) == 1
    one_line_error(capsys.readouterr().err, f"{out / 'summary.json'}: cannot be written (No space left",
                   f"then continue with the same command and --resume --out {out}")
    monkeypatch.undo()  # space freed
    assert eval_main([*args, "--resume"]) == 0
    capsys.readouterr()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["resumed_items"] == len(list((out / "items").glob("*.npz"))) > 0  # nothing flown again


def test_resume_refuses_a_batch_counter_past_the_end_of_the_run(tmp_path, capsys):
    out = tmp_path / "run"
    assert train_main([*TINY, "--out", str(out)]) == 0
    capsys.readouterr()
    path = out / "checkpoint.safetensors"
    tensors, meta = load_checkpoint(path)
    save_checkpoint(path, tensors, {**meta, "next_batch": 40})
    assert train_main([*TINY, "--resume", str(path)]) == 2
    err = capsys.readouterr().err
    one_line_error(err, "its metadata 'next_batch' = 40 is past the end of the run (4 batches")
    # the identity edited together with the nominal one: named against the eye the config rebuilds
    save_checkpoint(path, tensors, {**meta, "eye_identity": "0" * 64, "eye_nominal_identity": "0" * 64})
    cfg = load_config(SMOKE, TINY[2:-2])
    from hebbvision.eye.faults import eye_from_config

    with pytest.raises(CheckpointError, match=r"learned with eye 'icosphere1'.*identity 000000000000"):
        load_controller(path, eye=eye_from_config(cfg.eye))
    with pytest.raises(CheckpointError, match=r"is a directory: pass the checkpoint file inside it \("):
        load_controller(out)


def test_a_refused_run_leaves_the_lock_file_as_it_was(tmp_path, capsys):
    out = tmp_path / "run"
    assert train_main([*TINY, "--bootstrap.episodes", "8", "--bootstrap.force_episodes", "8", "--out",
                       str(out)]) == 0
    capsys.readouterr()
    before = (out / LOCK_FILE).read_text()
    assert eval_main([*TINY, "--eval.controllers", "[none]", "--out", str(out)]) == 2
    one_line_error(capsys.readouterr().err, "holds a hebbvision-train run")
    assert (out / LOCK_FILE).read_text() == before and "hebbvision-train" in before


def coloured_obj(path: Path, comment: bytes) -> Path:
    """A one-triangle OBJ with vertex colours and ``comment`` (raw bytes) as its first line."""
    body = b"v 0 0 0 0.2 0.2 0.2\nv 1 0 0 0.8 0.8 0.8\nv 0 1 0 0.5 0.5 0.5\nf 1 2 3\n"
    path.write_bytes(b"# " + comment + b"\n" + body)
    return path


def test_an_obj_with_a_latin1_comment_loads(tmp_path):
    latin1 = coloured_obj(tmp_path / "export.obj", "modèle exporté à Zürich".encode("latin-1"))
    utf8 = coloured_obj(tmp_path / "same.obj", b"plain")
    world, same = load_world(latin1), load_world(utf8)
    assert np.array_equal(world.vertices, same.vertices) and len(world.faces) == 1
    assert np.array_equal(world.vertex_luminance, same.vertex_luminance)
    noise = tmp_path / "noise.obj"
    noise.write_bytes(np.random.default_rng(0).integers(0, 256, 3000, dtype=np.uint8).tobytes())
    with pytest.raises(WorldLoadError, match="no triangles"):
        load_world(noise)


def test_a_missing_optional_package_of_trimesh_is_named_with_its_install(tmp_path, monkeypatch):
    import trimesh

    def without_charset_normalizer(*args, **kwargs):
        raise ModuleNotFoundError("No module named 'charset_normalizer'", name="charset_normalizer")

    monkeypatch.setattr(trimesh, "load", without_charset_normalizer)
    path = coloured_obj(tmp_path / "export.obj", b"x")
    with pytest.raises(WorldLoadError, match=r"needs the Python package 'charset_normalizer'.*pip install "
                       r"charset-normalizer"):
        load_world(path)


@pytest.mark.parametrize("value", ["inf", "-inf", "nan"])
def test_a_non_finite_override_asks_for_a_finite_number(value):
    with pytest.raises(ConfigError, match=rf"control\.k_p = {value} is not allowed: a finite number"):
        load_config(SMOKE, ["--control.k_p", value])


def test_an_unknown_key_in_a_config_file_names_the_file_and_the_line(tmp_path):
    path = tmp_path / "typo.yaml"
    path.write_text("run:\n  seed: 1\nsim:\n  batch_size: 8\n  batchsize: 9\n")
    with pytest.raises(ConfigError, match=rf"{path}: line 5: unknown key 'batchsize' in section 'sim'"):
        load_config(path)
