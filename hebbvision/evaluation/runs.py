"""The runs of one evaluation: their plan, one (controller, batch) work item, and the summary.

The runs, in a fixed global order: run 0 is the convergent example (its full trajectory is kept), then
``eval.trials`` runs of every level (``roa.levels_from_config``). The eval program
(``hebbvision.programs.evaluate``) cuts them into simulator batches and flies every (controller, batch)
item with ``run_item``; ``evaluation_summary`` turns the gathered per-run results into summary.json.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from ..animation import FlightRecorder
from ..config import Config, config_to_dict
from .controllers import EvalSetupError
from .roa import KINDS, Level, initial_poses, level_stats, levels_from_config
from .rollout import Criteria, SettleRule, closed_loop, final_errors, settling_time, success
from .stats import paired_tests

__all__ = [
    "check_goal",
    "controller_summary",
    "evaluation_summary",
    "paired_summary",
    "plan_runs",
    "run_item",
]


def check_goal(sim, goal) -> None:
    """EvalSetupError unless the goal pose is clear of surfaces by ``sim.clearance``."""
    if not bool(sim.clear_of_surfaces(goal.rotation[None], goal.position[None])[0]):
        raise EvalSetupError(
            f"the goal {goal.position.tolist()} of world {sim.world.name!r} is within sim.clearance = "
            f"{sim.cfg.sim.clearance} m of a surface (inside an object?): give a free spot with "
            "--eval.goal_position '[x, y, z]' (world frame, m)"
        )


def plan_runs(sim, goal, cfg: Config) -> tuple[list[Level], torch.Tensor, torch.Tensor, torch.Tensor]:
    """-> levels, initial rotations (N, 3, 3), positions (N, 3), level index of each run (N,; -1 = the
    example), in the global run order of the module docstring."""
    ev, seed = cfg.eval, cfg.run.seed
    example = Level("example", ev.example_rot_deg, ev.example_trans_m)
    levels = levels_from_config(ev)
    poses = [initial_poses(sim, goal, example, 1, seed)]
    poses += [initial_poses(sim, goal, lv, ev.trials, seed) for lv in levels]
    index = torch.cat([torch.tensor([-1])] + [torch.full((ev.trials,), i) for i in range(len(levels))])
    return levels, torch.cat([r for r, _ in poses]), torch.cat([p for _, p in poses]), index


def run_item(sim, goal, ctrl, r, p, ev, keep_example: bool, on_step, frames=None) -> dict:
    """One (controller, batch) work item -> per-run results (and the example's trajectory if asked).

    ``frames`` = (stride, count) (``animation.frame_schedule``): with ``keep_example``, also keep the
    example's poses and images at those frames for its animation (``["example"]["flight"]``)."""
    start, cast = time.perf_counter(), sim.views_cast
    box = sim.world.flight_box if ev.stop_outside else None
    recorder = FlightRecorder(*frames) if frames is not None and keep_example else None
    criteria = Criteria.from_config(ev)
    settle = SettleRule(criteria, ev.settle_tube, ev.settle_hold) if ev.stop_settled else None
    exempt = None
    if keep_example:  # the example's whole trajectory is plotted and animated
        exempt = torch.zeros(len(p), dtype=torch.bool)
        exempt[0] = True
    traj = closed_loop(
        sim,
        ctrl,
        r,
        p,
        ev.duration,
        record=keep_example,
        goal=goal,
        on_step=on_step,
        flight_box=box,
        observe=recorder,
        settle=settle,
        exempt=exempt,
        slots=ev.queue_slots,
    )
    rot, trans = final_errors(traj, ev.settle_window)
    out = {
        "final_rot": rot.cpu(),
        "final_trans": trans.cpu(),
        "success": success(traj, criteria).cpu(),
        "settle": settling_time(traj, criteria).cpu(),
        "diverged": traj.diverged.cpu(),
        "left_box": traj.left_box.cpu() if traj.left_box is not None else torch.zeros_like(traj.diverged),
        "settled": (traj.settled_at >= 0) if traj.settled_at is not None else torch.zeros_like(traj.diverged),
        "seconds": time.perf_counter() - start,
        "agent_steps": traj.batch_size * (len(traj.t) - 1),
        "views_cast": sim.views_cast - cast,  # fewer than the agent-steps: stopped runs are not cast again
    }
    if ev.save_trajectories:
        out["trajectory"] = {
            "rot_err_deg": traj.rot_err_deg.float().cpu(),
            "trans_err_m": traj.trans_err_m.float().cpu(),
            "failed": traj.failed.cpu(),
        }
    if keep_example:
        out["example"] = {
            "t": traj.t.numpy(),
            "rot_err_deg": traj.rot_err_deg[:, 0].double().cpu().numpy(),
            "trans_err_m": traj.trans_err_m[:, 0].double().cpu().numpy(),
            "omega": traj.omega[:, 0].double().cpu().numpy(),
            "v": traj.v[:, 0].double().cpu().numpy(),
        }
        if recorder is not None:
            out["example"]["flight"] = recorder.record(sim.dt)
    return out


def controller_summary(items: list[dict], levels: list[Level], index: torch.Tensor) -> dict:
    """Concatenated per-run results of one controller -> its summary.json entry."""
    cat = {k: torch.cat([it[k] for it in items]) for k in ("final_rot", "final_trans", "success", "settle")}
    diverged = torch.cat([it["diverged"] for it in items])
    left_box = torch.cat([it["left_box"] for it in items])
    roa = index >= 0

    def stats(mask):
        return level_stats(
            cat["success"][mask], cat["final_rot"][mask], cat["final_trans"][mask], cat["settle"][mask]
        )

    per_kind = {kind: [] for kind in KINDS}
    for i, lv in enumerate(levels):
        per_kind[lv.kind].append(
            {"level": lv.value, "rot_deg": lv.rot_deg, "trans_m": lv.trans_m, **stats(index == i)}
        )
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
        "left_box": int(left_box[roa].sum()),
        **_settled(items, roa),
        "runs": {"success": "".join("1" if ok else "0" for ok in cat["success"].tolist())},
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
        **_views_cast(items),
    }


