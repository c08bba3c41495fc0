"""Throughput of closed-loop evaluation vs rendering alone; prints one JSON line.

B = 256 bodies near the forest's goal (10 deg, 0.2 m off), eval's default sub-rays (``eval.subrays``),
the configured backend (embree-mp). Closed loop = ``hebbvision.evaluation.closed_loop``: render,
photoreceptors, controller, dynamics and the per-step error bookkeeping, for the dense learned-law shape
(random (n, 3, n) tensors through ``learned_controller``; also with its product in bfloat16 where
``DenseTensor`` offers it) and the sparse known-geometry PD law.
Rendering alone = ``renderer.render`` of the same poses. Target (issue 7): closed loop / rendering
alone >= 0.7 in agent-steps/s.
"""

from __future__ import annotations

import json
import os
import time

import torch
from timing import best_seconds

from hebbvision import load_config
from hebbvision.control import DenseTensor, law_from_config
from hebbvision.evaluation import closed_loop, eval_sim_config
from hebbvision.geometry import DEG, random_poses_around
from hebbvision.learning import learned_controller
from hebbvision.simulator import Simulator

B, STEPS = 256, 20


def _bf16_law(a, b, cfg):
    """The dense law with its product in bfloat16 (DenseTensor's compute_dtype), if this version has it."""
    law = learned_controller(a, b, cfg)
    try:
        law.A, law.B = (DenseTensor(t, compute_dtype=torch.bfloat16) for t in (a, b))
    except TypeError:
        return None
    return law


def main() -> None:
    cfg = load_config("configs/forest.yaml", ["--sim.batch_size", str(B)])
    sim_cfg = eval_sim_config(cfg)
    result = {
        "benchmark": "eval",
        "batch": B,
        "subrays": sim_cfg.optics.subrays,
        "backend": cfg.render.backend,
        "torch_threads": torch.get_num_threads(),
    }
    with Simulator(sim_cfg) as sim:
        goal = sim.goal()
        gen = torch.Generator().manual_seed(0)
        r, p = random_poses_around(goal.rotation, goal.position, B, 10 * DEG, 0.2, generator=gen)
        render_s = best_seconds(lambda: sim.renderer.render(r, p, False))
        result["render_agent_steps_per_s"] = round(B / render_s, 1)
        n = sim.eye.n
        # small random tensors: the dense law's cost without flinging the bodies out of the world
        a, b = (1e-6 * torch.randn(n, 3, n, generator=gen) for _ in range(2))
        laws = {"dense": learned_controller(a, b, cfg), "pd": law_from_config(cfg, sim.eye, "pd")}
        assert isinstance(laws["dense"].A, DenseTensor)
        bf16 = _bf16_law(a, b, cfg)
        if bf16 is not None:
            laws["dense_bf16"] = bf16
        for name, law in laws.items():
            # includes one reset render per STEPS steps: a slight underestimate of the steady rate
            def run(law=law):
                return closed_loop(sim, law, r, p, STEPS * sim.dt, record=False, goal=goal)

            seconds = best_seconds(run, repeats=3)
            rate = B * STEPS / seconds
            result[f"closed_loop_{name}_agent_steps_per_s"] = round(rate, 1)
            result[f"ratio_{name}"] = round(rate / result["render_agent_steps_per_s"], 3)
    result["target"] = "ratio >= 0.7 (closed loop vs rendering alone, agent-steps/s)"
    result["loadavg_1min"] = round(os.getloadavg()[0], 2)
    result["unix_time"] = int(time.time())
    print(json.dumps(result))


if __name__ == "__main__":
    main()
