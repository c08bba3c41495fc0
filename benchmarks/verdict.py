"""The cost of a paper-grade verdict: a fixed fraction of one world's paper-grade evaluation, timed
against the render bound of the same run; prints one JSON line.

    python benchmarks/verdict.py [--world forest] [--trials 5] [--checkpoint CK] [--full-length] \
        [--eval-args "--eval.queue_slots 32"]

The runs of ``configs/eval-paper.yaml`` (30 s, K = 4, strict criteria, matched gains, 12 levels) at
``--trials`` per level instead of 50 (5: 61 runs per controller, about a tenth of the verdict), for PD,
the photometric servo, no control and the ``--checkpoint``'s law if given, with the settled stop
(``eval.stop_settled``, the default). Reported:
- ``seconds`` of the evaluation and ``projected_verdict_s``: scaled to the full verdict's 50 trials;
- ``render_bound_s``: the views it cast x rays per view / (the raw one-core Embree rate x cores), the raw
  rate measured in the same run (before and after, mean); ``ratio_to_bound`` = bound / seconds;
- with ``--full-length``: the same runs with ``--eval.stop_settled false`` too, their time
  (``time_vs_full_length`` = settled / full-length seconds) and the runs whose success bit differs
  (there should be none: a stopped run is judged by ``SettleRule`` exactly as ``reproduce/settle_rule.py``
  measures it).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from render import raw_rate

from hebbvision import load_config
from hebbvision.sim.simulator import Simulator

ROOT = Path(__file__).resolve().parents[1]
EVAL = str(Path(sys.executable).parent / "hebbvision-eval")


def raw_one_core(world_config: Path) -> float:
    """Best rays/s of one raw Embree core in the world of ``world_config`` (B = 256 free poses, K = 1)."""
    cfg = load_config(world_config, ["--render.backend", "embree", "--optics.subrays", "1"])
    with Simulator(cfg) as sim:
        rot, pos = sim.random_free_poses(256, torch.Generator().manual_seed(0))
        world, eye = sim.world, sim.eye
    return raw_rate(world, eye, rot, pos, rounds=4)


def evaluation(args, out: Path, settled: bool) -> tuple[float, dict]:
    """Run the fraction of the verdict into ``out``; -> wall seconds, summary.json."""
    controllers = "[checkpoint, pd, photometric, none]" if args.checkpoint else "[pd, photometric, none]"
    command = [
        EVAL,
        "--config",
        str(ROOT / "configs" / f"{args.world}.yaml"),
        "--config",
        str(ROOT / "configs" / "eval-paper.yaml"),
        "--eval.trials",
        str(args.trials),
        "--eval.controllers",
        controllers,
        "--eval.stop_settled",
        str(settled).lower(),
        "--sim.batch_size",
        str(12 * args.trials + 1),
        "--animation.enabled",
        "false",
        "--progress",
        "false",
        "--out",
        str(out),
    ]
    if args.checkpoint:
        command += ["--checkpoint", args.checkpoint]
    command += shlex.split(args.eval_args)
    start = time.perf_counter()
    subprocess.run(command, cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start, json.loads((out / "summary.json").read_text())


def views_cast(summary: dict) -> float:
    """Body views the evaluation rendered (resets included), over its controllers: views per agent-step
    x agent-steps (rate x seconds)."""
    return sum(
        c.get("views_cast_per_agent_step", 0.0) * c["agent_steps_per_second"] * c["seconds"]
        for c in summary["controllers"].values()
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--world", default="forest", choices=["forest", "house"])
    parser.add_argument("--trials", type=int, default=5, help="runs per level (the verdict flies 50)")
    parser.add_argument("--checkpoint", help="a learned law to evaluate beside the known-geometry ones")
    parser.add_argument("--full-length", action="store_true", help="also fly every run its whole 30 s")
    parser.add_argument("--eval-args", default="", help="more eval options: '--eval.queue_slots 32'")
    args = parser.parse_args()
    world_config = ROOT / "configs" / f"{args.world}.yaml"
    cores = len(os.sched_getaffinity(0))
    result = {
        "benchmark": "verdict",
        "world": args.world,
        "trials": args.trials,
        "eval_args": args.eval_args,
        "cores": cores,
        "loadavg_1min_before": round(os.getloadavg()[0], 2),
    }
    before = raw_one_core(world_config)
    with tempfile.TemporaryDirectory() as tmp:
        seconds, summary = evaluation(args, Path(tmp) / "settled", True)
        if args.full_length:
            full_seconds, full = evaluation(args, Path(tmp) / "full", False)
    after = raw_one_core(world_config)
    raw = (before + after) / 2
    rays = summary["eye"]["n"] * summary["subrays"]
    bound = views_cast(summary) * rays / (raw * cores)
    result.update(
        {
            "seconds": round(seconds, 1),
            "projected_verdict_s": round(seconds * 50 / args.trials, 1),
            "render_bound_s": round(bound, 1),
            "ratio_to_bound": round(bound / seconds, 3),
            "raw_rays_per_s_before": round(before),
            "raw_rays_per_s_after": round(after),
            "settled_early": {k: c.get("settled_early") for k, c in summary["controllers"].items()},
            "success": {k: c["overall_success_rate"] for k, c in summary["controllers"].items()},
        }
    )
    if args.full_length:
        differ = {}
        for label, c in summary["controllers"].items():
            a, b = c["runs"]["success"], full["controllers"][label]["runs"]["success"]
            differ[label] = [i for i, (x, y) in enumerate(zip(a, b, strict=True)) if x != y]
        result.update(
            {
                "full_length_s": round(full_seconds, 1),
                "time_vs_full_length": round(seconds / full_seconds, 3),
                "runs_differing": differ,
            }
        )
    result["target"] = "time_vs_full_length <= 0.2 with no run differing; ratio_to_bound >= 0.7"
    result["loadavg_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
