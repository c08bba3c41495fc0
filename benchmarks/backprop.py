"""Backprop comparison cost with full-size tensors (buchner71: 1,398 ommatidia, A and B 1398 x 3 x 1398 each);
prints one JSON line.

For each recipe: the time of one optimizer step (forward, backward, Adam) at backprop.minibatch, the
parameter + optimizer memory, and the train loop's episodes per second over ``--batches`` batches of the
default config (forest, B = 256, K = 1: flights and steps), with the run's peak resident memory
(ru_maxrss of this process; the renderer's worker processes not included).
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from hebbvision import load_config
from hebbvision.config import with_subrays
from hebbvision.learning import make_learner
from hebbvision.learning.backprop import PolicySamples
from hebbvision.runs.processes import peak_rss_mb
from hebbvision.sim.simulator import Simulator


def step_seconds(learner, recipe: str, repeats: int = 3) -> float:
    """Seconds per optimizer step on synthetic samples of the right shapes (no rendering)."""
    n, mb = learner.sim.eye.n, learner.cfg.backprop.minibatch
    gen = torch.Generator().manual_seed(0)
    y, y_dot = torch.rand(mb, n, generator=gen), torch.randn(mb, n, generator=gen)
    if recipe == "policy":
        s = PolicySamples(mb, y, y_dot, torch.randn(mb, 3, generator=gen), torch.randn(mb, 3, generator=gen))
        learner._features(s)

        def loss(idx):
            return learner.losses(s, idx)["loss/total"], {}
    else:
        learner.observe(y)
        learner.set_scale(1.0, learner.mean_variance(), 3 * n, n)
        unit = torch.randn(mb, 3, generator=gen)

        def loss(idx):
            return learner.losses(learner.W_M, y[idx], y_dot[idx], unit[idx])["total"], {}

    learner._descend(loss, mb, 0)  # warm-up
    start = time.perf_counter()
    for r in range(repeats):
        learner._descend(loss, mb, r + 1)
    return (time.perf_counter() - start) / (repeats * learner.cfg.backprop.steps_per_batch)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--config", default="configs/forest.yaml")
    parser.add_argument("--batches", type=int, default=2, help="Train-loop batches timed per recipe.")
    args = parser.parse_args()
    out = {"torch_threads": torch.get_num_threads()}
    for recipe in ("policy", "model"):
        cfg = load_config(args.config, ["--bootstrap.method", "backprop", "--backprop.recipe", recipe])
        with Simulator(with_subrays(cfg, cfg.bootstrap.subrays)) as sim:
            learner = make_learner(cfg, sim)
            params = sum(p.numel() for p in learner.parameters().values())
            out[f"{recipe}_parameters"] = params
            out[f"{recipe}_param_and_adam_mb"] = round(3 * 4 * params / 2**20, 1)  # weights, m, v (float32)
            out[f"{recipe}_step_ms"] = round(1e3 * step_seconds(learner, recipe), 1)
            learner = make_learner(cfg, sim)  # fresh: the loop below starts from zero tensors
            start = time.perf_counter()
            for j in range(args.batches):
                learner.learn(j, learner.fly(j))
            seconds = time.perf_counter() - start
            out[f"{recipe}_episodes_per_second"] = round(learner.episodes_done / seconds, 2)
            plan_batches = learner.total_batches
            out[f"{recipe}_full_run_minutes"] = round(plan_batches * seconds / args.batches / 60, 1)
    out["peak_rss_mb"] = peak_rss_mb()
    print(json.dumps(out))


if __name__ == "__main__":
    main()
