"""Run directories: one run per directory (refused unless --overwrite, locked while a run writes it,
config.yaml only once the run has started, nothing left by a run that never started), stale temporary
files of a killed writer, atomic checkpoints under SIGKILL, and resume against another config."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from hebbvision.programs.cli import eval_main, train_main, view_main
from hebbvision.runs.checkpoint import load_checkpoint, save_checkpoint
from hebbvision.runs.rundir import LOCK_FILE, RunDir, RunDirError
from hebbvision.util.provenance import code_version

ROOT = Path(__file__).resolve().parents[2]
SMOKE = str(ROOT / "configs" / "smoke.yaml")
TINY_VIEW = ["--config", SMOKE, "--eye.name", "icosphere", "--eye.subdivisions", "1"]
TINY = [*TINY_VIEW, "--bootstrap.episodes", "16", "--bootstrap.force_episodes", "16", "--sim.batch_size", "8",
        "--progress", "false"]
TINY_EVAL = [*TINY, "--eval.controllers", "[none]", "--eval.trials", "1"]


def files(directory: Path) -> dict[str, bytes]:
    """Every file under ``directory`` (the lock file aside) and its bytes: "nothing lost" compares these."""
    return {
        str(p.relative_to(directory)): p.read_bytes()
        for p in sorted(directory.rglob("*"))
        if p.is_file() and p.name != LOCK_FILE
    }


def one_line_error(err: str, *needles: str) -> str:
    """The program's stderr: one line ``PROG: error: ...`` holding every needle, no traceback."""
    lines = [line for line in err.strip().splitlines() if "Warning" not in line and line.strip()]
    assert "Traceback" not in err, err
    assert len(lines) == 1 and ": error: " in lines[0], err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def program(script: str, args: list[str], **kw):
    return subprocess.Popen([sys.executable, script, *args], cwd=ROOT, text=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, **kw)


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """Two real trainings started at once into the same directory: one writes it, the other is refused
    (exit 2, nothing written). Returns the directory of the run that won, with its seed."""
    out = tmp_path_factory.mktemp("race") / "run"
    procs = {s: program("train.py", [*TINY, "--run.seed", str(s), "--out", str(out)]) for s in (1, 2)}
    results = {seed: (proc.wait(timeout=600), proc.stderr.read()) for seed, proc in procs.items()}
    assert sorted(rc for rc, _ in results.values()) == [0, 2], results
    winner = next(seed for seed, (rc, _) in results.items() if rc == 0)
    _, err = results[3 - winner]
    # usually still running ("being written by another run"); on a very uneven start, already done
    one_line_error(err, str(out))
    assert "being written by another run" in err or "holds an earlier hebbvision-train run" in err
    return out, winner


def test_two_runs_at_once_leave_one_consistent_directory(finished_run):
    out, seed = finished_run
    config = (out / "config.yaml").read_text()
    _, meta = load_checkpoint(out / "checkpoint.safetensors")
    assert f"seed: {seed}" in config and meta["config"] == config
    record = json.loads((out / "run.json").read_text())
    assert record["program"] == "hebbvision-train" and record["code"] == code_version()
    assert json.loads((out / "summary.json").read_text())["episodes"] == 32


def test_a_new_run_never_replaces_a_finished_one(finished_run, capsys):
    out, _ = finished_run
    before = files(out)
    assert train_main([*TINY, "--out", str(out)]) == 2
    one_line_error(capsys.readouterr().err, str(out), "holds an earlier hebbvision-train run", "--overwrite")
    assert eval_main([*TINY_EVAL, "--out", str(out)]) == 2  # eval outputs are kept apart from a training run
    one_line_error(capsys.readouterr().err, "holds a hebbvision-train run", str(out / "eval"))
    assert eval_main([*TINY_EVAL, "--out", str(out), "--overwrite"]) == 2  # not even when told to
    one_line_error(capsys.readouterr().err, "holds a hebbvision-train run")
    # --overwrite, but the run fails to start (its mesh is missing): the earlier run stays whole
    missing = ["--world.name", "mesh", "--world.path", str(out / "missing.obj")]
    assert train_main([*TINY, *missing, "--out", str(out), "--overwrite"]) == 2
    one_line_error(capsys.readouterr().err, "missing.obj", "no such file")
    assert files(out) == before


