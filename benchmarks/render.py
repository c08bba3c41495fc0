"""Full-renderer throughput vs the raw Embree engine on the same rays; prints one JSON line.

Forest world, the 1,398-ommatidia eye, B = 256 random free poses, K = 1 and K = 7 sub-rays.
- raw_embreex: one `scene.run` per call on pre-made float32 numpy rays (one core, no shading).
- raw_Nproc (the limit): N raw Embree processes side by side, each with its own scene, all casting the
  same rays, released together by a barrier and timed over one wall interval (first start to last end);
  N = the processes `embree-mp` renders on (its workers + the calling process). What this machine
  allows N processes; below N x one core wherever cores share caches, memory or a hypervisor's time.
- renderer_embree: the one-core fused renderer (rays from poses, cast, mipmapped shading, acceptance
  reduction, nearness), counted as the rays it casts. It casts through Embree's C API itself
  (``render.embree_native``: each ray made and cast in one numba loop, only the hit fields it shades
  read back), not through embreex's ``run``: the same library, scene and ``rtcIntersect1``, ~4 % faster.
- renderer_embree_mp: the same with `embree-mp` (worker processes, all cores).
Ratios: to one raw core (`*_over_raw`) and, for embree-mp, to the N-process limit (`*_over_limit`,
its parallel efficiency), each of the best rates; `*_paired_*`: the median over rounds of the same ratio
within one round, whose contenders ran seconds apart (this VM's speed drifts between rounds, so a ratio
of two best rates may pair a fast minute of one with a slow minute of the other). Targets:
renderer_embree / raw >= 0.85; renderer_embree_mp / limit >= 0.9 at K = 1 and K = 7.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import torch
from timing import RawProcesses, best_seconds

from hebbvision import load_config
from hebbvision.render.embree_backend import build_scene
from hebbvision.render.renderer import make_renderer
from hebbvision.sim.simulator import Simulator


def case(world, eye, rot, pos, k: int, rounds: int = 6) -> dict:
    """Best-of-``rounds`` rates, the contenders timed in rotation within each round: this VM's
    single-core speed drifts by tens of percent from minute to minute, and timing them back to back
    lets that drift hit all alike instead of skewing their ratios."""
    n_rays = rot.shape[0] * eye.n * (k if k == 1 else k + 1)  # K > 1 adds the axis rays for mu
    single = make_renderer(world, eye, subrays=k, backend="embree")
    multi = make_renderer(world, eye, subrays=k, backend="embree-mp")
    processes = multi.caster.num_workers + 1
    o, d = raw_rays(single.subray_directions, rot, pos)
    scene = build_scene(world.vertices, world.faces)
    limit = RawProcesses(world.vertices, world.faces, o, d, processes)
    contenders = {
        "raw": (len(o), lambda: best_seconds(lambda: scene.run(o, d, output=1), repeats=1)),
        "limit": (processes * len(o), lambda: [limit(), limit()][1]),  # warm-up + timed, as the others
        "embree": (n_rays, lambda: best_seconds(lambda: single.render(rot, pos), repeats=1)),
        "embree-mp": (n_rays, lambda: best_seconds(lambda: multi.render(rot, pos), repeats=1)),
    }
    rounds_of = []  # {contender: rate} of each round
    try:
        for _ in range(rounds):
            rounds_of.append({name: count / seconds() for name, (count, seconds) in contenders.items()})
    finally:
        limit.close()
        single.close()
        multi.close()
    rates = {name: max(r[name] for r in rounds_of) for name in contenders}  # best of the rounds
    raw, lim = rates["raw"], rates["limit"]

    def paired(a: str, b: str) -> float:  # median over rounds of a / b within the round (adjacent seconds)
        return round(float(np.median([r[a] / r[b] for r in rounds_of])), 3)

    return {
        f"K{k}_raw_embreex_rays_per_s": round(raw),
        f"K{k}_raw_{processes}proc_limit_rays_per_s": round(lim),
        f"K{k}_renderer_embree_rays_per_s": round(rates["embree"]),
        f"K{k}_renderer_embree_mp_rays_per_s": round(rates["embree-mp"]),
        f"K{k}_ratio_limit_over_raw": round(lim / raw, 3),
        f"K{k}_ratio_renderer_embree_over_raw": round(rates["embree"] / raw, 3),
        f"K{k}_ratio_renderer_embree_mp_over_raw": round(rates["embree-mp"] / raw, 3),
        f"K{k}_ratio_renderer_embree_mp_over_limit": round(rates["embree-mp"] / lim, 3),
        f"K{k}_paired_renderer_embree_over_raw": paired("embree", "raw"),
        f"K{k}_paired_renderer_embree_mp_over_limit": paired("embree-mp", "limit"),
    }


def raw_rays(subray_directions, rot, pos) -> tuple[np.ndarray, np.ndarray]:
    """(n, K, 3) sub-ray directions, (B, 3, 3), (B, 3) poses -> float32 origins and directions (B·n·K, 3):
    the rays the raw contenders cast."""
    dirs = torch.einsum("bij,nkj->bnki", rot, subray_directions).reshape(-1, 3)
    n, k = subray_directions.shape[:2]
    origins = pos[:, None, None, :].expand(-1, n, k, 3).reshape(-1, 3)
    return (
        np.ascontiguousarray(origins.numpy(), dtype=np.float32),
        np.ascontiguousarray(dirs.numpy(), dtype=np.float32),
    )


def forest_poses():
    """The benchmark's scene: forest world, the fly's eye, B = 256 random free poses (seed 0)."""
    config = Path(__file__).resolve().parents[1] / "configs" / "forest.yaml"  # from any directory
    cfg = load_config(config, ["--render.backend", "embree", "--optics.subrays", "1"])
    with Simulator(cfg) as sim:
        rot, pos = sim.random_free_poses(256, torch.Generator().manual_seed(0))
        return sim.world, sim.eye, rot, pos


def raw_rate(world, eye, rot, pos, rounds: int = 6) -> float:
    """Best-of-``rounds`` rays/s of one raw Embree core: one ``scene.run`` of pre-made float32 rays, K = 1."""
    renderer = make_renderer(world, eye, subrays=1, backend="embree")
    o, d = raw_rays(renderer.subray_directions, rot, pos)
    renderer.close()
    scene = build_scene(world.vertices, world.faces)
    return max(len(o) / best_seconds(lambda: scene.run(o, d, output=1), repeats=1) for _ in range(rounds))


def main() -> None:
    world, eye, rot, pos = forest_poses()
    result = {
        "benchmark": "render",
        "world": "forest",
        "faces": world.n_faces,
        "ommatidia": eye.n,
        "batch": 256,
        "cpus": len(os.sched_getaffinity(0)),
        "torch_threads": torch.get_num_threads(),
        "loadavg_1min_before": round(os.getloadavg()[0], 2),
    }
    for k in (1, 7):
        result.update(case(world, eye, rot, pos, k))
    result["targets"] = {"renderer_embree_over_raw": 0.85, "renderer_embree_mp_over_limit": 0.9}
    result["loadavg_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