def _settled(items: list[dict], roa: torch.Tensor) -> dict:
    """Runs stopped once their success was decided (``eval.stop_settled``), when every item says."""
    if not all("settled" in it for it in items):
        return {}
    return {"settled_early": int(torch.cat([it["settled"] for it in items])[roa].sum())}


def _views_cast(items: list[dict]) -> dict:
    """Views cast per agent-step (resets included), when every item counted them (items of an older
    version did not)."""
    if not all("views_cast" in it for it in items):
        return {}
    return {
        "views_cast_per_agent_step": round(
            sum(int(it["views_cast"]) for it in items) / max(sum(int(it["agent_steps"]) for it in items), 1),
            4,
        )
    }


def _finite(x: torch.Tensor) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def paired_summary(labels: list[str], items: dict, levels: list[Level], index: torch.Tensor) -> dict:
    """McNemar's exact test between every pair of controllers (``labels`` in order; ``items``: label ->
    its batches' results in run order), per level and over all levels."""
    successes = {label: torch.cat([it["success"] for it in items[label]]) for label in labels}
    groups = {"all levels": index >= 0}
    for i, lv in enumerate(levels):
        groups[f"{lv.kind} {lv.value}"] = index == i
    return paired_tests(successes, groups)


def evaluation_summary(
    cfg: Config, controllers, merged, levels, index, n_batches, goal_position, eye, linearization=None
) -> dict:
    """summary.json (less the timing) from every (controller, batch) item's results ``merged``;
    ``linearization``: label -> certificate / gain-matching entries (``matching.prepare``)."""
    ev = cfg.eval
    per_controller, items = {}, {}
    for c, e in enumerate(controllers):
        items[e.label] = [merged[(c, j)] for j in range(n_batches)]
        entry = controller_summary(items[e.label], levels, index)
        entry["checkpoint"] = e.checkpoint
        entry.update((linearization or {}).get(e.label, {}))
        per_controller[e.label] = entry
    w = cfg.world
    return {
        "controllers": per_controller,
        "paired_tests": paired_summary(list(items), items, levels, index),
        "runs": {"level_index": index.tolist()},
        "success": {
            "rot_deg": ev.success_rot_deg,
            "trans_m": ev.success_trans_m,
            "fraction": ev.success_fraction,
            "settle_window_s": ev.settle_window,
            "duration_s": ev.duration,
            "definition": "not diverged, inside the flight box, and the max error over the last "
            "settle_window_s <= max(rot_deg, fraction * initial rotation error) and <= max(trans_m, "
            "fraction * initial translation error)",
        },
        "gains": ev.gains,
        "checkpoints": [e.checkpoint for e in controllers if e.checkpoint is not None],
        "world": {"name": w.name, "seed": w.seed, "path": w.path, "goal_position": goal_position},
        "eye": {
            "name": eye.name,
            "n": eye.n,
            "identity": eye.identity(),
            "nominal_identity": eye.nominal_identity(),
            "permute_seed": cfg.eye.permute_seed,
            "faults": [list(f) for f in eye.faults],
            "known_geometry_eye": ev.known_geometry_eye,
        },
        "lighting": {
            "gain": ev.light_gain,
            "offset": ev.light_offset,
            "ramp_per_s": ev.light_ramp,
            "sky_luminance": ev.sky_luminance,
            "adaptation": cfg.optics.adaptation,
        },
        "subrays": cfg.eval.subrays or cfg.optics.subrays,
        "subray_pattern": cfg.eval.subray_pattern or cfg.optics.subray_pattern,
        "config": config_to_dict(cfg),
    }
