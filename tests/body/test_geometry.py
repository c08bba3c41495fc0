"""SO(3)/SE(3) helpers against independent references: Rodrigues, scipy, finite differences."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from hebbvision.body import geometry as G


def rodrigues(phi: np.ndarray) -> np.ndarray:
    """Direct Rodrigues formula in float64 numpy: the independent reference for Exp."""
    t = np.linalg.norm(phi)
    if t < 1e-12:
        return np.eye(3)
    k = phi / t
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(t) * kx + (1 - math.cos(t)) * kx @ kx


def test_hat_vee_cross(dtype, gen):
    a, b = torch.randn(2, 5, 7, 3, generator=gen, dtype=dtype)
    assert torch.allclose(G.hat(a) @ b.unsqueeze(-1), torch.linalg.cross(a, b).unsqueeze(-1), atol=1e-6)
    assert torch.allclose(G.vee(G.hat(a)), a)


@pytest.mark.parametrize("angle", [1e-9, 1e-4, 0.3, 1.0, 2.0, 3.0, 3.1, 3.13, 3.14159, math.pi])
def test_exp_log_round_trip_up_to_pi(angle, dtype, tol):
    axes = G.random_unit_vectors((64,), torch.Generator().manual_seed(3), dtype=torch.float64).to(dtype)
    phi = axes * angle
    back = G.so3_log(G.so3_exp(phi))
    if angle < math.pi - 1e-6:
        assert torch.allclose(back, phi, atol=tol * 10), (back - phi).abs().max()
    else:  # at exactly pi, phi and -phi are the same rotation
        err = torch.minimum((back - phi).norm(dim=-1), (back + phi).norm(dim=-1))
        assert err.max() < 1e-3 if dtype == torch.float32 else err.max() < 1e-7
    assert torch.allclose(back.norm(dim=-1), phi.norm(dim=-1), atol=tol * 10)


def test_exp_matches_rodrigues_and_scipy(gen):
    phi = torch.randn(200, 3, generator=gen, dtype=torch.float64) * 1.5
    r = G.so3_exp(phi).numpy()
    for i in range(len(phi)):
        assert np.allclose(r[i], rodrigues(phi[i].numpy()), atol=1e-13)
    assert np.allclose(r, Rotation.from_rotvec(phi.numpy()).as_matrix(), atol=1e-13)


def test_log_matches_scipy_near_pi():
    rot = Rotation.random(500, random_state=7)
    rotvec = rot.as_rotvec()
    rotvec *= (math.pi - 1e-4 * np.random.default_rng(0).random(500))[:, None] / np.linalg.norm(
        rotvec, axis=1, keepdims=True
    )
    r = torch.from_numpy(Rotation.from_rotvec(rotvec).as_matrix())
    assert np.allclose(G.so3_log(r).numpy(), rotvec, atol=1e-8)


def test_rotation_distance_is_geodesic(dtype, gen):
    angles = torch.linspace(0, math.pi - 1e-3, 50, dtype=dtype)
    r0 = G.random_rotations(50, gen, dtype)
    r1 = r0 @ G.random_rotations_at_angle(angles, 50, gen, dtype)
    d = G.rotation_distance(r0, r1)
    assert torch.allclose(d, angles, atol=1e-5 if dtype == torch.float32 else 1e-10)
    assert torch.allclose(G.rotation_distance(r1, r0), d, atol=1e-5)


def test_exp_log_gradcheck_float64(gen):
    phi = (torch.randn(6, 3, generator=gen, dtype=torch.float64) * 0.9).requires_grad_()
    assert torch.autograd.gradcheck(G.so3_exp, (phi,))
    r = G.so3_exp(torch.randn(6, 3, generator=gen, dtype=torch.float64) * 0.9).requires_grad_()
    assert torch.autograd.gradcheck(lambda m: G.so3_log(G.so3_exp(G.so3_log(m))), (r,))


def test_random_rotations_uniform(gen):
    r = G.random_rotations(20000, gen, torch.float64)
    assert torch.allclose(r.transpose(-1, -2) @ r, torch.eye(3, dtype=torch.float64).expand_as(r), atol=1e-12)
    # Haar measure: the rotation angle has density (1 - cos t)/pi, so E[t] = pi/2 + 2/pi.
    t = G.rotation_distance(torch.eye(3, dtype=torch.float64).expand_as(r), r)
    assert abs(float(t.mean()) - (math.pi / 2 + 2 / math.pi)) < 0.02
    # and the rotated x axis is uniform on the sphere: mean ~ 0
    assert r[:, :, 0].mean(0).abs().max() < 0.03


def test_random_poses_around_exact_errors(gen):
    r_goal = G.random_rotations(1, gen, torch.float64)[0]
    p_goal = torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
    r, p = G.random_poses_around(r_goal, p_goal, 100, 0.5, 0.3, generator=gen)
    assert torch.allclose(
        G.rotation_distance(r_goal.expand_as(r), r), torch.full((100,), 0.5, dtype=torch.float64)
    )
    assert torch.allclose((p - p_goal).norm(dim=-1), torch.full((100,), 0.3, dtype=torch.float64))
    r, p = G.random_poses_around(r_goal, p_goal, 2000, 0.5, 0.3, exact=False, generator=gen)
    d = G.rotation_distance(r_goal.expand_as(r), r)
    assert d.max() <= 0.5 + 1e-12 and (p - p_goal).norm(dim=-1).max() <= 0.3 + 1e-12
    assert abs(float(d.mean()) - 0.25) < 0.02


def test_se3_exp_is_the_flow_of_a_constant_twist(gen):
    """Exp of a twist equals integrating r' = r w^, p' = r v with tiny Euler-on-the-group steps."""
    xi = torch.randn(4, 6, generator=gen, dtype=torch.float64)
    q, p = G.se3_exp(xi)
    n = 20000
    r_num = torch.eye(3, dtype=torch.float64).repeat(4, 1, 1)
    p_num = torch.zeros(4, 3, dtype=torch.float64)
    step = G.so3_exp(xi[:, :3] / n)
    for _ in range(n):
        p_num = p_num + (r_num @ xi[:, 3:].unsqueeze(-1)).squeeze(-1) / n
        r_num = r_num @ step
    assert torch.allclose(G.quat_to_matrix(q), r_num, atol=1e-9)
    assert torch.allclose(p, p_num, atol=1e-3)  # first-order in 1/n


def test_compose_and_quaternions_agree(gen):
    a, b = G.random_rotations(2, gen, torch.float64)
    qa, qb = G.matrix_to_quat(a), G.matrix_to_quat(b)
    assert torch.allclose(G.quat_to_matrix(G.quat_multiply(qa, qb)), a @ b, atol=1e-12)
    r, p = G.compose(a, torch.ones(3, dtype=torch.float64), b, torch.tensor([1.0, 0, 0], dtype=torch.float64))
    assert torch.allclose(p, torch.ones(3, dtype=torch.float64) + a[:, 0])
    assert torch.allclose(r, a @ b)
