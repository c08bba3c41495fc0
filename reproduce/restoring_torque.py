"""The laws' static restoring torque against the rotation from the goal: what holds a large rotation.

    python reproduce/restoring_torque.py --checkpoint runs/forest/checkpoint.safetensors \\
        [--checkpoint runs/backprop/checkpoint.safetensors] [--world forest] [--out runs/restoring]

Every controller of the evaluation (``--controllers``, the checkpoints' learned laws among them) with the
paper-grade evaluation's optics and gains matched at the goal as the eval program matches them. The body
rests at the goal position, turned by theta about each of ``--axes`` random body-frame axes (seeded), its
photoreceptors at the steady state of that view (y_dot = 0: the damping terms are silent); the law's
torque a gives the angular acceleration I^-1 a, whose part -(I^-1 a) . axis turns the body back towards
the goal (rad/s^2; the matched stiffness k_p makes it k_p theta near the goal). Printed: one JSON line
per controller, mean and minimum over the axes at each angle, their ratio to k_p theta, the angle where
the mean peaks and where it first turns negative; written: a figure (``restoring_torque.png``) of the
mean against theta with the range over the axes and the linear k_p theta.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import torch

from hebbvision import load_config
from hebbvision.body.geometry import so3_exp
from hebbvision.config import with_subrays
from hebbvision.evaluation import matching
from hebbvision.evaluation.certificate import probe
from hebbvision.evaluation.controllers import build_controllers, known_geometry_eye
from hebbvision.eye.faults import eye_from_config
from hebbvision.scenes import world_from_config
from hebbvision.sim.simulator import Simulator


def restoring(sim, goal, law, axes: torch.Tensor, angles: list[float]) -> torch.Tensor:
    """(len(angles), A): the restoring angular acceleration -(I^-1 a) . axis (rad/s^2) of ``law``'s
    torque a at the goal position turned by each angle (deg) about each of the (A, 3) unit body axes."""
    inverse = torch.linalg.inv(sim.cfg.dynamics.inertia_matrix().double())
    out = []
    for theta in angles:
        rotation = goal.rotation @ so3_exp(axes * torch.tensor(theta).deg2rad().to(axes))
        position = goal.position.expand(len(axes), 3)
        obs = sim.reset(rotation, position, nearness=True)
        with torch.no_grad():
            a, _b = law(obs.y, torch.zeros_like(obs.y), goal.y, obs.mu)
        out.append(-((a.double().cpu() @ inverse.T) * axes.double().cpu()).sum(-1))
    return torch.stack(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", action="append", default=[])
    parser.add_argument("--world", default="forest")
    parser.add_argument("--controllers", default="[checkpoint, pd, photometric]")
    parser.add_argument("--axes", type=int, default=12)
    parser.add_argument("--max-deg", type=float, default=90.0)
    parser.add_argument("--step-deg", type=float, default=5.0)
    parser.add_argument("--out", type=Path, default=Path("runs/restoring"))
    args = parser.parse_args()
    cfg = load_config(args.world, ["--config", "eval-paper", "--eval.controllers", args.controllers])
    eye = eye_from_config(cfg.eye)
    controllers = build_controllers(cfg, eye, args.checkpoint)
    world = world_from_config(cfg.world, cfg.eval.goal_position)
    sim_cfg = with_subrays(cfg, cfg.eval.subrays, cfg.eval.subray_pattern)
    gen = torch.Generator().manual_seed(cfg.run.seed)
    axes = torch.nn.functional.normalize(torch.randn(args.axes, 3, generator=gen), dim=-1)
    steps = int(args.max_deg / args.step_deg)
    angles = [args.step_deg * (i + 1) for i in range(steps)]
    args.out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 4))
    with Simulator(sim_cfg, world=world, eye=eye) as sim:
        goal = sim.goal()
        views = probe(sim_cfg, world, eye, goal.rotation, goal.position)
        certificates, _ = matching.linearize(sim_cfg, controllers, views, known_geometry_eye(cfg, eye))
        modules, _ = matching.match(controllers, certificates, cfg, cfg.control.k_p, cfg.control.k_d)
        axes = axes.to(sim.device, sim.dtype)
        for label, law in modules.items():
            torque = restoring(sim, goal, law, axes, angles)  # (angles, axes)
            mean, low = torque.mean(1), torque.min(1).values
            linear = cfg.control.k_p * torch.tensor(angles, dtype=torch.float64).deg2rad()
            negative = [t for t, m in zip(angles, mean.tolist(), strict=True) if m <= 0]
            row = {
                "controller": label,
                "angles_deg": angles,
                "mean_restoring_rad_s2": [round(x, 4) for x in mean.tolist()],
                "min_restoring_rad_s2": [round(x, 4) for x in low.tolist()],
                "mean_over_linear": [round(x, 3) for x in (mean / linear).tolist()],
                "peak_deg": angles[int(mean.argmax())],
                "first_non_restoring_deg": negative[0] if negative else None,
            }
            print(json.dumps(row))
            ax.plot(angles, mean, label=label)
            ax.fill_between(angles, low, torque.max(1).values, alpha=0.15)
    top = max(line.get_ydata().max() for line in ax.get_lines())
    ax.plot(angles, cfg.control.k_p * torch.tensor(angles).deg2rad(), "k--", lw=0.8, label="k_p theta")
    ax.set_ylim(top=1.4 * top)  # the linear law leaves the frame: the laws' own range is the point
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("rotation from the goal (deg)")
    ax.set_ylabel("restoring angular acceleration (rad/s²)")
    ax.set_title(f"{args.world}: static restoring torque, gains matched at the goal")
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.out / "restoring_torque.png", dpi=120)


if __name__ == "__main__":
    main()
