"""The controller of learned tensors (Hebbian bootstrapping or backprop): the same ``TensorController``
as the known-geometry laws, with dense, calibrated tensors and the config's gains."""

from __future__ import annotations

import torch

from ..body.dynamics import BodyParams
from ..config import Config
from .controller import Gains, TensorController
from .tensors import ControlTensor, DenseTensor, compute_dtype, sparse_from_dense

__all__ = ["SPARSE_BELOW", "learned_controller"]

SPARSE_BELOW = 0.05
"""A frozen learned tensor with fewer non-zeros than this fraction (``bootstrap.locality`` masks it to
~0.5 %) is contracted sparsely: exact float32 and ~10x faster than the dense bfloat16 product."""


def learned_controller(
    a_tensor: torch.Tensor,
    b_tensor: torch.Tensor,
    cfg: Config,
    name: str = "bootstrapped",
    y_offset: torch.Tensor | None = None,
    trainable: bool = False,
    device: str | torch.device | None = None,
    motion_saturation: float | None = None,
) -> TensorController:
    """The tensor controller with learned, calibrated tensors (n, 3, n) (dense, or sparse COO: a masked
    law, contracted sparsely) and the config's gains
    (``trainable``: the tensors are ``nn.Parameter``s, for the backprop comparison; ``device``: where it
    will run, default ``run.device``, which resolves ``control.precision: auto``; ``motion_saturation``:
    the alpha of ``saturate_motion`` the tensors were calibrated with, None: off).

    Calibrated tensors estimate velocities in physical units, so the body scales are ||I|| and m
    (second order) or 1 and 1 (first order), without alpha: the learned law approximates
    -k_p phi - k_d omega and -k_p p - k_d v directly.
    """
    d, c = cfg.dynamics, cfg.control
    inertia_norm = BodyParams.from_config(d).inertia_norm
    second = d.order == "second"
    gains = Gains(c.k_p, c.k_d if second else 0.0, inertia_norm if second else 1.0, d.mass if second else 1.0)
    compute = compute_dtype(c.precision, cfg.run.device if device is None else device)

    def tensor(t: torch.Tensor) -> ControlTensor:
        if not trainable and (t.is_sparse or float((t != 0).float().mean()) < SPARSE_BELOW):
            return sparse_from_dense(t)
        return DenseTensor(t.float(), trainable, compute_dtype=compute)

    return TensorController(
        tensor(a_tensor),
        tensor(b_tensor),
        gains,
        d.order,
        name=name,
        y_offset=y_offset,
        motion_saturation=motion_saturation,
    )
