"""SO(3) and SE(3) helpers over ``pytorch_kinematics.transforms``.

Conventions (one for the whole package, those of pytorch_kinematics): quaternions are ``wxyz``,
vectors are columns, ``r_world_body`` maps body-frame vectors into the world frame. Exponential
coordinates ``phi = Log(r)^vee`` lie in the ball of radius pi.

The measured weak spots of pytorch_kinematics are routed around here, once:
- ``so3_log_map`` is wrong above ~3.1 rad, and ``matrix_to_axis_angle`` may return 2*pi - theta:
  ``so3_log`` goes through a *standardized* quaternion (w >= 0) and ``quaternion_to_axis_angle``,
  whose atan2 form is accurate on all of [0, pi].
- ``so3_exp_map``'s default eps limits float64 accuracy: ``so3_exp`` goes through
  ``axis_angle_to_quaternion`` (a Taylor branch near zero) and ``quaternion_to_matrix`` instead.
"""

from __future__ import annotations

import math

import torch
from pytorch_kinematics import transforms as pkt

__all__ = [
    "compose",
    "hat",
    "matrix_to_quat",
    "quat_exp",
    "quat_multiply",
    "quat_normalize",
    "quat_to_matrix",
    "random_poses_around",
    "random_rotations",
    "random_rotations_at_angle",
    "random_unit_vectors",
    "rotation_distance",
    "se3_exp",
    "so3_exp",
    "so3_log",
    "vee",
]


def hat(v: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) skew-symmetric matrix with ``hat(a) @ b == cross(a, b)``."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack(
        [torch.stack([o, -z, y], -1), torch.stack([z, o, -x], -1), torch.stack([-y, x, o], -1)], -2
    )


def vee(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 3): inverse of ``hat`` (uses the antisymmetric part, so it is a projection)."""
    return 0.5 * torch.stack(
        [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1
    )


def quat_normalize(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) wxyz -> unit quaternion with w >= 0 (the standard representative of q and -q)."""
    q = q / q.norm(dim=-1, keepdim=True)
    return pkt.standardize_quaternion(q)


def quat_exp(phi: torch.Tensor) -> torch.Tensor:
    """(..., 3) rotation vector, radians -> (..., 4) unit quaternion wxyz of ``Exp(phi^)``."""
    return pkt.axis_angle_to_quaternion(phi)


def quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(..., 4), (..., 4) wxyz -> (..., 4) the Hamilton product ``a * b`` (rotation ``a`` after ``b``)."""
    return pkt.quaternion_raw_multiply(a, b)


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) wxyz -> (..., 3, 3) rotation matrix (orthonormal to rounding for a unit quaternion)."""
    return pkt.quaternion_to_matrix(q)