def test_overwrite_replaces_the_earlier_run_once_the_new_one_started(tmp_path, capsys):
    out = tmp_path / "view"
    assert view_main([*TINY_VIEW, "--out", str(out)]) == 0
    (out / "tb").mkdir()  # something of the earlier run that this program does not write
    first = files(out)
    assert view_main([*TINY_VIEW, "--rpy_deg", "[0, 0, 90]", "--out", str(out)]) == 2
    one_line_error(capsys.readouterr().err, "holds an earlier hebbvision-view run", "--overwrite")
    assert files(out) == first
    assert view_main([*TINY_VIEW, "--rpy_deg", "[0, 0, 90]", "--out", str(out), "--overwrite"]) == 0
    second = files(out)
    assert set(second) == set(first) and not (out / "tb").exists()
    assert second["luminance_cylindrical.png"] != first["luminance_cylindrical.png"]


def test_default_out_is_a_fresh_numbered_directory(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs" / "view-3").mkdir(parents=True)
    assert view_main(TINY_VIEW) == 0
    assert "writing runs/view-4" in capsys.readouterr().err
    assert (tmp_path / "runs" / "view-4" / "luminance_mollweide.png").is_file()
    # a run that fails before it starts leaves no directory behind
    assert view_main([*TINY_VIEW, "--world.name", "mesh", "--world.path", "missing.obj"]) == 2
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["view-3", "view-4"]


def test_a_failed_start_removes_the_directories_it_made(tmp_path, capsys):
    out = tmp_path / "a" / "b" / "run"
    missing = ["--world.name", "mesh", "--world.path", str(tmp_path / "no.obj")]
    assert train_main([*TINY, *missing, "--out", str(out)]) == 2
    one_line_error(capsys.readouterr().err, "no.obj")
    assert list(tmp_path.iterdir()) == []


def test_a_directory_in_use_is_refused(tmp_path, capsys):
    with RunDir.claim(tmp_path / "run", "hebbvision-train") as held:
        holder = rf"being written by another run \(hebbvision-train, pid {os.getpid()}"
        with pytest.raises(RunDirError, match=holder):
            RunDir.claim(tmp_path / "run", "hebbvision-train")
        assert train_main([*TINY, "--out", str(held.path)]) == 2
        one_line_error(capsys.readouterr().err, "being written by another run", "wait for it")
    RunDir.claim(tmp_path / "run", "hebbvision-train").release()  # free again


def test_out_that_cannot_be_a_directory_is_refused(tmp_path, monkeypatch, capsys):
    afile = tmp_path / "afile"
    afile.write_text("keep")
    assert train_main([*TINY, "--out", str(afile)]) == 2
    one_line_error(capsys.readouterr().err, str(afile), "is a file, not a directory")
    assert eval_main([*TINY_EVAL, "--out", str(afile / "eval")]) == 2
    one_line_error(capsys.readouterr().err, f"inside {afile}, which is a file, not a directory")
    assert afile.read_text() == "keep"
    readonly = tmp_path / "readonly"
    readonly.mkdir()
    real_open = os.open

    def denied(path, *args, **kwargs):  # as a read-only directory answers (root ignores chmod)
        if str(path).startswith(str(readonly)):
            raise PermissionError(13, "Permission denied", str(path))
        return real_open(path, *args, **kwargs)

    monkeypatch.setattr(os, "open", denied)
    assert train_main([*TINY, "--out", str(readonly)]) == 2
    err = capsys.readouterr().err
    one_line_error(err, f"cannot write in {readonly}", "Permission denied", "writable --out")
    assert list(readonly.iterdir()) == []


def test_resume_continues_the_run_in_its_own_directory(finished_run, tmp_path, capsys):
    out, seed = finished_run
    run = tmp_path / "run"
    shutil.copytree(out, run)
    ckpt = str(run / "checkpoint.safetensors")
    longer = [*TINY, "--run.seed", str(seed), "--bootstrap.episodes", "24", "--resume", ckpt]
    before = files(run)
    assert train_main(longer) == 2  # more episodes change the plan: only when asked for
    err = capsys.readouterr().err
    one_line_error(err, "bootstrap.episodes (16 in the checkpoint, 24 now)", "--allow_changes")
    longer += ["--allow_changes", "[bootstrap.episodes]"]
    assert train_main([*longer, "--overwrite"]) == 2  # would delete what it continues
    one_line_error(capsys.readouterr().err, "--overwrite would delete the run", "drop --overwrite")
    other = tmp_path / "other"
    other.mkdir()
    (other / "summary.json").write_text("{}")
    assert train_main([*longer, "--out", str(other)]) == 2
    one_line_error(capsys.readouterr().err, f"{other} holds an earlier hebbvision run (summary.json)")
    assert files(run) == before
    assert train_main(longer) == 0  # no --out: the checkpoint's directory
    capsys.readouterr()
    summary = json.loads((run / "summary.json").read_text())
    assert summary["episodes"] == 40 and summary["checkpoint"] == ckpt
    assert "episodes: 24" in (run / "config.yaml").read_text()
    assert len(json.loads((run / "run.json").read_text())["resumed"]) == 1
    assert len(list((run / "tb").glob("events.out.tfevents.*"))) == 2  # the same run's curves, continued


KILLED_WRITER = """
import os, sys, time
import torch
import hebbvision.util.atomic as atomic
import hebbvision.runs.checkpoint as checkpoint

path = sys.argv[1]

def slow(fd):  # the new checkpoint is whole in the temporary file
    open(path + ".written", "w").close()
    time.sleep(600)  # SIGKILLed here: before the fsync and the rename

atomic.os.fsync = slow
checkpoint.save_checkpoint(path, {"A": torch.ones(512, 512)}, {"kind": "hebbian", "v": 2})
"""


def test_sigkill_mid_checkpoint_keeps_the_old_one_and_the_next_start_cleans_up(tmp_path, capsys):
    old_meta = {"kind": "hebbian", "v": 1}
    path = save_checkpoint(tmp_path / "checkpoint.safetensors", {"A": torch.zeros(4)}, old_meta)
    old = path.read_bytes()
    writer = subprocess.Popen([sys.executable, "-c", KILLED_WRITER, str(path)], cwd=ROOT)
    deadline = time.monotonic() + 300
    while not Path(f"{path}.written").exists():
        assert writer.poll() is None and time.monotonic() < deadline, "the writer did not get to write"
        time.sleep(0.1)
    writer.send_signal(signal.SIGKILL)
    writer.wait(timeout=60)
    assert path.read_bytes() == old and load_checkpoint(path)[1]["v"] == 1
    (stale,) = tmp_path.glob(".checkpoint.safetensors.*.tmp")
    assert stale.stat().st_size > 512 * 512 * 4
    # what safetensors' own save_file leaves when killed (checkpoints of earlier versions were written so)
    foreign = tmp_path / ".tmpQcSnPQ"
    foreign.write_bytes(bytes(3_000_000))
    with RunDir.claim(tmp_path, "hebbvision-train", continuing=True):
        assert not stale.exists() and not foreign.exists() and path.read_bytes() == old
    assert "removed 2 temporary file(s) (4.0 MB) that a killed run left" in capsys.readouterr().err


# ---- Ctrl-C: during the imports, during the set-up, twice ------------------------------------------
def interruptible():
    """Run the child with SIGINT at its default: a shell's background jobs inherit it ignored, and
    Python then never raises KeyboardInterrupt (the programs keep an ignored SIGINT ignored, as nohup
    wants)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def catches_sigint(pid: int) -> bool:
    """Whether the process has a SIGINT handler installed yet (Linux: the SigCgt mask in /proc)."""
    status = Path(f"/proc/{pid}/status").read_text()
    caught = int(next(line for line in status.splitlines() if line.startswith("SigCgt:")).split()[1], 16)
    return bool(caught >> (signal.SIGINT - 1) & 1)


def ctrl_c(proc) -> None:
    """What a terminal's Ctrl-C does: SIGINT to the whole process group (workers included)."""
    os.killpg(proc.pid, signal.SIGINT)


@pytest.mark.parametrize("when", ["imports", "set-up"])
def test_ctrl_c_before_the_run_starts_exits_130_and_leaves_nothing(tmp_path, when):
    out = tmp_path / "run"
    # the parallel renderer's worker processes get the Ctrl-C too
    args = [*TINY, "--render.backend", "embree-mp", "--render.workers", "1", "--out", str(out)]
    proc = program("train.py", args, preexec_fn=interruptible, start_new_session=True)
    deadline = time.monotonic() + 300
    if when == "imports":
        while not catches_sigint(proc.pid):  # the interpreter is up (under load this can take a while)
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.01)
        time.sleep(1.0)  # the programs' imports take seconds
    else:
        while not (out / LOCK_FILE).exists():  # claimed: the world, renderer and learner are next
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
    ctrl_c(proc)
    rc = proc.wait(timeout=300)
    err = proc.stderr.read()
    assert rc == 130, err
    assert "Traceback" not in err and "hebbvision-train: interrupted" in err, err
    assert not out.exists()


