"""Evaluation in process: closed-loop runs, success and settling, Wilson intervals and McNemar, the
region of attraction's initial conditions, the certificate, bad bodies (NaN, runaway, out of the box)
(the program itself: test_eval_program.py)."""

from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import cast_every_body

from hebbvision import load_config
from hebbvision.body.geometry import DEG, rotation_distance
from hebbvision.config import ConfigError
from hebbvision.control import law_from_config
from hebbvision.evaluation import (
    Criteria,
    EvalSetupError,
    Level,
    SettleRule,
    Trajectory,
    build_controllers,
    closed_loop,
    final_errors,
    initial_poses,
    settled_step,
    settling_time,
    success,
    wilson_interval,
)
from hebbvision.evaluation.stats import mcnemar_exact, median_all, paired_tests
from hebbvision.eye.faults import eye_from_config
from hebbvision.programs.cli import eval_main
from hebbvision.scenes import world_from_config
from hebbvision.sim.simulator import Simulator

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "configs" / "smoke.yaml"


def smoke(*overrides):
    return load_config(SMOKE, list(overrides))


pytestmark = pytest.mark.usefixtures("one_thread")  # small batches: see conftest


# ---- statistics ------------------------------------------------------------------------------------
def test_wilson_interval_matches_published_and_scipy_values():
    """Newcombe (1998), Table I, Wilson score method without continuity correction; and scipy's."""
    from scipy.stats import binomtest

    published = {
        (81, 263): (0.2553, 0.3662),
        (15, 148): (0.0624, 0.1605),
        (0, 20): (0.0, 0.1611),
        (1, 29): (0.0061, 0.1718),
    }
    for (k, n), (lo, hi) in published.items():
        low, high = wilson_interval(k, n)
        assert abs(low - lo) < 6e-5 and abs(high - hi) < 6e-5, (k, n, low, high)
    for k, n in ((0, 16), (3, 16), (8, 16), (16, 16), (7, 41)):
        ref = binomtest(k, n).proportion_ci(0.95, method="wilson")
        assert wilson_interval(k, n) == pytest.approx((ref.low, ref.high), abs=1e-12)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == 1.0


def test_mcnemar_exact_and_medians_over_all_runs():
    """McNemar's exact test is the two-sided binomial test of the discordant pairs (scipy's binomtest);
    medians count failed runs with their errors and diverged ones as +inf."""
    from scipy.stats import binomtest

    a = torch.tensor([1, 1, 1, 1, 1, 1, 1, 0, 0, 1, 0, 0], dtype=torch.bool)
    b = torch.tensor([0, 0, 0, 0, 0, 0, 1, 0, 1, 1, 0, 0], dtype=torch.bool)
    out = mcnemar_exact(a, b)
    assert (out["only_a"], out["only_b"]) == (6, 1)
    assert out["p_value"] == pytest.approx(binomtest(6, 7, 0.5).pvalue) and out["p_value"] == pytest.approx(
        0.125
    )
    assert mcnemar_exact(a, a)["p_value"] == 1.0
    assert median_all(torch.tensor([1.0, 2.0, float("inf")])) == 2.0
    assert median_all(torch.tensor([1.0, float("inf"), float("inf")])) is None
    groups = {"all": torch.ones(12, dtype=torch.bool), "first": torch.arange(12) < 6}
    tests = paired_tests({"x": a, "y": b, "z": b}, groups)
    assert set(tests) == {"x vs y", "x vs z", "y vs z"} and tests["x vs y"]["first"]["only_a"] == 6


def _trajectory(rot, trans, dt=0.1, diverged=None, left_box=None):
    rot, trans = torch.tensor(rot).T.float(), torch.tensor(trans).T.float()  # (T, B)
    t = dt * torch.arange(rot.shape[0], dtype=torch.float64)
    d = torch.zeros(rot.shape[1], dtype=torch.bool) if diverged is None else torch.tensor(diverged)
    out = None if left_box is None else torch.tensor(left_box, dtype=torch.bool)
    return Trajectory(t, rot, trans, None, None, d, out)


