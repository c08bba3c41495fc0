"""Shared fixtures: dtypes with their tolerances in one table (as in kornia / roma)."""

import pytest
import torch

# Absolute tolerances by dtype for quantities of order one (angles in rad, unit vectors).
TOL = {torch.float32: 2e-5, torch.float64: 1e-11}


@pytest.fixture(params=[torch.float32, torch.float64], ids=["f32", "f64"])
def dtype(request):
    return request.param


@pytest.fixture
def tol(dtype):
    return TOL[dtype]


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
    return World(name="sphere", vertices=v, faces=mesh.faces.astype(np.int32), vertex_luminance=lum,
                 uv=None, face_texture=None, textures=(), sky_luminance=0.5,
                 goal_position=np.zeros(3, np.float32),
                 flight_box=np.array([[-1, -1, -1], [1, 1, 1]], np.float32))
