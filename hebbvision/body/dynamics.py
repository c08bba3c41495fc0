"""Batched rigid-body dynamics on SE(3), eq. 1 of the paper, first and second order.

Second order, body-frame velocities (``r = r_world_body``)::

    r' = r omega^          I omega' = (I omega) x omega - eps_w omega + tau
    p' = r v               m v'     = m v x omega      - eps_v v     + f

Integrator: RKMK4 (Runge-Kutta-Munthe-Kaas, classical RK4 tableau) on the joint state
(Theta in se(3), omega, v), where the pose is ``g0 Exp(Theta)``. It is 4th order in dt for pose and
velocities alike (a test measures the order), the attitude only ever changes by a group product
with ``Exp``, and the attitude is stored as a unit quaternion renormalized each step, so
``r`` stays orthonormal to rounding however long the run.

First order: the commanded (omega, v) is held over the step and the pose is advanced by the exact
SE(3) exponential of ``dt * [omega, v]``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch

from ..config import DynamicsConfig
from .geometry import quat_multiply, quat_normalize, quat_to_matrix, se3_exp

__all__ = ["BodyParams", "BodyState", "NonFiniteStateError", "RigidBody", "check_finite"]


class NonFiniteStateError(FloatingPointError):
    """A state or input of some bodies of the batch is NaN or infinite."""

    def __init__(self, what: str, bad: torch.Tensor):
        self.bodies = bad.nonzero().flatten().tolist()
        shown = self.bodies[:20]
        more = "" if len(self.bodies) <= 20 else f" (and {len(self.bodies) - 20} more)"
        super().__init__(
            f"non-finite {what} in {len(self.bodies)} bodies of the batch: indices {shown}{more}. "
            "Check the inputs of those bodies (controller gains too high for dt? a NaN image?) "
            "or lower dynamics.dt."
        )


def check_finite(what: str, *tensors: torch.Tensor) -> None:
    """Raise NonFiniteStateError naming the batch rows (dim 0) where any tensor is not finite."""
    flat = torch.cat([t.reshape(t.shape[0], -1) for t in tensors], 1)
    # One reduction and one host sync in the common all-finite case; rows are found only on failure.
    if not bool(torch.isfinite(flat).all()):
        raise NonFiniteStateError(what, ~torch.isfinite(flat).all(-1))


@dataclass(frozen=True)
class BodyState:
    """A batch of B rigid bodies; change it only through ``replace`` (or ``dataclasses.replace``).

    q:     (B, 4) attitude ``r_world_body`` as a unit quaternion, wxyz, w >= 0
    p:     (B, 3) position of the body in the world frame, m
    omega: (B, 3) angular velocity in the body frame, rad/s
    v:     (B, 3) linear velocity in the body frame, m/s
    """

    q: torch.Tensor
    p: torch.Tensor
    omega: torch.Tensor
    v: torch.Tensor

    @property
    def rotation(self) -> torch.Tensor:
        """(B, 3, 3) ``r_world_body``."""
        return quat_to_matrix(self.q)

    @property
    def batch_size(self) -> int:
        return self.q.shape[0]

    def replace(self, **changes) -> BodyState:
        return replace(self, **changes)

    def __getitem__(self, index) -> BodyState:
        """The sub-batch ``index`` (an int keeps a batch of one)."""
        if isinstance(index, int):
            index = slice(index, index + 1)
        return BodyState(self.q[index], self.p[index], self.omega[index], self.v[index])

    @staticmethod
    def at_rest(q: torch.Tensor, p: torch.Tensor) -> BodyState:
        """(B, 4), (B, 3) -> bodies at rest at those poses."""
        return BodyState(quat_normalize(q), p, torch.zeros_like(p), torch.zeros_like(p))

    @staticmethod
    def cat(states: list[BodyState]) -> BodyState:
        return BodyState(*(torch.cat([getattr(s, k) for s in states]) for k in ("q", "p", "omega", "v")))


@dataclass(frozen=True)
class BodyParams:
    """Physical parameters shared by the batch (SI units).

    inertia: (3, 3) kg m^2, symmetric positive definite, body frame
    mass: kg;  damping_rot: eps_w, N m s;  damping_trans: eps_v, N s / m
    """

    inertia: torch.Tensor
    mass: float
    damping_rot: float
    damping_trans: float

    @property
    def inertia_norm(self) -> float:
        """||I||, the spectral norm: the scale the PD law (Prop. 7) multiplies by."""
        return float(torch.linalg.matrix_norm(self.inertia.double(), ord=2))

    @staticmethod
    def from_config(dynamics: DynamicsConfig, dtype=None, device=None) -> BodyParams:
        """The parameters of a ``dynamics`` config section, inertia in ``dtype`` on ``device``."""
        inertia = dynamics.inertia_matrix().to(dtype=dtype, device=device)
        return BodyParams(inertia, dynamics.mass, dynamics.damping_rot, dynamics.damping_trans)


def _bracket(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(..., 6), (..., 6) twists [omega, v] -> (..., 6) Lie bracket [a, b] of se(3)."""
    wa, va, wb, vb = a[..., :3], a[..., 3:], b[..., :3], b[..., 3:]
    return torch.cat(
        [torch.linalg.cross(wa, wb), torch.linalg.cross(wa, vb) - torch.linalg.cross(wb, va)], -1
    )


