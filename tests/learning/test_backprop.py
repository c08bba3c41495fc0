"""The backprop comparison: the teacher's frames, the forward model's least-squares solution against the
Hebbian closed form, policy regression learning, checkpoints that load and resume, the train program
end to end, and config errors."""

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from conftest import config_path

from hebbvision import ConfigError, load_config
from hebbvision.learning import Bootstrapper, HeldOut, known_geometry_cosines
from hebbvision.learning.backprop import ForwardModelRegression, PolicyRegression, teacher_velocities
from hebbvision.programs.train import resume_from, save_learner_checkpoint
from hebbvision.runs.checkpoint import CheckpointError, load_checkpoint, load_controller
from hebbvision.sim.simulator import Simulator

ROOT = Path(__file__).resolve().parents[2]
# a small eye (icosphere, 42 or 162 ommatidia) keeps the n x 3 x n tensors tiny; the forest as in smoke.yaml
SMALL = ["--eye.name", "icosphere", "--bootstrap.force_worlds", "main", "--backprop.settle_steps", "2"]


def small_config(*overrides):
    return load_config(config_path("smoke"), [*SMALL, *overrides])


def test_teacher_is_the_true_state_pd_law_in_the_body_frame():
    """r = r_goal Exp(phi) and p = p_goal + r p_b: the teacher commands -k_p phi - k_d omega and
    -k_p p_b - k_d v, whatever the goal's attitude."""
    from types import SimpleNamespace

    from hebbvision.body.dynamics import BodyState
    from hebbvision.body.geometry import matrix_to_quat, so3_exp

    gen = torch.Generator().manual_seed(3)
    r_goal = so3_exp(torch.tensor([0.3, -1.2, 0.7], dtype=torch.float64))
    goal = SimpleNamespace(rotation=r_goal, position=torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))
    phi = 0.2 * torch.randn(5, 3, generator=gen, dtype=torch.float64)
    p_body = 0.1 * torch.randn(5, 3, generator=gen, dtype=torch.float64)
    r = r_goal @ so3_exp(phi)
    omega, v = torch.randn(5, 3, generator=gen, dtype=torch.float64), torch.randn(5, 3, dtype=torch.float64)
    state = BodyState(matrix_to_quat(r), goal.position + (r @ p_body[..., None])[..., 0], omega, v)
    t_a, t_b = teacher_velocities(state, goal, k_p=2.0, k_d=0.5)
    torch.testing.assert_close(t_a, -2.0 * phi - 0.5 * omega)
    torch.testing.assert_close(t_b, -2.0 * p_body - 0.5 * v)


