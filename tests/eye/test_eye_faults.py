"""Eye faults: each fault drawn deterministically from its seed, changing the true eye and what
it reports as specified, refused when impossible; the identity that records them; the calibrated oracle;
the flight lighting and the divisive adaptation stage; the experiment's tables."""

import numpy as np
import pytest
import torch
from conftest import config_path, sphere_world

from hebbvision import load_config
from hebbvision.config import ConfigError, FaultConfig
from hebbvision.control import law_from_config
from hebbvision.evaluation import SensorCorrected
from hebbvision.evaluation.faults import (
    arms_from_summaries,
    fault_figure,
    fault_rows,
    fault_table,
    lighting_table,
)
from hebbvision.eye.faults import apply_faults, calibrated_eye, eye_from_config
from hebbvision.eye.registry import get_eye
from hebbvision.eye.sphere import tangent_basis
from hebbvision.runs.tensorboard import figure_image
from hebbvision.sim.simulator import Lighting, Simulator

ALL = [
    FaultConfig("jitter", 2.0, 1),
    FaultConfig("mirror", 5.0, 1),
    FaultConfig("acceptance", 0.3, 1),
    FaultConfig("gain", 0.2, 1),
    FaultConfig("offset", 0.05, 1),
    FaultConfig("dead", 0.1, 1),
    FaultConfig("stuck", 0.05, 1),
]


@pytest.fixture(scope="module")
def ico3():
    return get_eye("icosphere", subdivisions=3)


def _tangent_offsets(nominal, true) -> np.ndarray:
    """(n, 2) the true axes' small offsets from the nominal ones in the nominal tangent basis, radians."""
    d0, d1 = nominal.directions.numpy(), true.directions.numpy()
    e1, e2 = tangent_basis(d0)
    return np.stack([(d1 * e1).sum(1), (d1 * e2).sum(1)], 1)


@pytest.mark.parametrize("fault", ALL, ids=lambda f: f.kind)
def test_each_fault_is_deterministic_in_its_seed_and_recorded_in_the_identity(ico3, fault):
    a, b = apply_faults(ico3, [fault]), apply_faults(ico3, [fault])
    other = apply_faults(ico3, [FaultConfig(fault.kind, fault.level, fault.seed + 1)])
    for x, y in ((a.directions, b.directions), (a.acceptance_fwhm, b.acceptance_fwhm)):
        assert torch.equal(x, y)
    assert a.identity() == b.identity() != other.identity() != ico3.identity()
    assert a.nominal is ico3 and a.nominal_identity() == ico3.identity()
    assert a.faults == ((fault.kind, fault.level, fault.seed),)


def test_jitter_moves_the_axes_by_sigma_per_tangent_axis(ico3):
    true = apply_faults(ico3, [FaultConfig("jitter", 3.0, 7)])
    offsets = np.degrees(_tangent_offsets(ico3, true))  # (642, 2): 1,284 draws of N(0, 3^2)
    assert abs(offsets.std() - 3.0) < 0.15 and abs(offsets.mean()) < 0.25
    angle = np.degrees(np.arccos(np.clip((true.directions * ico3.directions).sum(1).numpy(), -1, 1)))
    assert abs(np.sqrt((angle**2).mean()) - 3.0 * np.sqrt(2)) < 0.2  # RMS angle sigma sqrt(2)
    # neighbours move independently; the rebuilt eye's geometry is the true one's
    i, j = ico3.neighbors.numpy()
    assert abs(np.corrcoef(offsets[i, 0], offsets[j, 0])[0, 1]) < 0.15
    assert true.neighbors.shape[1] > 0 and torch.allclose(true.acceptance_fwhm, ico3.acceptance_fwhm)


def test_mirror_is_a_smooth_warp_of_the_given_rms(ico3):
    true = apply_faults(ico3, [FaultConfig("mirror", 8.0, 2)])
    angle = np.degrees(np.arccos(np.clip((true.directions * ico3.directions).sum(1).numpy(), -1, 1)))
    assert abs(np.sqrt((angle**2).mean()) - 8.0) < 1e-3  # the RMS displacement is the level
    # smooth: neighbouring ommatidia (about 8 deg apart) move almost alike, unlike jittered ones
    assert _neighbour_alike(ico3, true) > 0.9  # measured 0.94
    assert abs(_neighbour_alike(ico3, apply_faults(ico3, [FaultConfig("jitter", 3.0, 2)]))) < 0.1


def _neighbour_alike(nominal, true) -> float:
    """Mean cosine between the displacements (true - nominal axis) of neighbouring ommatidia."""
    moved = (true.directions - nominal.directions).numpy()
    i, j = nominal.neighbors.numpy()
    a, b = moved[i], moved[j]
    return float(((a * b).sum(1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)).mean())


