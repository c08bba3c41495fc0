"""Bootstrapping throughput vs its bound, on the default config (forest.yaml); prints one JSON line.

Runs ``--episodes`` torque and as many force episodes of the default config (a slice of the paper-scale
run) and compares the time with the bound: per batch, max(its renders at raw Embree throughput on one
core, its Hebbian FLOPs at measured matmul throughput). Also extrapolates the full default run;
``--episodes 20000`` runs it whole (the paper scale: 40,000 episodes, ~5 min here), where the first
batch's start and the last batch's update, which no next flight hides, weigh 2 batches in 158, not 2 in 8.

The raw reference is paired with each batch (this VM's speed drifts by tens of percent from minute to
minute, so one short reference sample taken once can flatter or damn the whole run): after a batch is
timed, one core casts that batch's own rays (its world, its bodies' last poses, every ommatidium's
sub-rays) with raw `scene.run`, untimed. ``ratio_to_bound`` is the sum of the batches' seconds over the
sum of their bounds (``ratio_to_bound_main_world_reference``: the same with the main world's rate for
every batch, which overstates the sparser force worlds' cost); ``ratio_to_bound_after_first`` leaves out
batch 0, which also pays the one-time costs (worker start, compiled kernels loaded from numba's cache) that a
40,000-episode run amortizes.
Targets: full run <= 10 min on 2 cores, ratio to bound <= 1.2.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import torch
from render import raw_rays
from scipy.linalg import blas

from hebbvision import load_config
from hebbvision.config import with_subrays
from hebbvision.learning import Bootstrapper
from hebbvision.render.embree_backend import build_scene
from hebbvision.sim.simulator import Simulator


class RawReference:
    """Rays/s of one raw Embree core on a batch's own rays: its world, its bodies' current poses."""

    def __init__(self):
        self._scenes: dict[int, object] = {}  # id(world) -> embreex scene, built once per world

    def __call__(self, sim: Simulator) -> float:
        world, state = sim.world, sim.state
        scene = self._scenes.get(id(world))
        if scene is None:
            scene = self._scenes[id(world)] = build_scene(world.vertices, world.faces)
        o, d = raw_rays(sim.renderer.subray_directions, state.rotation, state.p)
        scene.run(o, d, output=1)  # warm: caches, page faults of the output arrays
        start = time.perf_counter()
        scene.run(o, d, output=1)
        return len(o) / (time.perf_counter() - start)


def matmul_flops(n: int, samples: int) -> float:
    """FLOP/s of the Hebbian correlation's product, (3n x S) @ (S x n), on all cores: the best of torch's
    matmul and the OpenBLAS sgemm the accumulator calls (``learning.hebbian.gram``), best of 3 each."""
    ta, tb = torch.rand(samples, 3 * n), torch.rand(samples, n)
    a, b = ta.numpy(), tb.numpy()
    best = float("inf")
    for product in (lambda: ta.T @ tb, lambda: blas.sgemm(1.0, b.T, a.T, trans_b=1)):
        product()
        for _ in range(3):
            start = time.perf_counter()
            product()
            best = min(best, time.perf_counter() - start)
    return 2 * 3 * n * n * samples / best


def main() -> None:
    args = argparse.ArgumentParser(description=__doc__)
    args.add_argument("--episodes", type=int, default=1024)
    args.add_argument("--config", default="configs/forest.yaml")
    opts = args.parse_args()
    full = load_config(opts.config)
    cfg = load_config(
        opts.config,
        ["--bootstrap.episodes", str(opts.episodes), "--bootstrap.force_episodes", str(opts.episodes)],
    )
    cfg = with_subrays(cfg, cfg.bootstrap.subrays)  # learning renders at bootstrap.subrays, as in training
    sim = Simulator(cfg)
    boot = Bootstrapper(cfg, sim)
    steps = max(1, round(cfg.bootstrap.duration / cfg.dynamics.dt))
    n, k = sim.eye.n, sim.renderer.subrays
    gemm = matmul_flops(n, cfg.sim.batch_size * steps)
    reference = RawReference()
    batches = []  # (seconds, episodes, raw rays/s, in the main world) per batch
    for j in boot.remaining_batches():  # fly and learn, as the train program's loop does
        done, start = boot.episodes_done, time.perf_counter()
        boot.learn(j, boot.fly(j))
        if j == boot.plan.total - 1:
            boot.fold_pending()  # the last batch's update, which no next flight overlaps
        seconds = time.perf_counter() - start
        batches.append((seconds, boot.episodes_done - done, reference(sim), boot.plan.kind(j)[0] == "torque"))
    sim.close()
    seconds, episodes, raw, in_main = (np.array(x, np.float64) for x in zip(*batches))
    render_bound = episodes * steps * n * k / raw  # per batch
    # per sample: the M (or N) correlation 2 * 3n^2 flops and the second moment of y n^2 (one triangle)
    hebbian_bound = episodes * steps * (2 * 3 * n * n + n * n) / gemm
    bound = np.maximum(render_bound, hebbian_bound)
    # the older reference: the main world's rate for every batch, which
    # overstates the cost of the force worlds' rays (sparser worlds: Embree casts them ~1.5-2x faster)
    main_rate = float(np.median(raw[in_main == 1])) if in_main.any() else float(np.median(raw))
    main_bound = np.maximum(episodes * steps * n * k / main_rate, hebbian_bound)
    per_episode = seconds.sum() / episodes.sum()
    total_full = full.bootstrap.episodes + full.bootstrap.force_episodes
    result = {
        "benchmark": "bootstrap",
        "config": opts.config,
        "episodes_run": int(episodes.sum()),
        "steps_per_episode": steps,
        "subrays": k,
        "batch": cfg.sim.batch_size,
        "seconds": round(float(seconds.sum()), 2),
        "episodes_per_second": round(float(episodes.sum() / seconds.sum()), 2),
        "raw_embree_rays_per_s_one_core": round(float(np.median(raw))),
        "raw_embree_rays_per_s_min_max": [round(float(raw.min())), round(float(raw.max()))],
        "matmul_gflops": round(gemm / 1e9, 1),
        "bound_seconds_per_episode": round(float(bound.sum() / episodes.sum()), 5),
        "render_bound_seconds_per_episode": round(float(render_bound.sum() / episodes.sum()), 5),
        "hebbian_bound_seconds_per_episode": round(float(hebbian_bound.sum() / episodes.sum()), 5),
        "ratio_to_bound": round(float(seconds.sum() / bound.sum()), 3),
        "ratio_to_bound_after_first": round(float(seconds[1:].sum() / bound[1:].sum()), 3),
        "ratio_to_bound_per_batch": [round(float(x), 3) for x in seconds / bound],
        "ratio_to_bound_main_world_reference": round(float(seconds.sum() / main_bound.sum()), 3),
        "full_run_episodes": total_full,
        "full_run_minutes_estimate": round(total_full * per_episode / 60, 2),
        "targets": {"full_run_minutes": 10, "ratio_to_bound": 1.2},
        "loadavg_1min": round(os.getloadavg()[0], 2),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
