"""The eval program's engine: every controller on the same initial conditions, Monte Carlo region of
attraction and the convergent example, split over torch.distributed ranks, written by rank 0.

The runs of one evaluation, in a fixed global order: run 0 is the convergent example (its full
trajectory is kept), then ``eval.trials`` runs of every level (``roa.levels_from_config``). They are
cut into simulator batches of ``sim.batch_size``; a work item is (controller, batch) and rank r takes
items r, r + R, ... . A batch is the same bodies whatever the number of ranks, so 2 processes give
the numbers of 1 (a test checks it). Rank 0 gathers the per-run results and writes DIR/summary.json,
DIR/figures/*.png and DIR/tb.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np
import torch

from ..config import atomic_write_text, config_to_dict, config_yaml, save_config
from ..learning.train import distributed as _distributed
from .controllers import EvalSetupError, build_controllers
from .roa import KINDS, Level, initial_poses, level_stats, levels_from_config
from .rollout import closed_loop, final_errors, settling_time, success

__all__ = ["eval_sim_config", "evaluate"]


def _gather(obj, world_size: int) -> list:
    """Every rank's ``obj`` (picklable), in rank order (a collective: every rank calls it)."""
    if world_size == 1:
        return [obj]
    import torch.distributed as dist

    out = [None] * world_size
    dist.all_gather_object(out, obj)
    return out


def eval_sim_config(cfg):
    """The config the evaluation simulator runs with: optics.subrays replaced by eval.subrays."""
    k = cfg.eval.subrays
    if k is None or k == cfg.optics.subrays:
        return cfg
    return dataclasses.replace(cfg, optics=dataclasses.replace(cfg.optics, subrays=k))


def _world(cfg):
    """The configured world with ``eval.goal_position`` if given (a mesh then gets its flight box around
    that goal, as ``load_world`` draws it: the goal +- a quarter of the mesh's extent)."""
    from ..scenes import load_world
    from ..simulator import world_from_config

    w, goal = cfg.world, cfg.eval.goal_position
    if goal is None:
        return world_from_config(cfg)
    goal = np.asarray(goal, dtype=np.float64)
    if w.name == "mesh":
        return load_world(
            w.path, sky_luminance=w.sky_luminance, goal_position=goal, default_luminance=w.default_luminance
        )
    return dataclasses.replace(world_from_config(cfg), goal_position=goal)


def _check_goal(sim, goal) -> None:
    if not bool(sim.clear_of_surfaces(goal.rotation[None], goal.position[None])[0]):
        raise EvalSetupError(
            f"the goal {goal.position.tolist()} of world {sim.world.name!r} is within sim.clearance = "
            f"{sim.cfg.sim.clearance} m of a surface (inside an object?): give a free spot with "
            "--eval.goal_position '[x, y, z]' (world frame, m)"
        )


def _plan(sim, goal, cfg) -> tuple[list[Level], torch.Tensor, torch.Tensor, torch.Tensor]:
    """-> levels, initial rotations (N, 3, 3), positions (N, 3), level index of each run (N,; -1 = the
    example), in the global run order of the module docstring."""
    ev, seed = cfg.eval, cfg.run.seed
    example = Level("example", ev.example_rot_deg, ev.example_trans_m)
    levels = levels_from_config(ev)
    poses = [initial_poses(sim, goal, example, 1, seed)]
    poses += [initial_poses(sim, goal, lv, ev.trials, seed) for lv in levels]
    index = torch.cat([torch.tensor([-1])] + [torch.full((ev.trials,), i) for i in range(len(levels))])
    return levels, torch.cat([r for r, _ in poses]), torch.cat([p for _, p in poses]), index


def _run_item(sim, goal, ctrl, r, p, ev, keep_example: bool, on_step) -> dict:
    """One (controller, batch) work item -> per-run results (and the example's trajectory if asked)."""
    start = time.perf_counter()
    traj = closed_loop(sim, ctrl, r, p, ev.duration, record=keep_example, goal=goal, on_step=on_step)
    rot, trans = final_errors(traj, ev.settle_window)
    out = {
        "final_rot": rot.cpu(),
        "final_trans": trans.cpu(),
        "success": success(traj, ev.success_rot_deg, ev.success_trans_m, ev.settle_window).cpu(),
        "settle": settling_time(traj, ev.success_rot_deg, ev.success_trans_m).cpu(),
        "diverged": traj.diverged.cpu(),
        "seconds": time.perf_counter() - start,
        "agent_steps": traj.batch_size * (len(traj.t) - 1),
    }
    if keep_example:
        out["example"] = {
            "t": traj.t.numpy(),
            "rot_err_deg": traj.rot_err_deg[:, 0].double().cpu().numpy(),
            "trans_err_m": traj.trans_err_m[:, 0].double().cpu().numpy(),
            "omega": traj.omega[:, 0].double().cpu().numpy(),
            "v": traj.v[:, 0].double().cpu().numpy(),
        }
    return out