def test_acceptance_spread_and_sensor_faults(ico3):
    true = apply_faults(ico3, [FaultConfig("acceptance", 0.3, 1)])
    ratio = np.log((true.acceptance_fwhm / ico3.acceptance_fwhm).numpy())
    assert abs(ratio.std() - 0.3) < 0.03 and true.sensor is None
    assert torch.equal(true.directions, ico3.directions)  # only the acceptance differs
    true = apply_faults(ico3, [FaultConfig("gain", 0.2, 1), FaultConfig("dead", 0.1, 3)])
    s = true.sensor
    assert int(s.stuck.sum()) == round(0.1 * 642) and bool((s.stuck_value[s.stuck] == 0).all())
    y = torch.full((2, 642), 0.5)
    out = s.apply(y)
    assert bool((out[:, s.stuck] == 0).all())
    torch.testing.assert_close(out[:, ~s.stuck], (0.5 * s.gain[~s.stuck]).float().expand(2, -1))
    stuck = apply_faults(ico3, [FaultConfig("stuck", 0.1, 3)]).sensor  # seeded by kind and seed: others
    assert int(stuck.stuck.sum()) == 64 and not torch.equal(stuck.stuck, s.stuck)
    values = stuck.stuck_value[stuck.stuck]
    assert bool(((values > 0) & (values < 1)).all()) and float(values.std()) > 0.2  # uniform in [0, 1]


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("[{kind: dead, level: 1.0}]", "eye.faults[0].level = 1.0 is not allowed: a fraction of dead"),
        ("[{kind: stuck, level: -0.1}]", "eye.faults[0].level = -0.1 is not allowed: a fraction"),
        ("[{kind: gain, level: 0.1}, {kind: jitter, level: -1}]", "eye.faults[1].level = -1.0 is not all"),
        ("[{kind: mirror, level: 30}]", "beyond, the warp folds"),
        ("[{kind: jitter, level: 1, seed: -2}]", "eye.faults[0].seed = -2 is not allowed"),
        ("[{kind: blur, level: 1}]", "eye.faults"),
    ],
)
def test_impossible_faults_are_refused_with_the_key(spec, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_config(config_path("smoke"), ["--eye.faults", spec])


def test_configured_eye_applies_faults_then_permutation():
    base = ["--eye.name", "icosphere", "--eye.subdivisions", "2"]
    spec = ["--eye.faults", "[{kind: jitter, level: 2, seed: 4}, {kind: dead, level: 0.2, seed: 4}]"]
    plain = eye_from_config(load_config(config_path("smoke"), base + spec).eye)
    permuted = load_config(config_path("smoke"), [*base, *spec, "--eye.permute_seed", "5"])
    permuted = eye_from_config(permuted.eye)
    perm = permuted.permutation
    assert torch.equal(permuted.directions, plain.directions[perm])
    assert torch.equal(permuted.sensor.stuck, plain.sensor.stuck[perm])
    assert torch.equal(permuted.nominal.directions, plain.nominal.directions[perm])
    assert permuted.identity() != plain.identity()


def _sim(overrides, lighting=None):
    cfg = load_config(
        config_path("smoke"),
        [
            "--eye.name",
            "icosphere",
            "--eye.subdivisions",
            "2",
            "--optics.filter",
            "none",
            "--optics.quantize",
            "false",
            *overrides,
        ],
    )
    return Simulator(cfg, world=sphere_world(subdivisions=4), lighting=lighting)


def test_the_simulator_reports_through_the_faulty_sensor_and_the_lighting():
    with _sim([]) as sim:
        clean = sim.goal().y
    faults = "[{kind: gain, level: 0.3, seed: 1}, {kind: dead, level: 0.25, seed: 1}]"
    with _sim(["--eye.faults", faults]) as sim:
        goal, s = sim.goal().y, sim.eye.sensor
        obs = sim.reset(torch.eye(3)[None], torch.zeros(1, 3))
    assert bool((goal[s.stuck] == 0).all()) and bool((obs.y[0, s.stuck] == 0).all())
    torch.testing.assert_close(goal[~s.stuck], (clean * s.gain.float())[~s.stuck])
    with _sim([], Lighting(gain=0.5, ramp=0.5)) as sim:  # the gain grows 0.5 per second from 0.5
        obs = sim.reset(torch.eye(3)[None], torch.zeros(1, 3))
        torch.testing.assert_close(obs.y[0], 0.5 * clean)
        for _ in range(10):
            obs = sim.step(torch.zeros(1, 3), torch.zeros(1, 3))
        torch.testing.assert_close(obs.y[0], (0.5 + 0.5 * 10 * sim.dt) * clean)


def test_divisive_adaptation_removes_a_global_gain_once_adapted():
    adapt = ["--optics.adaptation", "divisive", "--optics.adaptation_tau", "0.1"]
    images = {}
    for gain in (0.5, 1.0, 2.0):
        with _sim(adapt, Lighting(gain=gain)) as sim:
            images[gain] = sim.goal().y
    torch.testing.assert_close(images[0.5], images[1.0])
    torch.testing.assert_close(images[2.0], images[1.0])
    assert abs(float(images[1.0].mean()) - 0.4) < 1e-5  # the adapted mean level
    with _sim(adapt, Lighting(gain=1.0, ramp=1.0)) as sim:  # the light doubles within 1 s...
        sim.reset(torch.eye(3)[None], torch.zeros(1, 3))
        for _ in range(150):  # ...and is followed with a lag of ~tau: the image drifts by ~tau/t
            obs = sim.step(torch.zeros(1, 3), torch.zeros(1, 3))
    drift = float((obs.y[0] / images[1.0]).mean())
    assert 1.0 < drift < 1.1


def test_the_calibrated_oracle_undoes_gain_offset_and_drops_dead_ommatidia():
    spec = ["--eye.faults", "[{kind: gain, level: 0.3, seed: 2}, {kind: offset, level: 0.02, seed: 2}]"]
    with _sim(spec) as sim:
        cfg, true = sim.cfg, sim.eye
        g, obs = sim.goal(), sim.reset(torch.eye(3)[None], torch.tensor([[0.3, 0.0, 0.1]]))
    with _sim([]) as sim:
        clean_g, clean = sim.goal(), sim.reset(torch.eye(3)[None], torch.tensor([[0.3, 0.0, 0.1]]))
    oracle = SensorCorrected(law_from_config(cfg, calibrated_eye(true), "pd"), true.sensor)
    plain = law_from_config(cfg, true.nominal_map(), "pd")
    for a, b in zip(oracle(obs.y, obs.y_dot, g.y), plain(clean.y, clean.y_dot, clean_g.y)):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4 * float(b.abs().max()))
    dead = apply_faults(get_eye("icosphere", subdivisions=2), [FaultConfig("dead", 0.2, 1)])
    cal = calibrated_eye(dead)
    bad = dead.sensor.stuck
    assert bool((cal.solid_angles[bad] == 0).all()) and not bool(bad[cal.neighbors].any())
    grad = cal.gradient_operator().to_dense()
    assert float(grad[:, :, bad].abs().max()) == 0  # no live ommatidium reads a dead one


