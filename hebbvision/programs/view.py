"""The view program (``hebbvision-view``): what the eye sees at one pose, as pictures."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

from ..body.geometry import so3_exp
from ..runs.plotting import save_eye_image
from ..runs.rundir import RunDir
from ..sim.simulator import Simulator
from .options import parse_program

__all__ = ["OUTPUTS", "PROG", "ViewOptions", "main"]

PROG = "hebbvision-view"
PICTURES = tuple(
    f"{kind}_{projection}.png"
    for kind in ("luminance", "nearness")
    for projection in ("cylindrical", "mollweide")
)
OUTPUTS = (*PICTURES, "config.yaml", "run.json")
"""What a view writes in its directory."""


@dataclass
class ViewOptions:
    """Options of hebbvision-view besides the config."""

    out: str | None = None
    """Output directory: luminance and nearness PNGs, config.yaml, run.json. Default: a fresh runs/view-N;
    a directory that holds another run is refused unless --overwrite."""
    overwrite: bool = False
    """Replace the earlier view in --out."""
    position: list[float] | None = None
    """World position [x, y, z] in m (default: the world's goal)."""
    rpy_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    """Attitude as roll, pitch, yaw in degrees (body +X front, +Y left, +Z up)."""


def main(argv: list[str] | None = None) -> int:
    """Picture what the eye sees: luminance and nearness on cylindrical and Mollweide maps (PNG)."""
    cfg, options = parse_program(argv, PROG, main.__doc__, ViewOptions)
    roll, pitch, yaw = (math.radians(a) for a in options.rpy_deg)
    axes = torch.eye(3, dtype=torch.float64)
    rotation = so3_exp(yaw * axes[2]) @ so3_exp(pitch * axes[1]) @ so3_exp(roll * axes[0])
    claim = RunDir.claim(options.out, PROG, OUTPUTS, overwrite=options.overwrite)
    with claim as run, Simulator(cfg) as sim:
        out = run.path
        goal = sim.goal(rotation.to(sim.dtype), options.position)
        run.start(cfg)
        near_max = float(goal.mu.max()) or 1.0
        title = f"{sim.world.name}: {sim.eye.name} ({sim.eye.n} ommatidia)"
        written = []
        for projection in ("cylindrical", "mollweide"):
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