def test_forward_model_least_squares_is_the_normalized_hebbian_estimate():
    """Gradient descent on the forward-model loss, run to convergence on the Hebbian episodes, lands on
    M (P + ridge <var> I)^-1 / sigma, Algorithm 1's estimate with P^-1 normalization: the raw tensors
    agree in direction and (after the 1/sigma) in size, and so do the calibrated A."""
    cfg = small_config(
        "--eye.subdivisions",
        "0",  # 12 ommatidia: 36 features per output, so 4,096 episodes pin C down
        "--bootstrap.episodes",
        "4096",
        "--bootstrap.force_episodes",
        "0",
        "--sim.batch_size",
        "512",
        "--bootstrap.calibration_samples",
        "512",
        "--backprop.recipe",
        "model",
        "--bootstrap.normalization",
        "inverse-covariance",  # what the model's least squares equals
        "--bootstrap.locality",
        "null",
        "--bootstrap.motion_saturation",
        "null",  # Algorithm 1's estimate as written, calibrated alike
    )
    sim = Simulator(cfg)
    boot = Bootstrapper(cfg, sim)
    model = ForwardModelRegression(cfg, sim, flights=boot)
    flights = [boot.fly(j) for j in range(boot.plan.total)]
    for j, ep in enumerate(flights):
        boot.learn(j, ep)
        model.observe(ep.y)
    sim.close()
    sigma = cfg.bootstrap.torque_std
    y = torch.cat([ep.y for ep in flights]) - model.mean_image()
    y_dot = torch.cat([ep.y_dot for ep in flights])
    unit = torch.cat([ep.signal for ep in flights]) / sigma
    opt = torch.optim.LBFGS([model.W_M], lr=1, max_iter=500, history_size=50, tolerance_grad=1e-12)

    def closure():
        opt.zero_grad()
        loss = model.losses(model.W_M, y, y_dot, unit)["total"]
        loss.backward()
        return loss

    opt.step(closure)
    fitted = model.W_M.detach().double()
    hebbian, _ = boot.acc.tensors("inverse-covariance", cfg.backprop.weight_decay, centered=True)
    cos = float((fitted * hebbian).sum() / (fitted.norm() * hebbian.norm()))
    ratio = float(fitted.norm() / (hebbian.norm() / sigma))
    # measured 0.994 (0.978 after 1,024 episodes, 0.91 with 42 ommatidia after 768): the gap is the finite
    # sample's E[a a^T (x) y y^T] departing from I (x) P, and it closes as episodes grow
    assert cos > 0.985, cos
    assert ratio == pytest.approx(1.0, abs=0.05)
    t_model, t_hebb = model.tensors(), boot.tensors()
    a_m, a_h = t_model["A"].double(), t_hebb["A"].double()
    assert float((a_m * a_h).sum() / (a_m.norm() * a_h.norm())) > 0.97
    assert float(a_m.norm() / a_h.norm()) == pytest.approx(1.0, abs=0.08)
    assert t_model["c_a"] > 0 and t_hebb["c_a"] > 0


def test_policy_regression_lowers_its_loss_and_learns_the_known_geometry_law():
    cfg = small_config(
        "--eye.subdivisions",
        "2",
        "--bootstrap.episodes",
        "256",
        "--bootstrap.force_episodes",
        "256",
        "--sim.batch_size",
        "128",
        "--bootstrap.duration",
        "0.1",
        "--backprop.val_episodes",
        "64",
        "--backprop.steps_per_batch",
        "16",
        "--backprop.minibatch",
        "256",
    )
    sim = Simulator(cfg)
    learner = PolicyRegression(cfg, sim)
    heldout = HeldOut.sample(sim, 64, cfg.run.seed)
    val = learner.validation_set()
    before = learner.validate(val)
    cos_before = known_geometry_cosines(cfg, sim.eye, heldout, learner.controller())
    curve = []
    for j in learner.remaining_batches():
        learner.learn(j, learner.fly(j))
        curve.append(learner.validate(val)["loss/val_tau_relative"])
    after = learner.validate(val)
    cos_tau, _cos_f = known_geometry_cosines(cfg, sim.eye, heldout, learner.controller())
    sim.close()
    # at zero tensors the command is zero: relative loss exactly 1, cosine 0
    assert before["loss/val_tau_relative"] == pytest.approx(1.0) and cos_before == (0.0, 0.0)
    # measured (162 ommatidia, 512 episodes): relative loss 0.67 -> 0.53 over the 4 batches, cosine to the
    # teacher 0.67, to the known-geometry law 0.28 (that law is itself coarse on so small an eye; with the
    # fly's 1,398 ommatidia it is 0.85 after 512 episodes, docs: results, backprop)
    assert after["loss/val_tau_relative"] < 0.65, curve
    assert curve[-1] < curve[0], curve
    assert after["eval/cosine_teacher_tau"] > 0.55, after
    assert cos_tau > 0.15, cos_tau