def test_success_and_settling_use_the_settled_error_not_a_crossing():
    # run 0 settles at t = 0.3 s; run 1 crosses below the thresholds only at the last sample (a lucky
    # crossing, not settled over the 0.2 s window); run 2 settles in rotation but not translation;
    # run 3 is inside throughout but diverged (a failure whatever its errors); run 4 settled, but it
    # left the flight box (a failure)
    rot = [[9, 5, 3, 1, 1, 0.5, 0.5], [9, 8, 7, 6, 5, 4, 1], [9, 1, 1, 1, 1, 1, 1], [1] * 7, [9] + [1] * 6]
    trans = [
        [0.5, 0.3, 0.2, 0.05, 0.08, 0.02, 0.01],
        [0.0] * 7,
        [0.5, 0.5, 0.4, 0.3, 0.3, 0.3, 0.3],
        [0.0] * 7,
        [0.5] + [0.0] * 6,
    ]
    traj = _trajectory(rot, trans, diverged=[False, False, False, True, False], left_box=[0, 0, 0, 0, 1])
    rot_f, trans_f = final_errors(traj, 0.2)
    assert rot_f[:3].tolist() == pytest.approx([1.0, 5.0, 1.0]) and torch.isinf(rot_f[3])
    assert trans_f[0] == pytest.approx(0.08)
    # absolute thresholds 1 deg / 0.1 m, or 20 % of the start (9 deg -> 1.8 deg; 0.5 m -> 0.1 m)
    criteria = Criteria(rot_deg=1.0, trans_m=0.1, fraction=0.2, settle_window_s=0.2)
    assert success(traj, criteria).tolist() == [True, False, False, False, False]
    settle = settling_time(traj, criteria)
    assert settle[0] == pytest.approx(0.3) and settle[1] == pytest.approx(0.6)
    assert torch.isnan(settle[2]) and torch.isnan(settle[3]) and torch.isnan(settle[4])
    # without the relative part run 0 (1 deg over the window, a crossing at 1.0 exactly) still passes at
    # 1 deg; at 0.9 deg absolute it does not
    strict = Criteria(rot_deg=0.9, trans_m=0.1, fraction=0.0, settle_window_s=0.2)
    assert success(traj, strict).tolist() == [False, False, False, False, False]


# ---- initial conditions ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def world():
    return world_from_config(smoke().world)  # built once: the forest is the slow part of a Simulator


@pytest.fixture(scope="module")
def sim(world):
    with Simulator(smoke(), world=world) as s:
        yield s


def test_initial_conditions_are_exact_seeded_and_clear(sim):
    goal = sim.goal()
    rot_level, trans_level = Level("rotation", 30.0, 0.0), Level("translation", 0.0, 1.5)
    r, p = initial_poses(sim, goal, rot_level, 32, run_seed=0)
    angles = rotation_distance(goal.rotation.expand(32, 3, 3), r) / DEG
    assert torch.allclose(angles, torch.full_like(angles, 30.0), atol=1e-3)
    assert torch.allclose(p, goal.position.expand(32, 3))
    # 1.5 m from the forest's goal (1 m above ground): downward starts would be in the ground; they are
    # redrawn, so every start is in the flight box (z >= 0.3 m), clear by sim.clearance and still exactly
    # 1.5 m away
    r, p = initial_poses(sim, goal, trans_level, 64, run_seed=0)
    assert torch.allclose((p - goal.position).norm(dim=-1), torch.full((64,), 1.5), atol=1e-5)
    assert bool(sim.clear_of_surfaces(r, p).all())
    assert float(p[:, 2].min()) >= 0.3 - 1e-6  # nothing under the ground
    again = initial_poses(sim, goal, trans_level, 64, run_seed=0)
    other = initial_poses(sim, goal, trans_level, 64, run_seed=1)
    assert torch.equal(again[1], p) and not torch.allclose(other[1], p)


