"""The eye-fault and lighting experiment's tables and figure (the library part of ``hebbvision-fault-table``).

Each evaluation of the experiment (``reproduce/faults.sh``) is one *arm*: one true eye (no faults, or one
fault kind at one level) under one lighting, every controller on the same initial conditions. Arms are
compared run by run: a controller's successes on a faulty eye against its own on the perfect eye (the
same initial conditions, so McNemar's exact test on the paired runs), and, within an arm, every law
against the bootstrapped one. A law built from the true map (``pd@true``) is compared with the same law
on the perfect eye, where the nominal and the true map are one.
"""

from __future__ import annotations

from dataclasses import dataclass

import matplotlib.pyplot as plt
import numpy as np
import torch
from matplotlib.figure import Figure

from .stats import mcnemar_exact, wilson_interval
from .table import _p  # one p-value format across the tables

__all__ = ["Arm", "arms_from_summaries", "fault_figure", "fault_rows", "fault_table", "lighting_table"]

LEARNED = "hebbian"
"""The bootstrapped law's label in every arm (the first checkpoint)."""

_LIGHTING_LAWS = ("hebbian", "pd", "photometric")
"""The laws of the lighting table (the perfect eye's evaluation also holds the paper-scale checkpoint)."""

_FREE = (
    "controllers",
    "light_gain",
    "light_offset",
    "light_ramp",
    "sky_luminance",
    "known_geometry_eye",
    "allow_other_faults",
)
"""eval settings an arm may change without changing the initial conditions or the success test."""


@dataclass(frozen=True)
class Arm:
    """One evaluation of the experiment: its fault (kind "none" for the perfect eye) and its lighting."""

    name: str
    summary: dict
    fault: str
    level: float
    gain: float
    adaptation: str

    @property
    def controllers(self) -> dict:
        return self.summary["controllers"]

    def bits(self, label: str) -> torch.Tensor:
        """(N,) bool: the label's success in every run of the region of attraction (the example left out)."""
        bits = torch.tensor([c == "1" for c in self.controllers[label]["runs"]["success"]])
        return bits[torch.tensor(self.summary["runs"]["level_index"]) >= 0]


def _arm(name: str, summary: dict) -> Arm:
    faults = summary["eye"].get("faults") or []
    if len(faults) > 1:
        raise ValueError(f"{name}: {len(faults)} faults; an arm of this experiment has one at most")
    kind, level = (faults[0][0], float(faults[0][1])) if faults else ("none", 0.0)
    light = summary.get("lighting") or {}
    return Arm(name, summary, kind, level, float(light.get("gain", 1.0)), light.get("adaptation", "none"))


def _comparable(summary: dict) -> dict:
    cfg = summary["config"]
    ev = {k: v for k, v in cfg["eval"].items() if k not in _FREE}
    return {
        "eval": ev,
        "seed": cfg["run"]["seed"],
        "world": cfg["world"],
        "dynamics": cfg["dynamics"],
        "runs": summary["runs"]["level_index"],
    }


def arms_from_summaries(named: dict[str, dict]) -> list[Arm]:
    """name -> summary.json -> the arms; ValueError unless all share the initial conditions and criteria."""
    arms = [_arm(name, s) for name, s in named.items()]
    if not arms:
        raise ValueError("no evaluations given")
    first = _comparable(arms[0].summary)
    for arm in arms[1:]:
        if _comparable(arm.summary) != first:
            raise ValueError(
                f"{arm.name} and {arms[0].name} differ in their eval settings, seed, world or dynamics: "
                "their runs do not share initial conditions and cannot be compared run by run"
            )
    return arms


def _perfect(arms: list[Arm], adaptation: str = "none") -> Arm:
    for arm in arms:
        if arm.fault == "none" and arm.gain == 1.0 and arm.adaptation == adaptation:
            return arm
    raise ValueError(f"no evaluation of the perfect eye in its own light (adaptation {adaptation})")


def _reference_label(label: str) -> str:
    """The label whose perfect-eye success a law is compared with: pd@true -> pd (one map there)."""
    return label.split("@", 1)[0]


def _cell(arm: Arm, label: str, reference: Arm | None) -> dict:
    entry = arm.controllers[label]
    ok = arm.bits(label)
    low, high = wilson_interval(int(ok.sum()), len(ok))
    out = {
        "success": float(ok.float().mean()),
        "successes": int(ok.sum()),
        "trials": len(ok),
        "ci": (low, high),
        "rot": entry["median_final_rot_err_deg"],
        "trans": entry["median_final_trans_err_m"],
    }
    ref = _reference_label(label)
    if reference is not None and ref in reference.controllers:
        base = reference.bits(ref)
        test = mcnemar_exact(ok, base)
        out |= {"delta": out["success"] - float(base.float().mean()), "p_vs_perfect": test["p_value"]}
    if label != LEARNED and LEARNED in arm.controllers:
        out["p_vs_learned"] = mcnemar_exact(ok, arm.bits(LEARNED))["p_value"]
    return out


def fault_rows(arms: list[Arm]) -> list[dict]:
    """One dict per (fault arm, controller) in the world's own light: success, its Wilson interval, the
    medians, the change from the same law on the perfect eye with its paired p, and p against the
    bootstrapped law in the same arm."""
    perfect = _perfect(arms)
    out = []
    own_light = [a for a in arms if a.gain == 1.0 and a.adaptation == "none"]
    for arm in sorted(own_light, key=lambda a: (a.fault != "none", a.fault, a.level)):
        for label in arm.controllers:
            if label == "none":
                continue
            out.append(
                {
                    "fault": arm.fault,
                    "level": arm.level,
                    "controller": label,
                    **_cell(arm, label, perfect if arm is not perfect else None),
                }
            )
    return out


