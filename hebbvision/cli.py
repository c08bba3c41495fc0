"""The ``hebbvision-train`` and ``hebbvision-eval`` programs (also ``./train`` and ``./eval``)."""

from __future__ import annotations

import sys
from pathlib import Path

from .config import parse_args, save_config

__all__ = ["eval_main", "train_main", "view_main"]


def _add_out(parser) -> None:
    parser.add_argument("--out", type=str, default="runs/latest", help="Run directory (created).")


def _add_train_options(parser) -> None:
    _add_out(parser)
    parser.add_argument(
        "--resume",
        type=str,
        default=None,
        help="Continue from this checkpoint.safetensors (its running sums continue exactly).",
    )
    parser.add_argument("--progress", type=bool, default=True, help="Show a progress bar.")


def _prepare(argv, prog: str, description: str):
    cfg, options = parse_args(argv, prog, description, extra=_add_out)
    out = Path(options["out"])
    save_config(cfg, out / "config.yaml")
    return cfg, out


def train_main(argv: list[str] | None = None) -> int:
    """Bootstrap the control tensors (Algorithm 1) in a simulated world; see README."""
    import json

    from .learning import train

    cfg, options = parse_args(argv, "hebbvision-train", train_main.__doc__, extra=_add_train_options)
    out = Path(options["out"])
    save_config(cfg, out / "config.yaml")
    summary = train(cfg, out, resume=options["resume"], progress=options["progress"])
    if summary:
        print(json.dumps(summary, indent=2))
        print(f"tensorboard --logdir {out / 'tb'}", file=sys.stderr)
    return 130 if summary.get("interrupted") else 0


def eval_main(argv: list[str] | None = None) -> int:
    """Evaluate controllers: convergence runs and Monte Carlo region of attraction; see README."""
    _cfg, out = _prepare(argv, "hebbvision-eval", eval_main.__doc__)
    print(f"hebbvision-eval: resolved config written to {out / 'config.yaml'}.")
    print(
        "Not built yet: evaluation needs the simulator and controllers (issues 3-7). Nothing was evaluated.",
        file=sys.stderr,
    )
    return 0


def _add_view_options(parser) -> None:
    _add_out(parser)
    parser.add_argument(
        "--position",
        type=list[float] | None,
        default=None,
        help="World position [x, y, z] in m (default: the world's goal).",
    )
    parser.add_argument(
        "--rpy_deg",
        type=list[float],
        default=[0.0, 0.0, 0.0],
        help="Attitude as roll, pitch, yaw in degrees (body +X front, +Y left, +Z up).",
    )


def view_main(argv: list[str] | None = None) -> int:
    """Picture what the eye sees: luminance and nearness on cylindrical and Mollweide maps (PNG)."""
    import math

    import torch

    from .geometry import so3_exp
    from .plotting import save_eye_image
    from .simulator import Simulator

    cfg, options = parse_args(argv, "hebbvision-view", view_main.__doc__, extra=_add_view_options)
    out = Path(options["out"])
    save_config(cfg, out / "config.yaml")
    roll, pitch, yaw = (math.radians(a) for a in options["rpy_deg"])
    axes = torch.eye(3, dtype=torch.float64)
    rotation = so3_exp(yaw * axes[2]) @ so3_exp(pitch * axes[1]) @ so3_exp(roll * axes[0])
    with Simulator(cfg) as sim:
        goal = sim.goal(rotation.to(sim.dtype), options["position"])
        near_max = float(goal.mu.max()) or 1.0
        written = []
        for projection in ("cylindrical", "mollweide"):
            title = f"{sim.world.name}: {sim.eye.name} ({sim.eye.n} ommatidia)"
            written.append(
                save_eye_image(
                    sim.eye,
                    goal.y,
                    out / f"luminance_{projection}.png",
                    projection,
                    title=f"{title}, luminance",
                )
            )
            written.append(
                save_eye_image(
                    sim.eye,
                    goal.mu,
                    out / f"nearness_{projection}.png",
                    projection,
                    title=f"{title}, nearness",
                    cmap="viridis",
                    vmax=near_max,
                    colorbar_label="nearness (1/m)",
                )
            )
    for path in written:
        print(path)
    return 0
