"""The eval program: checkpoints, summary.json, figures and TensorBoard, work items and resume, the
uncalibrated (permuted-eye) check, torchrun and mesh worlds (in process: test_eval.py)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from hebbvision import load_config
from hebbvision.evaluation import (
    EvalSetupError,
    Level,
    closed_loop,
    initial_poses,
)
from hebbvision.eye.faults import eye_from_config
from hebbvision.programs import evaluate as evaluate_program
from hebbvision.programs.cli import eval_main
from hebbvision.programs.evaluate import evaluate
from hebbvision.runs.checkpoint import CheckpointError, load_controller
from hebbvision.scenes import world_from_config
from hebbvision.sim.simulator import Simulator
from hebbvision.util.provenance import code_version

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "configs" / "smoke.yaml"


def smoke(*overrides):
    return load_config(SMOKE, list(overrides))


pytestmark = pytest.mark.usefixtures("one_thread")  # small batches: see conftest


@pytest.fixture(scope="module")
def world():
    return world_from_config(smoke().world)  # built once: the forest is the slow part of a Simulator


# ---- the program: checkpoints, CLI, permuted eye, torchrun -----------------------------------------
def command(args):
    return [sys.executable, *args], {"cwd": ROOT, "env": {**os.environ, "OMP_NUM_THREADS": "1"}}


def run(args):
    cmd, kw = command(args)
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, **kw)


# smoke's bootstrap with only the final TensorBoard log and checkpoint, force episodes in the main world
FAST_TRAIN = [
    "--bootstrap.log_every",
    "100",
    "--bootstrap.checkpoint_every",
    "100",
    "--bootstrap.force_worlds",
    "main",
]


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """Smoke bootstraps with the fly's eye and with the same eye in a permuted order (uncalibrated), run
    side by side (each is mostly one core's work)."""
    base = tmp_path_factory.mktemp("boot")
    procs = {}
    for name, extra in (("plain", []), ("permuted", ["--eye.permute_seed", "3"])):
        cmd, kw = command(
            [
                "train.py",
                "--config",
                str(SMOKE),
                *extra,
                *FAST_TRAIN,
                "--out",
                str(base / name),
                "--progress",
                "false",
            ]
        )
        pipes = {"stdout": subprocess.DEVNULL, "stderr": subprocess.PIPE}
        procs[name] = subprocess.Popen(cmd, text=True, **pipes, **kw)
    for proc in procs.values():
        _, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err[-3000:]
    return {name: base / name / "checkpoint.safetensors" for name in procs}


@pytest.fixture(scope="module")
def cli_run(checkpoints, tmp_path_factory):
    """The CLI end to end on smoke, with a checkpoint and no --config (its stored config is the base)."""
    out = tmp_path_factory.mktemp("ev") / "one"
    proc = run(
        [
            "eval.py",
            "--checkpoint",
            str(checkpoints["plain"]),
            "--sim.batch_size",
            "8",
            "--out",
            str(out),
            "--progress",
            "false",
        ]
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, proc


def test_cli_writes_summary_figures_and_tensorboard(cli_run, checkpoints):
    out, proc = cli_run
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["controllers"]) == {"hebbian", "pd", "photometric", "none"}
    for entry in summary["controllers"].values():
        for key in ("median_final_rot_err_deg", "median_final_trans_err_m", "median_settling_time_s"):
            assert key in entry
        levels = entry["success_rate"]
        assert [e["level"] for e in levels["rotation"]] == [5.0, 60.0]
        assert [e["level"] for e in levels["joint"]] == [[10.0, 0.3]]
        for e in levels["rotation"] + levels["translation"] + levels["joint"]:
            assert e["trials"] == 3 and 0 <= e["ci_low"] <= e["success_rate"] <= e["ci_high"] <= 1
    ident = summary["controllers"]["hebbian"]["checkpoint"]
    import hashlib

    assert ident["sha256"] == hashlib.sha256(checkpoints["plain"].read_bytes()).hexdigest()
    assert ident["kind"] == "hebbian" and ident["eye_identity"] == summary["eye"]["identity"]
    assert (
        summary["config"]["sim"]["batch_size"] == 8
        and summary["config"]["bootstrap"]["checkpoint_every"] == 100
    )
    assert (out / "config.yaml").exists() and any((out / "tb").iterdir())
    assert {p.name for p in (out / "figures").iterdir()} == {
        "convergent_example.png",
        "region_of_attraction.png",
        "certificate.png",
    }
    # the strict evaluation's additions: paired tests between every pair, the certificate of every law,
    # the gain-matching scales of every law that can be scaled (eval.gains = matched, the default)
    assert summary["gains"] == "matched"
    pair = summary["paired_tests"]["hebbian vs pd"]
    groups = {"all levels", "rotation 5.0", "rotation 60.0", "translation 0.3", "joint [10.0, 0.3]"}
    assert set(pair) == groups
    assert all(0 <= g["p_value"] <= 1 and g["only_a"] + g["only_b"] <= 13 for g in pair.values())
    for label in ("hebbian", "pd", "photometric", "none"):
        cert = summary["controllers"][label]["certificate"]
        assert len(cert["eigenvalues_real"]) == 12 and cert["stable"] == (cert["max_real_eigenvalue"] < 0)
    for label in ("hebbian", "pd", "photometric"):
        scales = summary["controllers"][label]["gain_matching"]
        assert all(scales[k] > 0 for k in ("p_a", "d_a", "p_b", "d_b"))
    assert "gain_matching" not in summary["controllers"]["none"]
    cosines = summary["controllers"]["hebbian"]["block_cosines_to_pd"]
    assert set(cosines) >= {"stiffness_rot", "damping_trans"} and all(-1 <= c <= 1 for c in cosines.values())
    assert len(summary["controllers"]["pd"]["runs"]["success"]) == len(summary["runs"]["level_index"]) == 13
    assert "summary.json" in proc.stdout and "tensorboard --logdir" in proc.stderr
    table = (out / "results.md").read_text().split("\n\n")[0].splitlines()
    assert [line.split(" | ")[1] for line in table[2:]] == ["hebbian", "pd", "photometric", "none"]
    none = summary["controllers"]["none"]
    assert none["overall_success_rate"] == 0.0  # every level lies outside the success region
    for label in ("hebbian", "pd", "photometric"):  # each step casts at most every body once (+ the reset)
        assert 0 < summary["controllers"][label]["views_cast_per_agent_step"] <= 1.05
    assert none["views_cast_per_agent_step"] < 0.05  # only the resets: coasting from rest needs no view


def test_work_items_round_trip_through_their_files(tmp_path):
    from hebbvision.animation import FlightRecord
    from hebbvision.evaluation.items import ItemStore

    y = np.zeros((3, 5), np.float32)
    flight = FlightRecord(np.arange(3.0), np.eye(3)[None].repeat(3, 0), np.ones((3, 3)), y)
    item = {
        "success": torch.tensor([True, False]),
        "final_rot": torch.tensor([0.5, float("inf")]),
        "seconds": 1.25,
        "agent_steps": 7,
        "example": {"t": np.arange(4.0), "flight": flight},
    }
    store = ItemStore(tmp_path, {"config": "x"}, resume=False)
    store.save("k_p 2", "hebbian ab12", 3, item)
    assert store.load("k_p 2", "hebbian ab12", 3) is None  # a fresh evaluation reads nothing back
    back = ItemStore(tmp_path, {"config": "x"}, resume=False)
    back.resume = True
    assert back.load("k_p 2", "hebbian cd34", 3) is None  # another checkpoint under that label: fly again
    got = back.load("k_p 2", "hebbian ab12", 3)
    assert got["success"].tolist() == [True, False] and got["final_rot"].tolist() == [0.5, float("inf")]
    assert (got["seconds"], got["agent_steps"]) == (1.25, 7) and type(got["agent_steps"]) is int
    assert np.array_equal(got["example"]["t"], np.arange(4.0))
    assert got["example"]["flight"].y.dtype == np.float32
    assert back.load("eval", "hebbian ab12", 3) is None and back.resumed == 1
    assert store.by_code == back.by_code == {code_version(): 1}  # counted by the code that flew it


def test_an_item_of_another_code_version_is_counted_apart(tmp_path, monkeypatch):
    """Items record the code that flew them; one of an older version (no record) is 'unrecorded'."""
    from hebbvision.evaluation import items

    store = items.ItemStore(tmp_path, {"config": "x"}, resume=False)
    store.begin()
    store.save("eval", "pd known", 0, {"seconds": 1.0})
    monkeypatch.setattr(items, "code_version", lambda: "0.0.9+gabc")
    store.save("eval", "pd known", 1, {"seconds": 2.0})
    path = tmp_path / "items" / "eval-pd-b0002.npz"  # as an earlier version wrote it: no code record
    np.savez(
        path,
        **{k: v for k, v in np.load(tmp_path / "items" / "eval-pd-b0000.npz").items() if k != "__code__"},
    )
    back = items.ItemStore(tmp_path, {"config": "x"}, resume=True)
    assert [back.load("eval", "pd known", j)["seconds"] for j in (0, 1, 2)] == [1.0, 2.0, 1.0]
    assert back.by_code == {code_version(): 1, "0.0.9+gabc": 1, "unrecorded": 1}


def test_an_interrupted_evaluation_resumes_to_the_same_summary(cli_run, checkpoints, tmp_path, monkeypatch):
    """Killed after 3 of its 8 work items, the evaluation resumes with --resume, flies only the other 5
    and writes the summary of the uninterrupted run; another config is refused; a controller added on
    resume is the only one flown."""
    out_one, _ = cli_run
    out = tmp_path / "interrupted"
    argv = [
        "--checkpoint",
        str(checkpoints["plain"]),
        "--sim.batch_size",
        "8",
        "--out",
        str(out),
        "--progress",
        "false",
    ]
    flown, real = [], evaluate_program.run_item

    def interrupted_after_three(*args, **kw):
        if len(flown) == 3:
            raise KeyboardInterrupt
        flown.append(1)
        return real(*args, **kw)

    monkeypatch.setattr(evaluate_program, "run_item", interrupted_after_three)
    assert eval_main(argv) == 130 and not (out / "summary.json").exists()
    assert len(list((out / "items").glob("*.npz"))) == 3
    monkeypatch.setattr(evaluate_program, "run_item", real)
    assert eval_main([*argv, "--eval.duration", "0.5", "--resume"]) == 2  # another config: refused
    first = [*argv, "--eval.controllers", "[checkpoint, pd, none]", "--resume"]
    assert eval_main(first) == 0  # finishes hebbian and pd (flown 2 items, none costs nothing)
    one = json.loads((out_one / "summary.json").read_text())
    two = json.loads((out / "summary.json").read_text())
    assert set(json.loads((out / "summary.json").read_text())["controllers"]) == {"hebbian", "pd", "none"}
    assert eval_main([*argv, "--resume"]) == 0  # photometric added: only its 2 items are flown
    two = json.loads((out / "summary.json").read_text())
    assert two["resumed_items"] == 6 and one["resumed_items"] == 0
    n_items = len(list((out / "items").glob("*.npz")))  # loaded and flown, counted by the code that flew them
    assert list(one["items_by_code_version"]) == [code_version()]
    assert two["items_by_code_version"] == {code_version(): n_items}
    for label, entry in one["controllers"].items():
        assert two["controllers"][label]["runs"] == entry["runs"], label
        assert two["controllers"][label]["example"] == entry["example"], label
    assert two["paired_tests"] == one["paired_tests"]
    assert len(json.loads((out / "run.json").read_text())["resumed"]) == 2


def test_resume_without_an_interrupted_evaluation_is_a_clear_error(tmp_path, capsys):
    out = tmp_path / "nothing"
    assert eval_main(["--config", str(SMOKE), "--out", str(out), "--resume"]) == 2
    assert "no interrupted evaluation" in capsys.readouterr().err and not out.exists()


def test_wrong_eye_checkpoint_is_refused_and_nothing_is_lost(checkpoints, tmp_path):
    out = tmp_path / "kept"
    out.mkdir()
    (out / "summary.json").write_text("{}")
    (out / "run.json").write_text('{"program": "hebbvision-eval"}')  # an earlier evaluation, to overwrite
    argv = ["--config", str(SMOKE), "--checkpoint", str(checkpoints["permuted"]), "--out", str(out)]
    assert eval_main([*argv, "--overwrite"]) == 2  # the eye is wrong: refused before the run starts
    assert (out / "summary.json").read_text() == "{}" and not (out / "config.yaml").exists()
    with pytest.raises(CheckpointError, match="identity"):
        load_controller(checkpoints["permuted"], eye=eye_from_config(smoke().eye))


def test_permuted_eye_checkpoint_evaluates_like_the_plain_one(checkpoints, world):
    """The uncalibrated check: bootstrapped on a permuted eye and flown with that eye, the learned law
    gives the same closed-loop errors as the one learned and flown with the eye in its own order (the
    same physics; only the order of the ommatidia, and so float rounding, differs)."""
    trajs = {}
    for name, extra in (("plain", []), ("permuted", ["--eye.permute_seed", "3"])):
        with Simulator(smoke(*extra), world=world) as s:
            goal = s.goal()
            r, p = initial_poses(s, goal, Level("joint", 10.0, 0.2), 4, run_seed=0)
            trajs[name] = closed_loop(s, load_controller(checkpoints[name], eye=s.eye), r, p, 1.0, goal=goal)
    a, b = trajs["plain"], trajs["permuted"]
    assert a.diverged.tolist() == b.diverged.tolist() == [False] * 4
    scale = float(a.omega.abs().max())
    assert scale > 1e-4  # the (smoke-sized, weak) learned law does turn the bodies
    # measured differences: 5e-4 of the angular velocity, 3e-6 deg, 6e-8 m
    torch.testing.assert_close(b.omega, a.omega, atol=1e-2 * scale, rtol=0)
    torch.testing.assert_close(b.rot_err_deg, a.rot_err_deg, atol=1e-3, rtol=0)
    torch.testing.assert_close(b.trans_err_m, a.trans_err_m, atol=1e-5, rtol=0)


def test_torchrun_two_processes_match_one(cli_run, checkpoints):
    """Work items (controller, batch) split over 2 gloo ranks, results gathered to rank 0: the summary
    numbers of one process."""
    out_one, _ = cli_run
    out = out_one.parent / "two"
    proc = run(
        [
            "-m",
            "torch.distributed.run",
            "--standalone",
            "--nproc_per_node",
            "2",
            "eval.py",
            "--checkpoint",
            str(checkpoints["plain"]),
            "--sim.batch_size",
            "8",
            "--out",
            str(out),
            "--progress",
            "false",
        ]
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    one = json.loads((out_one / "summary.json").read_text())
    two = json.loads((out / "summary.json").read_text())
    assert two["world_size"] == 2 and one["world_size"] == 1
    for label, entry in one["controllers"].items():
        other = two["controllers"][label]
        assert other["success_rate"] == entry["success_rate"], label
        assert other["example"] == entry["example"], label


def _mesh_file(path, with_box: bool):
    """A 6 m room (an icosphere seen from inside, smoothly shaded by vertex colours), optionally with a
    0.4 m box at its centre, written as PLY."""
    import numpy as np
    import trimesh

    room = trimesh.creation.icosphere(subdivisions=4, radius=6.0)
    d = room.vertices / 6.0
    lum = 0.5 + 0.3 * d[:, 0] * d[:, 1] + 0.15 * d[:, 2]
    grey = np.round(255 * lum).astype(np.uint8)
    room.visual.vertex_colors = np.c_[grey, grey, grey, np.full_like(grey, 255)]
    parts = [room]
    if with_box:
        box = trimesh.creation.box(extents=[0.4, 0.4, 0.4])
        box.visual.vertex_colors = [80, 80, 80, 255]
        parts.append(box)
    trimesh.util.concatenate(parts).export(path)
    return path


def test_a_mesh_file_is_evaluated_and_a_goal_inside_an_object_is_refused(tmp_path):
    """Any mesh: the goal is its bounding-box centre unless eval.goal_position says otherwise; a goal
    inside (or touching) an object is refused with the option to fix it."""
    common = [
        "--world.name",
        "mesh",
        "--eval.controllers",
        "[pd, none]",
        "--eval.trials",
        "2",
        "--eval.rot_levels_deg",
        "[10.0]",
        "--eval.trans_levels_m",
        "[0.5]",
        "--eval.joint_levels",
        "[]",
        "--eval.duration",
        "0.3",
        "--eval.settle_window",
        "0.1",
    ]
    boxed = _mesh_file(tmp_path / "boxed.ply", with_box=True)
    # the default goal, the bounding-box centre, is inside the box
    with pytest.raises(EvalSetupError, match=r"the goal .* of world 'boxed' .*eval\.goal_position"):
        evaluate(smoke(*common, "--world.path", str(boxed)), tmp_path / "boxed", progress=False)
    assert not (tmp_path / "boxed").exists()
    moved = smoke(*common, "--world.path", str(boxed), "--eval.goal_position", "[2.0, 0.0, 0.5]")
    summary = evaluate(moved, tmp_path / "moved", progress=False)
    assert summary["world"]["goal_position"] == pytest.approx([2.0, 0.0, 0.5])
    assert summary["controllers"]["pd"]["success_rate"]["translation"][0]["trials"] == 2
    assert (tmp_path / "moved" / "summary.json").exists()