def test_checkpoint_loads_as_the_trained_module_and_resume_is_exact(tmp_path):
    cfg = small_config(
        "--eye.subdivisions",
        "1",
        "--bootstrap.episodes",
        "32",
        "--bootstrap.force_episodes",
        "32",
        "--sim.batch_size",
        "16",
        "--backprop.steps_per_batch",
        "3",
        "--backprop.minibatch",
        "32",
        "--control.precision",
        "float32",  # the trained module's own dtype: the round trip must be exact
    )
    sim = Simulator(cfg)
    for recipe in ("policy", "model"):
        optimizer = "adam" if recipe == "policy" else "sgd"  # both optimizers' states must resume
        rcfg = dataclasses.replace(
            cfg, backprop=dataclasses.replace(cfg.backprop, recipe=recipe, optimizer=optimizer)
        )
        make = PolicyRegression if recipe == "policy" else ForwardModelRegression
        straight = make(rcfg, sim)
        for j in straight.remaining_batches():
            straight.learn(j, straight.fly(j))
        first = make(rcfg, sim)
        for j in (0, 1):
            first.learn(j, first.fly(j))
        path = tmp_path / f"{recipe}.safetensors"
        save_learner_checkpoint(path, first, first.snapshot(), 1.0, {})
        resumed = make(rcfg, sim)
        assert resume_from(path, resumed) == 1.0 and resumed.remaining_batches() == [2, 3]
        for j in resumed.remaining_batches():
            resumed.learn(j, resumed.fly(j))
        for name, param in straight.parameters().items():
            torch.testing.assert_close(resumed.parameters()[name], param, rtol=0, atol=0)
        # load_controller rebuilds the very module that was trained (policy) or formed (model)
        save_learner_checkpoint(path, straight, straight.snapshot(), 2.0, {})
        loaded = load_controller(path, eye=sim.eye)
        assert loaded.checkpoint_meta["kind"] == "backprop" and loaded.checkpoint_meta["recipe"] == recipe
        gen = torch.Generator().manual_seed(0)
        y, y_dot = torch.rand(4, sim.eye.n, generator=gen), torch.randn(4, sim.eye.n, generator=gen)
        g = torch.rand(sim.eye.n, generator=gen)
        with torch.no_grad():
            want = straight.module(y, y_dot, g) if recipe == "policy" else straight.controller()(y, y_dot, g)
            got = loaded(y, y_dot, g)
        for w, o in zip(want, got):
            assert float(w.abs().max()) > 0
            torch.testing.assert_close(o, w, rtol=1e-5, atol=1e-6 * float(w.abs().max()))
    # a checkpoint of the other recipe (or kind) is refused by name
    with pytest.raises(CheckpointError, match="recipe 'model'"):
        resume_from(path, PolicyRegression(cfg, sim))
    sim.close()


