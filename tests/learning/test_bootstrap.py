"""Hebbian bootstrapping: the uncalibrated-eye (permutation) invariance, exact resume, checkpoints that
fail clearly, the train program end to end, calibration (the sums themselves: test_hebbian.py)."""

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from conftest import TINY, config_path
from smoke_numbers import mismatches, smoke_numbers

from hebbvision import load_config
from hebbvision.learning import Bootstrapper, HebbianAccumulator
from hebbvision.programs.train import resume_from, save_learner_checkpoint
from hebbvision.runs.checkpoint import CheckpointError, load_checkpoint, load_controller, save_checkpoint
from hebbvision.sim.simulator import Simulator

ROOT = Path(__file__).resolve().parents[2]


def learn_batches(learner, batches=None):
    """Fly and learn ``batches`` (default: all remaining) as the training loop does, without the program."""
    for j in batches if batches is not None else learner.remaining_batches():
        learner.learn(j, learner.fly(j))


def run_boot(cfg, eye=None, batches=None):
    sim = Simulator(cfg, eye=eye)
    boot = Bootstrapper(cfg, sim)
    learn_batches(boot, batches)
    return boot, sim


def test_permuted_eye_learns_the_same_controller_up_to_the_permutation():
    """The zero-configuration claim: nothing in learning reads the ommatidia's directions, so an eye
    with its ommatidia shuffled learns the shuffled tensors (K = 1: the same rays in another order)."""
    cfg = load_config(config_path("smoke"), TINY)
    boot, sim = run_boot(cfg)
    perm_eye = sim.eye.permuted(11)
    boot_p, sim_p = run_boot(cfg, eye=perm_eye)
    perm = perm_eye.permutation
    t, tp = boot.tensors(), boot_p.tensors()
    for key in ("A", "B"):
        # P^-1 (the default normalization) of this tiny run's near-singular covariance amplifies the
        # float32 rounding differences of summing in another order: compare at 1e-4 of the scale
        scale = float(t[key].abs().max())
        torch.testing.assert_close(_unpermute(tp[key], perm), t[key], rtol=1e-3, atol=1e-4 * scale)
    assert tp["c_a"] == pytest.approx(t["c_a"], rel=1e-4) and tp["c_b"] == pytest.approx(t["c_b"], rel=1e-4)
    sim.close()
    sim_p.close()


def _unpermute(tensor, perm):
    """T_perm[i, k, j] = T[perm[i], k, perm[j]]  ->  T."""
    out = torch.empty_like(tensor)
    out[perm[:, None], :, perm[None, :]] = tensor.permute(0, 2, 1)
    return out


def test_resume_continues_the_running_sums_exactly(tmp_path):
    cfg = load_config(config_path("smoke"), TINY)
    straight, sim = run_boot(cfg)
    sim.close()
    first, sim1 = run_boot(cfg, batches=[0, 1])
    path = tmp_path / "ck.safetensors"
    save_learner_checkpoint(path, first, first.snapshot(), 1.0, {})
    sim1.close()
    sim2 = Simulator(cfg)
    resumed = Bootstrapper(cfg, sim2)
    resume_from(path, resumed)
    learn_batches(resumed)
    for key, value in straight.acc.state_dict().items():
        torch.testing.assert_close(resumed.acc.state_dict()[key], value, rtol=0, atol=0)
    assert resumed.episodes_done == straight.episodes_done
    sim2.close()


def test_a_deferred_update_gives_the_sums_of_an_immediate_one_and_survives_a_ctrl_c(monkeypatch):
    """``learn`` leaves the update pending (done during the next flight's render, or when the sums are
    read): the same sums, bit for bit, as updating at once; a Ctrl-C while its products are computed
    changes no sum and leaves the batch pending."""
    cfg = load_config(config_path("smoke"), TINY)
    with Simulator(cfg) as sim:
        boot = Bootstrapper(cfg, sim)
        direct = HebbianAccumulator(sim.eye.n, cfg.bootstrap.decay)
        for j in boot.remaining_batches()[:3]:
            ep = boot.fly(j)  # folds the previous batch alongside its render
            boot.learn(j, ep)
            torque, force = (ep.signal, None) if ep.kind == "torque" else (None, ep.signal)
            direct.update(ep.y, ep.y_dot, torque=torque, force=force, weight=sim.dt)
        assert boot._pending is not None
        before = {k: v.clone() for k, v in boot._acc.state_dict().items()}

        def interrupted(*args, **kwargs):
            raise KeyboardInterrupt

        monkeypatch.setattr(boot._acc, "batch_sums", interrupted)
        with pytest.raises(KeyboardInterrupt):
            boot.fold_pending()
        monkeypatch.undo()
        assert boot._pending is not None
        for key, value in boot._acc.state_dict().items():
            assert torch.equal(value, before[key]), key
        for key, value in direct.state_dict().items():  # reading the sums folds the pending batch, once
            assert torch.equal(boot.acc.state_dict()[key], value), key
        assert boot._pending is None


