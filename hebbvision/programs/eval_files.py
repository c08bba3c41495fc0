"""What hebbvision-eval's rank 0 writes from the gathered results: summary.json, results.md, figures/*.png
and the TensorBoard scalars, images and text (tb/), and trajectories.npz."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

from ..evaluation.figures import certificate_figure, convergent_figure, roa_figure
from ..evaluation.table import level_table, markdown_table
from ..runs.rundir import atomic_path, atomic_write_text, open_writer, write_json
from ..runs.tensorboard import figure_image

__all__ = ["write_results", "write_trajectories"]


def write_results(out: Path, cfg, summary: dict, examples: dict) -> None:
    """summary.json (atomic), figures/*.png and TensorBoard (tb/) from the gathered results."""
    ev = cfg.eval
    (out / "figures").mkdir(parents=True, exist_ok=True)
    world = summary["world"]["name"]
    writer = open_writer(out / "tb", cfg)
    title = f"{world}: from {ev.example_rot_deg:g} deg and {ev.example_trans_m:g} m"
    figures = {
        "convergent_example": convergent_figure(
            examples,
            max(ev.success_rot_deg, ev.success_fraction * ev.example_rot_deg),
            max(ev.success_trans_m, ev.success_fraction * ev.example_trans_m),
            title,
        ),
        "region_of_attraction": roa_figure(
            {k: v["success_rate"] for k, v in summary["controllers"].items()},
            f"{world}: region of attraction",
        ),
    }
    certified = {k: v["certificate"] for k, v in summary["controllers"].items() if "certificate" in v}
    if certified:
        figures["certificate"] = certificate_figure(certified, f"{world}: linearization at the goal")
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
        for kind, levels in entry["success_rate"].items():
            for i, e in enumerate(levels):
                writer.add_scalar(f"roa/{kind}/{label}", e["success_rate"], i)
        writer.add_scalar(f"eval/overall_success_rate/{label}", entry["overall_success_rate"], 0)
    table = markdown_table([summary]) + "\n\n" + level_table([summary])
    writer.add_text("results", table)  # TensorBoard renders Markdown tables in its text tab
    writer.add_text("summary", "```json\n" + json.dumps(_brief(summary), indent=2) + "\n```")
    writer.close()
    atomic_write_text(out / "results.md", table + "\n")
    write_json(out / "summary.json", summary)


def _brief(summary: dict) -> dict:
    """The summary without the config (TensorBoard text)."""
    return {k: v for k, v in summary.items() if k != "config"}


def write_trajectories(path: Path, controllers, merged, n_batches: int, index, dt: float) -> None:
    """DIR/trajectories.npz (atomic): "<label>/rot_err_deg", "<label>/trans_err_m" (T, N) and
    "<label>/failed" (N,; diverged or left the box) per controller in the global run order,
    "level_index" (N,; -1 the example) and "t" (T,) s."""
    arrays = {"level_index": index.numpy()}
    for c, e in enumerate(controllers):
        for name in ("rot_err_deg", "trans_err_m", "failed"):
            parts = [np.asarray(merged[(c, j)]["trajectory"][name]) for j in range(n_batches)]
            arrays[f"{e.label}/{name}"] = np.concatenate(parts, axis=-1)
    arrays["t"] = dt * np.arange(arrays[f"{controllers[0].label}/rot_err_deg"].shape[0])
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
