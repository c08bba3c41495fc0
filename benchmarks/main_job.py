"""The main job end to end (the README's quickstart: bootstrap with ``--config forest``, then the eval
defaults), timed with the raw Embree rate of the same run before and after; prints one JSON line.

Both halves are bound by rendering, so the time scales with the inverse of the raw one-core Embree rate,
which drifts by 2x between machines and between hours on one machine; ``normalized_minutes`` is
the time this run would take on a machine whose raw rate is ``--reference`` (default 3.68 M rays/s:
a 2-core AMD EPYC virtual machine), using the mean of the two raw rates. Target: the main job <= 12 min.

    python benchmarks/main_job.py [--out DIR] [--reference RAYS_PER_S]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from render import forest_poses, raw_rate

ROOT = Path(__file__).resolve().parents[1]


def raw_one_core() -> float:
    """Rays/s of one raw Embree core on render.py's rays (forest, B = 256 random poses, K = 1)."""
    return raw_rate(*forest_poses())


def timed(command: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(command, cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, help="run directory (default: a temporary one, removed)")
    parser.add_argument("--reference", type=float, default=3.68e6, help="raw rays/s to normalize to")
    args = parser.parse_args()
    bin_dir = Path(sys.executable).parent
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp) / "forest"
        loadavg = os.getloadavg()[0]
        before = raw_one_core()
        programs = {name: str(bin_dir / f"hebbvision-{name}") for name in ("train", "eval")}
        config, quiet = ["--config", "configs/forest.yaml"], ["--progress", "false"]
        train = timed([programs["train"], *config, "--out", str(out), *quiet])
        checkpoint = str(out / "checkpoint.safetensors")
        evaluate = timed(
            [programs["eval"], "--checkpoint", checkpoint, *config, "--out", str(out / "eval"), *quiet]
        )
        after = raw_one_core()
        summary = json.loads((out / "summary.json").read_text())
        verdict = json.loads((out / "eval" / "summary.json").read_text())["controllers"]
    total, raw = train + evaluate, (before + after) / 2
    print(
        json.dumps(
            {
                "benchmark": "main_job",
                "cpus": len(os.sched_getaffinity(0)),
                "loadavg_1min_before": round(loadavg, 2),
                "train_s": round(train, 1),
                "eval_s": round(evaluate, 1),
                "total_s": round(total, 1),
                "minutes": round(total / 60, 2),
                "raw_embreex_rays_per_s_before": round(before),
                "raw_embreex_rays_per_s_after": round(after),
                "reference_rays_per_s": args.reference,
                "normalized_minutes": round(total / 60 * raw / args.reference, 2),
                "target_minutes": 12,
                "episodes_per_second": summary["episodes_per_second"],
                "cosine_tau": summary["cosine_tau"],
                "prop9_corr_M": summary["prop9_corr_M"],
                "prop9_corr_N": summary["prop9_corr_N"],
                "success": {label: c["overall_success_rate"] for label, c in verdict.items()},
                "loadavg_1min": round(os.getloadavg()[0], 2),
            }
        )
    )


if __name__ == "__main__":
    main()
