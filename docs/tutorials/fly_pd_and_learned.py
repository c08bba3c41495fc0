"""Tutorial 1: fly the known-geometry PD law and a learned law from the same starts, and plot them.

    python docs/tutorials/fly_pd_and_learned.py --checkpoint runs/forest/checkpoint.safetensors
    python docs/tutorials/fly_pd_and_learned.py                  # bootstraps a small law first (minutes)
    python docs/tutorials/fly_pd_and_learned.py --tiny           # seconds: the smoke settings (CI)

Writes OUT/errors.png (the median rotation and translation error of each law against time, with the
range over the bodies) and prints each law's final errors. Both laws fly the same bodies from the same
initial poses, at the same distance from the goal. The laws keep their own gains here; the evaluation
program (``hebbvision-eval``) also matches them at the goal before it compares. With --tiny the learned
law has seen 64 episodes and does not fly well: the main job's checkpoint (``--checkpoint``) does.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no window
import matplotlib.pyplot as plt

from hebbvision import load_config, load_controller, train
from hebbvision.control import law_from_config
from hebbvision.evaluation import Level, closed_loop, initial_poses
from hebbvision.sim.simulator import Simulator


def options() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", help="a learned law; default: bootstrap one first")
    parser.add_argument("--tiny", action="store_true", help="the smoke settings: seconds, not minutes")
    parser.add_argument("--out", default="runs/tutorial-fly", help="where the figure (and training) go")
    return parser.parse_args()


def main() -> None:
    args = options()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # the shipped configs by name; any key overridden as on the command line
    tiny = ["--sim.batch_size", "8"]
    small = ["--bootstrap.episodes", "2048", "--bootstrap.force_episodes", "2048", "--optics.subrays", "1"]
    cfg = load_config("smoke" if args.tiny else "forest", tiny if args.tiny else small)
    checkpoint = args.checkpoint
    if checkpoint is None:  # Algorithm 1: random torques and forces, Hebbian sums, no eye geometry
        summary = train(cfg, out / "train", progress=False, overwrite=True)
        checkpoint = out / "train" / "checkpoint.safetensors"
        print(f"bootstrapped {summary['episodes']} episodes in {summary['seconds']:.0f} s")
    level = Level("joint", rot_deg=10.0, trans_m=0.3)  # 10 degrees and 30 cm off the goal
    duration = 2.0 if args.tiny else 15.0
    with Simulator(cfg) as sim:
        goal = sim.goal()  # the goal image, at the world's goal pose
        laws = {
            "PD (known geometry)": law_from_config(cfg, sim.eye, "pd"),
            "learned (Hebbian)": load_controller(checkpoint, eye=sim.eye),
        }
        rotation, position = initial_poses(sim, goal, level, cfg.sim.batch_size, cfg.run.seed)
        flights = {
            name: closed_loop(sim, law, rotation, position, duration, goal=goal) for name, law in laws.items()
        }

    figure, axes = plt.subplots(1, 2, figsize=(10, 3.5), constrained_layout=True)
    for name, flight in flights.items():
        for axis, errors, unit in ((axes[0], flight.rot_err_deg, "deg"), (axes[1], flight.trans_err_m, "m")):
            line = axis.plot(flight.t, errors.median(dim=1).values, label=name)[0]
            axis.fill_between(
                flight.t,
                errors.min(dim=1).values,
                errors.max(dim=1).values,
                color=line.get_color(),
                alpha=0.15,
            )
            axis.set_xlabel("time (s)")
            axis.set_ylabel(f"error to the goal ({unit})")
        print(
            f"{name}: final rotation error {flight.rot_err_deg[-1].median():.2f} deg, "
            f"translation {100 * flight.trans_err_m[-1].median():.1f} cm (median of "
            f"{flight.rot_err_deg.shape[1]} bodies), diverged {int(flight.diverged.sum())}"
        )
    axes[0].set_title("rotation")
    axes[1].set_title("translation")
    axes[0].legend()
    figure.savefig(out / "errors.png", dpi=120)
    print(f"wrote {out / 'errors.png'}")


if __name__ == "__main__":
    main()
