"""The fused shading kernel alone (shade + K-reduction, ``views.shade_reduce``) on real Embree hits;
prints one JSON line of nanoseconds per ray and per hit.

Forest and house worlds, the buchner71 eye, K = 7 sub-rays, B = 64 random free poses, cast chunk by
chunk exactly as ``views.render_bodies`` does; then each chunk's hits are shaded again and again.
Cases: untextured (the tables with textures switched off), level 0 (no mipmap), mip (mipmapped).
Timing: CPU time of this single-threaded process (``time.process_time``), best of REPEATS passes over
all chunks, so that other jobs on the machine distort it little (wall clock would count their share).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import numpy as np
import torch

from hebbvision import load_config
from hebbvision.render.embree_backend import build_scene
from hebbvision.render.renderer import make_renderer
from hebbvision.render.views import Scratch, _world_rays, pose_rows, shade_reduce
from hebbvision.sim.simulator import Simulator

K, BODIES, REPEATS, PASSES = 7, 64, 7, 3


def chunks(world, eye, rend, rot, pos):
    """[(b0, hits, dirs)] of every chunk of bodies, as render_bodies casts them."""
    poses, er = pose_rows(rot.numpy(), pos.numpy()), rend.eye_rays
    scene, step, out = build_scene(world.vertices, world.faces), er.chunk_bodies(len(poses)), []
    for b0 in range(0, len(poses), step):
        b1 = min(b0 + step, len(poses))
        origins, dirs = (a.copy() for a in Scratch().rays((b1 - b0) * er.n * er.subrays))
        _world_rays(poses, b0, b1, er.directions.reshape(-1, 3), origins, dirs)
        hits = {k: np.ascontiguousarray(v) for k, v in scene.run(origins, dirs, output=1).items()}
        out.append((b0, hits, dirs))
    return out


def ns_per_ray(eye_rays, work) -> float:
    y = np.empty((BODIES, eye_rays.n), np.float32)
    rays = sum(len(h["primID"]) for _, h, _ in work)

    def one_pass():
        for b0, hits, dirs in work:
            shade_reduce(eye_rays, hits, dirs, b0, y)

    one_pass()  # compile / warm the caches
    best = np.inf
    for _ in range(REPEATS):
        start = time.process_time()
        for _ in range(PASSES):
            one_pass()
        best = min(best, (time.process_time() - start) / PASSES)
    return best * 1e9 / rays


def main() -> None:
    torch.set_num_threads(1)
    result = {
        "benchmark": "shade_kernel",
        "subrays": K,
        "batch": BODIES,
        "timer": f"process_time, best of {REPEATS}x{PASSES}",
    }
    for name in ("forest", "house"):
        cfg = load_config("configs/forest.yaml", ["--world.name", name, "--render.backend", "embree"])
        with Simulator(cfg) as sim:
            rot, pos = sim.random_free_poses(BODIES, torch.Generator().manual_seed(0))
            world, eye = sim.world, sim.eye
        with make_renderer(world, eye, subrays=K, backend="embree") as rend:
            work = chunks(world, eye, rend, rot, pos)
            er = rend.eye_rays
        hit = np.mean(np.concatenate([h["primID"] for _, h, _ in work]) >= 0)
        cases = {
            "untextured": dataclasses.replace(
                er, footprint=None, tables=dataclasses.replace(er.tables, textured=False)
            ),
            "level0": dataclasses.replace(er, footprint=None),
            "mip": er,
        }
        result[f"{name}_hit_fraction"] = round(float(hit), 3)
        for case, eye_rays in cases.items():
            ns = ns_per_ray(eye_rays, work)
            result[f"{name}_{case}_ns_per_ray"] = round(ns, 1)
            result[f"{name}_{case}_ns_per_hit"] = round(ns / hit, 1)
    result["loadavg_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
