"""The tensor controller (eq. 10): one ``nn.Module`` for every law of the paper.

With ``e = k_p (g - y) - k_d y_dot``:

    a^k = scale_a * sum_{u,v} A^{uk}_v e^v y_u          b^k = scale_b * sum_{u,v} B^{uk}_v e^v y_u

Second order (``order="second"``): ``a = tau`` (N m) and ``b = f`` (N), body frame, with
``scale_a = ||I||`` and ``scale_b = alpha m`` (Prop. 7). First order: ``a = omega`` (rad/s) and
``b = v`` (m/s) with ``scale_a = 1`` and ``scale_b = alpha`` (Props. 5-6). ``k_p = 0`` gives the damping
laws (Props. 2-4). A law differs only in where A and B come from: known geometry (``GeometricTensor``,
sparse), Hebbian bootstrapping or backprop (``DenseTensor``). ``nearness_weighted`` multiplies e by the
true nearness mu in the B contraction: the exact gradient flow of Prop. 5, an oracle that reads mu.
``motion_saturation`` (a learned law's option, ``bootstrap.motion_saturation``) compresses y_dot first
(``saturate_motion``).
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass

import torch
from torch import nn

from .tensors import ControlTensor

__all__ = ["Gains", "TensorController", "saturate_motion"]


def saturate_motion(y_dot: torch.Tensor, alpha: float | None) -> torch.Tensor:
    """(B, n) -> (B, n): each image's y_dot compressed as c tanh(y_dot / c), c = alpha * mean |y_dot| over
    its ommatidia (None: unchanged).

    Why: the bilinear velocity estimates sum y_dot over the eye, and y_dot is heavy-tailed: where a
    silhouette edge crosses an ommatidium's axis it jumps by orders of magnitude over the smooth flow
    (held-out states at K = 4: median |y_dot| 0.003 /s, 99.9 % quantile 2.3 /s), so a few ommatidia decide
    the estimate and its direction. Saturating them (as photoreceptor and lamina stages compress large
    signals) lets the whole eye vote. The scale c follows the image's own mean motion, so the stage is
    homogeneous of degree 1 (psi(lambda y_dot) = lambda psi(y_dot)): velocity estimates stay proportional
    to the velocity, and no geometry is used."""
    if alpha is None:
        return y_dot
    c = alpha * y_dot.abs().mean(-1, keepdim=True)
    c = torch.where(c > 0, c, torch.ones_like(c))  # an image without motion: y_dot is 0 and stays 0
    return c * torch.tanh(y_dot / c)


@dataclass(frozen=True)
class Gains:
    """k_p (proportional, 0 = pure damping), k_d (derivative, s), scales of the two outputs; the second
    output (b: force or linear velocity) may have gains of its own, ``k_p_b``, ``k_d_b`` (gain matching)."""

    k_p: float = 1.0
    k_d: float = 0.5
    scale_a: float = 1.0
    scale_b: float = 1.0
    k_p_b: float | None = None
    """None: k_p."""
    k_d_b: float | None = None
    """None: k_d."""

    def output_b(self) -> tuple[float, float]:
        """(k_p, k_d) of the second output."""
        k_p = self.k_p if self.k_p_b is None else self.k_p_b
        return k_p, self.k_d if self.k_d_b is None else self.k_d_b

    def scaled(self, p_a: float, d_a: float, p_b: float, d_b: float) -> Gains:
        """These gains with each output's proportional and derivative gains multiplied."""
        k_p_b, k_d_b = self.output_b()
        return dataclasses.replace(
            self, k_p=self.k_p * p_a, k_d=self.k_d * d_a, k_p_b=k_p_b * p_b, k_d_b=k_d_b * d_b
        )


class TensorController(nn.Module):
    """(y, y_dot, g[, mu]) (B, n) -> (a, b) (B, 3): torque/force or angular/linear velocity commands."""

    def __init__(
        self,
        tensor_a: ControlTensor | None,
        tensor_b: ControlTensor | None,
        gains: Gains,
        order: str = "second",
        nearness_weighted: bool = False,
        name: str = "tensor",
        y_offset: torch.Tensor | None = None,
        motion_saturation: float | None = None,
    ):
        super().__init__()
        if order not in ("first", "second"):
            raise ValueError(f"order = {order!r}: first or second")
        self.A, self.B = tensor_a, tensor_b  # either may be None: that output is zero
        self.gains, self.order, self.nearness_weighted, self.name = gains, order, nearness_weighted, name
        self.n = (tensor_a or tensor_b).n
        self.motion_saturation = motion_saturation  # saturate_motion's alpha for y_dot (None: off)
        # subtracted from y where it enters bilinearly (the u index): a learned law's mean image, the
        # photoreceptors' adaptation to mean luminance; zero for the known-geometry laws (S kills it)
        self.register_buffer(
            "y_offset", torch.zeros(self.n) if y_offset is None else y_offset.clone().float()
        )

    def error_signal(
        self, y: torch.Tensor, y_dot: torch.Tensor, g: torch.Tensor, gains: tuple[float, float] | None = None
    ) -> torch.Tensor:
        """(B, n) e = k_p (g - y) - k_d y_dot, with the first output's gains unless ``gains`` = (k_p, k_d)."""
        k_p, k_d = (self.gains.k_p, self.gains.k_d) if gains is None else gains
        e = -k_d * y_dot
        return e + k_p * (g - y) if k_p else e

    def with_output_gains(self, p_a: float, d_a: float, p_b: float, d_b: float) -> TensorController:
        """A copy (sharing the tensors) whose outputs' proportional and derivative gains are multiplied
        by these factors (gain matching: ``hebbvision.evaluation.certificate``)."""
        out = copy.copy(self)
        out.gains = self.gains.scaled(p_a, d_a, p_b, d_b)
        return out

    def forward(
        self, y: torch.Tensor, y_dot: torch.Tensor, g: torch.Tensor, mu: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if y.shape[-1] != self.n:
            raise ValueError(
                f"the controller's tensors are for n = {self.n} ommatidia; got images of "
                f"{y.shape[-1]}: was it built (or learned) for another eye?"
            )
        g = g.expand_as(y)
        y_dot = saturate_motion(y_dot, self.motion_saturation)
        e = self.error_signal(y, y_dot, g)
        gains_b = self.gains.output_b()
        e_b = e if gains_b == (self.gains.k_p, self.gains.k_d) else self.error_signal(y, y_dot, g, gains_b)
        zeros = torch.zeros(y.shape[0], 3, dtype=y.dtype, device=y.device)
        y = y - self.y_offset.to(y)
        a = self.gains.scale_a * self.A(y, e) if self.A is not None else zeros
        if self.B is None:
            b = zeros
        else:
            if self.nearness_weighted and mu is None:
                raise ValueError(f"controller {self.name!r} is an oracle law: pass the true nearness mu")
            b = self.gains.scale_b * self.B(y, e_b, mu if self.nearness_weighted else None)
        return a, b

    def velocity_estimates(self, y: torch.Tensor, y_dot: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, n) -> the bilinear estimators (B, 3) omega_hat = <(Sy) y_dot>, v_hat = <(grad y) y_dot>
        of this controller's tensors (for the known-geometry tensors; for learned ones, their analog),
        after the controller's motion saturation (if any)."""
        y_dot = saturate_motion(y_dot, self.motion_saturation)
        zeros = torch.zeros(y.shape[0], 3, dtype=y.dtype, device=y.device)
        y = y - self.y_offset.to(y)
        w = self.A(y, y_dot) if self.A is not None else zeros
        v = self.B(y, y_dot) if self.B is not None else zeros
        return w, v
