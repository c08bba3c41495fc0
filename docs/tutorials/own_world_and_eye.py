"""Tutorial 2: bootstrap on your own mesh and your own eye file, then evaluate against the PD law.

    python docs/tutorials/own_world_and_eye.py             # several minutes on 2 cores
    python docs/tutorials/own_world_and_eye.py --tiny      # seconds: tiny learning and evaluation (CI)

Writes OUT/meadow.glb (a textured ground with a ring of boulders, +Y up as glTF specifies) and
OUT/eye.csv (400 viewing directions, jittered: an eye nobody calibrated), checks at the goal that the
eye can see rotation and translation there (the contrast matrix, Prop. 1 of the paper), bootstraps the
control tensors in that world with that eye, and evaluates the learned law against the known-geometry PD
law on the same initial conditions: OUT/eval/results.md. With --tiny the learned law has seen far too
few episodes to fly well; the point is the path from files to results.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
import trimesh

from hebbvision import evaluate, load_config, train
from hebbvision.control import observability
from hebbvision.sim.simulator import Simulator

Z_UP_TO_GLTF = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
"""World (x, y, z), +Z up -> glTF (x, z, -y), +Y up: the inverse of what the loader does."""


def meadow(path: Path, seed: int = 0) -> Path:
    """A 40 m x 40 m ground of 0.5 m cells in random greys and 12 boulders 1-3 m high around the origin,
    written as glTF (+Y up)."""
    rng = np.random.default_rng(seed)
    n = 81
    x, y = np.meshgrid(np.linspace(-20, 20, n), np.linspace(-20, 20, n))
    vertices = np.column_stack([x.ravel(), y.ravel(), 0.05 * rng.standard_normal(n * n)])
    cells = [
        (i * n + j, i * n + j + 1, (i + 1) * n + j, (i + 1) * n + j + 1)
        for i in range(n - 1)
        for j in range(n - 1)
    ]
    faces = [(a, b, c) for a, b, c, _ in cells] + [(b, d, c) for _, b, c, d in cells]
    ground = trimesh.Trimesh(vertices, faces, process=False)
    ground.visual.vertex_colors = np.repeat(rng.integers(40, 200, (n * n, 1)), 3, axis=1)
    parts = [ground]
    for angle in np.linspace(0, 2 * np.pi, 12, endpoint=False):
        height = rng.uniform(1.0, 3.0)
        boulder = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        boulder.apply_scale([rng.uniform(0.8, 1.5), rng.uniform(0.8, 1.5), height / 2])
        boulder.apply_translation([6 * np.cos(angle), 6 * np.sin(angle), height / 2])
        grey = rng.integers(120, 255, (len(boulder.vertices), 1))
        boulder.visual.vertex_colors = np.repeat(grey, 3, axis=1)
        parts.append(boulder)
    world = trimesh.util.concatenate(parts)
    world.vertices = world.vertices @ Z_UP_TO_GLTF.T
    world.export(path)
    return path


def eye_file(path: Path, n: int = 400, jitter_deg: float = 2.0, seed: int = 0) -> Path:
    """``n`` near-uniform directions (a Fibonacci sphere), each moved by a random ``jitter_deg``, as the
    CSV the ``csv`` eye reads: x,y,z per line, body frame (+X front, +Y left, +Z up)."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5**0.5) * i
    d = np.column_stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z])
    d += np.radians(jitter_deg) * np.random.default_rng(seed).standard_normal(d.shape)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    np.savetxt(path, d, delimiter=",", header="x,y,z", comments="", fmt="%.6f")
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tiny", action="store_true", help="tiny learning and evaluation: seconds")
    parser.add_argument("--out", default="runs/tutorial-own", help="where the files and runs go")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    world, eye = meadow(out / "meadow.glb"), eye_file(out / "eye.csv")
    setting = [
        "--world.name",
        "mesh",
        "--world.path",
        str(world),  # the loader turns the glTF +Y up to +Z up
        "--eye.name",
        "csv",
        "--eye.path",
        str(eye),
        "--eval.goal_position",
        "[0.0, 0.0, 1.5]",  # 1.5 m above the middle of the meadow
        "--eval.controllers",
        "[checkpoint, pd, none]",
    ]
    size = (
        ["--sim.batch_size", "8", "--eval.trials", "2"]
        if args.tiny
        else [
            "--bootstrap.episodes",
            "4096",
            "--bootstrap.force_episodes",
            "4096",
            "--bootstrap.force_worlds",
            "main",
            "--eval.trials",
            "10",
            "--eval.duration",
            "15",
        ]
    )
    cfg = load_config("smoke" if args.tiny else "forest", setting + size)

    # can this eye see rotation and translation at the goal? (train and eval check it too, and warn)
    with Simulator(cfg) as sim:
        goal = sim.goal(position=torch.tensor(cfg.eval.goal_position))  # identity attitude
        rot, trans = observability(sim.eye, goal.y, goal.mu)
    print(f"contrast matrix at the goal, smallest eigenvalues: rotation {rot:.3g}, translation {trans:.3g}")

    learned = train(cfg, out / "train", progress=False, overwrite=True)
    print(f"bootstrapped {learned['episodes']} episodes in {learned['seconds']:.0f} s")
    checkpoint = out / "train" / "checkpoint.safetensors"
    evaluate(cfg, out / "eval", checkpoints=[checkpoint], progress=False, overwrite=True)
    print((out / "eval" / "results.md").read_text())


if __name__ == "__main__":
    main()
