"""Learning curves at equal episodes: Hebbian bootstrapping against both backprop recipes.

    python -m hebbvision.learning.compare --config configs/forest.yaml --budgets "[512, 1024, 2048]" \\
        --out runs/compare

One run per method, with snapshots at the budgets (not one run per budget). Hebbian and the forward-model
recipe learn from the very same flights (each batch is flown once and given to both: the same poses,
commands and worlds); the policy recipe flies its own episodes near the goal. A budget counts all
episodes of a method: torque + force episodes for Hebbian and model (alternating, so half each), policy
episodes (each teaches A and B) for policy. At each budget, each method's controller is scored by

- ``cosine_tau``, ``cosine_f``: the mean cosine of its command to the known-geometry PD law's on the
  held-out states near the goal (``HeldOut``, as the train program's ``eval/cosine_*``);
- closed-loop servoing (``hebbvision.evaluation.rollout``): ``runs`` bodies from rest at ``rot_deg``
  and ``trans_m`` from the goal (the same poses for every method and budget), ``duration`` s in the
  main world at ``eval_subrays`` sub-rays; ``success`` = both errors within ``success_rot_deg`` and
  ``success_trans_m`` over the last ``settle_window_s`` (``success_rot``: the rotation alone); median
  final errors (the largest over that window).

The known-geometry PD law and no control are scored once as references. Writes DIR/compare.json,
DIR/learning_curve.png and TensorBoard scalars ``compare/<method>/<metric>`` (step = episodes) in DIR/tb.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import torch

from ..config import ConfigError, atomic_write_text, config_to_dict, parse_args, save_config
from ..geometry import DEG, random_poses_around
from ..simulator import Simulator
from .backprop_model import ForwardModelRegression
from .backprop_policy import PolicyRegression
from .bootstrap import Bootstrapper, HeldOut, known_geometry_cosines
from .train import learning_config

__all__ = ["METHODS", "compare", "main"]

METHODS = ("hebbian", "backprop-model", "backprop-policy")


def _options(parser) -> None:
    parser.add_argument("--out", type=str, default="runs/compare", help="Output directory (created).")
    parser.add_argument("--budgets", type=list[int], default=[512, 1024, 2048], help="Episode budgets.")
    parser.add_argument("--methods", type=list[str], default=list(METHODS), help=f"Any of {METHODS}.")
    parser.add_argument("--runs", type=int, default=16, help="Closed-loop bodies per evaluation.")
    parser.add_argument("--rot_deg", type=float, default=5.0, help="Initial rotation error, deg.")
    parser.add_argument("--trans_m", type=float, default=0.1, help="Initial translation error, m.")
    parser.add_argument("--duration", type=float, default=8.0, help="Closed-loop duration, s.")
    parser.add_argument("--success_rot_deg", type=float, default=1.0, help="Success: rotation within, deg.")
    parser.add_argument("--success_trans_m", type=float, default=0.05, help="Success: translation within, m.")
    parser.add_argument("--settle_window_s", type=float, default=1.0, help="Success: over the last s.")
    parser.add_argument("--eval_subrays", type=int | None, default=None, help="Closed-loop K (None: optics).")
    parser.add_argument("--progress", type=bool, default=True, help="Show progress bars.")


class _Scorer:
    """Held-out cosines and closed-loop success, on the same states and initial poses for every method."""

    def __init__(self, cfg, learn_sim, opts):
        self.cfg, self.opts = cfg, opts
        self.heldout = HeldOut.sample(learn_sim, cfg.bootstrap.heldout_states, cfg.run.seed)
        k = opts["eval_subrays"] or cfg.optics.subrays
        self.sim = Simulator(dataclasses.replace(cfg, optics=dataclasses.replace(cfg.optics, subrays=k)))
        self.goal = self.sim.goal()
        gen = torch.Generator().manual_seed(cfg.run.seed + 4242)
        self.r0, self.p0 = random_poses_around(
            self.goal.rotation,
            self.goal.position,
            opts["runs"],
            opts["rot_deg"] * DEG,
            opts["trans_m"],
            generator=gen,
        )

    def __call__(self, controller, cosines: bool = True) -> dict:
        from ..evaluation.rollout import closed_loop, final_errors, success

        o = self.opts
        out = {}
        if cosines:
            out["cosine_tau"], out["cosine_f"] = known_geometry_cosines(
                self.cfg, self.sim.eye, self.heldout, controller
            )
        traj = closed_loop(
            self.sim, controller, self.r0, self.p0, o["duration"], record=False, goal=self.goal
        )
        ok = success(traj, o["success_rot_deg"], o["success_trans_m"], o["settle_window_s"])
        rot, trans = final_errors(traj, o["settle_window_s"])
        out["success"] = float(ok.float().mean())
        out["success_rot"] = float((rot <= o["success_rot_deg"]).float().mean())  # inf when diverged
        out["median_rot_deg"] = float(rot.median())
        out["median_trans_m"] = float(trans.median())
        out["diverged"] = float(traj.diverged.float().mean())
        return out

    def close(self):
        self.sim.close()


def _shared_flights(cfg, sim, budgets, score, record, bar) -> None:
    """Hebbian and the forward-model recipe on the same flights, snapshots at the budgets."""
    boot = Bootstrapper(cfg, sim)
    model = ForwardModelRegression(cfg, sim, boot=boot)
    clock = {"fly": 0.0, "hebbian": 0.0, "backprop-model": 0.0}
    todo, logs = sorted(budgets), {}
    for j in range(boot.plan.total):
        t0 = time.perf_counter()
        ep = boot.fly_batch(j)
        t1 = time.perf_counter()
        boot.episodes_done += boot.accumulate(ep)
        t2 = time.perf_counter()
        logs.update(model.fit(j, ep))
        t3 = time.perf_counter()
        clock["fly"] += t1 - t0
        clock["hebbian"] += t2 - t1
        clock["backprop-model"] += t3 - t2
        bar.update(1)
        while todo and boot.episodes_done >= todo[0]:
            budget = todo.pop(0)
            for name, ctrl in (("hebbian", boot.controller()), ("backprop-model", model.controller())):
                seconds = clock["fly"] + clock[name]
                extra = {k: v for k, v in logs.items() if k.startswith("loss/")} if name != "hebbian" else {}
                record(name, budget, boot.episodes_done, seconds, score(ctrl), extra)
    boot._use_world("torque", 0)  # back to the main world (force batches may have left another)


def _policy_flights(cfg, sim, budgets, score, record, bar) -> None:
    learner = PolicyRegression(cfg, sim)
    todo, seconds, logs = sorted(budgets), 0.0, {}
    for j in learner.remaining_batches():
        t0 = time.perf_counter()
        logs.update(learner.run_batch(j))
        seconds += time.perf_counter() - t0  # learning time only, not the scoring below
        bar.update(1)
        while todo and learner.episodes_done >= todo[0]:
            budget = todo.pop(0)
            extra = {k: v for k, v in logs.items() if k.startswith("loss/")}
            record(
                "backprop-policy", budget, learner.episodes_done, seconds, score(learner.controller()), extra
            )


def compare(cfg, opts: dict) -> dict:
    """Run the comparison of module docstring; returns (and writes) the results."""
    from torch.utils.tensorboard import SummaryWriter
    from tqdm import tqdm

    out = Path(opts["out"])
    unknown = set(opts["methods"]) - set(METHODS)
    if unknown:
        raise ConfigError(f"--methods {sorted(unknown)} is not allowed: any of {list(METHODS)}")
    budgets = sorted(set(opts["budgets"]))
    if not budgets or budgets[0] < 1:
        raise ConfigError(f"--budgets {opts['budgets']} is not allowed: episode counts >= 1")
    top = budgets[-1]
    # each method flies exactly the largest budget: half torque, half force (policy: all of it)
    cfg = dataclasses.replace(
        cfg,
        bootstrap=dataclasses.replace(cfg.bootstrap, episodes=-(-top // 2), force_episodes=top // 2),
    )
    save_config(cfg, out / "config.yaml")
    writer = SummaryWriter(str(out / "tb"))
    results = {"budgets": budgets, "options": {k: v for k, v in opts.items() if k != "out"}, "methods": {}}

    def record(name, budget, episodes, seconds, scores, extra):
        row = {"budget": budget, "episodes": episodes, "seconds": round(seconds, 2), **scores, **extra}
        results["methods"].setdefault(name, []).append(row)
        for key, value in scores.items():
            writer.add_scalar(f"compare/{name}/{key}", value, episodes)
        writer.add_scalar(f"compare/{name}/seconds", seconds, episodes)
        print(json.dumps({"method": name, **row}), file=sys.stderr, flush=True)

    sim = Simulator(learning_config(cfg))
    score = _Scorer(cfg, sim, opts)
    from ..control import law_from_config, make_law

    results["references"] = {
        "known-geometry pd": score(law_from_config(cfg, score.sim.eye, "pd"), cosines=False),
        "none": score(make_law("none", score.sim.eye), cosines=False),
    }
    batches = -(-top // cfg.sim.batch_size)
    methods = opts["methods"]
    shared = [m for m in ("hebbian", "backprop-model") if m in methods]
    total = batches * (bool(shared) + ("backprop-policy" in methods))
    bar = tqdm(total=total, unit="batch", disable=not opts["progress"], desc="compare")
    start = time.perf_counter()
    if shared:
        _shared_flights(cfg, sim, budgets, score, record, bar)
    if "backprop-policy" in methods:
        _policy_flights(cfg, sim, budgets, score, record, bar)
    bar.close()
    results["methods"] = {k: v for k, v in results["methods"].items() if k in methods}
    results["seconds"] = round(time.perf_counter() - start, 1)
    results["peak_rss_mb"] = peak_rss_mb()
    results["config"] = config_to_dict(cfg)
    atomic_write_text(out / "compare.json", json.dumps(results, indent=2) + "\n")
    figure = plot_learning_curve(results, out / "learning_curve.png")
    writer.add_figure("compare/learning_curve", figure)
    writer.close()
    score.close()
    sim.close()
    return results


def peak_rss_mb() -> float:
    """Peak resident memory of this process (the renderer's worker processes not included), MB."""
    import resource

    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # kilobytes on Linux
    return round(kb / (1024.0 if sys.platform != "darwin" else 1024.0**2), 1)


def plot_learning_curve(results: dict, path: Path):
    """Episodes -> cosine (tau, f), success rate, median final rotation and translation error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [
        ("cosine_tau", "cosine to known-geometry law, torque"),
        ("cosine_f", "cosine to known-geometry law, force"),
        ("success", "closed-loop success rate (rotation and translation)"),
        ("success_rot", "closed-loop success rate, rotation only"),
        ("median_rot_deg", "median final rotation error (deg)"),
        ("median_trans_m", "median final translation error (m)"),
    ]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.6), constrained_layout=True)
    for ax, (key, title) in zip(axes, panels):
        for name, rows in results["methods"].items():
            ax.plot([r["episodes"] for r in rows], [r[key] for r in rows], "o-", label=name)
        for name, ref in results.get("references", {}).items():
            if key in ref:
                ax.axhline(ref[key], ls="--", lw=1, color="gray" if name == "none" else "k", label=name)
        ax.set_xscale("log", base=2)
        ax.set_xlabel("episodes")
        ax.set_title(title, fontsize=9)
        if key.startswith("median"):
            ax.set_yscale("log")
    handles, labels = axes[2].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return fig


def main(argv: list[str] | None = None) -> int:
    cfg, opts = parse_args(argv, "python -m hebbvision.learning.compare", __doc__, extra=_options)
    try:
        compare(cfg, opts)
    except ConfigError as err:
        print(f"compare: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
