"""The eval program (``hebbvision-eval``): every controller on the same initial conditions, the Monte
Carlo region of attraction and the convergent example, split over torch.distributed ranks, written by
rank 0.

The runs (``hebbvision.evaluation.runs``) are cut into simulator batches of ``sim.batch_size``; a work
item is (controller, batch) and rank r takes items r, r + R, ... . A batch is the same bodies whatever the
number of ranks, so 2 processes give the numbers of 1 (a test checks it). Rank 0 gathers the per-run
results and writes DIR/summary.json, DIR/results.md, DIR/figures/*.png and DIR/tb.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image
from tqdm import tqdm

from ..animation import frame_schedule
from ..checkpoint import load_checkpoint
from ..config import Config, parse_args, save_config, with_subrays
from ..evaluation import build_controllers, check_goal, evaluation_summary, plan_runs, run_item
from ..evaluation.figures import convergent_figure, roa_figure
from ..evaluation.table import markdown_table
from ..eye import eye_from_config
from ..rundir import atomic_write_text, distributed, gather_objects, open_writer, write_json
from ..scenes import world_from_config
from ..simulator import Simulator
from ..tb import figure_image
from .fly import write_animations

__all__ = ["EvalOptions", "evaluate", "main"]

PROG = "hebbvision-eval"


@dataclass
class EvalOptions:
    """Options of hebbvision-eval besides the config."""

    out: str = "runs/latest"
    """Output directory (created): summary.json, results.md, config.yaml, figures/, tb/, animations/."""
    progress: bool = True
    """Show a progress bar."""


def _add_options(parser) -> None:
    parser.add_class_arguments(EvalOptions, None, instantiate=False)
    parser.add_argument(
        "--checkpoint",
        action="append",
        type=str,
        default=None,
        help="A learned controller (checkpoint.safetensors); repeat for several. Without --config, the first "
        "one's stored config is the base config (overrides still apply).",
    )


def evaluate(cfg: Config, out: str | os.PathLike, checkpoints=(), progress: bool = True) -> dict:
    """Evaluate ``cfg.eval.controllers`` (with the ``checkpoints`` for ``checkpoint``) in ``cfg``'s world;
    writes DIR/summary.json, DIR/figures, DIR/tb on rank 0 and returns the summary ({} on other ranks).

    Raises EvalSetupError / CheckpointError before any simulation if the setup is wrong.
    """
    start = time.perf_counter()
    rank, world_size = distributed()
    eye = eye_from_config(cfg.eye)
    controllers = build_controllers(cfg, eye, list(checkpoints))  # fails fast: names, orders, eyes
    ev, out = cfg.eval, Path(out)
    world = world_from_config(cfg.world, cfg.eval.goal_position)
    with Simulator(with_subrays(cfg, ev.subrays), world=world, eye=eye) as sim:
        goal = sim.goal()
        check_goal(sim, goal)
        levels, r0, p0, index = plan_runs(sim, goal, cfg)
        if rank == 0:
            save_config(cfg, out / "config.yaml")  # only now: a setup error leaves an existing DIR untouched
        size = cfg.sim.batch_size
        batches = [slice(s, min(s + size, len(index))) for s in range(0, len(index), size)]
        items = [(c, j) for c in range(len(controllers)) for j in range(len(batches))]
        mine = items[rank::world_size]
        steps = max(1, round(ev.duration / sim.dt))
        frames = frame_schedule(cfg.animation, sim.dt, ev.duration) if cfg.animation.enabled else None
        bar = tqdm(total=len(mine) * steps, unit="step", disable=not progress or rank != 0, desc="eval")
        results = {}
        try:
            for c, j in mine:
                bar.set_postfix(controller=controllers[c].label, batch=j)
                sl = batches[j]
                module, step = controllers[c].module, lambda: bar.update(1)
                results[(c, j)] = run_item(sim, goal, module, r0[sl], p0[sl], ev, j == 0, step, frames=frames)
        finally:
            bar.close()
        goal_position = goal.position.tolist()
    gathered = gather_objects(results, world_size)
    if rank != 0:
        return {}
    merged = {k: v for part in gathered for k, v in part.items()}
    summary = evaluation_summary(cfg, controllers, merged, levels, index, len(batches), goal_position, eye)
    summary["world_size"] = world_size
    summary["seconds"] = round(time.perf_counter() - start, 3)
    _write(out, cfg, summary, {e.label: merged[(c, 0)]["example"] for c, e in enumerate(controllers)})
    if frames is not None:
        _animate(out, cfg, world, eye, goal, {e.label: merged[(c, 0)]["example"]["flight"]
                                              for c, e in enumerate(controllers)})  # fmt: skip
    return summary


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


def _write(out: Path, cfg, summary: dict, examples: dict) -> None:
    """summary.json (atomic), figures/*.png and TensorBoard (tb/) from the gathered results."""
    ev = cfg.eval
    (out / "figures").mkdir(parents=True, exist_ok=True)
    world = summary["world"]["name"]
    writer = open_writer(out / "tb", cfg)
    title = f"{world}: from {ev.example_rot_deg:g} deg and {ev.example_trans_m:g} m"
    figures = {
        "convergent_example": convergent_figure(examples, ev.success_rot_deg, ev.success_trans_m, title),
        "region_of_attraction": roa_figure(
            {k: v["success_rate"] for k, v in summary["controllers"].items()},
            f"{world}: region of attraction",
        ),
    }
    for name, fig in figures.items():
        image = figure_image(fig)  # drawn once, for the PNG and for TensorBoard
        Image.fromarray(image).save(out / "figures" / f"{name}.png")
        writer.add_image(f"figures/{name}", image, 0, dataformats="HWC")
    for label, ex in examples.items():
        series = {
            "rot_err_deg": ex["rot_err_deg"],
            "trans_err_m": ex["trans_err_m"],
            "angular_speed_deg_s": np.degrees(np.linalg.norm(ex["omega"], axis=-1)),
            "linear_speed_m_s": np.linalg.norm(ex["v"], axis=-1),
        }
        for name, values in series.items():
            for i, value in enumerate(values):  # step = time index (t = step * dynamics.dt)
                writer.add_scalar(f"example/{name}/{label}", float(value), i)
    for label, entry in summary["controllers"].items():
        for kind, entries in entry["success_rate"].items():
            for i, e in enumerate(entries):
                writer.add_scalar(f"roa/{kind}/{label}", e["success_rate"], i)
        writer.add_scalar(f"eval/overall_success_rate/{label}", entry["overall_success_rate"], 0)
    table = markdown_table([summary])
    writer.add_text("results", table)  # TensorBoard renders Markdown tables in its text tab
    writer.add_text("summary", "```json\n" + json.dumps(_brief(summary), indent=2) + "\n```")
    writer.close()
    atomic_write_text(out / "results.md", table + "\n")
    write_json(out / "summary.json", summary)


def _brief(summary: dict) -> dict:
    """The summary without the config (TensorBoard text)."""
    return {k: v for k, v in summary.items() if k != "config"}


def _checkpoint_base(argv: list[str], tmpdir: str) -> list[str]:
    """With --checkpoint and no --config: argv with the first checkpoint's stored config as --config."""
    checkpoints = _option_values(argv, "--checkpoint")
    if not checkpoints or _option_values(argv, "--config") or "-h" in argv or "--help" in argv:
        return argv
    _, meta = load_checkpoint(checkpoints[0])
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


def main(argv: list[str] | None = None) -> int:
    """Evaluate controllers: convergent example and Monte Carlo region of attraction; see README."""
    argv = list(sys.argv[1:] if argv is None else argv)
    with tempfile.TemporaryDirectory() as tmpdir:
        argv = _checkpoint_base(argv, tmpdir)
        cfg, options = parse_args(argv, PROG, main.__doc__, extra=_add_options)
    out = Path(options["out"])
    summary = evaluate(cfg, out, options["checkpoint"] or (), progress=options["progress"])
    if summary:
        keys = ("overall_success_rate", "median_final_rot_err_deg", "median_final_trans_err_m",
                "median_settling_time_s")  # fmt: skip
        brief = {label: {k: c[k] for k in keys} for label, c in summary["controllers"].items()}
        print(json.dumps(brief, indent=2))
        print(f"summary: {out / 'summary.json'}  figures: {out / 'figures'}")
        print(f"tensorboard --logdir {out / 'tb'}", file=sys.stderr)
    return 0