_UNITS = {
    "none": "",
    "jitter": "°",
    "mirror": "° RMS",
    "dead": "",
    "stuck": "",
    "gain": "",
    "offset": "",
    "acceptance": "",
}


def _level(fault: str, level: float) -> str:
    if fault == "none":
        return "perfect eye"
    if fault in ("dead", "stuck"):
        return f"{fault} {100 * level:g} %"
    return f"{fault} {level:g}{_UNITS.get(fault, '')}"


def _rate(row: dict) -> str:
    return f"{row['success']:.2f} ({row['successes']}/{row['trials']})"


def _delta(row: dict) -> str:
    if "delta" not in row:
        return "–"
    return f"{row['delta']:+.2f} (p {_p(row['p_vs_perfect'])})"


def _errors(row: dict) -> str:
    rot, trans = row["rot"], row["trans"]
    if rot is None or trans is None:
        return "–"
    return f"{rot:.2f}° / {100 * trans:.1f} cm"


def fault_table(arms: list[Arm]) -> str:
    """Markdown: every fault arm's controllers (see ``fault_rows``)."""
    lines = [
        "| true eye | controller | success | change from the perfect eye (paired p) | p vs bootstrapped "
        "| median settled error |",
        "|---|---|---|---|---|---|",
    ]
    for r in fault_rows(arms):
        learned = _p(r["p_vs_learned"]) if "p_vs_learned" in r else "–"
        lines.append(
            f"| {_level(r['fault'], r['level'])} | {r['controller']} | {_rate(r)} | {_delta(r)} | "
            f"{learned} | {_errors(r)} |"
        )
    return "\n".join(lines)


def lighting_table(arms: list[Arm]) -> str:
    """Markdown: the perfect eye under every lighting gain, without and with adaptation; each law against
    itself in the world's own light with the same adaptation (paired p)."""
    lines = [
        "| adaptation | light gain | controller | success | change from gain 1 (paired p) "
        "| p vs bootstrapped | median settled error |",
        "|---|---|---|---|---|---|---|",
    ]
    lit = sorted((a for a in arms if a.fault == "none"), key=lambda a: (a.adaptation, a.gain))
    for arm in lit:
        try:
            reference = _perfect(arms, arm.adaptation)
        except ValueError:
            reference = None
        for label in arm.controllers:
            if label not in _LIGHTING_LAWS:
                continue
            r = _cell(arm, label, reference if reference is not arm else None)
            learned = _p(r["p_vs_learned"]) if "p_vs_learned" in r else "–"
            cells = [arm.adaptation, f"×{arm.gain:g}", label, _rate(r), _delta(r), learned, _errors(r)]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


_STYLE = {  # label: colour, marker, line (dotted: built from the true map)
    "hebbian": ("C0", "o", "-"),
    "pd": ("C1", "s", "-"),
    "photometric": ("C2", "^", "-"),
    "pd@true": ("C1", "s", ":"),
    "photometric@true": ("C2", "^", ":"),
}
_NAMES = {
    "hebbian": "bootstrapped (Hebbian)",
    "pd": "PD, nominal map",
    "photometric": "photometric, nominal map",
    "pd@true": "PD, true map (calibrated)",
    "photometric@true": "photometric, true map (calibrated)",
}
_AXES = {
    "jitter": "direction jitter σ (deg)",
    "dead": "dead ommatidia (%)",
    "mirror": "mirror warp, RMS displacement (deg)",
}


def fault_figure(arms: list[Arm]) -> Figure:
    """Success against fault level, one panel per fault kind (perfect eye at level 0), every controller
    with its Wilson 95 % interval."""
    rows = fault_rows(arms)
    kinds = sorted({r["fault"] for r in rows} - {"none"})
    fig = plt.figure(figsize=(4.2 * max(1, len(kinds)), 3.6), layout="constrained")  # with an Agg canvas
    axes = fig.subplots(1, max(1, len(kinds)), squeeze=False)[0]
    base = {r["controller"]: r for r in rows if r["fault"] == "none"}
    for ax, kind in zip(axes, kinds):
        mine = [r for r in rows if r["fault"] == kind]
        for label in [k for k in _STYLE if any(r["controller"] == k for r in mine)]:
            points = [(r["level"], r) for r in mine if r["controller"] == label]
            if _reference_label(label) in base:
                points.append((0.0, base[_reference_label(label)]))
            points.sort(key=lambda p: p[0])
            x = np.array([p[0] * (100 if kind in ("dead", "stuck") else 1) for p in points])
            y = np.array([r["success"] for _, r in points])
            err = np.array([[r["success"] - r["ci"][0], r["ci"][1] - r["success"]] for _, r in points]).T
            color, marker, line = _STYLE[label]
            ax.errorbar(
                x,
                y,
                yerr=err,
                color=color,
                marker=marker,
                linestyle=line,
                capsize=3,
                label=_NAMES.get(label, label),
            )
        ax.set_xlabel(_AXES.get(kind, kind))
        ax.set_ylim(-0.03, 1.03)
        ax.set_ylabel("success rate")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower left")
    fig.suptitle("forest: success against eye fault (strict criteria, matched gains, K = 4)", fontsize=10)
    return fig
