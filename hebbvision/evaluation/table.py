"""The results tables of one or more evaluations, as Markdown (the library part of ``hebbvision-table``).

    hebbvision-table runs/forest/eval/summary.json runs/house/eval/summary.json [--figures DIR]

``markdown_table``: one row per world and controller: its overall success rate, the extent of its region
of attraction in rotation, in translation and jointly (the largest level up to which *every* level
succeeds in at least ``threshold`` of the trials: a basin radius that a lucky far level cannot inflate),
the medians of the settled errors over all runs, McNemar's exact p against the reference law (``pd``) on
the same runs, and the stability certificate (largest real part of the closed-loop eigenvalues at the
goal). ``level_table``: the success rate of every controller at every level with its Wilson interval and
the paired p-value of each learned law against the reference.

Several summaries of the same world are merged into one block (e.g. the main job's evaluation and a later
one of a backprop checkpoint); they are only comparable on the same initial conditions, so summaries whose
``eval`` settings or seed differ within a world are refused, and a controller (or checkpoint) already
listed for a world is not repeated. Paired tests across merged summaries use the per-run successes every
summary stores (``runs.success``: one character per run, in the common run order).
"""

from __future__ import annotations

import torch

from .stats import mcnemar_exact

__all__ = ["REFERENCE", "basin_extent", "level_table", "markdown_table", "merged_success_rates", "rows"]

REFERENCE = "pd"
"""The law every other one is tested against (the known-geometry PD law, eq. 8)."""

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


def _bits(entry: dict) -> torch.Tensor | None:
    """A controller's per-run successes (N,) bool, or None for a summary without them."""
    bits = (entry.get("runs") or {}).get("success")
    return None if bits is None else torch.tensor([c == "1" for c in bits], dtype=torch.bool)


def _p_value(controllers: dict, label: str, mask=None) -> float | None:
    """McNemar's exact p of ``label`` against the reference law on the same runs (``mask``: a subset)."""
    if label == REFERENCE or REFERENCE not in controllers:
        return None
    a, b = _bits(controllers[label]), _bits(controllers[REFERENCE])
    if a is None or b is None or a.shape != b.shape:
        return None
    if mask is not None:
        a, b = a[mask], b[mask]
    return mcnemar_exact(a, b)["p_value"]


def rows(summary: dict, threshold: float = 0.5) -> list[dict]:
    """One dict per controller of a summary: world, controller, success, basins, medians, p, certificate."""
    out = []
    controllers = summary["controllers"]
    roa = _roa_mask(summary)
    for label, entry in controllers.items():
        rate = entry["success_rate"]
        cert = entry.get("certificate") or {}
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
                "p_vs_reference": _p_value(controllers, label, roa),
                "max_real_eigenvalue": cert.get("max_real_eigenvalue"),
                "stable": cert.get("stable"),
            }
        )
    return out


def _roa_mask(summary: dict):
    """(N,) bool: the runs of the region of attraction (run 0 is the convergent example)."""
    index = (summary.get("runs") or {}).get("level_index")
    return None if index is None else torch.tensor(index) >= 0


def _cell(value, fmt: str = "{}") -> str:
    if value is None:
        return "–"
    if isinstance(value, list):
        return " + ".join(f"{v:g}" for v in value)
    return fmt.format(value)


def _cm(metres):
    return None if metres is None else 100 * metres


def _p(value) -> str:
    if value is None:
        return "–"
    return "< 0.001" if value < 0.001 else f"{value:.3f}"


def _certificate(row: dict) -> str:
    value = row["max_real_eigenvalue"]
    if value is None:
        return "–"
    verdict = "stable" if row["stable"] else ("marginal" if abs(value) < 1e-9 else "UNSTABLE")
    return f"{verdict} ({value:.3g})"


def _distinct(summaries: list[dict]) -> list[dict]:
    """The summaries with each controller (law or checkpoint) kept once per world, after checking that
    the summaries of one world share their initial conditions (ValueError if not); the controllers of
    one world's later summaries are added to its first (so paired tests span them)."""
    _check_same_runs(summaries)
    worlds: dict[str, dict] = {}
    seen = set()
    for s in summaries:
        world = s["world"]["name"]
        merged = worlds.setdefault(world, {**s, "controllers": {}})
        for label, entry in s["controllers"].items():
            key = (world, label, (entry.get("checkpoint") or {}).get("sha256"))
            if key in seen:  # the same law (or checkpoint) on the same runs: listed once
                continue
            seen.add(key)
            name = label
            if name in merged["controllers"]:  # another checkpoint of the same kind
                name = next(
                    f"{label}-{i}" for i in range(2, 10_000) if f"{label}-{i}" not in merged["controllers"]
                )
            merged["controllers"][name] = entry
    return list(worlds.values())


def merged_success_rates(summaries: list[dict]) -> dict[str, dict[str, dict]]:
    """world -> controller label -> its ``success_rate`` (per kind of level), merged over summaries."""
    return {
        s["world"]["name"]: {label: entry["success_rate"] for label, entry in s["controllers"].items()}
        for s in _distinct(summaries)
    }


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
    """The overview table of ``summaries`` (see the module docstring); raises ValueError when two
    summaries of one world were not run on the same initial conditions."""
    header = (
        "| world | controller | success (all levels) | rotation basin | translation basin | joint basin "
        "| median final rotation error (all runs) | median final translation error (all runs) "
        f"| McNemar p vs {REFERENCE} | certificate (max Re λ, 1/s) |\n"
        "|---|---|---|---|---|---|---|---|---|---|"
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
                f"| {_p(r['p_vs_reference'])} | {_certificate(r)} |"
            )
    return "\n".join(lines)


def level_table(summaries: list[dict]) -> str:
    """Success rate [Wilson 95 %] of every controller at every level, and McNemar's exact p of each
    controller against the reference law at that level (same runs)."""
    blocks = []
    for s in _distinct(summaries):
        controllers = s["controllers"]
        labels = list(controllers)
        others = [label for label in labels if label != REFERENCE and REFERENCE in controllers]
        header = (
            "| world | level | " + " | ".join(labels) + "".join(f" | p: {o} vs {REFERENCE}" for o in others)
        )
        lines = [header + " |", "|" + "---|" * (2 + len(labels) + len(others))]
        index = (s.get("runs") or {}).get("level_index")
        first = controllers[labels[0]]["success_rate"]
        number = 0
        for kind in ("rotation", "translation", "joint"):
            for i, level in enumerate(first.get(kind, [])):
                cells = []
                for label in labels:
                    e = controllers[label]["success_rate"][kind][i]
                    cells.append(f"{e['success_rate']:.2f} [{e['ci_low']:.2f}, {e['ci_high']:.2f}]")
                mask = None if index is None else torch.tensor(index) == number
                ps = [_p(_p_value(controllers, o, mask)) if mask is not None else "–" for o in others]
                name = f"{kind} {_cell(level['level'], '{:g}')}"
                lines.append(f"| {s['world']['name']} | {name} | " + " | ".join(cells + ps) + " |")
                number += 1
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)
