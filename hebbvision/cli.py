"""The ``hebbvision-train`` and ``hebbvision-eval`` programs (also ``./train`` and ``./eval``)."""

from __future__ import annotations

import sys
from pathlib import Path

from .config import ConfigError, parse_args, save_config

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


def train_main(argv: list[str] | None = None) -> int:
    """Bootstrap the control tensors (Algorithm 1) in a simulated world; see README."""
    import json

    from .learning import train

    cfg, options = parse_args(argv, "hebbvision-train", train_main.__doc__, extra=_add_train_options)
    out = Path(options["out"])
    save_config(cfg, out / "config.yaml")
    try:
        summary = train(cfg, out, resume=options["resume"], progress=options["progress"])
    except ConfigError as err:  # a combination of values found impossible once the run is set up
        print(f"hebbvision-train: error: {err}", file=sys.stderr)
        return 2
    if summary:
        print(json.dumps(summary, indent=2))
        print(f"tensorboard --logdir {out / 'tb'}", file=sys.stderr)
    return 130 if summary.get("interrupted") else 0


def _add_eval_options(parser) -> None:
    _add_out(parser)
    parser.add_argument(
        "--checkpoint",
        action="append",
        type=str,
        default=None,
        help="A learned controller (checkpoint.safetensors); repeat for several. Without --config, the first "
        "one's stored config is the base config (overrides still apply).",
    )
    parser.add_argument("--progress", type=bool, default=True, help="Show a progress bar.")


def _option_values(argv: list[str], name: str) -> list[str]:
    """The values of ``--name X`` / ``--name=X`` in argv, in order."""
    values = []
    for i, arg in enumerate(argv):
        if arg == name and i + 1 < len(argv):
            values.append(argv[i + 1])
        elif arg.startswith(name + "="):
            values.append(arg.split("=", 1)[1])
    return values


def _checkpoint_base(argv: list[str], tmpdir: str) -> list[str]:
    """With --checkpoint and no --config: argv with the first checkpoint's stored config as --config."""
    from .checkpoint import load_checkpoint

    checkpoints = _option_values(argv, "--checkpoint")
    if not checkpoints or _option_values(argv, "--config") or "-h" in argv or "--help" in argv:
        return argv
    _, meta = load_checkpoint(checkpoints[0])
    path = Path(tmpdir) / "checkpoint_config.yaml"
    path.write_text(meta["config"])
    return ["--config", str(path), *argv]


def eval_main(argv: list[str] | None = None) -> int:
    """Evaluate controllers: convergent example and Monte Carlo region of attraction; see README."""
    import json
    import tempfile

    from .checkpoint import CheckpointError
    from .evaluation import EvalSetupError, evaluate
    from .scenes import WorldLoadError

    argv = list(sys.argv[1:] if argv is None else argv)
    prog = "hebbvision-eval"
    with tempfile.TemporaryDirectory() as tmpdir:
        try:
            argv = _checkpoint_base(argv, tmpdir)
        except CheckpointError as err:
            print(f"{prog}: error: {err}", file=sys.stderr)
            return 2
        cfg, options = parse_args(argv, prog, eval_main.__doc__, extra=_add_eval_options)
    out = Path(options["out"])
    try:
        summary = evaluate(cfg, out, options["checkpoint"] or (), progress=options["progress"])
    except (CheckpointError, EvalSetupError, WorldLoadError) as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\n{prog}: interrupted; no summary written", file=sys.stderr)
        return 130
    if summary:
        brief = {
            label: {
                "overall_success_rate": c["overall_success_rate"],
                "median_final_rot_err_deg": c["median_final_rot_err_deg"],
                "median_final_trans_err_m": c["median_final_trans_err_m"],
                "median_settling_time_s": c["median_settling_time_s"],
            }
            for label, c in summary["controllers"].items()
        }
        print(json.dumps(brief, indent=2))
        print(f"summary: {out / 'summary.json'}  figures: {out / 'figures'}")
        print(f"tensorboard --logdir {out / 'tb'}", file=sys.stderr)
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
