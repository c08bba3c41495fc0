"""The ``hebbvision-train`` and ``hebbvision-eval`` programs (also ``./train`` and ``./eval``)."""

from __future__ import annotations

import sys
from pathlib import Path

from .config import parse_args, save_config

__all__ = ["eval_main", "train_main"]


def _add_out(parser) -> None:
    parser.add_argument("--out", type=str, default="runs/latest", help="Run directory (created).")


def _add_train_options(parser) -> None:
    _add_out(parser)
    parser.add_argument("--resume", type=str, default=None,
                        help="Continue from this checkpoint.safetensors (its running sums continue exactly).")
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
