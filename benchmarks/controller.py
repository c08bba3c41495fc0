"""Cost of the control laws per batch vs rendering the same batch; prints one JSON line.

B = 256 images of the 1,398-ommatidia eye: the dense learned law (two n x 3 x n tensors, eq. 10) in
float32 and in bfloat16 (``control.precision``; the default, auto, is bfloat16 where native: then the
first and the bfloat16 line coincide in dtype), the sparse known-geometry PD law, and
rendering B = 256 views of the forest (K = 1 and K = 7, embree-mp).
Target: the dense law for B = 256 costs less than rendering B = 256 views.
"""

from __future__ import annotations

import json
import os

import torch
from timing import best_seconds

from hebbvision import load_config
from hebbvision.control import DenseTensor, compute_dtype, law_from_config, learned_controller
from hebbvision.sim.simulator import Simulator


def main() -> None:
    result = {"benchmark": "controller", "batch": 256, "torch_threads": torch.get_num_threads()}
    for k in (1, 7):
        overrides = ["--optics.subrays", str(k), "--render.backend", "embree-mp"]
        cfg = load_config("configs/forest.yaml", overrides)
        with Simulator(cfg) as sim:
            r, p = sim.random_free_poses(256, torch.Generator().manual_seed(0))
            seconds = best_seconds(lambda sim=sim, r=r, p=p: sim.renderer.render(r, p))
            result[f"render_K{k}_ms"] = round(1e3 * seconds, 2)
            eye, goal = sim.eye, sim.goal()
    n = eye.n
    gen = torch.Generator().manual_seed(1)
    y, y_dot = torch.rand(256, n, generator=gen), torch.randn(256, n, generator=gen)
    a, b = (1e-3 * torch.randn(n, 3, n, generator=gen) for _ in range(2))
    dense = learned_controller(a, b, load_config("configs/forest.yaml", ["--control.precision", "float32"]))
    assert isinstance(dense.A, DenseTensor) and dense.A.compute_dtype is torch.float32
    pd = law_from_config(cfg, eye, "pd")
    result["dense_law_ms"] = round(1e3 * best_seconds(lambda: dense(y, y_dot, goal.y)), 2)
    bf16 = learned_controller(a, b, load_config("configs/forest.yaml", ["--control.precision", "bfloat16"]))
    result["dense_law_bfloat16_ms"] = round(1e3 * best_seconds(lambda: bf16(y, y_dot, goal.y)), 2)
    result["default_precision"] = str(compute_dtype(cfg.control.precision, cfg.run.device))
    result["geometric_pd_law_ms"] = round(1e3 * best_seconds(lambda: pd(y, y_dot, goal.y)), 2)
    flops = 2 * 2 * 256 * 3 * n * n
    result["dense_law_gflops"] = round(flops / (result["dense_law_ms"] * 1e-3) / 1e9, 1)  # float32
    for k in (1, 7):
        result[f"dense_over_render_K{k}"] = round(result["dense_law_ms"] / result[f"render_K{k}_ms"], 3)
    result["target"] = "dense_law_ms < render_ms (default optics K = 7)"
    result["loadavg_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
