"""The contrast-report program (``hebbvision-contrast``): observability at a world's goal as one JSON
line (the contrast matrix's smallest eigenvalues, Condition 3's alpha range, the Hessian check)."""

from __future__ import annotations

import dataclasses
import json

from ..control import contrast_report
from ..sim.simulator import Simulator
from .options import parse_program

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Print the ContrastReport at the world's default goal as one JSON line (float64 simulation)."""
    cfg, _ = parse_program(argv, "hebbvision-contrast", main.__doc__)
    cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, dtype="float64"))
    with Simulator(cfg) as sim:
        goal = sim.goal()
        report = contrast_report(sim.renderer, goal.rotation, goal.position)
    line = {"world": cfg.world.name, "eye": cfg.eye.name, "subrays": cfg.optics.subrays, **report.as_dict()}
    print(json.dumps(line))
    return 0