# ---- closed loop ---------------------------------------------------------------------------------------
def _matched(sim, goal, names, flipped=False):
    """The laws ``names`` scaled to the config's linearized gains at the goal (eval.gains = matched), their
    certificates, and a PD law with its sign flipped (the controller that must fail everything)."""
    from hebbvision.evaluation import Evaluated
    from hebbvision.evaluation.certificate import probe
    from hebbvision.evaluation.matching import linearize, match

    laws = [Evaluated(n, law_from_config(sim.cfg, sim.eye, n)) for n in names]
    views = probe(sim.cfg, sim.world, sim.eye, goal.rotation, goal.position)
    certs, reference = linearize(sim.cfg, laws, views, sim.eye)
    modules, scales = match(laws, certs, sim.cfg, sim.cfg.control.k_p, sim.cfg.control.k_d)
    return modules, scales, certs, reference, views


@pytest.fixture(scope="module")
def sim4(world):
    """The smoke simulator with K = 4 acceptance sub-rays: K = 1 aliases silhouette edges so much that no
    law settles to 1 deg and 0.1 m (measured: docs, results, ablations, the eval's optics)."""
    with Simulator(smoke("--optics.subrays", "4"), world=world) as s:
        yield s


def test_pd_law_succeeds_under_the_strict_criteria_and_no_control_does_not(sim4):
    """5 deg and 0.25 m off the goal (both beyond twice the absolute thresholds): with the default strict
    criteria (settled within max(1 deg, 20 %) and max(0.1 m, 20 %) over the last 1 s) the known-geometry PD
    law at matched gains succeeds within 15 s at K = 4 (measured: 0.04-0.14 deg, 0.3-3.7 cm; at K = 1
    none of 8 runs does); with no control the body stays where it started."""
    sim = sim4
    ev = sim.cfg.eval.__class__()  # the defaults, not smoke's tiny run
    criteria = Criteria.from_config(ev)
    goal = sim.goal()
    modules, scales, certs, _, _ = _matched(sim, goal, ["pd", "none"])
    assert scales["none"] is None and not certs["none"].stable  # marginal: eigenvalues at 0
    r, p = initial_poses(sim, goal, Level("joint", 5.0, 0.25), 3, run_seed=0)
    runs = {name: closed_loop(sim, modules[name], r, p, 15.0, goal=goal) for name in ("pd", "none")}
    for traj in runs.values():  # the same initial conditions for both controllers
        assert torch.allclose(traj.rot_err_deg[0], torch.full((3,), 5.0), atol=1e-3)
        assert torch.allclose(traj.trans_err_m[0], torch.full((3,), 0.25), atol=1e-6)
    pd, none = runs["pd"], runs["none"]
    rot, trans = final_errors(pd, ev.settle_window)
    assert bool(success(pd, criteria).all()), (rot, trans)
    settle = settling_time(pd, criteria)
    assert bool((settle > 0).all() and (settle < 14.0).all()), settle
    assert not bool(success(none, criteria).any())
    assert torch.allclose(none.rot_err_deg[-1], none.rot_err_deg[0], atol=1e-3)
    assert float(none.omega.abs().max()) == 0.0 and float(none.v.abs().max()) == 0.0

    # the settled stop (eval.stop_settled, the default rule): the same runs stop once decided, with the
    # success bit of their full-length twins and settled errors within the tube of theirs; the example
    # (exempt) flies to the end, bit for bit its full-length twin
    rule = SettleRule(criteria, ev.settle_tube, ev.settle_hold)
    cast = sim.views_cast
    exempt = torch.tensor([True, False, False])
    early = closed_loop(sim, modules["pd"], r, p, 15.0, goal=goal, settle=rule, exempt=exempt)
    assert sim.views_cast - cast < 0.8 * 3 * 1501, "no run stopped early"
    assert early.settled_at.tolist()[0] == -1 and min(early.settled_at.tolist()[1:]) > 0
    assert torch.equal(early.rot_err_deg[:, 0], pd.rot_err_deg[:, 0])
    assert torch.equal(success(early, criteria), success(pd, criteria))
    rot_e, trans_e = final_errors(early, ev.settle_window)
    rot_max, trans_max = criteria.thresholds(pd)
    assert bool(((rot_e - rot).abs() <= ev.settle_tube * rot_max).all()), (rot_e, rot)
    assert bool(((trans_e - trans).abs() <= ev.settle_tube * trans_max).all()), (trans_e, trans)
    assert torch.equal(early.settled_at, torch.where(exempt, -1, settled_step(pd, rule)))  # the reference
    stop = int(early.settled_at[1])
    assert torch.equal(early.rot_err_deg[: stop + 1, 1], pd.rot_err_deg[: stop + 1, 1])  # same flight
    assert bool((early.rot_err_deg[stop:, 1] == early.rot_err_deg[stop, 1]).all())  # held since


