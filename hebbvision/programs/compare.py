"""Learning curves at equal episodes: Hebbian bootstrapping against both backprop recipes.

    hebbvision-compare --config configs/forest.yaml --budgets "[512, 1024, 2048]" --out runs/compare

One run per method, with snapshots at the budgets (not one run per budget). Hebbian and the forward-model
recipe learn from the very same flights (each batch is flown once and given to both: the same poses,
commands and worlds); the policy recipe flies its own episodes near the goal. A budget counts all
episodes of a method: torque + force episodes for Hebbian and model (alternating, so half each), policy
episodes (each teaches A and B) for policy. At each budget, each method's controller is scored by

- ``cosine_tau``, ``cosine_f``: the mean cosine of its command to the known-geometry PD law's on the
  held-out states near the goal (``HeldOut``, as the train program's ``eval/cosine_*``);
- closed-loop servoing (``hebbvision.evaluation.closed_loop``): ``runs`` bodies from rest at ``rot_deg``
  and ``trans_m`` from the goal (the same poses for every method and budget), ``duration`` s in the
  main world at ``eval_subrays`` sub-rays; ``success`` = both errors within the evaluation's absolute
  thresholds ``eval.success_rot_deg`` and ``eval.success_trans_m`` over its last ``eval.settle_window``
  (``success_rot``: the rotation alone; no fraction of the initial error: every run starts from the same
  small offset); median final errors (the largest over that window).

The known-geometry PD law and no control are scored once as references. Writes DIR/compare.json,
DIR/learning_curve.png and TensorBoard scalars ``compare/<method>/<metric>`` (step = episodes) in DIR/tb.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib
import torch
from tqdm import tqdm

from ..body.geometry import DEG, random_poses_around
from ..config import Config, ConfigError, config_to_dict, with_subrays
from ..control import law_from_config, make_law
from ..evaluation import Criteria, closed_loop, final_errors, success
from ..learning import Bootstrapper, ForwardModelRegression, HeldOut, PolicyRegression, known_geometry_cosines
from ..runs.processes import peak_rss_mb
from ..runs.rundir import RunDir, claimed, open_writer, write_json
from ..sim.simulator import Simulator
from .options import parse_program

matplotlib.use("Agg")  # headless: the figure goes to a file and TensorBoard
import matplotlib.pyplot as plt

__all__ = ["METHODS", "OUTPUTS", "CompareOptions", "compare", "main"]

METHODS = ("hebbian", "backprop-model", "backprop-policy")
PROG = "hebbvision-compare"
OUTPUTS = ("compare.json", "learning_curve.png", "config.yaml", "run.json", "tb")
"""What a comparison writes in its directory."""


@dataclass
class CompareOptions:
    """Options of hebbvision-compare besides the config."""

    out: str | None = None
    """Output directory: compare.json, learning_curve.png, config.yaml, run.json, tb/. Default: a fresh
    runs/compare-N; a directory that holds another run is refused unless --overwrite."""
    overwrite: bool = False
    """Replace the earlier comparison in --out."""
    budgets: list[int] = field(default_factory=lambda: [512, 1024, 2048])
    """Episode budgets (snapshots of one run per method)."""
    methods: list[str] = field(default_factory=lambda: list(METHODS))
    """Any of hebbian, backprop-model, backprop-policy."""
    runs: int = 16
    """Closed-loop bodies per evaluation."""
    rot_deg: float = 5.0
    """Initial rotation error, deg."""
    trans_m: float = 0.1
    """Initial translation error, m."""
    duration: float = 8.0
    """Closed-loop duration, s."""
    eval_subrays: int | None = None
    """Closed-loop K (None: optics.subrays)."""
    progress: bool = True
    """Show progress bars."""


class _Scorer:
    """Held-out cosines and closed-loop success, on the same states and initial poses for every method."""

    def __init__(self, cfg: Config, learn_sim, opts: CompareOptions):
        self.cfg, self.opts = cfg, opts
        # absolute thresholds only: every run starts from the same small offset
        self.criteria = dataclasses.replace(Criteria.from_config(cfg.eval), fraction=0.0)
        self.heldout = HeldOut.sample(learn_sim, cfg.bootstrap.heldout_states, cfg.run.seed)
        self.sim = Simulator(with_subrays(cfg, opts.eval_subrays))
        self.goal = self.sim.goal()
        gen = torch.Generator().manual_seed(cfg.run.seed + 4242)
        self.r0, self.p0 = random_poses_around(
            self.goal.rotation,
            self.goal.position,
            opts.runs,
            opts.rot_deg * DEG,
            opts.trans_m,
            generator=gen,
        )

    def __call__(self, controller, cosines: bool = True) -> dict:
        o = self.opts
        out = {}
        if cosines:
            out["cosine_tau"], out["cosine_f"] = known_geometry_cosines(
                self.cfg, self.sim.eye, self.heldout, controller
            )
        traj = closed_loop(self.sim, controller, self.r0, self.p0, o.duration, record=False, goal=self.goal)
        ok = success(traj, self.criteria)
        rot, trans = final_errors(traj, self.criteria.settle_window_s)
        out["success"] = float(ok.float().mean())
        out["success_rot"] = float((rot <= self.criteria.rot_deg).float().mean())  # inf when diverged
        out["median_rot_deg"] = float(rot.median())
        out["median_trans_m"] = float(trans.median())
        out["diverged"] = float(traj.diverged.float().mean())
        return out

    def close(self):
        self.sim.close()


def _shared_flights(cfg, sim, budgets, score, record, bar) -> None:
    """Hebbian and the forward-model recipe on the same flights, snapshots at the budgets."""
    boot = Bootstrapper(cfg, sim)
    model = ForwardModelRegression(cfg, sim, flights=boot)
    clock = {"fly": 0.0, "hebbian": 0.0, "backprop-model": 0.0}
    todo, logs = sorted(budgets), {}
    for j in range(boot.plan.total):
        t0 = time.perf_counter()
        ep = boot.fly(j)
        t1 = time.perf_counter()
        boot.learn(j, ep)
        boot.fold_pending()  # now, not during the next flight: this clock is the Hebbian update's
        t2 = time.perf_counter()
        logs.update(model.learn(j, ep))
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
    sim.set_world(boot.worlds.main)  # back to the main world (force batches may have left another)


def _policy_flights(cfg, sim, budgets, score, record, bar) -> None:
    learner = PolicyRegression(cfg, sim)
    todo, seconds, logs = sorted(budgets), 0.0, {}
    for j in learner.remaining_batches():
        t0 = time.perf_counter()
        logs.update(learner.learn(j, learner.fly(j)))
        seconds += time.perf_counter() - t0  # learning time only, not the scoring below
        bar.update(1)
        while todo and learner.episodes_done >= todo[0]:
            budget = todo.pop(0)
            extra = {k: v for k, v in logs.items() if k.startswith("loss/")}
            record(
                "backprop-policy", budget, learner.episodes_done, seconds, score(learner.controller()), extra
            )


def compare(cfg: Config, opts: CompareOptions, out: str | os.PathLike | RunDir | None = None) -> dict:
    """Run the comparison of module docstring; returns (and writes) the results. ``out``: the run
    directory (default: ``opts.out``, see ``hebbvision.runs.rundir.RunDir``)."""
    unknown = set(opts.methods) - set(METHODS)
    if unknown:
        raise ConfigError(f"--methods {sorted(unknown)} is not allowed: any of {list(METHODS)}")
    budgets = sorted(set(opts.budgets))
    if not budgets or budgets[0] < 1:
        raise ConfigError(f"--budgets {opts.budgets} is not allowed: episode counts >= 1")
    top = budgets[-1]
    # each method flies exactly the largest budget: half torque, half force (policy: all of it)
    cfg = dataclasses.replace(
        cfg,
        bootstrap=dataclasses.replace(cfg.bootstrap, episodes=-(-top // 2), force_episodes=top // 2),
    )
    target = opts.out if out is None else out
    with claimed(target, PROG, OUTPUTS, overwrite=opts.overwrite) as run:
        return _compare(cfg, opts, budgets, top, run)


def _compare(cfg: Config, opts: CompareOptions, budgets: list[int], top: int, run: RunDir) -> dict:
    with Simulator(with_subrays(cfg, cfg.bootstrap.subrays)) as sim:
        score = _Scorer(cfg, sim, opts)
        try:
            run.start(cfg)
            return _curves(cfg, opts, budgets, top, run.path, sim, score)
        finally:
            score.close()


def _curves(cfg: Config, opts: CompareOptions, budgets: list[int], top: int, out: Path, sim, score) -> dict:
    writer = open_writer(out / "tb", cfg)
    options = {k: v for k, v in dataclasses.asdict(opts).items() if k not in ("out", "overwrite")}
    criteria = dataclasses.asdict(score.criteria)
    results = {"budgets": budgets, "options": options, "criteria": criteria, "methods": {}}

    def record(name, budget, episodes, seconds, scores, extra):
        row = {"budget": budget, "episodes": episodes, "seconds": round(seconds, 2), **scores, **extra}
        results["methods"].setdefault(name, []).append(row)
        for key, value in scores.items():
            writer.add_scalar(f"compare/{name}/{key}", value, episodes)
        writer.add_scalar(f"compare/{name}/seconds", seconds, episodes)
        print(json.dumps({"method": name, **row}), file=sys.stderr, flush=True)

    results["references"] = {
        "known-geometry pd": score(law_from_config(cfg, score.sim.eye, "pd"), cosines=False),
        "none": score(make_law("none", score.sim.eye), cosines=False),
    }
    batches = -(-top // cfg.sim.batch_size)
    methods = opts.methods
    shared = [m for m in ("hebbian", "backprop-model") if m in methods]
    total = batches * (bool(shared) + ("backprop-policy" in methods))
    bar = tqdm(total=total, unit="batch", disable=not opts.progress, desc="compare")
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
    write_json(out / "compare.json", results)
    figure = plot_learning_curve(results, out / "learning_curve.png")
    writer.add_figure("compare/learning_curve", figure)
    writer.close()
    return results


def plot_learning_curve(results: dict, path: Path):
    """Episodes -> cosine (tau, f), success rate, median final rotation and translation error."""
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
    """Learning curves at equal episodes: Hebbian bootstrapping against both backprop recipes."""
    cfg, opts = parse_program(argv, PROG, __doc__, CompareOptions)
    compare(cfg, opts)
    return 0