def _dexp_inv(theta: torch.Tensor, xi: torch.Tensor) -> torch.Tensor:
    """Theta' for a body-frame velocity xi when g = g0 Exp(Theta), to the order RKMK4 needs.

    The sign of the first bracket term was decided by measurement: the convergence-order test in
    tests/body/test_dynamics.py drops from 4 to 2 with the opposite sign.
    """
    b1 = _bracket(theta, xi)
    return xi + 0.5 * b1 + _bracket(theta, b1) / 12.0


class RigidBody:
    """Integrates a batch of bodies with shared parameters and a fixed step ``dt`` (s)."""

    def __init__(self, params: BodyParams, dt: float, check: bool = True):
        if not dt > 0:
            raise ValueError(f"dt = {dt!r}: the time step must be > 0 s")
        self.params, self.dt, self.check = params, float(dt), check
        self._inertia_cache: dict = {}

    def _inertia(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(I^T, I^-T) in the dtype/device of ``like``, converted once (not on every step)."""
        key = (like.dtype, like.device)
        if key not in self._inertia_cache:
            inertia = self.params.inertia.double()
            self._inertia_cache[key] = (
                inertia.T.to(like).contiguous(),
                torch.linalg.inv(inertia).T.to(like).contiguous(),
            )
        return self._inertia_cache[key]

    def accelerations(
        self, omega: torch.Tensor, v: torch.Tensor, tau: torch.Tensor, f: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, 3) x4 -> (omega', v') of eq. 1, body frame."""
        par = self.params
        inertia_t, inertia_inv_t = self._inertia(omega)
        i_omega = omega @ inertia_t
        torque = torch.linalg.cross(i_omega, omega) - par.damping_rot * omega + tau
        omega_dot = torque @ inertia_inv_t
        v_dot = torch.linalg.cross(v, omega) + (f - par.damping_trans * v) / par.mass
        return omega_dot, v_dot

    def step(self, state: BodyState, tau: torch.Tensor, f: torch.Tensor) -> BodyState:
        """Second order: advance by dt under torque ``tau`` (B, 3) and force ``f`` (B, 3), body frame,
        held constant over the step (zero-order hold, as a digital controller applies them)."""
        if self.check:
            check_finite("torque/force input", tau, f)
        h = self.dt
        xi0 = torch.cat([state.omega, state.v], -1)

        def deriv(theta, xi):
            w_dot, v_dot = self.accelerations(xi[:, :3], xi[:, 3:], tau, f)
            return _dexp_inv(theta, xi), torch.cat([w_dot, v_dot], -1)

        theta0 = torch.zeros_like(xi0)
        k1t, k1x = deriv(theta0, xi0)
        k2t, k2x = deriv(0.5 * h * k1t, xi0 + 0.5 * h * k1x)
        k3t, k3x = deriv(0.5 * h * k2t, xi0 + 0.5 * h * k2x)
        k4t, k4x = deriv(h * k3t, xi0 + h * k3x)
        theta = (h / 6.0) * (k1t + 2 * k2t + 2 * k3t + k4t)
        xi = xi0 + (h / 6.0) * (k1x + 2 * k2x + 2 * k3x + k4x)
        new = self._advance_pose(state, theta).replace(omega=xi[:, :3], v=xi[:, 3:])
        if self.check:
            check_finite("state after a second-order step", new.q, new.p, new.omega, new.v)
        return new

    def step_velocity(self, state: BodyState, omega: torch.Tensor, v: torch.Tensor) -> BodyState:
        """First order: the body moves with commanded body velocities ``omega``, ``v`` (B, 3) for dt."""
        if self.check:
            check_finite("velocity command", omega, v)
        theta = self.dt * torch.cat([omega, v], -1)
        return self._advance_pose(state, theta).replace(omega=omega, v=v)

    def _advance_pose(self, state: BodyState, theta: torch.Tensor) -> BodyState:
        """g <- g Exp(theta): the right (body-frame) increment, quaternion renormalized."""
        dq, dp_body = se3_exp(theta)
        dp_world = (state.rotation @ dp_body.unsqueeze(-1)).squeeze(-1)
        return state.replace(q=quat_normalize(quat_multiply(state.q, dq)), p=state.p + dp_world)

    def kinetic_energy(self, state: BodyState) -> torch.Tensor:
        """(B,) J: 1/2 w^T I w + 1/2 m |v|^2."""
        i_omega = state.omega @ self._inertia(state.omega)[0]
        return 0.5 * (state.omega * i_omega).sum(-1) + 0.5 * self.params.mass * (state.v**2).sum(-1)

    def world_angular_momentum(self, state: BodyState) -> torch.Tensor:
        """(B, 3) about the world origin: r I w + p x (m r v)."""
        r = state.rotation
        i_omega = state.omega @ self._inertia(state.omega)[0]
        spin = (r @ i_omega.unsqueeze(-1)).squeeze(-1)
        linear = self.params.mass * (r @ state.v.unsqueeze(-1)).squeeze(-1)
        return spin + torch.linalg.cross(state.p, linear)

    def world_linear_momentum(self, state: BodyState) -> torch.Tensor:
        """(B, 3) m r v."""
        return self.params.mass * (state.rotation @ state.v.unsqueeze(-1)).squeeze(-1)
