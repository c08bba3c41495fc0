"""A linearized stability certificate of a controller at the goal, and gain matching from it.

The state of the closed loop near the goal is x = (phi, p, omega, v): attitude and position offsets in
the goal's body frame (``r = r_goal Exp(phi)``, ``p_world = p_goal + r_goal p``) and the body-frame
velocities. The whole pipeline (render -> controller) is differentiated by central finite differences:
a pose offset is rendered at rest (then only the law's proportional part acts), a velocity is rendered
as the image motion of one first-order step from the goal (then only its derivative part acts, against
y = g), both through the ideal eye (no photoreceptor filter, no quantization: small steps must change the
image), with the evaluation's acceptance sub-rays. That gives the law's gain matrix
``G = d(tau, f)/dx`` (6 x 12; first order: ``d(omega, v)/d(phi, p)``, 6 x 6) and the closed-loop matrix of
eq. 1 linearized at rest,

    phi' = omega,  p' = v,  omega' = I^-1 (G_tau x - eps_w omega),  v' = (G_f x - eps_v v) / m,

whose eigenvalues certify local asymptotic stability when all have Re < 0 (the photoreceptor delay and
the sampling are left out: a continuous-time certificate of the law itself). Blocks are reported per unit
inertia and mass: stiffness ``-d(tau/||I||)/dphi`` (s^-2), damping ``-d(tau/||I||)/domega`` (s^-1), and the
same for f/m against p and v, plus the couplings.

Gain matching: every law's rotation and translation outputs, proportional and derivative parts apart,
are scaled so that the mean eigenvalue (trace / 3) of its stiffness and damping blocks equals the targets
(``control.k_p`` s^-2 and ``control.k_d`` s^-1): laws are then compared at the same linearized gains. A
block whose mean eigenvalue is not positive cannot be matched (its scale stays 1: matching never flips a
law's sign).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..body.dynamics import BodyParams
from ..body.geometry import so3_exp
from ..config import Config, ideal_eye_config
from ..sim.episodes import Start, constant, fly
from ..sim.simulator import Simulator

__all__ = [
    "BLOCKS",
    "Certificate",
    "Probe",
    "block_cosines",
    "certify",
    "gain_matrix",
    "matching_scales",
    "probe",
    "scaled",
]

H_ROT, H_POS = 0.02, 0.02
"""Finite-difference steps: rad and m of pose; velocities move the pose as far in one time step."""

BLOCKS = {  # name: (output rows, state columns) of the normalized gain matrix; sign: restoring > 0
    "stiffness_rot": (slice(0, 3), slice(0, 3)),
    "stiffness_trans": (slice(3, 6), slice(3, 6)),
    "damping_rot": (slice(0, 3), slice(6, 9)),
    "damping_trans": (slice(3, 6), slice(9, 12)),
    "coupling_rot_from_p": (slice(0, 3), slice(3, 6)),
    "coupling_trans_from_phi": (slice(3, 6), slice(0, 3)),
    "coupling_rot_from_v": (slice(0, 3), slice(9, 12)),
    "coupling_trans_from_omega": (slice(3, 6), slice(6, 9)),
}


@dataclass(frozen=True)
class Certificate:
    """The linearization of one controller at the goal.

    gain:        (6, 12) d(a, b)/d(phi, p, omega, v), a and b per unit inertia / mass (second order:
                 tau/||I||, f/m); first order (6, 6): d(omega, v)/d(phi, p)
    closed_loop: (12, 12) or (6, 6) the linearized closed-loop matrix
    eigenvalues: complex (12,) or (6,)
    """

    order: str
    gain: np.ndarray
    closed_loop: np.ndarray
    eigenvalues: np.ndarray

    @property
    def max_real(self) -> float:
        return float(self.eigenvalues.real.max())

    @property
    def stable(self) -> bool:
        """All eigenvalues in the open left half-plane."""
        return self.max_real < 0

    def blocks(self) -> dict[str, np.ndarray]:
        """The 3 x 3 blocks of BLOCKS, negated (restoring gains positive); first order: stiffness and
        coupling from poses only."""
        out = {}
        for name, (rows, cols) in BLOCKS.items():
            if cols.stop <= self.gain.shape[1]:
                out[name] = -self.gain[rows, cols]
        return out

    def as_dict(self) -> dict:
        blocks = self.blocks()
        return {
            "stable": self.stable,
            "max_real_eigenvalue": self.max_real,
            "eigenvalues_real": self.eigenvalues.real.tolist(),
            "eigenvalues_imag": self.eigenvalues.imag.tolist(),
            "mean_gains": {name: float(np.trace(b) / 3) for name, b in blocks.items()},
            "blocks": {name: b.tolist() for name, b in blocks.items()},
        }


def _perturbations(cfg: Config, r_goal: torch.Tensor, p_goal: torch.Tensor):
    """Start states: the goal, then +-H of each pose coordinate (at rest), then the goal with +-H/dt of
    each velocity (commanded for one first-order step)."""
    dt, dtype = cfg.dynamics.dt, r_goal.dtype
    eye3 = torch.eye(3, dtype=dtype)
    rot, pos, vel = [r_goal], [p_goal], [torch.zeros(6, dtype=dtype)]
    for sign in (1.0, -1.0):
        for i in range(3):
            rot.append(r_goal @ so3_exp(sign * H_ROT * eye3[i]))
            pos.append(p_goal)
            vel.append(torch.zeros(6, dtype=dtype))
        for i in range(3):
            rot.append(r_goal)
            pos.append(p_goal + r_goal @ (sign * H_POS * eye3[i]))
            vel.append(torch.zeros(6, dtype=dtype))
    for sign in (1.0, -1.0):
        for i in range(6):
            rot.append(r_goal)
            pos.append(p_goal)
            step = torch.zeros(6, dtype=dtype)
            step[i] = sign * (H_ROT if i < 3 else H_POS) / dt
            vel.append(step)
    return torch.stack(rot), torch.stack(pos), torch.stack(vel)


@dataclass(frozen=True)
class Probe:
    """What the ideal eye sees around the goal, rendered once for every controller's linearization.

    g (n,) the goal image; pose_y, pose_mu (12, n) the views at the 12 pose offsets (+H then -H of
    phi_x..z, p_x..z); vel_y_dot (12, n) the image motion of the 12 velocity steps (+ then -); mu (n,)
    the goal's nearness.
    """

    g: torch.Tensor
    mu: torch.Tensor
    pose_y: torch.Tensor
    pose_mu: torch.Tensor
    vel_y_dot: torch.Tensor


def probe(cfg: Config, world, eye, goal_rotation: torch.Tensor, goal_position: torch.Tensor) -> Probe:
    """Render the perturbations of the module docstring through the ideal eye (one batch of 25 bodies)."""
    r, p, xi = _perturbations(cfg, goal_rotation.double().cpu(), goal_position.double().cpu())
    seen = {}

    def observe(t, obs):
        seen[t] = obs

    with Simulator(ideal_eye_config(cfg), world=world, eye=eye) as sim:
        r, p, xi = r.to(sim.dtype), p.to(sim.dtype), xi.to(sim.dtype)
        fly(sim, Start(r, p), 1, constant(xi[:, :3], xi[:, 3:]), observe=observe, nearness=True)
    y0, mu0, y_dot = seen[0].y, seen[0].mu, seen[1].y_dot
    return Probe(y0[0], mu0[0], y0[1:13], mu0[1:13], y_dot[13:])


def gain_matrix(controller, probe: Probe, cfg: Config) -> np.ndarray:
    """The normalized gain matrix of ``controller`` at the goal (see the module docstring)."""
    with torch.no_grad():
        a_pose, b_pose = controller(probe.pose_y, torch.zeros_like(probe.pose_y), probe.g, probe.pose_mu)
        vel_y = probe.g.expand_as(probe.vel_y_dot)
        a_vel, b_vel = controller(vel_y, probe.vel_y_dot, probe.g, probe.mu.expand_as(vel_y))
    params = BodyParams.from_config(cfg.dynamics)
    second = cfg.dynamics.order == "second"
    scale_a, scale_b = (params.inertia_norm, params.mass) if second else (1.0, 1.0)
    steps = torch.tensor([H_ROT] * 3 + [H_POS] * 3, dtype=torch.float64)
    out = torch.cat([a_pose / scale_a, b_pose / scale_b], -1).double().cpu()  # (12, 6)
    gain_pose = ((out[:6] - out[6:]) / (2 * steps[:, None])).T
    if not second:
        return gain_pose.numpy()
    out_v = torch.cat([a_vel / scale_a, b_vel / scale_b], -1).double().cpu()  # (12, 6)
    gain_vel = ((out_v[:6] - out_v[6:]) / (2 * steps[:, None] / cfg.dynamics.dt)).T
    return torch.cat([gain_pose, gain_vel], 1).numpy()


def certify(gain: np.ndarray, cfg: Config) -> Certificate:
    """The closed loop of a normalized gain matrix (see the module docstring) and its eigenvalues."""
    if cfg.dynamics.order == "first":
        return Certificate("first", gain, gain.copy(), np.linalg.eigvals(gain))
    params = BodyParams.from_config(cfg.dynamics, torch.float64)
    inertia = params.inertia.numpy()
    n_i = params.inertia_norm
    inv_i = np.linalg.inv(inertia)
    a = np.zeros((12, 12))
    a[0:3, 6:9] = np.eye(3)
    a[3:6, 9:12] = np.eye(3)
    a[6:9] = inv_i @ (n_i * gain[:3])  # tau = ||I|| (normalized gain) x
    a[6:9, 6:9] -= inv_i * params.damping_rot
    a[9:12] = gain[3:]
    a[9:12, 9:12] -= np.eye(3) * params.damping_trans / params.mass
    return Certificate("second", gain, a, np.linalg.eigvals(a))


def matching_scales(cert: Certificate, k_p: float, k_d: float) -> dict:
    """Positive scales (proportional and derivative part of the rotation output a and translation
    output b) that bring each stiffness and damping block's mean eigenvalue to k_p and k_d; a block that
    is not restoring (mean eigenvalue <= 0) keeps scale 1 and is listed in ``unmatched``."""
    means = {name: float(np.trace(block) / 3) for name, block in cert.blocks().items()}
    targets = {"stiffness_rot": ("p_a", k_p), "stiffness_trans": ("p_b", k_p)}
    if cert.order == "second":
        targets |= {"damping_rot": ("d_a", k_d), "damping_trans": ("d_b", k_d)}
    scales, unmatched = {"p_a": 1.0, "d_a": 1.0, "p_b": 1.0, "d_b": 1.0}, []
    for block, (key, target) in targets.items():
        if means[block] > 0 and target > 0:
            scales[key] = target / means[block]
        else:
            unmatched.append(block)
    return {**scales, "unmatched": unmatched}


def scaled(cert: Certificate, scales: dict, cfg: Config) -> Certificate:
    """The certificate of the law with its outputs scaled by ``scales`` (no re-rendering: pose columns
    see only the proportional part, velocity columns only the derivative part)."""
    gain = cert.gain.copy()
    gain[:3, :6] *= scales["p_a"]
    gain[3:, :6] *= scales["p_b"]
    if gain.shape[1] > 6:
        gain[:3, 6:] *= scales["d_a"]
        gain[3:, 6:] *= scales["d_b"]
    return certify(gain, cfg)


def block_cosines(cert: Certificate, reference: Certificate) -> dict[str, float]:
    """Frobenius cosine of each block to the reference law's (e.g. the known-geometry PD law)."""
    out = {}
    mine, ref = cert.blocks(), reference.blocks()
    for name in mine:
        a, b = mine[name].ravel(), ref[name].ravel()
        norm = float(np.linalg.norm(a) * np.linalg.norm(b))
        out[name] = float(a @ b / norm) if norm > 0 else 0.0
    return out
