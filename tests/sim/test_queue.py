"""A queue of starts (``episodes.fly_queue``, ``closed_loop(slots=...)``, ``eval.queue_slots``): runs
flown through fewer bodies, each refilled with the next start when its run ends, give the flights of one
whole batch bit for bit in float64 (in float32 the batch's shape moves the last bits)."""

import pytest
import torch
from conftest import config_path

from hebbvision import load_config
from hebbvision.control import law_from_config
from hebbvision.evaluation import Criteria, SettleRule
from hebbvision.evaluation.roa import Level, initial_poses
from hebbvision.evaluation.rollout import closed_loop
from hebbvision.eye.photoreceptors import Lighting
from hebbvision.sim.simulator import Simulator


@pytest.fixture(scope="module")
def sim64():
    cfg = load_config(config_path("smoke"), ["--optics.subrays", "1", "--run.dtype", "float64"])
    with Simulator(cfg) as sim:
        yield sim


def test_queued_runs_are_the_batch_runs_bit_for_bit(sim64):
    sim = sim64
    goal = sim.goal()
    pd = law_from_config(sim.cfg, sim.eye, "pd")
    r1, p1 = initial_poses(sim, goal, Level("joint", 2.0, 0.05), 6, 0)  # these settle
    r2, p2 = initial_poses(sim, goal, Level("joint", 10.0, 0.3), 6, 1)
    r, p = torch.cat([r1, r2]), torch.cat([p1, p2])
    rule = SettleRule(Criteria(1.0, 0.1, 0.2, 0.5), tube=0.5, hold_s=1.0)
    g = goal.position.double()
    box = torch.stack([g - 0.29, g + 0.31])  # tight: one of the far starts leaves it
    exempt = torch.zeros(12, dtype=torch.bool)
    exempt[1] = True  # a run that would settle, flown to the end
    kw = dict(goal=goal, settle=rule, flight_box=box, exempt=exempt)
    whole = closed_loop(sim, pd, r, p, 6.0, **kw)
    queued = closed_loop(sim, pd, r, p, 6.0, slots=5, **kw)
    assert int((whole.settled_at >= 0).sum()) >= 2 and bool(whole.left_box.any())  # both stops exercised
    assert whole.settled_at[1] == -1
    for field in ("t", "rot_err_deg", "trans_err_m", "omega", "v", "diverged", "left_box", "settled_at"):
        assert torch.equal(getattr(whole, field), getattr(queued, field)), field


def test_queue_refuses_a_lighting_ramp():
    cfg = load_config(config_path("smoke"), ["--optics.subrays", "1"])
    with Simulator(cfg, lighting=Lighting(ramp=0.01)) as sim:
        goal = sim.goal()
        r, p = initial_poses(sim, goal, Level("rotation", 5.0, 0.0), 3, 0)
        with pytest.raises(ValueError, match="lighting ramp"):
            closed_loop(sim, law_from_config(cfg, sim.eye, "pd"), r, p, 0.1, goal=goal, slots=2)
