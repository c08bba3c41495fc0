"""The eval program (``hebbvision-eval``): every controller on the same initial conditions, the Monte
Carlo region of attraction and the convergent example, split over torch.distributed ranks, written by
rank 0.

The runs (``hebbvision.evaluation.runs``) are cut into simulator batches of ``sim.batch_size``; a work
item is (controller, batch) and rank r takes items r, r + R, ... . A batch is the same bodies whatever the
number of ranks, so 2 processes give the numbers of 1 (a test checks it). Rank 0 gathers the per-run
results and writes DIR/summary.json, DIR/results.md, DIR/figures/*.png and DIR/tb.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shlex
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from ..animation import frame_schedule
from ..config import Config, with_subrays
from ..control import warn_if_unobservable
from ..evaluation import (
    build_controllers,
    check_goal,
    controller_summary,
    evaluation_summary,
    known_geometry_eye,
    matching,
    plan_runs,
    run_item,
)
from ..evaluation.certificate import probe
from ..evaluation.items import ItemStore, controller_identity, evaluation_key
from ..evaluation.table import basin_extent
from ..eye.faults import eye_from_config
from ..runs.checkpoint import checkpoint_config, read_meta
from ..runs.processes import distributed, gather_objects, sum_over_ranks
from ..runs.rundir import RunDir, claimed
from ..runs.tensorboard import raised_by_tensorboard
from ..scenes import world_from_config
from ..sim.simulator import Lighting, Simulator
from ..util.atomic import disk_error
from .eval_files import write_results, write_trajectories
from .fly import write_animations
from .options import parse_program

__all__ = ["OUTPUTS", "EvalOptions", "evaluate", "main"]

PROG = "hebbvision-eval"
OUTPUTS = (
    "summary.json",
    "results.md",
    "config.yaml",
    "run.json",
    "figures",
    "tb",
    "animations",
    "items",
    "trajectories.npz",
)
"""What an evaluation writes in its directory."""


@dataclass
class EvalOptions:
    """Options of hebbvision-eval besides the config."""

    out: str | None = None
    """Output directory: summary.json, results.md, config.yaml, run.json, figures/, tb/. Default: a fresh
    runs/eval-N. A directory that holds another run is refused unless --overwrite (never a training
    run's directory: evaluate into e.g. runs/forest/eval)."""
    overwrite: bool = False
    """Replace the earlier evaluation in --out (its files are removed once this one has started)."""
    resume: bool = False
    """Continue the interrupted evaluation in --out: the work items it finished (--out/items) are kept and
    only the others are flown. Refused unless the config is the same; controllers (eval.controllers,
    --checkpoint) may be added, and only theirs are flown."""
    progress: bool = True
    """Show a progress bar."""
    checkpoint: list[str] | None = field(
        default=None,
        metadata={
            "append": "A learned controller (checkpoint.safetensors); repeat for several. Without --config, "
            "the first one's stored config is the base config (overrides still apply)."
        },
    )
    """Repeatable (``append``): one learned controller per ``--checkpoint``."""


def evaluate(
    cfg: Config,
    out: str | os.PathLike | RunDir | None,
    checkpoints=(),
    progress: bool = True,
    overwrite: bool = False,
    resume: bool = False,
) -> dict:
    """Evaluate ``cfg.eval.controllers`` (with the ``checkpoints`` for ``checkpoint``) in ``cfg``'s world;
    writes DIR/summary.json, DIR/results.md, DIR/figures, DIR/tb on rank 0 and returns the summary ({} on
    other ranks).

    ``out``: the run directory (``hebbvision.runs.rundir.RunDir``; None: a fresh runs/eval-N); ``overwrite``
    replaces an earlier evaluation there; ``resume`` continues the interrupted one there, flying only the
    work items it did not finish (``hebbvision.evaluation.items``). Raises RunDirError / EvalSetupError /
    CheckpointError before any simulation if the setup is wrong.
    """
    with claimed(out, PROG, OUTPUTS, overwrite=overwrite, continuing=resume) as run:
        return _evaluate(cfg, run, checkpoints, progress, resume)


def _evaluate(cfg: Config, run: RunDir, checkpoints, progress: bool, resume: bool = False) -> dict:
    start = time.perf_counter()
    rank, world_size = distributed()
    eye = eye_from_config(cfg.eye)  # the true eye: the one rendered through and learned with
    controllers = build_controllers(cfg, eye, list(checkpoints))  # fails fast: names, orders, eyes
    store = ItemStore(run.path, evaluation_key(cfg), resume)  # fails fast: nothing to resume
    ev, out = cfg.eval, run.path
    world = world_from_config(cfg.world, ev.goal_position)
    sim_cfg = with_subrays(cfg, ev.subrays, ev.subray_pattern)
    with Simulator(sim_cfg, world=_lit(world, ev), eye=eye, lighting=flight_lighting(ev)) as sim:
        goal = sim.goal()
        check_goal(sim, goal)
        warn_if_unobservable(sim.eye, goal.y, goal.mu, f"{PROG}: {cfg.world.path or cfg.world.name}")
        levels, r0, p0, index = plan_runs(sim, goal, cfg)
        modules = {e.label: e.module for e in controllers}
        certificates = reference = scales = None
        if ev.certificate:  # the linearization at the goal; matching scales every law to the same gains
            # in the world's own light (a flight lighting changes after the gains are set)
            views = probe(sim_cfg, world, eye, goal.rotation, goal.position)
            certificates, reference = matching.linearize(
                sim_cfg, controllers, views, known_geometry_eye(cfg, eye)
            )
            if ev.gains == "matched":
                modules, scales = matching.match(
                    controllers, certificates, cfg, cfg.control.k_p, cfg.control.k_d
                )
        run.start(cfg)  # only now: a setup error leaves an existing DIR untouched (rank 0 writes)
        if rank == 0:
            store.begin()
        frames = frame_schedule(cfg.animation, sim.dt, ev.duration) if cfg.animation.enabled else None
        fly_all = _Flights(sim, goal, controllers, r0, p0, ev, rank, world_size, progress, store)
        results = fly_all(modules, "eval", frames)
        sweep = {}
        for k_p in ev.gain_sweep:  # the same runs again, every law matched to another stiffness
            k_d = cfg.control.k_d * math.sqrt(k_p / cfg.control.k_p)
            swept = matching.match(controllers, certificates, cfg, k_p, k_d)[0]
            sweep[k_p] = (k_d, fly_all(swept, f"k_p {k_p:g}"))
        goal_position = goal.position.tolist()
    resumed = sum_over_ranks(store.resumed)  # every rank takes part in the reduction
    gathered = gather_objects((results, sweep), world_size)
    by_code = gather_objects(store.by_code, world_size)
    if rank != 0:
        return {}
    merged = {k: v for part, _ in gathered for k, v in part.items()}
    n_batches = fly_all.n_batches
    linearized = matching.entries(controllers, certificates, reference, scales, cfg) if certificates else None
    summary = evaluation_summary(
        cfg, controllers, merged, levels, index, n_batches, goal_position, eye, linearized
    )
    if ev.gain_sweep:
        summary["gain_sweep"] = _sweep_summary(gathered, controllers, levels, index, n_batches)
    summary["world_size"] = world_size
    summary["resumed_items"] = resumed  # work items read back from DIR/items, not flown (--resume)
    # which code flew the items: a resumed evaluation may mix versions (its key guards only the config)
    summary["items_by_code_version"] = dict(sorted(sum(by_code, Counter()).items()))
    summary["seconds"] = round(time.perf_counter() - start, 3)
    write_results(out, cfg, summary, {e.label: merged[(c, 0)]["example"] for c, e in enumerate(controllers)})
    if ev.save_trajectories:
        write_trajectories(out / "trajectories.npz", controllers, merged, n_batches, index, sim.dt)
    if frames is not None:
        _animate(
            out,
            cfg,
            world,
            eye,
            goal,
            {e.label: merged[(c, 0)]["example"]["flight"] for c, e in enumerate(controllers)},
        )
    return summary


def flight_lighting(ev) -> Lighting:
    """The illumination of the flights (``eval.light_*``)."""
    return Lighting(ev.light_gain, ev.light_offset, ev.light_ramp)


def _lit(world, ev):
    """``world`` with the flights' sky luminance (``eval.sky_luminance``), if set."""
    if ev.sky_luminance is None:
        return world
    return dataclasses.replace(world, sky_luminance=float(ev.sky_luminance))


class _Flights:
    """Fly every (controller, batch) work item of this rank: (c, j) -> ``run_item`` results."""

    def __init__(self, sim, goal, controllers, r0, p0, ev, rank, world_size, progress, store):
        self.sim, self.goal, self.controllers, self.r0, self.p0, self.ev = sim, goal, controllers, r0, p0, ev
        self.store = store  # finished items are written there; with --resume, read back from there
        size = sim.cfg.sim.batch_size
        self.batches = [slice(s, min(s + size, len(r0))) for s in range(0, len(r0), size)]
        items = [(c, j) for c in range(len(controllers)) for j in range(len(self.batches))]
        self.mine = items[rank::world_size]
        self.show = progress and rank == 0

    @property
    def n_batches(self) -> int:
        return len(self.batches)

    def __call__(self, modules: dict, desc: str, frames=None) -> dict:
        """``frames``: the animation's frame schedule (kept for the convergent example only)."""
        steps = max(1, round(self.ev.duration / self.sim.dt))
        bar = tqdm(total=len(self.mine) * steps, unit="step", disable=not self.show, desc=desc)
        results = {}
        try:
            for c, j in self.mine:
                label = self.controllers[c].label
                bar.set_postfix(controller=label, batch=j)
                who = controller_identity(self.controllers[c])
                done = self.store.load(desc, who, j)
                if done is not None:
                    results[(c, j)] = done
                    bar.update(steps)
                    continue
                sl = self.batches[j]
                results[(c, j)] = run_item(
                    self.sim,
                    self.goal,
                    modules[label],
                    self.r0[sl],
                    self.p0[sl],
                    self.ev,
                    j == 0,
                    lambda: bar.update(1),
                    frames,
                )
                self.store.save(desc, who, j, results[(c, j)])
        finally:
            bar.close()
        return results


def _sweep_summary(gathered, controllers, levels, index, n_batches) -> dict:
    """k_p -> {"k_d": ..., label -> success per kind and level, overall, and the basins}."""
    out = {}
    for k_p in gathered[0][1]:
        k_d = gathered[0][1][k_p][0]
        merged = {key: v for _, sweep in gathered for key, v in sweep[k_p][1].items()}
        entry = {"k_d": k_d}
        for c, e in enumerate(controllers):
            s = controller_summary([merged[(c, j)] for j in range(n_batches)], levels, index)
            entry[e.label] = {
                "overall_success_rate": s["overall_success_rate"],
                "basins": {kind: basin_extent(s["success_rate"][kind]) for kind in s["success_rate"]},
                "success_rate": {
                    kind: [lv["success_rate"] for lv in lvs] for kind, lvs in s["success_rate"].items()
                },
            }
        out[f"{k_p:g}"] = entry
    return out


def _animate(out: Path, cfg, world, eye, goal, flights: dict) -> None:
    """DIR/animations: the convergent example's flight animations; the GIFs into TensorBoard (tb/)."""
    from torch.utils.tensorboard import SummaryWriter  # as rundir.open_writer: ~1 s, only when used

    to_tb = cfg.animation.tensorboard
    writer = SummaryWriter(str(out / "tb"), filename_suffix=".animations") if to_tb else None
    try:
        write_animations(out / "animations", cfg, world, eye, goal, flights, writer)
    finally:
        if writer is not None:
            writer.close()


def _checkpoint_base(argv: list[str], tmpdir: str) -> list[str]:
    """With --checkpoint and no --config: argv with the first checkpoint's stored config as --config."""
    checkpoints = _option_values(argv, "--checkpoint")
    if not checkpoints or _option_values(argv, "--config") or "-h" in argv or "--help" in argv:
        return argv
    meta = read_meta(checkpoints[0])
    checkpoint_config(checkpoints[0], meta)  # an unusable stored config: an error naming the checkpoint
    path = Path(tmpdir) / "checkpoint_config.yaml"
    path.write_text(meta["config"])
    return ["--config", str(path), *argv]


def _option_values(argv: list[str], name: str) -> list[str]:
    """The values of ``--name X`` / ``--name=X`` in argv, in order."""
    values = []
    for i, arg in enumerate(argv):
        if arg == name and i + 1 < len(argv):
            values.append(argv[i + 1])
        elif arg.startswith(name + "="):
            values.append(arg.split("=", 1)[1])
    return values


def _resume_options(run: RunDir) -> str:
    """The options that continue the evaluation in ``run`` (with the command that started it)."""
    return f"--resume --out {shlex.quote(str(run.path))}"


def main(argv: list[str] | None = None) -> int:
    """Evaluate controllers: convergent example and Monte Carlo region of attraction (docs: guides,
    evaluation)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    with tempfile.TemporaryDirectory() as tmpdir:
        argv = _checkpoint_base(argv, tmpdir)
        cfg, options = parse_program(argv, PROG, main.__doc__, EvalOptions)
    with RunDir.claim(
        options.out, PROG, OUTPUTS, overwrite=options.overwrite, continuing=options.resume
    ) as run:
        try:
            summary = evaluate(
                cfg, run, options.checkpoint or (), progress=options.progress, resume=options.resume
            )
        except KeyboardInterrupt:  # Ctrl-C, SIGTERM, SIGUSR1: the finished work items are kept
            if run.started:
                print(
                    f"\n{PROG}: the finished work items are in {run / 'items'}; continue with the same "
                    f"command and {_resume_options(run)}",
                    file=sys.stderr,
                )
            raise
        except OSError as err:  # a full disk: the finished work items are kept as well
            failed = disk_error(err, run / "tb" if raised_by_tensorboard(err) else run.path)
            if failed is None or not run.started:
                raise
            hint = f"{failed.hint}; then continue with the same command and {_resume_options(run)}"
            raise failed.with_hint(hint) from None
    out = run.path
    if summary:
        keys = (
            "overall_success_rate",
            "median_final_rot_err_deg",
            "median_final_trans_err_m",
            "median_settling_time_s",
        )
        brief = {label: {k: c[k] for k in keys} for label, c in summary["controllers"].items()}
        print(json.dumps(brief, indent=2))
        print(f"summary: {out / 'summary.json'}  figures: {out / 'figures'}")
        print(f"tensorboard --logdir {shlex.quote(str(out / 'tb'))}", file=sys.stderr)
    return 0
