"""Shared fixtures: dtypes with their tolerances in one table (as in kornia / roma), one torch thread
for small-batch modules, and each pytest-xdist worker's share of the cores."""

import os
from pathlib import Path

import pytest
import torch

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
"""The checkout's configs/: tests name their files by absolute path, so they run from any directory."""


TINY = ["--bootstrap.episodes", "32", "--bootstrap.force_episodes", "32", "--sim.batch_size", "16"]
TINY += ["--bootstrap.force_worlds", "main"]
"""Overrides of the smoke config for a bootstrap of a few seconds (force episodes in the main world)."""


def config_path(name: str) -> str:
    """The path of configs/<name>.yaml, as a string (an argument for load_config and the programs)."""
    return str(CONFIGS / f"{name}.yaml")


def pytest_configure(config):
    """Under pytest-xdist (the default, `-n auto`), every worker gets its share of the cores for torch
    and, through OMP_NUM_THREADS, for the programs the tests start: N workers each running torch on
    every core would fight for them (measured: 400 PD steps of 3 bodies take 41 s with 2 threads on a
    busy 2-core machine, 3 s with 1)."""
    workers = os.environ.get("PYTEST_XDIST_WORKER_COUNT")
    if workers:
        share = max(1, len(os.sched_getaffinity(0)) // int(workers))
        torch.set_num_threads(share)
        os.environ["OMP_NUM_THREADS"] = str(share)


# Absolute tolerances by dtype for quantities of order one (angles in rad, unit vectors).
TOL = {torch.float32: 2e-5, torch.float64: 1e-11}


@pytest.fixture(params=[torch.float32, torch.float64], ids=["f32", "f64"])
def dtype(request):
    return request.param


@pytest.fixture
def tol(dtype):
    return TOL[dtype]


@pytest.fixture(scope="module")
def one_thread():
    """One torch thread for a module of small-batch runs, where a second thread only waits for a core
    (use with ``pytestmark = pytest.mark.usefixtures("one_thread")``)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def gen():
    return torch.Generator().manual_seed(1234)


def sphere_world(radius: float = 20.0, subdivisions: int = 6):
    """A World inside a sphere of ``radius`` around the origin, luminance a smooth low-order function of
    direction (vertex luminance, no texture): the analytic scene where Lemma 1 must hold tightly and
    nearness is exactly 1/radius from the centre."""
    import numpy as np
    import trimesh

    from hebbvision.scenes import World

    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    v = mesh.vertices.astype(np.float32)
    d = v / np.linalg.norm(v, axis=1, keepdims=True)
    lum = (0.5 + 0.3 * d[:, 0] * d[:, 1] + 0.15 * d[:, 2]).astype(np.float32)
    return World(
        name="sphere",
        vertices=v,
        faces=mesh.faces.astype(np.int32),
        vertex_luminance=lum,
        uv=None,
        face_texture=None,
        textures=(),
        sky_luminance=0.5,
        goal_position=np.zeros(3, np.float32),
        flight_box=np.array([[-1, -1, -1], [1, 1, 1]], np.float32),
    )


def cast_every_body(sim, nearness: bool = True):
    """-> y, mu (B, n): every body of ``sim`` cast at its current pose, held or not (the reference for
    ``Simulator._render``, which reuses the views of held bodies)."""
    view = sim.renderer.render(sim.state.rotation, sim.state.p, nearness)
    return view.y, view.mu
