"""The force-tensor arms (docs/results/ablations.md): one checkpoint's Hebbian sums formed into tensors
with other settings (JSON lines).

    python reproduce/force_tensor_arms.py CHECKPOINT [--subrays K] [--states 64] [--only TEXT ...]

Every arm re-forms A and B from the *same* accumulated sums and calibration reservoirs (no episode is
flown), exactly as ``hebbvision-train --resume CHECKPOINT --allow_changes ...`` would, and reports on the
same held-out states (pure rotation, pure translation, both) rendered at K sub-rays:
- ``cos_tau`` / ``cos_f``: cosine of the learned command to the known-geometry PD command; ``cos_f_trans``
  on pure-translation states only;
- ``omega`` / ``v``: cosine of the learned velocity estimates to the true velocities (pure rotation /
  pure translation states);
- ``stable`` / ``max_re``: the linearized closed loop's certificate (largest real part of its eigenvalues);
- ``block_cosines``: cosine of each 3 x 3 stiffness and damping block to the PD law's, ``gains``: their
  mean diagonal (the PD law's are printed in the first line, and the known-geometry estimators' cosines
  with the motion saturation of the saturated arms, ``known_geometry_saturated``).
The geometry (directions, the PD law) is used here only to *score* the arms, never to form them, except
in the Remark 3 arm, which is the paper's shortcut N = s x M.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

from hebbvision.config import with_subrays
from hebbvision.control import law_from_config, learned_controller
from hebbvision.evaluation.certificate import block_cosines, certify, gain_matrix, probe
from hebbvision.learning import HebbianAccumulator, HeldOut, known_geometry_cosines, velocity_cosines
from hebbvision.learning.calibration import Reservoir
from hebbvision.learning.forming import form_tensors
from hebbvision.runs.checkpoint import checkpoint_config, load_checkpoint
from hebbvision.sim.simulator import Simulator

SATURATION = 4.0
"""The saturated arms' ``bootstrap.motion_saturation``."""
ARMS = [  # name, normalization, ridge, locality, remark3, motion saturation
    ("dense P^-1", "inverse-covariance", 0.01, None, False, None),
    ("dense, no normalization", "none", 0.0, None, False, None),
    ("dense P (Algorithm 1's A = P M)", "covariance", 0.0, None, False, None),
    ("Remark 3 (N = s x M, P^-1)", "inverse-covariance", 0.01, None, True, None),
    ("P^-1, locality 7", "inverse-covariance", 0.01, 7, False, None),
    ("P^-1 ridge 1, locality 7", "inverse-covariance", 1.0, 7, False, None),
    ("no normalization, locality 3", "none", 0.0, 3, False, None),
    ("no normalization, locality 5", "none", 0.0, 5, False, None),
    ("no normalization, locality 7", "none", 0.0, 7, False, None),
    ("no normalization, locality 13", "none", 0.0, 13, False, None),
    ("no normalization, locality 25", "none", 0.0, 25, False, None),
    ("no normalization, locality 7, motion saturation 4 (the default)", "none", 0.0, 7, False, SATURATION),
    ("Remark 3 (N = s x M, P^-1), motion saturation 4", "inverse-covariance", 0.01, None, True, SATURATION),
]


def sums(tensors: dict, n: int, calibration_samples: int) -> tuple[HebbianAccumulator, dict]:
    acc = HebbianAccumulator(n)
    acc.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("acc.")})
    reservoirs = {}
    for kind in ("torque", "force"):
        prefix = f"reservoir.{kind}."
        reservoirs[kind] = Reservoir(calibration_samples, n)
        reservoirs[kind].load({k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)})
    return acc, reservoirs


def formed(acc, reservoirs, directions, normalization, ridge, locality, remark3, saturation) -> dict:
    """``Bootstrapper.tensors`` (``form_tensors``) with these settings (centred, as the main job)."""
    return form_tensors(
        acc,
        reservoirs,
        directions,
        normalization=normalization,
        ridge=ridge,
        locality=locality,
        remark3=remark3,
        centered=True,
        motion_saturation=saturation,
    )


def main() -> None:
    args = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    args.add_argument("checkpoint")
    args.add_argument("--subrays", type=int, default=4, help="K of the held-out renders and the probe")
    args.add_argument("--states", type=int, default=64, help="held-out states per motion")
    args.add_argument(
        "--only", nargs="*", default=None, help="only the arms whose names contain one of these"
    )
    opts = args.parse_args()

    tensors, meta = load_checkpoint(opts.checkpoint)
    cfg = checkpoint_config(opts.checkpoint, meta)
    cfg = dataclasses.replace(cfg, render=dataclasses.replace(cfg.render, backend="embree"))
    sim = Simulator(with_subrays(cfg, opts.subrays))
    acc, reservoirs = sums(tensors, sim.eye.n, cfg.bootstrap.calibration_samples)
    held = HeldOut.sample_sets(sim, opts.states, cfg.run.seed)
    goal = sim.goal()
    probed = probe(sim.cfg, sim.world, sim.eye, goal.rotation, goal.position)
    pd = law_from_config(cfg, sim.eye, "pd")
    reference = certify(gain_matrix(pd, probed, cfg), cfg)
    w, v = velocity_cosines(pd, held["rotation"], held["translation"])
    head = {"K": opts.subrays, "known_geometry": {"omega": round(w, 3), "v": round(v, 3)}}
    pd.motion_saturation = SATURATION
    w, v = velocity_cosines(pd, held["rotation"], held["translation"])
    pd.motion_saturation = None
    head["known_geometry_saturated"] = {"omega": round(w, 3), "v": round(v, 3)}
    head["pd_gains"] = {k: round(x, 3) for k, x in reference.as_dict()["mean_gains"].items()}
    print(json.dumps(head), flush=True)

    for name, *settings in ARMS:
        if opts.only is not None and not any(text in name for text in opts.only):
            continue
        t = formed(acc, reservoirs, sim.eye.directions, *settings)
        ctrl = learned_controller(
            t["A"], t["B"], cfg, y_offset=t["y_offset"], motion_saturation=t["motion_saturation"]
        )
        cos_tau, cos_f = known_geometry_cosines(cfg, sim.eye, held["both"], ctrl)
        cos_f_trans = known_geometry_cosines(cfg, sim.eye, held["translation"], ctrl)[1]
        w, v = velocity_cosines(ctrl, held["rotation"], held["translation"])
        cert = certify(gain_matrix(ctrl, probed, cfg), cfg)
        blocks = {k: round(x, 2) for k, x in block_cosines(cert, reference).items() if "coupling" not in k}
        gains = {k: round(x, 3) for k, x in cert.as_dict()["mean_gains"].items() if "coupling" not in k}
        row = {"arm": name, "cos_tau": round(cos_tau, 3), "cos_f": round(cos_f, 3)}
        row.update({"cos_f_trans": round(cos_f_trans, 3), "omega": round(w, 3), "v": round(v, 3)})
        row.update({"stable": cert.stable, "max_re": round(cert.max_real, 3), "block_cosines": blocks})
        row.update({"gains": gains, "c_a": float(f"{t['c_a']:.3g}"), "c_b": float(f"{t['c_b']:.3g}")})
        print(json.dumps(row), flush=True)
    sim.close()


if __name__ == "__main__":
    main()