def test_train_program_runs_backprop_end_to_end(tmp_path):
    out = tmp_path / "run"
    args = [
        "--config",
        config_path("smoke"),
        "--out",
        str(out),
        "--progress",
        "false",
        "--bootstrap.method",
        "backprop",
        "--backprop.recipe",
        "model",
        "--eye.name",
        "icosphere",
        "--bootstrap.episodes",
        "16",
        "--bootstrap.force_episodes",
        "16",
        "--backprop.val_episodes",
        "8",
        "--backprop.steps_per_batch",
        "2",
        "--bootstrap.log_every",
        "1",
    ]
    proc = subprocess.run(
        [sys.executable, "train.py", *args], cwd=ROOT, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    for key in ("episodes", "seconds", "episodes_per_second", "cosine_tau", "cosine_f", "losses"):
        assert key in summary
    assert summary["episodes"] == 32 and summary["recipe"] == "model"
    assert all(math.isfinite(v) for v in summary["losses"].values())
    assert list((out / "tb").glob("events.out.tfevents.*"))
    _tensors, meta = load_checkpoint(out / "checkpoint.safetensors")
    assert meta["kind"] == "backprop" and meta["next_batch"] == 2
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags = EventAccumulator(str(out / "tb")).Reload().Tags()["scalars"]
    for tag in ("loss/model_M", "loss/val_model_N", "grad_norm/W_M", "eval/cosine_tau"):
        assert tag in tags, tags
    assert "perf/episodes_per_second" in tags
    ctrl = load_controller(out / "checkpoint.safetensors")
    y = torch.rand(2, ctrl.n)
    tau, f = ctrl(y, torch.zeros_like(y), y * 0.9)
    assert torch.isfinite(tau).all() and torch.isfinite(f).all()


def test_ctrl_c_keeps_a_usable_checkpoint_and_resume_finishes(tmp_path, monkeypatch):
    """A KeyboardInterrupt in the second batch: summary and checkpoint of the first batch are written
    (the CLI exits 130 on ``interrupted``), and --resume flies the rest."""
    from hebbvision.programs.train import train

    cfg = small_config(
        "--eye.subdivisions",
        "1",
        "--bootstrap.method",
        "backprop",
        "--bootstrap.episodes",
        "32",
        "--bootstrap.force_episodes",
        "16",
        "--sim.batch_size",
        "16",
        "--backprop.val_episodes",
        "8",
        "--bootstrap.heldout_states",
        "8",
    )
    original = PolicyRegression.learn

    def interrupted(self, j, samples):
        if j == 1:
            raise KeyboardInterrupt
        return original(self, j, samples)

    monkeypatch.setattr(PolicyRegression, "learn", interrupted)
    summary = train(cfg, tmp_path / "run", progress=False)
    assert summary["interrupted"] and summary["episodes"] == 16
    _tensors, meta = load_checkpoint(tmp_path / "run" / "checkpoint.safetensors")
    assert meta["interrupted"] and meta["next_batch"] == 1
    monkeypatch.setattr(PolicyRegression, "learn", original)
    done = train(cfg, tmp_path / "run", resume=tmp_path / "run" / "checkpoint.safetensors", progress=False)
    assert (
        not done["interrupted"]
        and done["episodes"] == 48
        and done["optimizer_steps"] == 3 * cfg.backprop.steps_per_batch
    )


def test_learning_curve_comparison_writes_json_png_and_tensorboard(tmp_path):
    from hebbvision.programs.cli import compare_main as main
    from hebbvision.programs.compare import METHODS

    args = [
        "--config",
        config_path("smoke"),
        *SMALL,
        "--eye.subdivisions",
        "1",
        "--bootstrap.heldout_states",
        "8",
        "--budgets",
        "[16, 32]",
        "--runs",
        "2",
        "--duration",
        "0.3",
        "--out",
        str(tmp_path),
        "--progress",
        "false",
    ]
    assert main(args) == 0
    result = json.loads((tmp_path / "compare.json").read_text())
    assert set(result["methods"]) == set(METHODS)
    for rows in result["methods"].values():
        assert [r["episodes"] for r in rows] == [16, 32]
        for row in rows:
            assert -1 <= row["cosine_tau"] <= 1 and 0 <= row["success"] <= 1 and row["seconds"] > 0
    assert result["references"]["none"]["median_rot_deg"] == pytest.approx(5.0, abs=1e-3)
    assert (tmp_path / "learning_curve.png").stat().st_size > 10_000
    assert list((tmp_path / "tb").glob("events.out.tfevents.*"))
    assert main([*args, "--methods", "[hebbian, genetic]"]) == 2


def test_config_errors_name_the_problem():
    with pytest.raises(ConfigError, match="recipe"):
        load_config(config_path("smoke"), ["--backprop.recipe", "magic"])
    with pytest.raises(ConfigError, match="method"):
        load_config(config_path("smoke"), ["--bootstrap.method", "evolution"])
    with pytest.raises(ConfigError, match=r"backprop\.lr"):
        load_config(config_path("smoke"), ["--backprop.lr", "-1"])
    cfg = small_config("--eye.subdivisions", "1", "--backprop.settle_steps", "5")  # smoke: 5-step episodes
    sim = Simulator(cfg)
    with pytest.raises(ConfigError, match="settle_steps = 5"):
        PolicyRegression(cfg, sim)
    remark3 = small_config("--eye.subdivisions", "1", "--bootstrap.remark3", "true")
    with pytest.raises(ConfigError, match="remark3"):
        ForwardModelRegression(remark3, sim)
    sim.close()
    for name in ("backprop.yaml", "backprop-model.yaml"):
        cfg = load_config(ROOT / "configs" / name)
        assert cfg.bootstrap.method == "backprop"
