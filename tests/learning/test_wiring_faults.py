"""Miswiring and a turned mount: faults a calibration-free law is blind to and a known map is not.

A miswired eye (ommatidia wired to one another's outputs) learns the law of the intact eye with its
inputs and outputs rewired, while the known-geometry law built from the nominal map is measurably wrong;
an eye turned in the body sees what the straight eye sees from a turned body, so learning gets the
statistics of an eye that looks elsewhere, not of a wrong map, while the nominal map's tensors are off
by the turn."""

import pytest
import torch
from conftest import TINY, config_path
from test_bootstrap import _unpermute, run_boot

from hebbvision import load_config
from hebbvision.config import FaultConfig
from hebbvision.control.laws import rotation_tensor, translation_tensor
from hebbvision.eye.faults import apply_faults, fault_generator, miswiring, mount_rotation
from hebbvision.eye.registry import get_eye
from hebbvision.sim.simulator import Simulator


def _cosine(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a * b).sum() / (a.norm() * b.norm()))


def test_miswiring_rewires_exactly_the_fraction_asked():
    gen = lambda: torch.Generator().manual_seed(4)  # noqa: E731
    sigma = miswiring(100, 0.3, gen())
    assert sorted(sigma.tolist()) == list(range(100))  # a permutation
    assert int((sigma != torch.arange(100)).sum()) == 30  # every chosen one moved, none of the rest
    assert torch.equal(sigma, miswiring(100, 0.3, gen()))  # seeded
    assert torch.equal(miswiring(100, 0.0, gen()), torch.arange(100))


@pytest.mark.parametrize("kind", ["mount_roll", "mount_pitch", "mount_yaw"])
def test_mount_turns_every_axis_about_its_body_axis(kind):
    eye = get_eye("icosphere", subdivisions=2)
    true = apply_faults(eye, [FaultConfig(kind, 20.0)])
    rotation = mount_rotation(kind, 20.0)
    torch.testing.assert_close(true.directions.double(), eye.directions.double() @ rotation.T)
    axis = {"mount_roll": 0, "mount_pitch": 1, "mount_yaw": 2}[kind]
    torch.testing.assert_close(rotation[:, axis], torch.eye(3, dtype=torch.float64)[axis])  # the axis stays
    torch.testing.assert_close(true.solid_angles.sum(), eye.solid_angles.sum())  # a rigid turn


def test_miswired_eye_learns_the_rewired_law_and_the_nominal_map_is_wrong():
    cfg = load_config(config_path("smoke"), TINY)
    boot, sim = run_boot(cfg)
    fault = FaultConfig("miswire", 0.3, seed=2)
    miswired = apply_faults(sim.eye, [fault])
    boot_w, sim_w = run_boot(cfg, eye=miswired)
    sigma = miswiring(sim.eye.n, fault.level, fault_generator("miswire", 2))
    t, tw = boot.tensors(), boot_w.tensors()
    for key in ("A", "B"):  # as in the permuted-eye test: the same sums in another order
        scale = float(t[key].abs().max())
        torch.testing.assert_close(_unpermute(tw[key], sigma), t[key], rtol=1e-3, atol=1e-4 * scale)
    # the known-geometry tensors of the nominal map against those of the true (miswired) one
    for tensor in (rotation_tensor, translation_tensor):
        assert _cosine(tensor(miswired.nominal_map()).dense(), tensor(miswired).dense()) < 0.8
    sim.close()
    sim_w.close()


def test_turned_eye_sees_what_a_turned_body_sees_and_the_nominal_map_is_off_by_the_turn():
    cfg = load_config(config_path("smoke"), ["--optics.subrays", "1"])
    with Simulator(cfg) as sim:
        turned = apply_faults(sim.eye, [FaultConfig("mount_yaw", 15.0)])
        rot, pos = sim.random_free_poses(4, torch.Generator().manual_seed(1))
        mount = mount_rotation("mount_yaw", 15.0).to(rot.dtype)
        straight = sim.renderer.render(rot @ mount, pos).y
    with Simulator(cfg, eye=turned) as sim_t:
        seen = sim_t.renderer.render(rot, pos).y
    assert float((seen - straight).abs().max()) < 1e-3
    nominal = rotation_tensor(turned.nominal_map()).dense()
    assert _cosine(nominal, rotation_tensor(turned).dense()) < 0.99  # measurably wrong ...
    assert _cosine(nominal, rotation_tensor(turned.nominal_map()).dense()) == pytest.approx(1.0)  # not noise