def _summary(faults, bits: dict[str, str], gain=1.0, adaptation="none"):
    index = [-1] + [0] * (len(next(iter(bits.values()))) - 1)
    errors = {"median_final_rot_err_deg": 0.5, "median_final_trans_err_m": 0.02}
    controllers = {k: {"runs": {"success": v}, **errors} for k, v in bits.items()}
    config = {
        "eval": {"duration": 1.0, "controllers": list(bits), "light_gain": gain},
        "run": {"seed": 0},
        "world": {"name": "forest"},
        "dynamics": {"dt": 0.01},
    }
    return {
        "controllers": controllers,
        "runs": {"level_index": index},
        "config": config,
        "eye": {"faults": faults},
        "lighting": {"gain": gain, "adaptation": adaptation},
    }


def test_the_fault_tables_compare_each_law_with_itself_on_the_perfect_eye_run_by_run():
    ones, tens = "0" + "1" * 20, "0" + "1" * 10 + "0" * 10
    arms = arms_from_summaries(
        {
            "eval-perfect": _summary([], {"hebbian": ones, "pd": ones}),
            "eval-dead10": _summary([["dead", 0.1, 1]], {"hebbian": ones, "pd": tens, "pd@true": ones}),
            "eval-light2": _summary([], {"hebbian": tens, "pd": ones}, gain=2.0),
        }
    )
    rows = {(r["fault"], r["controller"]): r for r in fault_rows(arms)}
    assert rows[("dead", "hebbian")]["delta"] == 0 and rows[("dead", "hebbian")]["p_vs_perfect"] == 1
    pd = rows[("dead", "pd")]
    assert pd["delta"] == -0.5 and pd["p_vs_perfect"] == pytest.approx(2 * 0.5**10)  # 10 discordant runs
    assert rows[("dead", "pd@true")]["delta"] == 0  # compared with pd on the perfect eye
    assert "dead 10 %" in fault_table(arms) and "×2" in lighting_table(arms)
    image = figure_image(fault_figure(arms))  # the figure hebbvision-fault-table --figure writes
    assert image.ndim == 3 and image.shape[2] == 3 and image.std() > 0
    with pytest.raises(ValueError, match="do not share initial conditions"):
        other = _summary([], {"hebbian": ones})
        other["config"]["run"]["seed"] = 1
        arms_from_summaries({"a": _summary([], {"hebbian": ones}), "b": other})
