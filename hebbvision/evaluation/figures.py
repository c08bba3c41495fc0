"""The eval program's figures (PNG and TensorBoard): the convergent example and the region of attraction.

``convergent_figure``: the paper's Fig. 3c,d / h,i: rotation and translation error and angular and linear
speed against time, one line per controller, all from the same initial pose.
``roa_figure``: Fig. 3e / j: success rate against the initial error level with Wilson 95 % intervals, one
line per controller, for rotation, translation and joint levels.
``certificate_figure``: each controller's closed-loop eigenvalues at the goal in the complex plane, and the
mean restoring gains of its linearization (stiffness s^-2, damping s^-1) per block.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # headless: figures go to files and TensorBoard, never to a window
import matplotlib.pyplot as plt
import numpy as np

from .roa import KINDS

__all__ = ["certificate_figure", "convergent_figure", "in_figure_order", "roa_figure"]

_XLABEL = {
    "rotation": "initial rotation error (deg)",
    "translation": "initial translation error (m)",
    "joint": "initial error (deg, m)",
}


def _positive(values: np.ndarray) -> np.ndarray:
    """Log axes cannot show exact zeros (a body at the goal): floor them just below the scale."""
    return np.maximum(values, 1e-4)


def convergent_figure(examples: dict[str, dict], rot_deg: float, trans_m: float, title: str = ""):
    """``examples``: label -> {"t": (T,), "rot_err_deg": (T,), "trans_err_m": (T,), "omega": (T, 3),
    "v": (T, 3)} (numpy) -> a 2 x 2 matplotlib Figure; dashed lines mark the success thresholds."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for label, ex in examples.items():
        t = ex["t"]
        axes[0, 0].plot(t, _positive(ex["rot_err_deg"]), label=label)
        axes[0, 1].plot(t, _positive(ex["trans_err_m"]), label=label)
        axes[1, 0].plot(t, np.degrees(np.linalg.norm(ex["omega"], axis=-1)), label=label)
        axes[1, 1].plot(t, np.linalg.norm(ex["v"], axis=-1), label=label)
    for ax, limit in ((axes[0, 0], rot_deg), (axes[0, 1], trans_m)):
        ax.axhline(limit, color="k", ls="--", lw=0.8, label="success threshold")
        ax.set_yscale("log")
    axes[0, 0].set_ylabel("rotation error (deg, geodesic)")
    axes[0, 1].set_ylabel("translation error (m)")
    axes[1, 0].set_ylabel("angular speed |ω| (deg/s)")
    axes[1, 1].set_ylabel("linear speed |v| (m/s)")
    for ax in axes[1]:
        ax.set_xlabel("time (s)")
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(title or "convergent example")
    fig.tight_layout()
    return fig


def roa_figure(stats: dict[str, dict], title: str = ""):
    """``stats``: label -> {kind: [level entries with "level", "success_rate", "ci_low", "ci_high"]}
    -> a matplotlib Figure with one panel per kind that has levels."""
    kinds = [k for k in KINDS if any(s.get(k) for s in stats.values())]
    fig, axes = plt.subplots(1, len(kinds), figsize=(5 * len(kinds), 4), squeeze=False)
    for ax, kind in zip(axes[0], kinds):
        for i, (label, per_kind) in enumerate(stats.items()):
            entries = per_kind.get(kind) or []
            if not entries:
                continue
            x = np.arange(len(entries)) if kind == "joint" else np.array([e["level"] for e in entries])
            # controllers side by side within a level, so their error bars do not hide each other
            span = 0.2 if kind == "joint" else 0.03 * (np.ptp(x) if len(x) > 1 else abs(float(x[0])) or 1.0)
            x = x + (i - (len(stats) - 1) / 2) * span / max(1, len(stats) - 1)
            rate = np.array([e["success_rate"] for e in entries])
            bounds = [[r - e["ci_low"], e["ci_high"] - r] for r, e in zip(rate, entries)]
            yerr = np.maximum(np.array(bounds).T, 0.0)  # rounding can put a bound a hair past the rate
            ax.errorbar(x, rate, yerr=yerr, marker="o", capsize=3, label=label)
        if kind == "joint":
            some = next(s[kind] for s in stats.values() if s.get(kind))
            ax.set_xticks(range(len(some)), [f"{e['level'][0]:g}°\n{e['level'][1]:g} m" for e in some])
        ax.set_xlabel(_XLABEL[kind])
        ax.set_ylabel("success rate (Wilson 95 % CI)")
        ax.set_ylim(-0.05, 1.05)
        ax.set_title(kind)
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(title or "region of attraction")
    fig.tight_layout()
    return fig


_FIGURE_ORDER = {"hebbian": 0, "backprop": 1, "pd": 2, "photometric": 3, "none": 5}


def in_figure_order(stats: dict) -> dict:
    """``stats`` (controller label -> anything) in one order for every figure, hence one colour per
    controller across worlds: learned laws first, then the known-geometry laws, no control last."""
    return dict(sorted(stats.items(), key=lambda item: _FIGURE_ORDER.get(item[0].split("-")[0], 4)))


_GAIN_BLOCKS = ("stiffness_rot", "damping_rot", "stiffness_trans", "damping_trans")


def certificate_figure(certificates: dict[str, dict], title: str = ""):
    """``certificates``: label -> summary.json's ``certificate`` (eigenvalues_real / _imag, mean_gains)
    -> a 1 x 2 Figure: eigenvalues (stable where Re < 0) and the mean gain of each block."""
    fig, (ax_eig, ax_gain) = plt.subplots(1, 2, figsize=(12, 4.5))
    labels = list(certificates)
    width = 0.8 / max(1, len(labels))
    for i, (label, cert) in enumerate(certificates.items()):
        ax_eig.scatter(cert["eigenvalues_real"], cert["eigenvalues_imag"], label=label, s=25, alpha=0.8)
        gains = [cert["mean_gains"].get(block, np.nan) for block in _GAIN_BLOCKS]
        ax_gain.bar(
            np.arange(len(_GAIN_BLOCKS)) + (i - (len(labels) - 1) / 2) * width, gains, width, label=label
        )
    ax_eig.axvline(0, color="k", lw=0.8)
    ax_eig.set_xlabel("Re λ (1/s)")
    ax_eig.set_ylabel("Im λ (1/s)")
    ax_eig.set_title("closed-loop eigenvalues (stable: all Re λ < 0)")
    ax_eig.grid(True, alpha=0.3)
    ax_eig.legend(fontsize=8)
    ax_gain.set_xticks(range(len(_GAIN_BLOCKS)), [b.replace("_", "\n") for b in _GAIN_BLOCKS])
    ax_gain.axhline(0, color="k", lw=0.8)
    ax_gain.set_ylabel("mean restoring gain (trace / 3): s^-2 stiffness, s^-1 damping")
    ax_gain.set_title("linearized law per unit inertia and mass")
    ax_gain.grid(True, axis="y", alpha=0.3)
    fig.suptitle(title or "stability certificate")
    fig.tight_layout()
    return fig