def _controller_summary(items: list[dict], levels: list[Level], index: torch.Tensor) -> dict:
    """Concatenated per-run results of one controller -> its summary.json entry."""
    cat = {k: torch.cat([it[k] for it in items]) for k in ("final_rot", "final_trans", "success", "settle")}
    diverged = torch.cat([it["diverged"] for it in items])
    roa = index >= 0

    def stats(mask):
        return level_stats(cat["success"][mask], cat["final_rot"][mask], cat["final_trans"][mask],
                           cat["settle"][mask])  # fmt: skip

    per_kind = {kind: [] for kind in KINDS}
    for i, lv in enumerate(levels):
        per_kind[lv.kind].append({"level": lv.value, "rot_deg": lv.rot_deg, "trans_m": lv.trans_m,
                                  **stats(index == i)})  # fmt: skip
    overall = stats(roa)
    ex = 0  # run 0 is the example
    return {
        "success_rate": per_kind,
        "median_final_rot_err_deg": overall["median_final_rot_err_deg"],
        "median_final_trans_err_m": overall["median_final_trans_err_m"],
        "median_settling_time_s": overall["median_settling_time_s"],
        "successes": overall["successes"],
        "trials": overall["trials"],
        "overall_success_rate": overall["success_rate"],
        "diverged": int(diverged[roa].sum()),
        "example": {
            "final_rot_err_deg": _finite(cat["final_rot"][ex]),
            "final_trans_err_m": _finite(cat["final_trans"][ex]),
            "settling_time_s": _finite(cat["settle"][ex]),
            "success": bool(cat["success"][ex]),
        },
        "seconds": round(sum(it["seconds"] for it in items), 3),
        "agent_steps_per_second": round(
            sum(it["agent_steps"] for it in items) / max(sum(it["seconds"] for it in items), 1e-9), 1
        ),
    }


def _finite(x: torch.Tensor) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def evaluate(cfg, out: str | os.PathLike, checkpoints=(), progress: bool = True) -> dict:
    """Evaluate ``cfg.eval.controllers`` (with the ``checkpoints`` for ``checkpoint``) in ``cfg``'s world;
    writes DIR/summary.json, DIR/figures, DIR/tb on rank 0 and returns the summary ({} on other ranks).

    Raises EvalSetupError / CheckpointError before any simulation if the setup is wrong.
    """
    from tqdm import tqdm

    from ..simulator import Simulator, eye_from_config

    start = time.perf_counter()
    rank, world_size = _distributed()
    eye = eye_from_config(cfg)
    controllers = build_controllers(cfg, eye, list(checkpoints))  # fails fast: names, orders, eyes
    ev, out = cfg.eval, Path(out)
    with Simulator(eval_sim_config(cfg), world=_world(cfg), eye=eye) as sim:
        goal = sim.goal()
        _check_goal(sim, goal)
        levels, r0, p0, index = _plan(sim, goal, cfg)
        if rank == 0:
            save_config(cfg, out / "config.yaml")  # only now: a setup error leaves an existing DIR untouched
        size = cfg.sim.batch_size
        batches = [slice(s, min(s + size, len(index))) for s in range(0, len(index), size)]
        items = [(c, j) for c in range(len(controllers)) for j in range(len(batches))]
        mine = items[rank::world_size]
        steps = max(1, round(ev.duration / sim.dt))
        bar = tqdm(total=len(mine) * steps, unit="step", disable=not progress or rank != 0, desc="eval")
        results = {}
        try:
            for c, j in mine:
                bar.set_postfix(controller=controllers[c].label, batch=j)
                sl = batches[j]
                results[(c, j)] = _run_item(
                    sim, goal, controllers[c].module, r0[sl], p0[sl], ev, j == 0, lambda: bar.update(1)
                )
        finally:
            bar.close()
        goal_position = goal.position.tolist()
    gathered = _gather(results, world_size)
    if rank != 0:
        return {}
    merged = {k: v for part in gathered for k, v in part.items()}
    summary = _summary(cfg, controllers, merged, levels, index, len(batches), goal_position, eye)
    summary["world_size"] = world_size
    summary["seconds"] = round(time.perf_counter() - start, 3)
    _write(out, cfg, summary, {e.label: merged[(c, 0)]["example"] for c, e in enumerate(controllers)})
    return summary


def _summary(cfg, controllers, merged, levels, index, n_batches, goal_position, eye) -> dict:
    ev = cfg.eval
    per_controller = {}
    for c, e in enumerate(controllers):
        entry = _controller_summary([merged[(c, j)] for j in range(n_batches)], levels, index)
        entry["checkpoint"] = e.checkpoint
        per_controller[e.label] = entry
    w = cfg.world
    return {
        "controllers": per_controller,
        "success": {
            "rot_deg": ev.success_rot_deg,
            "trans_m": ev.success_trans_m,
            "settle_window_s": ev.settle_window,
            "duration_s": ev.duration,
            "definition": "not diverged and max error over the last settle_window_s <= both thresholds",
        },
        "checkpoints": [e.checkpoint for e in controllers if e.checkpoint is not None],
        "world": {"name": w.name, "seed": w.seed, "path": w.path, "goal_position": goal_position},
        "eye": {
            "name": eye.name,
            "n": eye.n,
            "identity": eye.identity(),
            "permute_seed": cfg.eye.permute_seed,
        },
        "subrays": cfg.eval.subrays or cfg.optics.subrays,
        "config": config_to_dict(cfg),
    }


def _write(out: Path, cfg, summary: dict, examples: dict) -> None:
    """summary.json (atomic), figures/*.png and TensorBoard (tb/) from the gathered results."""
    from PIL import Image
    from torch.utils.tensorboard import SummaryWriter

    from ..tb import figure_image
    from .figures import convergent_figure, roa_figure
    from .table import markdown_table

    ev = cfg.eval
    (out / "figures").mkdir(parents=True, exist_ok=True)
    world = summary["world"]["name"]
    writer = SummaryWriter(str(out / "tb"))
    writer.add_text("config", "```yaml\n" + config_yaml(cfg) + "\n```")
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
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")


def _brief(summary: dict) -> dict:
    """The summary without the config (TensorBoard text)."""
    return {k: v for k, v in summary.items() if k != "config"}
