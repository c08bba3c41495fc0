"""Bootstrapping throughput vs its bound, on the default config (forest.yaml); prints one JSON line.

Runs ``--episodes`` torque and as many force episodes of the default config (a slice of the paper-scale
run: the cost per episode does not depend on how many there are), and compares the time per episode with
the bound max(render time at raw Embree throughput on one core, Hebbian FLOPs at measured matmul
throughput). Also extrapolates the full default run. Targets (issue 5): full run <= 10 min on 2 cores,
time within 1.5x of the bound.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import torch

from hebbvision import load_config
from hebbvision.config import with_subrays
from hebbvision.learning import Bootstrapper
from hebbvision.render.embree_backend import build_scene
from hebbvision.simulator import Simulator


def raw_embree_rays_per_s(sim, n_bodies: int = 64) -> float:
    r, p = sim.random_free_poses(n_bodies, torch.Generator().manual_seed(5))
    dirs = torch.einsum("bij,nkj->bnki", r, sim.renderer.subray_directions).reshape(-1, 3).numpy()
    origins = p[:, None, None, :].expand(-1, sim.eye.n, sim.renderer.subrays, 3).reshape(-1, 3).numpy()
    o, d = np.ascontiguousarray(origins, np.float32), np.ascontiguousarray(dirs, np.float32)
    scene = build_scene(sim.world.vertices, sim.world.faces)
    scene.run(o, d, output=1)
    start = time.perf_counter()
    for _ in range(3):
        scene.run(o, d, output=1)
    return 3 * len(o) / (time.perf_counter() - start)


def matmul_flops(n: int, samples: int) -> float:
    a, b = torch.rand(3 * n, samples), torch.rand(samples, n)
    a @ b
    start = time.perf_counter()
    for _ in range(3):
        a @ b
    return 3 * 2 * 3 * n * n * samples / (time.perf_counter() - start)


def main() -> None:
    args = argparse.ArgumentParser(description=__doc__)
    args.add_argument("--episodes", type=int, default=1024)
    args.add_argument("--config", default="configs/forest.yaml")
    opts = args.parse_args()
    full = load_config(opts.config)
    cfg = load_config(opts.config, ["--bootstrap.episodes", str(opts.episodes),
                                    "--bootstrap.force_episodes", str(opts.episodes)])
    cfg = with_subrays(cfg, cfg.bootstrap.subrays)  # learning renders at bootstrap.subrays, as in training
    sim = Simulator(cfg)
    boot = Bootstrapper(cfg, sim)
    start = time.perf_counter()
    for j in boot.remaining_batches():  # fly and learn, as the train program's loop does
        boot.learn(j, boot.fly(j))
    seconds = time.perf_counter() - start
    episodes = boot.episodes_done
    sim.set_world(boot.worlds.main)
    steps = max(1, round(cfg.bootstrap.duration / cfg.dynamics.dt))
    n, k = sim.eye.n, sim.renderer.subrays
    raw = raw_embree_rays_per_s(sim)
    gemm = matmul_flops(n, cfg.sim.batch_size * steps)
    render_bound = steps * n * k / raw
    # per sample: the M (or N) correlation 2 * 3n^2 and the second moment of y 2 n^2 flops
    hebbian_bound = steps * (2 * 3 * n * n + 2 * n * n) / gemm
    per_episode = seconds / episodes
    total_full = full.bootstrap.episodes + full.bootstrap.force_episodes
    result = {
        "benchmark": "bootstrap", "config": opts.config, "episodes_run": episodes, "steps_per_episode": steps,
        "subrays": k, "batch": cfg.sim.batch_size, "seconds": round(seconds, 2),
        "episodes_per_second": round(episodes / seconds, 2),
        "raw_embree_rays_per_s_one_core": round(raw), "matmul_gflops": round(gemm / 1e9, 1),
        "bound_seconds_per_episode": round(max(render_bound, hebbian_bound), 5),
        "render_bound_seconds_per_episode": round(render_bound, 5),
        "hebbian_bound_seconds_per_episode": round(hebbian_bound, 5),
        "ratio_to_bound": round(per_episode / max(render_bound, hebbian_bound), 3),
        "full_run_episodes": total_full, "full_run_minutes_estimate": round(total_full * per_episode / 60, 2),
        "targets": {"full_run_minutes": 10, "ratio_to_bound": 1.5},
        "loadavg_1min": round(os.getloadavg()[0], 2),
    }
    sim.close()
    print(json.dumps(result))


if __name__ == "__main__":
    main()