def test_a_ctrl_c_swallowed_during_the_imports_still_stops_the_program(monkeypatch, capsys):
    """trimesh imports scipy and networkx under ``except BaseException``: a Ctrl-C landing there was
    swallowed, and the run went on to the end with exit 0 (CI, stop 21). The imports hold it back now."""
    import types

    import hebbvision.programs.cli as cli

    ran = []

    def import_like_trimesh(name):
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.5)  # the signal is handled here, inside the try
        except BaseException:  # what trimesh does with its optional imports
            pass
        return types.SimpleNamespace(main=lambda argv: ran.append(argv) or 0)

    monkeypatch.setattr(cli, "importlib", types.SimpleNamespace(import_module=import_like_trimesh))
    # Python's own handler, as in a terminal (pytest-xdist's workers run with SIGINT ignored)
    outer = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        assert cli.run_program("hebbvision-train", "train", []) == 130
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # put back after the imports
    finally:
        signal.signal(signal.SIGINT, outer)
    assert ran == [] and "hebbvision-train: interrupted" in capsys.readouterr().err


def test_an_error_after_a_swallowed_ctrl_c_is_reported_as_the_interruption(monkeypatch, capsys):
    """A Ctrl-C during the set-up that a library swallows stops the renderer's worker all the same (the
    whole process group gets it), and the program then finds the worker dead: that is the interruption,
    exit 130, not a crash (CI: exit 1). Without a Ctrl-C the same error is still raised."""
    import types

    import hebbvision.programs.cli as cli

    def set_up_like_trimesh(argv):
        if argv:
            try:
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.5)  # the signal is handled here, inside the try
            except BaseException:  # what trimesh does around its lazy imports
                pass
        raise RuntimeError("hebbvision-worker: worker 0 (pid 1) died, exit code 1")

    program = types.SimpleNamespace(main=set_up_like_trimesh)
    monkeypatch.setattr(cli, "importlib", types.SimpleNamespace(import_module=lambda name: program))
    outer = signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a terminal
    try:
        with pytest.raises(RuntimeError, match="died"):
            cli.run_program("hebbvision-train", "train", [])
        assert cli.run_program("hebbvision-train", "train", ["ctrl-c"]) == 130
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # put back
    finally:
        signal.signal(signal.SIGINT, outer)
    err = capsys.readouterr().err
    expected = "hebbvision-train: interrupted (RuntimeError after the Ctrl-C: hebbvision-worker: worker 0"
    assert expected in err and "Traceback" not in err


