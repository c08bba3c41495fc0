"""From learned estimates to the controller's tensors (shared by Hebbian bootstrapping and the backprop
forward-model recipe): the index swap into eq. 10's order, the sign-and-scale calibration, Remark 3's
shortcut, and Prop. 9's check of what was learned."""

from __future__ import annotations

import torch

from ..control import DenseTensor
from ..control.tensors import sparse_from_dense
from .calibration import calibration_factor
from .hebbian import HebbianAccumulator
from .masked import MaskedHebbianAccumulator, pair_matrix

__all__ = [
    "cross_with_directions",
    "finish_tensors",
    "form_masked_tensors",
    "form_tensors",
    "locality_mask",
    "masked_prop9_correlations",
    "prop9_correlations",
]


def form_tensors(
    acc: HebbianAccumulator,
    reservoirs: dict,
    directions: torch.Tensor,
    *,
    normalization: str,
    ridge: float,
    locality: int | None,
    remark3: bool,
    centered: bool,
    motion_saturation: float | None,
) -> dict:
    """Hebbian sums (reduced) and calibration reservoirs (merged) -> the controller's tensors, with the
    ``bootstrap`` forming settings given (``Bootstrapper.tensors`` passes its config's;
    ``reproduce/force_tensor_arms.py`` others, from the same sums): step 5's normalization, Remark 3's
    N = s x M if asked (the only use of the eye's ``directions``), the locality mask, then
    ``finish_tensors``."""
    a_raw, b_raw = acc.tensors(normalization, ridge, centered)
    if remark3:
        q = acc.normalizer(normalization, ridge)
        b_raw = cross_with_directions(acc.M(centered), directions)
        b_raw = b_raw if q is None else b_raw @ q
    if locality is not None:  # [u, k, s]: keep the s most correlated with u (the mask is symmetric)
        mask = locality_mask(acc.P(), locality).to(a_raw.dtype)[:, None, :]
        a_raw, b_raw = a_raw * mask, b_raw * mask
    y_offset = acc.mean_image().float() if centered else None
    return finish_tensors(a_raw, b_raw, y_offset, reservoirs, motion_saturation)


def form_masked_tensors(
    acc: MaskedHebbianAccumulator,
    reservoirs: dict,
    directions: torch.Tensor,
    *,
    remark3: bool,
    centered: bool,
    motion_saturation: float | None,
) -> dict:
    """``form_tensors`` for masked sums (normalization none: A = M, B = N on the mask learned from the
    images): the raw tensors are (n, 3, n) sparse COO holding only the mask's entries, then
    ``finish_tensors`` as for dense ones. Remark 3 (N = s x M) is taken entry by entry on the mask."""
    m = acc.M(centered)
    nn = torch.linalg.cross(directions.to(m.dtype)[acc.rows], m) if remark3 else acc.N(centered)
    a_raw, b_raw = (pair_matrix(acc.rows, acc.cols, t, acc.n) for t in (m, nn))
    y_offset = acc.mean_image().float() if centered else None
    return finish_tensors(a_raw, b_raw, y_offset, reservoirs, motion_saturation)


def locality_mask(p: torch.Tensor, neighbours: int) -> torch.Tensor:
    """(n, n) image covariance -> (n, n) bool: for every ommatidium u the ``neighbours`` ommatidia whose
    images correlate most with its own (|Pearson correlation|, u itself included), made symmetric.

    An image-statistics notion of "nearby" that needs no directions: natural images are smooth, so the
    most correlated ommatidia are the neighbouring ones (a permuted eye gets the permuted mask), and the
    known-geometry tensors S and grad are non-zero only there. Masking the learned tensors to it removes
    the estimation noise everywhere else (measured at paper scale: docs, results, ablations)."""
    d = p.diagonal().clamp(min=1e-300).sqrt()
    corr = (p / d[:, None] / d[None, :]).abs().nan_to_num(0.0, 0.0, 0.0)  # a dead ommatidium: no variance
    corr.fill_diagonal_(float("inf"))  # u itself first, whatever the rounding of its own correlation
    top = corr.topk(min(neighbours, p.shape[0]), dim=1).indices
    mask = torch.zeros(p.shape, dtype=torch.bool, device=p.device)
    mask[torch.arange(p.shape[0], device=p.device)[:, None], top] = True
    return mask | mask.T


