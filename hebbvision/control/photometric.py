"""Direct (photometric) visual servoing on the spherical eye: the engineer's baseline.

In the style of Collewet & Marchand (IEEE T-RO 2011), with known geometry and nearness: the image
Jacobian of Lemma 1, ``L_i = [ (S y)_i^T , mu_i (grad y)_i^T ]`` (n x 6, per image), weighted by the
solid angles W, gives the Levenberg-Marquardt step toward the goal image

    xi* = -lambda (L^T W L + mu_LM diag(L^T W L))^-1 L^T W (y - g)          xi = [omega; v], body frame

First order: command xi*. Second order, paired with damping: the body velocities are estimated by
least squares from the image motion, ``xi_hat = (L^T W L + eps I)^-1 L^T W y_dot``, and

    tau = ||I|| (omega* - k_d omega_hat),     f = m (v* - k_d v_hat).

Unlike the bio-plausible laws it solves a 6x6 system per image and needs the true nearness mu.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

__all__ = ["PhotometricServo", "interaction_matrix"]


def interaction_matrix(eye, y: torch.Tensor, mu: torch.Tensor) -> torch.Tensor:
    """(B, n) images and nearness -> (B, n, 6) L with y_dot = L @ [omega; v] (Lemma 1)."""
    return torch.cat([eye.rotation(y), mu[..., None] * eye.gradient(y)], -1)


class PhotometricServo(nn.Module):
    """(y, y_dot, g, mu) (B, n) -> (a, b) (B, 3); ``order`` picks velocity or force/torque commands."""

    name = "photometric"

    def __init__(
        self,
        eye,
        gain: float = 1.0,
        k_d: float = 0.5,
        inertia_norm: float = 1.0,
        mass: float = 1.0,
        order: str = "second",
        lm_damping: float = 1e-2,
    ):
        super().__init__()
        self.eye, self.gain, self.k_d, self.order = eye, gain, k_d, order
        # per-output multipliers of the proportional and derivative parts (gain matching)
        self.output_scales = (1.0, 1.0, 1.0, 1.0)
        self.inertia_norm, self.mass, self.lm_damping = inertia_norm, mass, lm_damping
        self.register_buffer("weights", eye.solid_angles.float())
        self.n = eye.n

    def forward(self, y, y_dot, g, mu=None):
        if mu is None:
            raise ValueError("the photometric servo needs the true nearness mu (known geometry)")
        w = self.weights.to(y)
        L = interaction_matrix(self.eye, y, mu)  # (B, n, 6)
        Lw = L * w[None, :, None]
        H = Lw.transpose(1, 2) @ L  # (B, 6, 6)
        eye6 = torch.eye(6, dtype=y.dtype, device=y.device)
        scale = H.diagonal(dim1=1, dim2=2).mean(-1)[:, None, None]
        lm = H + self.lm_damping * torch.diag_embed(H.diagonal(dim1=1, dim2=2)) + 1e-9 * scale * eye6
        step = -self.gain * torch.linalg.solve(lm, (Lw.transpose(1, 2) @ (y - g)[..., None]))[..., 0]
        p_a, d_a, p_b, d_b = self.output_scales
        if self.order == "first":
            return p_a * step[:, :3], p_b * step[:, 3:]
        xi_hat = torch.linalg.solve(H + 1e-6 * scale * eye6, Lw.transpose(1, 2) @ y_dot[..., None])[..., 0]
        tau = self.inertia_norm * (p_a * step[:, :3] - d_a * self.k_d * xi_hat[:, :3])
        f = self.mass * (p_b * step[:, 3:] - d_b * self.k_d * xi_hat[:, 3:])
        return tau, f

    def with_output_gains(self, p_a: float, d_a: float, p_b: float, d_b: float) -> PhotometricServo:
        """A copy whose outputs' proportional (servo step) and derivative (velocity damping) parts are
        multiplied by these factors (gain matching: ``hebbvision.evaluation.certificate``)."""
        out = copy.copy(self)
        old = self.output_scales
        out.output_scales = (old[0] * p_a, old[1] * d_a, old[2] * p_b, old[3] * d_b)
        return out