def matrix_to_quat(r: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation -> (..., 4) wxyz with w >= 0."""
    return pkt.standardize_quaternion(pkt.matrix_to_quaternion(r))


def so3_exp(phi: torch.Tensor) -> torch.Tensor:
    """(..., 3) rotation vector, radians -> (..., 3, 3) rotation matrix ``Exp(phi^)``."""
    return quat_to_matrix(quat_exp(phi))


def so3_log(r: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation -> (..., 3) rotation vector with norm in [0, pi], accurate up to pi."""
    return pkt.quaternion_to_axis_angle(matrix_to_quat(r))


def rotation_distance(r_a: torch.Tensor, r_b: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3), (..., 3, 3) -> (...,) geodesic distance ``||Log(r_a^T r_b)||`` in radians, in [0, pi]."""
    q = matrix_to_quat(r_a.transpose(-1, -2) @ r_b)
    # atan2 of (|xyz|, w) is accurate both near 0 and near pi, unlike acos of the trace.
    return 2.0 * torch.atan2(q[..., 1:].norm(dim=-1), q[..., 0].abs())


def compose(
    r_ab: torch.Tensor, p_ab: torch.Tensor, r_bc: torch.Tensor, p_bc: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """(..., 3, 3), (..., 3), (..., 3, 3), (..., 3) -> pose of c in a: ``(r_ab r_bc, p_ab + r_ab p_bc)``."""
    return r_ab @ r_bc, p_ab + (r_ab @ p_bc.unsqueeze(-1)).squeeze(-1)


def _se3_left_jacobian(phi: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) ``V(phi) = I + (1-cos t)/t^2 phi^ + (t - sin t)/t^3 phi^2`` (Taylor near 0)."""
    t2 = (phi * phi).sum(-1)
    t = t2.sqrt()
    small = t2 < 1e-6
    safe_t = torch.where(small, torch.ones_like(t), t)
    a = torch.where(small, 0.5 - t2 / 24.0, (1.0 - torch.cos(safe_t)) / safe_t**2)
    b = torch.where(small, 1.0 / 6.0 - t2 / 120.0, (safe_t - torch.sin(safe_t)) / safe_t**3)
    k = hat(phi)
    eye = torch.eye(3, dtype=phi.dtype, device=phi.device).expand(k.shape)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def se3_exp(xi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(..., 6) twist ``[omega, v]`` (body frame) -> (quaternion (..., 4), translation (..., 3)).

    The exact flow for one unit of time of a body moving with constant body velocities (omega, v).
    """
    phi, rho = xi[..., :3], xi[..., 3:]
    return quat_exp(phi), (_se3_left_jacobian(phi) @ rho.unsqueeze(-1)).squeeze(-1)


def random_unit_vectors(shape: tuple[int, ...], generator=None, dtype=torch.float32, device=None):
    """-> (*shape, 3) unit vectors uniform on the sphere."""
    v = torch.randn(*shape, 3, generator=generator, dtype=dtype, device=device)
    return v / v.norm(dim=-1, keepdim=True)


def random_rotations(n: int, generator=None, dtype=torch.float32, device=None) -> torch.Tensor:
    """-> (n, 3, 3) rotations uniform (Haar) on SO(3): normalized Gaussian quaternions."""
    q = torch.randn(n, 4, generator=generator, dtype=dtype, device=device)
    return quat_to_matrix(quat_normalize(q))


def random_rotations_at_angle(
    angle: float | torch.Tensor, n: int, generator=None, dtype=torch.float32, device=None
) -> torch.Tensor:
    """-> (n, 3, 3) rotations at geodesic distance exactly ``angle`` (radians) from identity,
    uniform random axis."""
    axis = random_unit_vectors((n,), generator, dtype, device)
    angle = torch.as_tensor(angle, dtype=dtype, device=device)
    return so3_exp(axis * angle.reshape(-1, 1) if angle.ndim else axis * angle)


def random_poses_around(
    r_goal: torch.Tensor,
    p_goal: torch.Tensor,
    n: int,
    rot_error: float,
    trans_error: float,
    *,
    exact: bool = True,
    generator=None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(3, 3), (3,) goal -> (n, 3, 3), (n, 3) poses with the given rotation / translation error.

    ``exact=True``: every pose is at geodesic distance ``rot_error`` (radians) and Euclidean distance
    ``trans_error`` (m) from the goal, in uniformly random directions (the region-of-attraction
    protocol). ``exact=False``: errors uniform in [0, rot_error] and uniform in the ball of radius
    ``trans_error``. The rotation offset is applied in the goal's body frame: ``r = r_goal Exp(phi)``.
    """
    dtype, device = r_goal.dtype, r_goal.device
    u = torch.rand(n, generator=generator, dtype=dtype, device=device)
    angles = torch.full_like(u, rot_error) if exact else u * rot_error
    offsets = random_rotations_at_angle(angles, n, generator, dtype, device)
    radius = (
        torch.full_like(u, trans_error)
        if exact
        else trans_error * torch.rand(n, generator=generator, dtype=dtype, device=device) ** (1.0 / 3.0)
    )
    dirs = random_unit_vectors((n,), generator, dtype, device)
    return r_goal @ offsets, p_goal + dirs * radius[:, None]


DEG = math.pi / 180.0
