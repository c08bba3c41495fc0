"""The fly program (``hebbvision-fly``): the eval's convergent example, flown by each controller and
written as animations, without the Monte Carlo runs; and the animation step the eval program shares.

    hebbvision-fly --config configs/forest.yaml --eval.controllers "[pd, photometric]" --out runs/fly
    hebbvision-fly --checkpoint runs/forest/checkpoint.safetensors --config configs/forest.yaml --out runs/fly

Every controller of ``eval.controllers`` (``checkpoint`` = each ``--checkpoint``) starts from the eval's
example initial condition (``eval.example_rot_deg``, ``eval.example_trans_m``, seeded by ``run.seed``:
the eval's own pose) and flies ``eval.duration`` s at ``eval.subrays``; ``animation.*`` says how the
videos look. DIR gets LABEL.mp4 per controller, side_by_side.mp4, config.yaml and run.json; a directory
that holds another run is refused unless --overwrite (then its earlier videos are replaced).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from ..animation import FlightAnimator, FlightRecorder, frame_schedule
from ..config import with_subrays
from ..evaluation import Level, build_controllers, check_goal, closed_loop, initial_poses
from ..eye.faults import eye_from_config
from ..runs.rundir import RunDir
from ..scenes import world_from_config
from ..sim.simulator import Simulator
from .options import parse_program

__all__ = ["FlyOptions", "main", "write_animations"]

PROG = "hebbvision-fly"
VIDEO_SUFFIXES = (".mp4", ".gif")
"""What --overwrite replaces besides config.yaml and run.json: the earlier run's videos, whatever their
controllers' labels were."""


@dataclass
class FlyOptions:
    """Options of hebbvision-fly besides the config."""

    out: str | None = None
    """Output directory: LABEL.mp4 (or .gif) per controller, side_by_side.mp4, config.yaml, run.json.
    Default: a fresh runs/fly-N; a directory that holds another run is refused unless --overwrite."""
    overwrite: bool = False
    """Replace the earlier flight videos in --out."""
    progress: bool = True
    """Show a progress bar."""
    checkpoint: list[str] | None = field(
        default=None,
        metadata={"append": "A learned controller (checkpoint.safetensors); repeat for several."},
    )
    """Repeatable (``append``): one learned controller per ``--checkpoint``."""


def write_animations(directory: Path, cfg, world, eye, goal, flights: dict, writer=None) -> dict[str, Path]:
    """The flights' videos into ``directory`` (created) and, with a TensorBoard ``writer``, its GIFs;
    -> name -> path. The chase camera renders on one core: ~100 small frames per controller cost less
    than starting render workers."""
    directory.mkdir(parents=True, exist_ok=True)
    backend = "embree" if cfg.render.backend == "embree-mp" else cfg.render.backend
    with FlightAnimator(world, eye, goal, cfg.animation, backend) as animator:
        return animator.write(directory, flights, writer)


def main(argv: list[str] | None = None) -> int:
    """Fly the eval's convergent example with every controller and write its flight animations."""
    argv = list(sys.argv[1:] if argv is None else argv)
    cfg, options = parse_program(argv, PROG, main.__doc__, FlyOptions)
    ev = cfg.eval
    eye = eye_from_config(cfg.eye)
    controllers = build_controllers(cfg, eye, options.checkpoint or [])
    world = world_from_config(cfg.world, ev.goal_position)
    flights = {}
    claim = RunDir.claim(options.out, PROG, _outputs(options.out), overwrite=options.overwrite)
    with (
        claim as run,
        Simulator(with_subrays(cfg, ev.subrays, ev.subray_pattern), world=world, eye=eye) as sim,
    ):
        goal = sim.goal()
        check_goal(sim, goal)
        example = Level("example", ev.example_rot_deg, ev.example_trans_m)
        r, p = initial_poses(sim, goal, example, 1, cfg.run.seed)  # the eval's example (runs.plan_runs)
        run.start(cfg)
        stride, count = frame_schedule(cfg.animation, sim.dt, ev.duration)
        steps = max(1, round(ev.duration / sim.dt))
        with tqdm(total=steps * len(controllers), unit="step", disable=not options.progress) as bar:
            for e in controllers:
                recorder = FlightRecorder(stride, count)
                closed_loop(
                    sim,
                    e.module,
                    r,
                    p,
                    ev.duration,
                    record=False,
                    goal=goal,
                    on_step=lambda: bar.update(1),
                    observe=recorder,
                )
                flights[e.label] = recorder.record(sim.dt)
        for path in write_animations(run.path, cfg, world, eye, goal, flights).values():
            print(path)
    return 0


def _outputs(out: str | None) -> tuple[str, ...]:
    """The names an earlier fly run left in ``out`` (its videos, config.yaml, run.json)."""
    found = sorted(p.name for p in Path(out).glob("*") if p.suffix in VIDEO_SUFFIXES) if out else []
    return ("config.yaml", "run.json", *found)
