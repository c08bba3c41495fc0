"""Observability: the contrast matrix C (Prop. 1), the modified contrast C~ (Condition 3), and a
finite-difference check that C is the Hessian of J = 1/2 <(y - g)^2> at the goal.

Coordinates x = (phi, p): the pose ``(r_goal Exp(phi), p_goal + r_goal p)``, so phi and p are in the
goal's body frame; by Lemmas 2-3, dy/dphi = S y and dy/dp = mu grad y at the goal.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import torch

from ..body.geometry import so3_exp

__all__ = [
    "OBSERVABLE_EIGENVALUE",
    "ContrastReport",
    "ObservabilityWarning",
    "alpha_range",
    "contrast_matrix",
    "contrast_report",
    "hessian_check",
    "modified_contrast",
    "observability",
    "warn_if_unobservable",
]

OBSERVABLE_EIGENVALUE = 1e-3
"""Below this smallest eigenvalue of a block of C a law that servoes the image cannot see that motion. The
shipped worlds' goals, K = 16: rotation 3.1-6.0, translation 0.07-0.14; a terrain whose texture varies by
0.03 over metres: translation 2e-6, where the PD law fails every run."""


class ObservabilityWarning(UserWarning):
    """The goal image does not show rotation or translation (the contrast matrix is near singular)."""


def _blocks(eye, y: torch.Tensor, mu: torch.Tensor, dtype=torch.float64):
    y, mu = y.to(dtype), mu.to(dtype)
    w = eye.solid_angles.to(dtype=dtype, device=y.device)
    return eye.rotation(y), eye.gradient(y), mu, w


def contrast_matrix(eye, y: torch.Tensor, mu: torch.Tensor) -> torch.Tensor:
    """(..., n) image and nearness -> (..., 6, 6) float64
    ``C(y, mu) = <[Sy; mu grad y] [Sy; mu grad y]^T>``."""
    sy, gy, mu, w = _blocks(eye, y, mu)
    j = torch.cat([sy, mu[..., None] * gy], -1)  # (..., n, 6)
    return torch.einsum("...ni,n,...nj->...ij", j, w, j)


def modified_contrast(eye, y: torch.Tensor, mu: torch.Tensor, alpha: float) -> torch.Tensor:
    """(..., 6, 6) C~(y, mu, alpha): [[<Sy Sy^T>, <(a+mu)/2 Sy grad^T>], [., alpha <mu grad grad^T>]]."""
    sy, gy, mu, w = _blocks(eye, y, mu)
    rr = torch.einsum("...ni,n,...nj->...ij", sy, w, sy)
    rt = torch.einsum("...ni,n,...n,...nj->...ij", sy, w, 0.5 * (alpha + mu), gy)
    tt = alpha * torch.einsum("...ni,n,...n,...nj->...ij", gy, w, mu, gy)
    top = torch.cat([rr, rt], -1)
    bottom = torch.cat([rt.transpose(-1, -2), tt], -1)
    return torch.cat([top, bottom], -2)


def alpha_range(eye, y: torch.Tensor, mu: torch.Tensor, alphas=None) -> tuple[float, float] | None:
    """(n,) goal image and nearness -> the (min, max) of the alphas (1/m, log grid from 1e-3 to 1e2 by
    default) where C~ is positive definite (Condition 3), or None if none is."""
    alphas = np.logspace(-3, 2, 101) if alphas is None else np.asarray(alphas)
    ok = [
        a for a in alphas if float(torch.linalg.eigvalsh(modified_contrast(eye, y, mu, float(a))).min()) > 0
    ]
    return (float(min(ok)), float(max(ok))) if ok else None


def hessian_check(
    renderer, rotation: torch.Tensor, position: torch.Tensor, h_rot: float = 0.02, h_pos: float = 0.02
) -> tuple[torch.Tensor, torch.Tensor]:
    """Hessian of J(x) = 1/2 <(y(x) - g)^2> at the goal pose x = 0 by central finite differences of
    rendered images, and C(g, mu_g) from the eye's operators: both (6, 6) float64.

    At the minimum (y = g) the Hessian is the Gauss-Newton matrix <J_y J_y^T>, so it is computed from
    the image Jacobian dy/dx_i = (y(+h e_i) - y(-h e_i)) / 2h: the same quantity without dividing
    tiny differences of J twice. The default steps (0.02 rad, 0.02 m) are large on purpose: with a
    Monte Carlo acceptance, differences over much smaller steps are dominated by sub-rays crossing
    fine edges, which inflates the Hessian (measured: 3x at 2 mm with K = 16).
    """
    eye = renderer.eye
    r0 = rotation.to(torch.float64)
    p0 = position.to(torch.float64)
    w = eye.solid_angles.to(torch.float64)
    columns = []
    for i in range(6):
        step = torch.zeros(6, dtype=torch.float64)
        h = h_rot if i < 3 else h_pos
        step[i] = h
        images = []
        for sign in (1.0, -1.0):
            s = sign * step
            r = r0 @ so3_exp(s[:3])
            p = p0 + r0 @ s[3:]
            images.append(renderer.render(r[None], p[None]).y[0].double())
        columns.append((images[0] - images[1]) / (2 * h))
    jac = torch.stack(columns, -1)  # (n, 6)
    hess = torch.einsum("ni,n,nj->ij", jac, w, jac)
    view = renderer.render(r0[None], p0[None])
    return hess, contrast_matrix(eye, view.y[0], view.mu[0])


@dataclass(frozen=True)
class ContrastReport:
    """Observability numbers at a goal: smallest eigenvalues, Condition 3's alpha range, the Hessian check."""

    min_eig_C: float
    min_eig_C_rot: float
    min_eig_C_trans: float
    alpha_range: tuple[float, float] | None
    hessian_rel_error: float
    """||H - C|| / ||H||: includes the operators' overall scale error."""
    hessian_cosine: float
    """<H, C>_F / (||H|| ||C||): agreement of the structure (which directions are observable)."""
    hessian_scale: float
    """trace(H) / trace(C): how much the discrete operators under-estimate the image gradients."""
    hessian_min_eig: float
    mean_nearness: float

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def contrast_report(renderer, rotation: torch.Tensor, position: torch.Tensor) -> ContrastReport:
    """All of the above for the goal pose (3, 3), (3,) of a renderer's world."""
    hess, c = hessian_check(renderer, rotation, position)
    view = renderer.render(rotation[None].double(), position[None].double())
    rng = alpha_range(renderer.eye, view.y[0], view.mu[0])
    return ContrastReport(
        min_eig_C=float(torch.linalg.eigvalsh(c).min()),
        min_eig_C_rot=float(torch.linalg.eigvalsh(c[:3, :3]).min()),
        min_eig_C_trans=float(torch.linalg.eigvalsh(c[3:, 3:]).min()),
        alpha_range=rng,
        hessian_rel_error=float((hess - c).norm() / hess.norm()),
        hessian_cosine=float((hess * c).sum() / (hess.norm() * c.norm())),
        hessian_scale=float(hess.trace() / c.trace()),
        hessian_min_eig=float(torch.linalg.eigvalsh(hess).min()),
        mean_nearness=float(view.mu[0].mean()),
    )


