"""Masked Hebbian statistics against the dense reference on the very same episodes; prints one JSON line.

One run of the default config (forest.yaml, the fly's 1,398-ommatidia eye unless ``--eye.*`` says
otherwise) keeps its dense sums (the reference: the locality mask from the whole run's P) and, fed the
same batches, masked sums (the mask from the first batch's images alone, P kept on the mask only). It
reports how much of the dense mask the early one recovers, and, for the law formed each way, the
held-out cosines to the known-geometry law (as the train program logs them), the velocity-estimate
cosines and Prop. 9's correlations (dense: on every entry; masked: on the mask, with P masked).
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from hebbvision import load_config
from hebbvision.config import with_subrays
from hebbvision.learning import (
    Bootstrapper,
    HeldOut,
    Snapshot,
    known_geometry_cosines,
    locality_mask,
    velocity_cosines,
)
from hebbvision.learning.forming import form_masked_tensors, masked_prop9_correlations, prop9_correlations
from hebbvision.learning.masked import MaskedHebbianAccumulator
from hebbvision.sim.simulator import Simulator


def scores(boot: Bootstrapper, tensors: dict, heldout: dict) -> dict:
    """The train program's held-out cosines of the law of ``tensors``."""
    ctrl = boot.controller(Snapshot(tensors))
    cos_tau, cos_f = known_geometry_cosines(boot.cfg, boot.sim.eye, heldout["both"], ctrl)
    w, v = velocity_cosines(ctrl, heldout["rotation"], heldout["translation"])
    return {
        "cosine_tau": round(cos_tau, 4),
        "cosine_f": round(cos_f, 4),
        "omega_cosine": round(w, 4),
        "v_cosine": round(v, 4),
        "c_a": tensors["c_a"],
        "c_b": tensors["c_b"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=1024, help="torque and as many force episodes")
    parser.add_argument("--config", default="configs/forest.yaml")
    opts, extra = parser.parse_known_args()
    episodes = ["--bootstrap.episodes", str(opts.episodes), "--bootstrap.force_episodes", str(opts.episodes)]
    cfg = load_config(opts.config, [*episodes, "--bootstrap.statistics", "dense", *extra])
    cfg = with_subrays(cfg, cfg.bootstrap.subrays)
    start = time.perf_counter()
    with Simulator(cfg) as sim:
        boot = Bootstrapper(cfg, sim)
        b = cfg.bootstrap
        masked = MaskedHebbianAccumulator(sim.eye.n, b.locality, b.decay)
        dense_sums = boot._acc.batch_sums

        def both(*args, **kwargs):  # the same samples into the masked sums, beside the dense ones
            masked.update(*args, **kwargs, weight=sim.dt)
            return dense_sums(*args, **kwargs)

        boot._acc.batch_sums = both
        for j in boot.remaining_batches():
            boot.learn(j, boot.fly(j))
        heldout = HeldOut.sample_sets(sim, b.heldout_states, cfg.run.seed)
        snap = boot.snapshot()
        dense_mask = locality_mask(snap.extra["acc"].P(), b.locality)
        early = torch.zeros_like(dense_mask)
        early[masked.rows, masked.cols] = True
        masked_t = form_masked_tensors(
            masked,
            snap.extra["reservoirs"],
            sim.eye.directions,
            remark3=b.remark3,
            centered=b.centered,
            motion_saturation=b.motion_saturation,
        )
        p9_dense = prop9_correlations(snap.extra["acc"], sim.eye) if sim.eye.n <= 4000 else (None, None)
        result = {
            "benchmark": "masked_statistics",
            "n": sim.eye.n,
            "episodes": boot.episodes_done,
            "dense_mask_entries": int(dense_mask.sum()),
            "early_mask_entries": int(early.sum()),
            "dense_mask_recovered": round(float((dense_mask & early).sum() / dense_mask.sum()), 4),
            "dense": {**scores(boot, snap.tensors, heldout), "prop9": p9_dense},
            "masked": {
                **scores(boot, masked_t, heldout),
                "prop9": masked_prop9_correlations(masked, sim.eye),
            },
            "seconds": round(time.perf_counter() - start, 1),
        }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
