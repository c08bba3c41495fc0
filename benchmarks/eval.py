"""Throughput of closed-loop evaluation vs rendering alone; prints one JSON line.

B = 256 bodies near the forest's goal (10 deg, 0.2 m off), eval's default sub-rays (``eval.subrays``),
the configured backend (embree-mp). Closed loop = ``hebbvision.evaluation.closed_loop``: render,
photoreceptors, controller, dynamics and the per-step error bookkeeping, for the dense learned-law shape
(random (n, 3, n) tensors through ``learned_controller``, with ``control.precision`` as configured
(default auto: bfloat16 where native) and in float32), the *masked* learned law (the default: the
same tensors kept on each ommatidium's 7 most correlated ommatidia, from the covariance of
views around the goal, and contracted sparsely) and the sparse known-geometry PD law.
Rendering alone = ``renderer.render`` of the same poses. Target: closed loop / rendering
alone >= 0.7 in agent-steps/s.
"""

from __future__ import annotations

import json
import os
import time

import torch
from timing import best_seconds

from hebbvision import load_config
from hebbvision.body.geometry import DEG, random_poses_around
from hebbvision.config import with_subrays
from hebbvision.control import compute_dtype, law_from_config, learned_controller
from hebbvision.evaluation import closed_loop
from hebbvision.learning.forming import locality_mask
from hebbvision.sim.simulator import Simulator

B, STEPS, ROUNDS = 256, 20, 4


def main() -> None:
    cfg = load_config("configs/forest.yaml", ["--sim.batch_size", str(B)])
    sim_cfg = with_subrays(cfg, cfg.eval.subrays)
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
        n = sim.eye.n
        # small random tensors: the dense law's cost without flinging the bodies out of the world
        a, b = (1e-6 * torch.randn(n, 3, n, generator=gen) for _ in range(2))
        fp32_cfg = load_config("configs/forest.yaml", ["--control.precision", "float32"])
        y = sim.renderer.render(r, p, False).y.double()
        mask = locality_mask(torch.cov(y.T), cfg.bootstrap.locality or 7).to(a.dtype)[:, None, :]
        laws = {
            "dense": learned_controller(a, b, cfg),  # control.precision as configured (default auto)
            "dense_float32": learned_controller(a, b, fp32_cfg),
            "masked": learned_controller(a * mask, b * mask, cfg),
            "pd": law_from_config(cfg, sim.eye, "pd"),
        }
        result["dense_compute_dtype"] = str(compute_dtype(cfg.control.precision, cfg.run.device))

        def render():  # the same STEPS + 1 renders a closed loop makes (its reset and each step)
            for _ in range(STEPS + 1):
                sim.renderer.render(r, p, False)

        runs = {"render": render}
        for name, law in laws.items():
            runs[name] = lambda law=law: closed_loop(sim, law, r, p, STEPS * sim.dt, record=False, goal=goal)
        # interleaved rounds, best of each: on a shared machine the load drifts between measurements,
        # and timing rendering alone at one moment and the loops at another would skew the ratio
        best = {name: float("inf") for name in runs}
        for _ in range(ROUNDS):
            for name, fn in runs.items():
                best[name] = min(best[name], best_seconds(fn, repeats=1))
        render_rate = B * (STEPS + 1) / best["render"]
        result["render_agent_steps_per_s"] = round(render_rate, 1)
        for name in laws:
            rate = B * STEPS / best[name]  # agent-steps of control; its STEPS + 1 renders in the time
            result[f"closed_loop_{name}_agent_steps_per_s"] = round(rate, 1)
            result[f"ratio_{name}"] = round(rate / render_rate, 3)
    result["target"] = "ratio >= 0.7 (closed loop vs rendering alone, agent-steps/s)"
    result["loadavg_1min"] = round(os.getloadavg()[0], 2)
    result["unix_time"] = int(time.time())
    print(json.dumps(result))


if __name__ == "__main__":
    main()
