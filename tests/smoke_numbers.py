"""The smoke run's key numbers (``configs/smoke.yaml`` as it is, seed 0): what they are, how they are read
from a run, and the pinned values with the tolerance each one is allowed.

Shared by the regression test (``tests/learning/test_bootstrap.py``) and by
``reproduce/arithmetic_spread.py``, which runs the same smoke train and eval under several arithmetic back
ends (torch's and MKL's SIMD level, OpenBLAS kernels, numba's and Embree's target ISA, thread counts) and
reports the spread of every number here. A number is pinned only where that spread is small against what
a change of behaviour moves:

- the accumulated Hebbian sums (``P``, ``y_offset``, ``acc.M_sum``, ``acc.N_sum``), Prop. 9's
  correlations and the force tensor's cosine to the known-geometry one: sums over thousands of samples,
  moved by a back end only through an 8-bit level that flips where a render's last bit moves;
- the convergent examples of the laws that learn nothing (PD, photometric servo, no control).

The 64-episode torque law and the calibration are ill-conditioned (the torque tensor's cosine with the
known-geometry one, and the calibration, move by ~8 % between CPUs while the sums behind them move by
1 %), so they are checked for sanity only: a change that moves only the calibration (the motion
saturation) is left to the calibration's own tests. Each
tolerance is several times the largest spread measured across back ends and CPUs (the spread itself is
printed by the script), so the same numbers and tolerances hold on every machine.
"""

import json
from pathlib import Path

from hebbvision.runs.checkpoint import load_checkpoint

# name: (pinned value, relative tolerance, absolute tolerance). Measured spread (reproduce/
# arithmetic_spread.py, 18 back-end settings on an AMD EPYC): <= 1.8e-5 relative for every number here.
# Across CPUs (an Intel Xeon against this AMD EPYC): the image mean 2e-4, Prop. 9's correlations 1.1 % and
# 0.26 %, the force tensor's cosine 0.35 %, the PD and photometric examples <= 3e-4. Tolerances: 5-10 x
# the largest of these. (A 1 % heavier body moves the force tensor's cosine by 50 %, a 5 % slower
# photoreceptor the sums by 5 % and the cosine by 66 %: both are caught.)
PINNED: dict[str, tuple[float, float, float]] = {
    "cosine_f": (-0.04033450605601842, 0.03, 0.0),
    "prop9_corr_M": (0.06520849083170666, 0.05, 0.0),
    "prop9_corr_N": (0.005510615835851389, 0.05, 0.0),
    "P.sum": (5890.231058410089, 2e-3, 0.0),
    "P.norm": (12.858397827023822, 2e-3, 0.0),
    "y_offset.sum": (477.2349584400654, 2e-3, 0.0),
    "y_offset.norm": (12.792457053283519, 2e-3, 0.0),
    "acc.M_sum.norm": (1.3910967486689697e-09, 0.05, 0.0),
    "acc.N_sum.norm": (0.00017082123549831452, 0.05, 0.0),
    "example.pd.rot_deg": (4.78593111038208, 2e-3, 0.0),
    "example.pd.trans_m": (0.21086974442005157, 2e-3, 0.0),
    "example.photometric.rot_deg": (4.783332824707031, 2e-3, 0.0),
    "example.photometric.trans_m": (0.19914941489696503, 2e-3, 0.0),
    "example.none.rot_deg": (5.0, 1e-6, 0.0),
    "example.none.trans_m": (0.19999998807907104, 1e-6, 0.0),
}

# name: (low, high): the ill-conditioned numbers, checked to lie in a sane range only
SANE: dict[str, tuple[float, float]] = {
    "cosine_tau": (0.0, 0.4),
    "example.hebbian.rot_deg": (0.0, 5.5),
}


def smoke_numbers(run_dir: Path, eval_dir: Path | None = None) -> dict[str, float]:
    """Every key number of a smoke run (and of its eval, where given), pinned or not, by name."""
    summary = json.loads((run_dir / "summary.json").read_text())
    out = {k: float(summary[k]) for k in ("cosine_tau", "cosine_f", "prop9_corr_M", "prop9_corr_N")}
    out.update({f"calibration.{k}": float(v) for k, v in summary["calibration"].items()})
    tensors, _meta = load_checkpoint(run_dir / "checkpoint.safetensors")
    for name in ("A", "B", "P", "y_offset", "acc.M_sum", "acc.N_sum"):
        t = tensors[name].double()
        out[f"{name}.sum"], out[f"{name}.norm"] = float(t.sum()), float(t.norm())
    if eval_dir is not None:
        controllers = json.loads((eval_dir / "summary.json").read_text())["controllers"]
        for label, c in controllers.items():
            out[f"example.{label}.rot_deg"] = float(c["example"]["final_rot_err_deg"])
            out[f"example.{label}.trans_m"] = float(c["example"]["final_trans_err_m"])
            out[f"successes.{label}"] = float(c["successes"])
    return out


def mismatches(numbers: dict[str, float]) -> list[str]:
    """One line for each pinned number outside its tolerance or sane number outside its range."""
    bad = []
    for name, (value, rel, abs_) in PINNED.items():
        if name in numbers and abs(numbers[name] - value) > max(rel * abs(value), abs_):
            bad.append(f"{name} {numbers[name]:.10g} expected {value:.10g} (rel {rel:g})")
    for name, (low, high) in SANE.items():
        if name in numbers and not low <= numbers[name] <= high:
            bad.append(f"{name} {numbers[name]:.10g} outside [{low}, {high}]")
    return bad
