"""Bootstrapping cost against the number of ommatidia n; prints one JSON line per n, then the fits.

For each n, a synthetic eye (``--eye fibonacci``: ``--eye.name fibonacci --eye.n N``, even spacing;
``--eye irregular``: denser in front, jittered; acceptance FWHM 1.1 x the local mean neighbour angle)
learns ``--episodes`` torque and as many force episodes of the default config (forest.yaml, K = 1
while learning) in a child process of its own, so its peak memory is its own. Per n: seconds per
episode; the render bound (the batches' rays at the raw Embree rate of the same run, measured on each
batch's own rays as ``bootstrap.py`` does, one core); the non-render time (seconds minus that bound;
also without the mask's one-time cost, S n^2 for at most 1,024 samples, which a short run cannot
amortize); the Hebbian update's own seconds (``batch_sums`` and ``add``, which mostly overlap the next
batch's rendering; the mask, learned inside the first update, left out); the snapshot's (calibration,
Prop. 9); peak resident memory of the main process and of the largest renderer worker; the
checkpoint's size, with the law, the sums and the calibration reservoirs apart, and both with the
reservoirs full, as a long run fills them; and the 40,000-episode run extrapolated. The last line fits
the exponent p of c n^p (least squares in log-log) to memory, non-render time, the update's time,
time per episode and checkpoint size over the eyes of one statistics mode (``--statistics``, default
masked at every n so that one law is fitted; auto: dense below 2,500 ommatidia). Other config
overrides pass through (``--sim.batch_size 64``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

NS = (1398, 3000, 6400, 8600, 15000, 30000)
FITTED = (
    "peak_rss_main_gb_full_run",
    "non_render_seconds_per_episode",
    "non_render_seconds_per_episode_after_mask",
    "hebbian_update_seconds_per_episode",
    "seconds_per_episode",
    "checkpoint_mb_full_run",
)


def one(n: int, eye: str, episodes: int, statistics: str, config: str, extra: list[str]) -> dict:
    """The measurements of one eye (run in its own process)."""
    import torch
    from bootstrap import RawReference

    from hebbvision import load_config
    from hebbvision.config import with_subrays
    from hebbvision.learning import Bootstrapper, masked
    from hebbvision.programs.train import save_learner_checkpoint
    from hebbvision.sim.simulator import Simulator

    args = [
        "--eye.name",
        eye,
        "--eye.n",
        str(n),
        "--bootstrap.episodes",
        str(episodes),
        "--bootstrap.force_episodes",
        str(episodes),
        "--bootstrap.statistics",
        statistics,
        *extra,
    ]
    cfg = load_config(config, args)
    cfg = with_subrays(cfg, cfg.bootstrap.subrays)
    start = time.perf_counter()
    sim = Simulator(cfg)
    setup = time.perf_counter() - start
    boot = Bootstrapper(cfg, sim)
    hebbian = [0.0]

    def timed(f):  # the update's own time, wherever it runs
        def call(*a, **kw):
            t0 = time.perf_counter()
            try:
                return f(*a, **kw)
            finally:
                hebbian[0] += time.perf_counter() - t0

        return call

    for name in ("batch_sums", "add"):
        setattr(boot._acc, name, timed(getattr(boot._acc, name)))
    mask_seconds = [0.0]

    def timed_mask(*a, _f=masked.mask_from_images, **kw):  # the mask's one-time cost, S n^2
        t0 = time.perf_counter()
        out = _f(*a, **kw)
        mask_seconds[0] += time.perf_counter() - t0
        return out

    masked.mask_from_images = timed_mask
    steps = max(1, round(cfg.bootstrap.duration / cfg.dynamics.dt))
    k = sim.renderer.subrays
    reference, seconds, bound, done = RawReference(), 0.0, 0.0, 0
    for j in boot.remaining_batches():
        before, t0 = boot.episodes_done, time.perf_counter()
        boot.learn(j, boot.fly(j))
        if j == boot.plan.total - 1:
            boot.fold_pending()
        seconds += time.perf_counter() - t0
        batch = boot.episodes_done - before
        done += batch
        raw = reference(sim)
        bound += batch * steps * n * k / raw
    t0 = time.perf_counter()
    snap = boot.snapshot()
    boot.scalars(snap)
    snapshot_seconds = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "checkpoint.safetensors"
        save_learner_checkpoint(path, boot, snap, seconds, {})
        size = path.stat().st_size
        from hebbvision.runs.checkpoint import load_checkpoint

        tensors, _ = load_checkpoint(path)
    parts = {"law": ("A", "B", "y_offset"), "sums": ("acc.", "P"), "reservoirs": ("reservoir.",)}
    part_mb = {}
    for name, prefixes in parts.items():
        stored = sum(t.numel() * t.element_size() for key, t in tensors.items() if key.startswith(prefixes))
        part_mb[name] = round(stored / 1e6, 2)
    # a short run leaves the calibration reservoirs part empty (2 samples per episode); a full one fills them
    unfilled = sum((r.capacity - r.filled()) * (8 * n + 8 + 12) for r in boot.reservoirs.values())
    sim.close()
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    per_episode = seconds / done
    return {
        "benchmark": "scaling",
        "n": n,
        "eye": sim.eye.name,
        "statistics": boot.statistics,
        "episodes_run": done,
        "batch": cfg.sim.batch_size,
        "subrays": k,
        "setup_seconds": round(setup, 2),
        "seconds_per_episode": round(per_episode, 5),
        "render_bound_seconds_per_episode": round(bound / done, 5),
        "ratio_to_render_bound": round(seconds / bound, 3),
        "raw_embree_rays_per_s_one_core": round(done * steps * n * k / bound),
        "non_render_seconds_per_episode": round(max(seconds - bound, 0.0) / done, 5),
        "mask_seconds": round(mask_seconds[0], 2),
        "non_render_seconds_per_episode_after_mask": round(
            max(seconds - bound - mask_seconds[0], 0) / done, 5
        ),
        "hebbian_update_seconds_per_episode": round((hebbian[0] - mask_seconds[0]) / done, 5),
        "snapshot_seconds": round(snapshot_seconds, 2),
        "peak_rss_main_gb": round(peak_gb, 3),
        "peak_rss_worker_gb": round(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20, 3),
        "checkpoint_mb": round(size / 1e6, 2),
        "checkpoint_parts_mb": part_mb,
        "calibration_capacity": boot.reservoirs["torque"].capacity,
        "checkpoint_mb_full_run": round((size + unfilled) / 1e6, 2),
        "peak_rss_main_gb_full_run": round(peak_gb + unfilled / 2**30, 3),
        "mask_pairs_per_ommatidium": round(len(boot.acc.rows) / n, 2) if boot.masked else None,
        "full_run_minutes_estimate": round(40000 * per_episode / 60, 1),
        "torch_threads": torch.get_num_threads(),
        "loadavg_1min": round(os.getloadavg()[0], 2),
    }


def fit(rows: list[dict]) -> dict:
    """Exponent p of c n^p for each FITTED quantity, least squares in log-log."""
    n = np.log([r["n"] for r in rows])
    out = {}
    for key in FITTED:
        values = np.array([r[key] for r in rows], dtype=np.float64)
        if len(rows) >= 2 and (values > 0).all():
            out[key] = round(float(np.polyfit(n, np.log(values), 1)[0]), 3)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--ns", type=int, nargs="+", default=list(NS))
    parser.add_argument("--episodes", type=int, default=256, help="torque and as many force episodes")
    parser.add_argument("--statistics", default="masked", choices=("auto", "dense", "masked"))
    parser.add_argument(
        "--eye",
        default="fibonacci",
        choices=("fibonacci", "irregular"),
        help="synthetic eye: even, or denser in front and jittered; FWHM from the spacing",
    )
    parser.add_argument("--config", default="configs/forest.yaml")
    parser.add_argument("--one", type=int, help=argparse.SUPPRESS)
    opts, extra = parser.parse_known_args()  # the rest: config overrides, e.g. --sim.batch_size 128
    if opts.one is not None:
        print(json.dumps(one(opts.one, opts.eye, opts.episodes, opts.statistics, opts.config, extra)))
        return
    rows = []
    for n in opts.ns:
        own = ["--one", str(n), "--eye", opts.eye, "--episodes", str(opts.episodes)]
        cmd = [
            sys.executable,
            __file__,
            *own,
            "--statistics",
            opts.statistics,
            "--config",
            opts.config,
            *extra,
        ]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            failed = {"benchmark": "scaling", "n": n, "error": proc.stderr.strip()[-600:]}
            print(json.dumps(failed), flush=True)
            continue
        rows.append(json.loads(proc.stdout.strip().splitlines()[-1]))
        print(json.dumps(rows[-1]), flush=True)
    by_mode = {}
    for r in rows:
        by_mode.setdefault(r["statistics"], []).append(r)
    fits = {mode: {"ns": [r["n"] for r in rs], "exponents": fit(rs)} for mode, rs in by_mode.items()}
    print(
        json.dumps(
            {
                "benchmark": "scaling_fit",
                **fits,
                "targets": {
                    "exponent": 1.2,
                    "peak_gb": 4,
                    "checkpoint_mb": 300,
                    "ratio_to_render_bound": 1.5,
                },
            }
        )
    )


if __name__ == "__main__":
    main()