def test_checkpoint_errors_name_the_problem(tmp_path):
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.safetensors")
    junk = tmp_path / "notes.txt"
    junk.write_text("hello, this is not a checkpoint at all\n" * 10)
    with pytest.raises(CheckpointError, match="not a hebbvision checkpoint"):
        load_checkpoint(junk)
    good = save_checkpoint(tmp_path / "good.safetensors", {"A": torch.ones(10, 3, 10)}, {"kind": "hebbian"})
    data = good.read_bytes()
    truncated = tmp_path / "truncated.safetensors"
    truncated.write_bytes(data[: len(data) - 100])
    with pytest.raises(CheckpointError, match="damaged or truncated"):
        load_checkpoint(truncated)


def test_atomic_write_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    import hebbvision.util.atomic
    from hebbvision.util.atomic import WriteError

    path = save_checkpoint(tmp_path / "ck.safetensors", {"x": torch.zeros(3)}, {"v": 1})

    def crash(*args, **kwargs):  # the new file is written whole, then the disk fails to sync it
        raise OSError(errno.EIO, "disk died mid-write")

    monkeypatch.setattr(hebbvision.util.atomic.os, "fsync", crash)
    with pytest.raises(WriteError, match=r"ck.safetensors: cannot be written \(disk died mid-write\)"):
        save_checkpoint(path, {"x": torch.ones(3)}, {"v": 2})
    tensors, meta = load_checkpoint(path)
    assert meta == {"v": 1} and (tensors["x"] == 0).all()
    assert not list(tmp_path.glob(".*.tmp"))