def observability(eye, y: torch.Tensor, mu: torch.Tensor) -> tuple[float, float]:
    """(n,) goal image and nearness -> the smallest eigenvalues of C's rotation and translation blocks."""
    dtype = eye.solid_angles.dtype  # the operators' dtype; C itself is summed in float64
    c = contrast_matrix(eye, y.to(dtype), mu.to(dtype))
    return float(torch.linalg.eigvalsh(c[:3, :3]).min()), float(torch.linalg.eigvalsh(c[3:, 3:]).min())


def warn_if_unobservable(eye, y: torch.Tensor, mu: torch.Tensor, where: str) -> str | None:
    """Warn (ObservabilityWarning) when Prop. 1's condition C > 0 fails in rotation or translation at the
    goal (y, mu), before any run is flown; returns the message, or None when both are observable."""
    rot, trans = observability(eye, y, mu)
    limit = OBSERVABLE_EIGENVALUE
    weak = [name for name, value in (("rotation", rot), ("translation", trans)) if value < limit]
    if not weak:
        return None
    message = (
        f"{where}: {' and '.join(weak)} cannot be observed at the goal: the contrast matrix's smallest "
        f"eigenvalue is {rot:.2g} for rotation and {trans:.2g} for translation (below {limit:g}; "
        "the shipped forest and house: 3-6 and 0.07-0.14). The image barely changes when the body moves "
        "so, and no law that servoes the image (pd, flow, photometric, a learned one) can correct it. "
        "Give the surfaces near the goal texture or contrast, or move the goal nearer to them "
        "(hebbvision-contrast prints the numbers)."
    )
    warnings.warn(ObservabilityWarning(message), stacklevel=2)
    return message
