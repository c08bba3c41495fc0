"""How far the verdict moves with the evaluation's acceptance quadrature: the same runs rendered with other
sub-ray counts K and other draws of the sub-rays, each against the first variant, run by run.

    python reproduce/subray_agreement.py --checkpoint runs/forest/checkpoint.safetensors \\
        --variants 4:0,4:1,2:0,2:1,2:0:ring,2:1:ring --trials 10 --out runs/subrays

Every variant ``K:seed[:pattern]`` (``--eval.subrays K --optics.subray_seed seed --eval.subray_pattern
pattern``, random unless given) evaluates the same controllers
(``--controllers``) on the same initial conditions (``configs/eval-paper.yaml``'s optics, duration,
criteria, matched gains and 12 levels at ``--trials`` per level; the settled stop on). Printed, one JSON
line per variant after the first: per controller the runs whose success bit differs from the first
variant's (level, and each side's settled errors), the fraction of runs that agree, McNemar's exact
p-value per level and over all levels, and the variant's seconds beside the first's. Two draws of the
same K measure the floor: the bits that flip with nothing but the Monte Carlo quadrature of the
acceptance.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import torch

from hebbvision.evaluation.stats import mcnemar_exact

ROOT = Path(__file__).resolve().parents[1]
EVAL = str(Path(sys.executable).parent / "hebbvision-eval")


def evaluate(args, k: int, seed: int, pattern: str, out: Path) -> tuple[float, dict]:
    """Run one variant into ``out`` (kept if it holds a finished summary); -> seconds, summary.json."""
    summary = out / "summary.json"
    if not summary.exists():
        command = [EVAL, "--config", args.world, "--config", "eval-paper", "--checkpoint", args.checkpoint]
        command += ["--eval.controllers", args.controllers, "--eval.trials", str(args.trials)]
        command += ["--sim.batch_size", str(12 * args.trials + 1), "--eval.subrays", str(k)]
        command += ["--optics.subray_seed", str(seed), "--eval.subray_pattern", pattern]
        command += ["--animation.enabled", "false", "--progress", "false", "--out", str(out)]
        start = time.perf_counter()
        subprocess.run(command, cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
        (out / "wall_seconds.txt").write_text(f"{time.perf_counter() - start:.1f}\n")
    return float((out / "wall_seconds.txt").read_text()), json.loads(summary.read_text())


def compare(reference: dict, other: dict) -> dict:
    """Per controller: agreement of the success bits, the differing runs, paired tests per level."""
    index = torch.tensor(reference["runs"]["level_index"])
    names = {-1: "example"}
    for kind, rows in reference["controllers"][next(iter(reference["controllers"]))]["success_rate"].items():
        for row in rows:
            names[len(names) - 1] = f"{kind} {row['level']}"
    out = {}
    for label, entry in reference["controllers"].items():
        a = torch.tensor([c == "1" for c in entry["runs"]["success"]])
        b = torch.tensor([c == "1" for c in other["controllers"][label]["runs"]["success"]])
        roa = index >= 0
        differ = torch.nonzero((a != b) & roa).flatten().tolist()
        levels = {
            names[i]: mcnemar_exact(a[index == i], b[index == i])["p_value"]
            for i in sorted(set(index.tolist()))
            if i >= 0
        }
        out[label] = {
            "runs": int(roa.sum()),
            "agree": round(1 - len(differ) / int(roa.sum()), 4),
            "success": [int(a[roa].sum()), int(b[roa].sum())],
            "p_all_levels": mcnemar_exact(a[roa], b[roa])["p_value"],
            "p_per_level": levels,
            "differ": [
                {"run": i, "level": names[int(index[i])], "reference_success": bool(a[i])} for i in differ
            ],
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--world", default="forest")
    parser.add_argument("--controllers", default="[checkpoint, pd]")
    parser.add_argument("--variants", default="4:0,4:1,2:0", help="K:seed, the first is the reference")
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "subrays")
    args = parser.parse_args()
    variants = [
        (int(v.split(":")[0]), int(v.split(":")[1]), [*v.split(":"), "random"][2])
        for v in args.variants.split(",")
    ]
    results = [
        evaluate(args, k, s, p, args.out / (f"K{k}-seed{s}" + ("" if p == "random" else f"-{p}")))
        for k, s, p in variants
    ]
    (ref_s, reference) = results[0]
    for (k, s, p), (seconds, summary) in zip(variants[1:], results[1:], strict=True):
        line = {
            "variant": f"K={k} seed={s} {p}",
            "reference": "K={} seed={} {}".format(*variants[0]),
            "seconds": seconds,
            "reference_seconds": ref_s,
            "controllers": compare(reference, summary),
        }
        print(json.dumps(line))


if __name__ == "__main__":
    main()