def run_train(args, **kw):
    return subprocess.run(
        [sys.executable, "train.py", *args], cwd=ROOT, capture_output=True, text=True, timeout=600, **kw
    )


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    """``train.py --config configs/smoke.yaml`` as it is, run once for this module (a real subprocess)."""
    out = tmp_path_factory.mktemp("smoke") / "run"
    proc = run_train(["--config", config_path("smoke"), "--out", str(out), "--progress", "false"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


def test_train_and_eval_programs_keep_the_smoke_numbers(smoke_run, tmp_path):
    out = smoke_run
    summary = json.loads((out / "summary.json").read_text())
    for key in ("episodes", "seconds", "episodes_per_second"):
        assert key in summary
    assert summary["episodes"] == 64
    assert list((out / "tb").glob("events.out.tfevents.*"))
    ctrl = load_controller(out / "checkpoint.safetensors")
    y = torch.rand(2, ctrl.n)
    tau, _f = ctrl(y, torch.zeros_like(y), y)
    assert tau.shape == (2, 3) and torch.isfinite(tau).all()
    from hebbvision.eye.registry import get_eye

    with pytest.raises(CheckpointError, match=r"learned with eye 'buchner71'.*icosphere"):
        load_controller(out / "checkpoint.safetensors", eye=get_eye("icosphere", subdivisions=2))
    load_controller(out / "checkpoint.safetensors", eye=get_eye("buchner71"))
    evaluation = subprocess.run(
        [
            sys.executable,
            "eval.py",
            "--checkpoint",
            str(out / "checkpoint.safetensors"),
            "--config",
            config_path("smoke"),
            "--out",
            str(tmp_path / "eval"),
            "--progress",
            "false",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert evaluation.returncode == 0, evaluation.stderr[-3000:]
    # the key numbers (tests/smoke_numbers.py): those a CPU's arithmetic cannot move pinned, with
    # tolerances of several times their spread across arithmetic back ends and CPUs; the rest sane
    misses = mismatches(smoke_numbers(out, tmp_path / "eval"))
    assert not misses, "the smoke run's behaviour changed:\n" + "\n".join(misses)


def test_ctrl_c_keeps_a_usable_checkpoint(tmp_path):
    out = tmp_path / "run"
    args = [
        "--config",
        config_path("smoke"),
        "--out",
        str(out),
        "--progress",
        "false",
        "--bootstrap.episodes",
        "100000",
        "--bootstrap.checkpoint_every",
        "1",
    ]
    proc = subprocess.Popen(
        [sys.executable, "train.py", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # a shell's background jobs inherit SIGINT ignored; the program would then (rightly) ignore it
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 300
    while not (out / "checkpoint.safetensors").exists() and time.monotonic() < deadline:
        time.sleep(0.5)  # the first batch is learned (a checkpoint after every batch): interrupt the next
    proc.send_signal(signal.SIGINT)
    seen = []
    while not seen or "interrupted after" not in seen[-1]:
        seen.append(proc.stderr.readline())
        assert seen[-1], "".join(seen)  # the program ended without saying it was interrupted
    proc.send_signal(signal.SIGINT)  # impatient: again, while the final checkpoint is being written
    _stdout, stderr = proc.communicate(timeout=300)
    stderr = "".join(seen) + stderr
    assert proc.returncode == 130, stderr[-3000:]
    assert "Traceback" not in stderr and "Ctrl-C is held back" in stderr, stderr[-3000:]
    _tensors, meta = load_checkpoint(out / "checkpoint.safetensors")
    assert meta["interrupted"] and meta["episodes"] > 0
    assert json.loads((out / "summary.json").read_text())["interrupted"] is True


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs processes")
def test_torchrun_two_processes_match_one(smoke_run, tmp_path):
    """Episodes split over 2 gloo ranks, accumulators all-reduced: the same tensors as one process."""
    common = ["--config", config_path("smoke"), "--progress", "false"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    two = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--standalone",
            "--nproc_per_node",
            "2",
            "train.py",
            *common,
            "--out",
            str(tmp_path / "two"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert two.returncode == 0, two.stderr[-3000:]
    a, _ = load_checkpoint(smoke_run / "checkpoint.safetensors")
    b, _meta = load_checkpoint(tmp_path / "two" / "checkpoint.safetensors")
    for key in ("acc.M_sum", "acc.N_sum", "acc.yy_sum", "A", "B"):
        torch.testing.assert_close(b[key], a[key], rtol=1e-4, atol=1e-6 * float(a[key].abs().max()))
    assert json.loads((tmp_path / "two" / "summary.json").read_text())["world_size"] == 2


def test_calibration_settles_sign_and_scale_without_geometry():
    """After a short bootstrap, the calibrated learned estimator c <A, y_dot> points along the true
    angular velocity on fresh states and its scale is about one (rad/s per rad/s). With the learned
    tensor's indices in eq. 10's order (its y_dot index against e) the factor is positive; the literal
    contraction flips it (c < 0), as the anti-self-adjointness of S predicts."""
    from hebbvision.body.geometry import quat_to_matrix, se3_exp

    cfg = load_config(
        config_path("smoke"),
        [
            "--bootstrap.episodes",
            "512",
            "--bootstrap.force_episodes",
            "16",
            "--sim.batch_size",
            "128",
            "--bootstrap.force_worlds",
            "main",
            "--bootstrap.duration",
            "0.2",
        ],
    )
    boot, sim = run_boot(cfg)
    snap = boot.snapshot()
    t = snap.tensors
    ctrl = boot.controller(snap)
    gen = torch.Generator().manual_seed(99)
    r, p = sim.random_free_poses(64, gen)
    w = torch.randn(64, 3, generator=gen)
    dq, dp = se3_exp(0.01 * torch.cat([w, torch.zeros_like(w)], -1))
    v0 = sim.renderer.render(r, p)
    v1 = sim.renderer.render(r @ quat_to_matrix(dq), p + (r @ dp[..., None])[..., 0])
    estimate, _ = ctrl.velocity_estimates(v1.y, (v1.y - v0.y) / 0.01)
    cos = torch.nn.functional.cosine_similarity(estimate, w, dim=-1)
    sim.close()
    assert t["c_a"] > 0
    from hebbvision.control import DenseTensor
    from hebbvision.learning.calibration import calibration_factor

    literal = t["A_raw"].permute(2, 1, 0)  # undo the index swap
    assert calibration_factor(DenseTensor(literal), boot.reservoirs["torque"], t["y_offset"]) < 0
    assert float((cos > 0).float().mean()) >= 0.7, cos  # measured 0.80 after 512 episodes; rises with more
    # least squares shrinks a noisy estimator (regression dilution): ~0.3 here, ~1.2 at paper scale
    assert 0.2 < float(estimate.norm() / w.norm()) < 3.0


def test_motion_saturation_is_formed_calibrated_and_kept_in_the_checkpoint(tmp_path):
    """bootstrap.motion_saturation changes only how the tensors are calibrated and applied (the raw
    tensors are the same sums); the checkpoint carries it, so the loaded law is the learned one."""
    import dataclasses

    cfg = load_config(config_path("smoke"), [*TINY, "--bootstrap.motion_saturation", "null"])
    boot, sim = run_boot(cfg)
    plain = boot.tensors()
    boot.cfg = dataclasses.replace(cfg, bootstrap=dataclasses.replace(cfg.bootstrap, motion_saturation=4.0))
    snap = boot.snapshot()
    sat = snap.tensors
    torch.testing.assert_close(sat["A_raw"], plain["A_raw"], rtol=0, atol=0)
    assert sat["motion_saturation"] == 4.0 and plain["motion_saturation"] is None
    assert sat["c_a"] != plain["c_a"] and sat["c_b"] != plain["c_b"] and sat["c_a"] > 0
    path = tmp_path / "sat.safetensors"
    save_learner_checkpoint(path, boot, snap, 1.0, {})
    loaded = load_controller(path, eye=sim.eye)
    assert loaded.motion_saturation == 4.0
    obs = sim.reset(*sim.random_free_poses(4, torch.Generator().manual_seed(1)))
    obs = sim.step(torch.full((4, 3), 1e-9), torch.zeros(4, 3))
    g = sim.goal().y
    want = boot.controller(snap)(obs.y, obs.y_dot, g)
    for got, expected in zip(loaded(obs.y, obs.y_dot, g), want, strict=True):
        torch.testing.assert_close(got, expected)
    sim.close()