def finish_tensors(
    a_raw: torch.Tensor,
    b_raw: torch.Tensor,
    y_offset,
    reservoirs: dict,
    motion_saturation: float | None = None,
) -> dict:
    """Learned (n, 3, n) estimates [u = y_dot's index, k, s = y's index] (dense, or sparse COO) -> the
    controller's tensors (in the same form):
    the index swap into eq. 10's order, then the sign-and-scale calibration on the reservoirs.

    Index trap: the learned tensor's first index u is the one y_dot occupied,
    its last the one y occupied; eq. 10 contracts e (which plays y_dot's role) with the *last* index.
    So swap them: then A ~ S and B ~ grad act on y and are correlated with e, as in the known-geometry
    law. Contracted literally, A gives the law with its sign flipped (S is anti-self-adjoint), but B
    gains a spurious term (on the sphere int grad f = 2 int f s, grad is not anti-self-adjoint); with
    the swap both calibration factors are positive (CHANGELOG.md: what the swap changed).

    ``motion_saturation``: the controller's ``saturate_motion`` alpha (None: off), calibrated with.
    Returns raw A, B (swapped), calibration factors, calibrated A, B, y_offset and motion_saturation.
    """
    a_raw, b_raw = (
        t.permute(2, 1, 0).coalesce() if t.is_sparse else t.permute(2, 1, 0).contiguous()
        for t in (a_raw, b_raw)
    )
    torque, force = reservoirs["torque"], reservoirs["force"]
    sat = motion_saturation

    def factor(t, reservoir) -> float:  # a masked law: sparsely, in its own float64, 256 samples at a time
        if not reservoir.filled():
            return 1.0
        if t.is_sparse:
            return calibration_factor(sparse_from_dense(t, t.dtype), reservoir, y_offset, sat, chunk=256)
        return calibration_factor(DenseTensor(t), reservoir, y_offset, sat)

    c_a, c_b = factor(a_raw, torque), factor(b_raw, force)
    return {
        "A_raw": a_raw,
        "B_raw": b_raw,
        "c_a": c_a,
        "c_b": c_b,
        "A": c_a * a_raw,
        "B": c_b * b_raw,
        "y_offset": y_offset,
        "motion_saturation": motion_saturation,
    }


def cross_with_directions(m: torch.Tensor, directions: torch.Tensor) -> torch.Tensor:
    """Remark 3: N^{u.}_s = s_u x M^{u.}_s (cross product over the k index). Uses the directions."""
    s = directions.to(m.dtype)[:, None, :].expand(-1, m.shape[2], -1)  # (n, n_s, 3)
    return torch.linalg.cross(s, m.transpose(1, 2)).transpose(1, 2)


def prop9_correlations(acc: HebbianAccumulator, eye) -> tuple[float, float]:
    """Pearson correlations of the learned M with S P and of N with grad P (Prop. 9; a diagnostic that
    uses the known geometry, never part of learning)."""
    p = acc.P()
    out = []
    for learned, op in ((acc.M(), eye.rotation_operator()), (acc.N(), eye.gradient_operator())):
        predicted = torch.einsum("kut,ts->uks", op.to_dense().to(p), p)
        a, b = learned.flatten(), predicted.flatten()
        a, b = a - a.mean(), b - b.mean()
        out.append(float((a @ b) / (a.norm() * b.norm()).clamp(min=1e-300)))
    return out[0], out[1]


def masked_prop9_correlations(acc: MaskedHebbianAccumulator, eye) -> tuple[float, float]:
    """``prop9_correlations`` on the mask: Pearson correlations of M with S P and of N with grad P over
    the masked entries, P itself known only on the mask (zero elsewhere): sparse products, O(nnz), for
    eyes whose dense (3, n, n) operators would not fit (a diagnostic with the known geometry)."""
    n = acc.n
    p = pair_matrix(acc.rows, acc.cols, acc.P(), n)
    keys = acc.rows * n + acc.cols
    out = []
    for learned, op in ((acc.M(), eye.rotation_operator()), (acc.N(), eye.gradient_operator())):
        predicted = torch.zeros_like(learned)
        for k in range(3):
            prod = torch.sparse.mm(op[k].to(p.dtype).coalesce(), p).coalesce()  # (S P)^k [u, s]
            have = prod.indices()[0] * n + prod.indices()[1]
            at = torch.searchsorted(have, keys).clamp(max=max(len(have) - 1, 0))
            found = have[at] == keys if len(have) else torch.zeros_like(keys, dtype=torch.bool)
            predicted[found, k] = prod.values()[at[found]]
        a, b = learned.flatten(), predicted.flatten()
        a, b = a - a.mean(), b - b.mean()
        out.append(float((a @ b) / (a.norm() * b.norm()).clamp(min=1e-300)))
    return out[0], out[1]
