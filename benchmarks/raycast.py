"""Ray-cast throughput: raw embreex vs the `embree` and `embree-mp` backends; prints one JSON line.

    python benchmarks/raycast.py                 # defaults below
    python benchmarks/raycast.py --repeats 3     # any field of RaycastBench

Rays: `origins` random viewpoints × `directions` eye directions (Fibonacci sphere), then each direction
split into `sub_rays` acceptance samples (centre plus a ring), as the renderer casts them. Rays are
origin-major, the simulator's order. Every rate is the best of `repeats` runs, in rays per second.
`raw_Nproc_limit`: N raw processes side by side, each casting all the rays (`timing.RawProcesses`,
N = embree-mp's processes), the machine's limit, which `mp_over_limit` reads embree-mp against.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch
import trimesh
from timing import RawProcesses

from hebbvision.render import available_raycasters, make_raycaster


@dataclass
class RaycastBench:
    """Settings of one benchmark run."""

    origins: int = 256
    """Number of viewpoints."""
    directions: int = 1398
    """Eye directions per viewpoint (1398 ≈ two Buchner eyes' ommatidia)."""
    sub_rays: int = 7
    """Acceptance samples per direction for the large case (centre + a ring of 6)."""
    ring_deg: float = 1.5
    """Angular radius of the sub-ray ring, degrees."""
    repeats: int = 5
    """Timed runs per measurement; the best is reported."""
    seed: int = 0
    """Seed for the fallback scene and the viewpoints."""
    warp: bool = True
    """Also time the `warp` backend on the CPU when it is installed."""


def fallback_scene(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float32, (F, 3) int32: ~61k triangles of trunks and canopies on a 40 m × 40 m ground."""
    rng = np.random.default_rng(seed)
    ground = trimesh.creation.box((40.0, 40.0, 0.1))
    parts = [ground.subdivide().subdivide().subdivide().subdivide()]  # 3072 triangles
    for x, y in rng.uniform(-19, 19, size=(130, 2)):
        h = rng.uniform(2.0, 6.0)
        parts.append(trimesh.creation.cylinder(0.15, h, sections=32).apply_translation([x, y, h / 2]))
        canopy = trimesh.creation.icosphere(subdivisions=2, radius=rng.uniform(0.6, 1.5))
        parts.append(canopy.apply_translation([x, y, h]))
    mesh = trimesh.util.concatenate(parts)
    return mesh.vertices.astype(np.float32), mesh.faces.astype(np.int32)


def load_scene(seed: int) -> tuple[str, np.ndarray, np.ndarray]:
    """The `forest` world if `hebbvision.scenes` is importable, else the fallback; with its name."""
    try:
        from hebbvision.scenes import get_world

        world = get_world("forest", seed=seed)
        return "forest", np.asarray(world.vertices, np.float32), np.asarray(world.faces, np.int32)
    except Exception:  # the scenes package may be mid-edit: any failure means "use the fallback"
        return "fallback-primitives", *fallback_scene(seed)


def fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) float32 near-uniform unit directions."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5**0.5) * i
    r = np.sqrt(1 - z**2)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1).astype(np.float32)


def sub_rays(dirs: np.ndarray, k: int, ring_deg: float) -> np.ndarray:
    """(n, 3) unit directions → (n·k, 3): each direction, then k−1 tilted by `ring_deg` around it."""
    helper = np.where(np.abs(dirs[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    e1 = np.cross(dirs, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(dirs, e1)
    ang = np.deg2rad(ring_deg)
    out = [dirs]
    for a in np.linspace(0, 2 * np.pi, k - 1, endpoint=False):
        out.append(np.cos(ang) * dirs + np.sin(ang) * (np.cos(a) * e1 + np.sin(a) * e2))
    return np.stack(out, axis=1).reshape(-1, 3).astype(np.float32)


def make_rays(vertices: np.ndarray, n_origins: int, dirs: np.ndarray, seed: int) -> tuple[np.ndarray, ...]:
    """(n_origins·D, 3) origins and directions, origin-major, viewpoints 0.5–3 m above the ground."""
    rng = np.random.default_rng(seed + 1)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    xy = rng.uniform(lo[:2] * 0.8, hi[:2] * 0.8, size=(n_origins, 2))
    centres = np.column_stack([xy, rng.uniform(0.5, 3.0, size=n_origins) + lo[2]]).astype(np.float32)
    origins = np.repeat(centres, len(dirs), axis=0)
    return np.ascontiguousarray(origins), np.ascontiguousarray(np.tile(dirs, (n_origins, 1)))


def best_rates(fns: dict, repeats: int) -> dict[str, float]:
    """Rays per second of the fastest of `repeats` calls of each `fns[name] = (rays, fn)`, after one
    warm-up each; an `fn` that returns a float has timed itself (`RawProcesses`).

    Round-robin rather than one function after another, so that load from other jobs on the machine
    falls on every contender alike.
    """
    best = dict.fromkeys(fns, float("inf"))
    for _, fn in fns.values():
        fn()
    for _ in range(repeats):
        for name, (_, fn) in fns.items():
            t0 = time.perf_counter()
            own = fn()
            seconds = own if isinstance(own, float) else time.perf_counter() - t0
            best[name] = min(best[name], seconds)
    return {name: fns[name][0] / t for name, t in best.items()}


def bench_case(cfg: RaycastBench, casters: dict, mesh, o: np.ndarray, d: np.ndarray) -> dict[str, float]:
    """Rates on one ray set: raw `scene.run` on numpy, the N-process limit (N raw processes side by
    side, each casting all the rays; N = embree-mp's processes), and each backend from torch tensors."""
    n = len(o)
    scene = casters["embree"].scene
    ot, dt = torch.from_numpy(o), torch.from_numpy(d)
    processes = casters["embree-mp"].num_workers + 1
    limit, limit_name = RawProcesses(*mesh, o, d, processes), f"raw_{processes}proc_limit"
    fns = {"raw_embreex": (n, lambda: scene.run(o, d, output=1)), limit_name: (processes * n, limit)}
    fns.update({name: (n, lambda c=caster: c.cast(ot, dt)) for name, caster in casters.items()})
    try:
        rates = best_rates(fns, cfg.repeats)
    finally:
        limit.close()
    rates["mp_over_raw"] = rates["embree-mp"] / rates["raw_embreex"]
    rates["limit_over_raw"] = rates[limit_name] / rates["raw_embreex"]
    rates["mp_over_limit"] = rates["embree-mp"] / rates[limit_name]
    return rates


def _format(rates: dict[str, float]) -> dict[str, float]:
    """Rates as integer `<name>_rays_per_s`, ratios (`*_over_*`) to three decimals."""
    return {
        k: round(v, 3) if "_over_" in k else round(v)
        for k, v in ((k if "_over_" in k else f"{k}_rays_per_s", v) for k, v in rates.items())
    }


def main(cfg: RaycastBench) -> None:
    """Build the scene and rays, time every case, print one JSON line."""
    name, vertices, faces = load_scene(cfg.seed)
    dirs = fibonacci_sphere(cfg.directions)
    casters = {
        "embree": make_raycaster("embree", vertices, faces),
        "embree-mp": make_raycaster("embree-mp", vertices, faces),
    }
    result = {
        "benchmark": "raycast",
        "scene": name,
        "faces": len(faces),
        "cpus": os.cpu_count(),
        "mp_workers": casters["embree-mp"].num_workers,
        "config": asdict(cfg),
    }
    try:
        for label, k in (("rays", 1), ("subrays", cfg.sub_rays)):
            o, d = make_rays(
                vertices, cfg.origins, sub_rays(dirs, k, cfg.ring_deg) if k > 1 else dirs, cfg.seed
            )
            rates = bench_case(cfg, casters, (vertices, faces), o, d)
            result[label] = {"n_rays": len(o), **_format(rates)}
        if cfg.warp and "warp" in available_raycasters():
            o, d = make_rays(vertices, cfg.origins, dirs, cfg.seed)
            warp = make_raycaster("warp", vertices, faces)
            ot, dt = torch.from_numpy(o), torch.from_numpy(d)
            rate = best_rates({"warp": (len(o), lambda: warp.cast(ot, dt))}, cfg.repeats)["warp"]
            result["rays"]["warp_cpu_rays_per_s"] = round(rate)
    finally:
        casters["embree-mp"].close()
    result["loadavg_1min"] = round(os.getloadavg()[0], 2)  # other jobs on the box skew every number
    print(json.dumps(result))


if __name__ == "__main__":
    from jsonargparse import auto_cli

    main(auto_cli(RaycastBench))