def test_a_second_ctrl_c_waits_for_the_checkpoint_and_summary(tmp_path, monkeypatch, request):
    """Deterministically: Ctrl-C in the second batch, and again while the final checkpoint is written."""
    import hebbvision.programs.train as program_module
    from hebbvision.config import load_config
    from hebbvision.learning import Bootstrapper

    learn, save = Bootstrapper.learn, program_module.save_learner_checkpoint

    def interrupted(self, j, batch):
        if j == 1:
            raise KeyboardInterrupt
        return learn(self, j, batch)

    def interrupted_again(path, learner, snap, seconds, extra):
        os.kill(os.getpid(), signal.SIGINT)  # arrives while the checkpoint is being written
        return save(path, learner, snap, seconds, extra)

    monkeypatch.setattr(Bootstrapper, "learn", interrupted)
    monkeypatch.setattr(program_module, "save_learner_checkpoint", interrupted_again)
    cfg = load_config(SMOKE, TINY[2:-2])
    # Ctrl-C as in a terminal, also when pytest itself runs with SIGINT ignored (nohup, &)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    request.addfinalizer(lambda: signal.signal(signal.SIGINT, previous))
    with pytest.raises(KeyboardInterrupt):  # raised only once everything is written: the CLI exits 130
        program_module.train(cfg, tmp_path / "run", progress=False)
    _, meta = load_checkpoint(tmp_path / "run" / "checkpoint.safetensors")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert meta["interrupted"] and meta["next_batch"] == 1
    assert summary["interrupted"] and summary["episodes"] == 8


def test_code_version_names_the_commit_only_of_a_checkout_that_tracks_the_package(monkeypatch):
    """A git checkout of hebbvision: version + commit (+ .dirty); an installed copy, even one inside some
    other repository (the file is not tracked there), or no git at all: the version alone."""
    from hebbvision import __version__
    from hebbvision.util import provenance

    def fake_git(tracked: bool, dirty: bool):
        answers = {"ls-files": "provenance.py" if tracked else None, "rev-parse": "0123456789ab",
                   "status": " M hebbvision/eye/registry.py" if dirty else ""}
        return lambda *args: answers[args[0]]

    commit = f"{__version__}+g0123456789ab"
    cases = [((True, False), commit), ((True, True), f"{commit}.dirty"), ((False, False), __version__)]
    try:
        for flags, expected in cases:
            monkeypatch.setattr(provenance, "_git", fake_git(*flags))
            provenance.code_version.cache_clear()
            assert provenance.code_version() == expected
        monkeypatch.undo()  # the real _git, with subprocess.run failing as if git were not installed

        def no_git(*args, **kwargs):
            raise FileNotFoundError("git")

        monkeypatch.setattr(provenance.subprocess, "run", no_git)
        provenance.code_version.cache_clear()
        assert provenance.code_version() == __version__
    finally:
        monkeypatch.undo()
        provenance.code_version.cache_clear()
