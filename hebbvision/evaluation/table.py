"""The results table of one or more evaluations, as Markdown: one row per world and controller.

    hebbvision-table runs/forest/eval/summary.json runs/house/eval/summary.json \
        [--figures DIR]      # also DIR/<world>_region_of_attraction.png of the merged controllers

(the program is ``hebbvision.programs.table``; this module is the library part).
Reads ``summary.json`` files of ``hebbvision-eval`` and prints, per controller: its overall success rate,
the extent of its region of attraction in rotation, in translation and jointly (the largest level up to
which *every* level succeeds in at least ``threshold`` of the trials: a basin radius that a lucky far
level cannot inflate), and the median final rotation and translation errors and settling time of its
successful runs. Several summaries of the same world are merged into one block (e.g. the main job's
evaluation and a later one of a backprop checkpoint); they are only comparable on the same initial
conditions, so summaries whose ``eval`` settings or seed differ within a world are refused, and a
controller (or checkpoint) already listed for a world is not repeated.
"""

from __future__ import annotations

__all__ = ["basin_extent", "markdown_table", "merged_success_rates", "rows"]

# the keys of summary["config"] that fix the initial conditions and the success test of a run
_SAME = ("eval", "run.seed", "world", "eye", "dynamics")


def basin_extent(levels: list[dict], threshold: float = 0.5):
    """Levels (summary.json's ``success_rate[kind]``, increasing) -> the largest ``level`` up to which
    every level's success rate is >= ``threshold``; None if the first level already fails."""
    extent = None
    for entry in levels:
        if entry["success_rate"] < threshold:
            break
        extent = entry["level"]
    return extent


def _setting(summary: dict, dotted: str):
    node = summary["config"]
    for key in dotted.split("."):
        node = node[key]
    if dotted == "eval":  # which controllers were run does not change the initial conditions
        node = {k: v for k, v in node.items() if k != "controllers"}
    return node


def rows(summary: dict, threshold: float = 0.5) -> list[dict]:
    """One dict per controller of a summary: world, controller, success, basins, medians."""
    out = []
    for label, entry in summary["controllers"].items():
        rate = entry["success_rate"]
        out.append(
            {
                "world": summary["world"]["name"],
                "controller": label,
                "success": f"{entry['overall_success_rate']:.2f} ({entry['successes']}/{entry['trials']})",
                "rotation_basin_deg": basin_extent(rate.get("rotation", []), threshold),
                "translation_basin_m": basin_extent(rate.get("translation", []), threshold),
                "joint_basin": basin_extent(rate.get("joint", []), threshold),
                "median_final_rot_err_deg": entry["median_final_rot_err_deg"],
                "median_final_trans_err_m": entry["median_final_trans_err_m"],
                "median_settling_time_s": entry["median_settling_time_s"],
            }
        )
    return out


def _cell(value, fmt: str = "{}") -> str:
    if value is None:
        return "–"
    if isinstance(value, list):
        return " + ".join(f"{v:g}" for v in value)
    return fmt.format(value)


def _cm(metres):
    return None if metres is None else 100 * metres


def _distinct(summaries: list[dict]) -> list[dict]:
    """The summaries with each controller (law or checkpoint) kept once per world, after checking that
    the summaries of one world share their initial conditions (ValueError if not)."""
    _check_same_runs(summaries)
    out, seen = [], set()
    for s in summaries:
        kept = {}
        for label, entry in s["controllers"].items():
            key = (s["world"]["name"], label, (entry.get("checkpoint") or {}).get("sha256"))
            if key not in seen:  # the same law (or checkpoint) on the same runs: listed once
                seen.add(key)
                kept[label] = entry
        out.append({**s, "controllers": kept})
    return out


def merged_success_rates(summaries: list[dict]) -> dict[str, dict[str, dict]]:
    """world -> controller label -> its ``success_rate`` (per kind of level), merged over summaries."""
    worlds: dict[str, dict] = {}
    for s in _distinct(summaries):
        worlds.setdefault(s["world"]["name"], {}).update(
            {label: entry["success_rate"] for label, entry in s["controllers"].items()}
        )
    return worlds


def _check_same_runs(summaries: list[dict]) -> None:
    first: dict[str, dict] = {}
    for s in summaries:
        world = s["world"]["name"]
        if world not in first:
            first[world] = s
            continue
        for key in _SAME:
            if _setting(s, key) != _setting(first[world], key):
                raise ValueError(
                    f"two summaries of world {world!r} differ in {key!r}: their runs did not start from "
                    "the same initial conditions; evaluate them with the same config (and seed)"
                )


def markdown_table(summaries: list[dict], threshold: float = 0.5) -> str:
    """The Markdown table of ``summaries`` (see the module docstring); raises ValueError when two
    summaries of one world were not run on the same initial conditions."""
    header = (
        "| world | controller | success (all levels) | rotation basin | translation basin | joint basin "
        "| median final rotation error | median final translation error | median settling time |\n"
        "|---|---|---|---|---|---|---|---|---|"
    )
    lines = [header]
    for s in _distinct(summaries):
        for r in rows(s, threshold):
            lines.append(
                f"| {r['world']} | {r['controller']} | {r['success']} "
                f"| {_cell(r['rotation_basin_deg'], '{:g}°')} "
                f"| {_cell(r['translation_basin_m'], '{:g} m')} | {_cell(r['joint_basin'])} "
                f"| {_cell(r['median_final_rot_err_deg'], '{:.2f}°')} "
                f"| {_cell(_cm(r['median_final_trans_err_m']), '{:.1f} cm')} "
                f"| {_cell(r['median_settling_time_s'], '{:.1f} s')} |"
            )
    return "\n".join(lines)