def test_certificate_and_matching_of_the_pd_law_and_a_flipped_law(sim):
    """The PD law's linearization at the goal is stable with restoring stiffness and damping; matched, its
    mean gains are the targets (k_p, k_d). The same law with its sign flipped fails the certificate,
    cannot be matched (matching never flips a sign) and fails the strict criteria from 5 deg."""
    from hebbvision.evaluation.certificate import certify, gain_matrix, scaled

    goal = sim.goal()
    modules, scales, certs, reference, views = _matched(sim, goal, ["pd"])
    pd = certs["pd"]
    assert pd.stable and pd.max_real < 0, pd.eigenvalues
    means = {k: float(np.trace(b) / 3) for k, b in pd.blocks().items()}
    assert all(means[k] > 0 for k in ("stiffness_rot", "stiffness_trans", "damping_rot", "damping_trans"))
    matched = scaled(pd, scales["pd"], sim.cfg).as_dict()["mean_gains"]
    k_p, k_d = sim.cfg.control.k_p, sim.cfg.control.k_d
    assert matched["stiffness_rot"] == pytest.approx(k_p) and matched["damping_trans"] == pytest.approx(k_d)
    # re-linearizing the matched module gives what scaling the certificate predicted
    again = certify(gain_matrix(modules["pd"], views, sim.cfg), sim.cfg).as_dict()["mean_gains"]
    assert again == pytest.approx(matched, rel=1e-4, abs=1e-9)
    assert reference.stable and np.allclose(reference.gain, pd.gain)

    law = law_from_config(sim.cfg, sim.eye, "pd")

    class Flipped(torch.nn.Module):
        def forward(self, y, y_dot, g, mu=None):
            tau, f = law(y, y_dot, g, mu)
            return -tau, -f

    flipped = certify(gain_matrix(Flipped(), views, sim.cfg), sim.cfg)
    assert not flipped.stable and flipped.max_real > 0
    from hebbvision.evaluation.certificate import matching_scales

    assert set(matching_scales(flipped, k_p, k_d)["unmatched"]) >= {"stiffness_rot", "stiffness_trans"}
    r, p = initial_poses(sim, goal, Level("rotation", 5.0, 0.0), 3, run_seed=0)
    traj = closed_loop(sim, Flipped(), r, p, 4.0, goal=goal)
    assert not bool(success(traj, Criteria.from_config(sim.cfg.eval.__class__())).any())


def test_no_control_shortcut_equals_the_rendered_loop(sim):
    """NoControl is not rendered (eq. 1 from rest with zero input stays at rest): the same errors as the
    full loop with a zero controller that the shortcut does not recognise."""

    class Zero(torch.nn.Module):
        def forward(self, y, y_dot, g, mu=None):
            return torch.zeros(y.shape[0], 3), torch.zeros(y.shape[0], 3)

    goal = sim.goal()
    r, p = initial_poses(sim, goal, Level("joint", 10.0, 0.2), 3, run_seed=2)
    fast = closed_loop(sim, law_from_config(sim.cfg, sim.eye, "none"), r, p, 0.2, goal=goal)
    slow = closed_loop(sim, Zero(), r, p, 0.2, goal=goal)
    assert torch.equal(fast.rot_err_deg, slow.rot_err_deg) and torch.equal(fast.trans_err_m, slow.trans_err_m)
    assert torch.equal(fast.v, slow.v)


def test_nan_and_runaway_bodies_fail_alone(sim):
    """Body 0 gets NaN commands, body 1 an absurd torque, body 2 the PD law: 0 and 1 are stopped and
    marked diverged (failures), body 2 runs exactly as it would alone."""
    pd = law_from_config(sim.cfg, sim.eye, "pd")

    class Broken(torch.nn.Module):
        def forward(self, y, y_dot, g, mu=None):
            tau, f = pd(y, y_dot, g)
            tau, f = tau.clone(), f.clone()
            tau[0] = float("nan")
            tau[1] = 1.0  # N m on a 1 mg fly: ~1e12 rad/s^2
            return tau, f

    goal = sim.goal()
    r, p = initial_poses(sim, goal, Level("rotation", 10.0, 0.0), 3, run_seed=3)
    traj = closed_loop(sim, Broken(), r, p, 0.3, goal=goal)
    alone = closed_loop(sim, pd, r[2:], p[2:], 0.3, goal=goal)
    assert traj.diverged.tolist() == [True, True, False]
    assert not bool(success(traj, Criteria(180.0, 100.0, 0.0, 0.1))[:2].any())
    assert torch.isfinite(traj.rot_err_deg).all() and torch.isfinite(traj.trans_err_m).all()
    torch.testing.assert_close(traj.rot_err_deg[:, 2], alone.rot_err_deg[:, 0], atol=1e-4, rtol=0)


def test_a_run_that_leaves_the_flight_box_is_stopped_and_no_longer_cast(sim, monkeypatch):
    """Body 0 is pushed out of the flight box: marked left_box and held where it left (a failure); its
    view is not cast again (the evaluation's saving), and every run is exactly what it is when every body
    is cast at every step."""
    pd = law_from_config(sim.cfg, sim.eye, "pd")

    class Pushed(torch.nn.Module):
        def forward(self, y, y_dot, g, mu=None):
            tau, f = pd(y, y_dot, g)
            f = f.clone()
            f[0] = torch.tensor([2e-4, 0.0, 0.0])  # 0.2 m/s^2 on 1 mg: out within the run, not a runaway
            return tau, f

    goal = sim.goal()
    r, p = initial_poses(sim, goal, Level("rotation", 10.0, 0.0), 3, run_seed=4)
    box = torch.as_tensor(sim.world.flight_box)
    runs, cast = [], []
    for every_body in (False, True):
        if every_body:
            monkeypatch.setattr(sim, "_render", lambda nearness: cast_every_body(sim, nearness))
        before = sim.views_cast
        runs.append(closed_loop(sim, Pushed(), r, p, 3.0, goal=goal, flight_box=box))
        cast.append(sim.views_cast - before)
    traj, reference = runs
    steps = len(traj.t) - 1
    assert traj.left_box.tolist() == [True, False, False] and traj.diverged.tolist() == [False] * 3
    assert not bool(success(traj, Criteria.from_config(sim.cfg.eval))[0])
    assert (traj.trans_err_m[-20:, 0] == traj.trans_err_m[-1, 0]).all()  # held where it left
    assert 2 * (steps + 1) < cast[0] < 0.8 * 3 * (steps + 1) and cast[1] == 0  # the patch does not count
    for name in ("rot_err_deg", "trans_err_m", "omega", "v"):
        assert torch.equal(getattr(traj, name), getattr(reference, name)), name


# ---- controllers and config --------------------------------------------------------------------------
def test_bad_controller_name_and_bad_levels_are_clear_errors():
    cfg = smoke("--eval.controllers", "[pd, warp-drive]")
    with pytest.raises(EvalSetupError, match=r"warp-drive.*available: checkpoint.*photometric"):
        build_controllers(cfg, eye_from_config(cfg.eye))
    cfg = smoke("--eval.controllers", "[flow]")
    with pytest.raises(EvalSetupError, match="first-order"):
        build_controllers(cfg, eye_from_config(cfg.eye))
    with pytest.raises(ConfigError, match=r"rot_levels_deg.*2 x success_rot_deg"):
        smoke("--eval.rot_levels_deg", "[1.0, 10.0]")
    assert eval_main(["--config", str(SMOKE), "--eval.controllers", "[nope]", "--out", "/nonexistent/x"]) == 2
