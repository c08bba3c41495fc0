"""Hebbian accumulators of Algorithm 1: M, N (correlations of commands, image motion and image) and
the covariance P of the image, as normalized running means; A = P M and B = P N.

    M^{uk}_s = E[ a^k y_dot^u y_s ]         N^{uk}_s = E[ b^k y_dot^u y_s ]         P = cov(y)

a is the torque (or, with Remark 2, the sensed angular velocity), b the force (or linear velocity).
Sums are kept in float64 with their total weight, so the running mean is exact however long the run,
two runs' sums add (torch.distributed all-reduce), and a resumed run continues bit for bit. An optional
per-batch decay ``gamma`` (< 1) makes them exponentially forgetting means (the paper's omitted decay term).
Nothing here reads the eye's directions: only the images and the agent's own commands.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.distributed as dist
from scipy.linalg import blas
from torch import nn

__all__ = ["HebbianAccumulator", "gram", "self_gram"]


def _host_float32(*xs: torch.Tensor) -> bool:
    return all(x.device.type == "cpu" and x.dtype == torch.float32 and not x.requires_grad for x in xs)


def gram(left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    """(S, m), (S, n) -> (m, n) left^T right, in the inputs' dtype.

    CPU float32 goes to scipy's OpenBLAS sgemm, faster than torch's matmul (MKL) on AMD CPUs for the
    Hebbian shape (3n x S) @ (S x n) (benchmarks/README.md); anything else (GPU, float64, autograd) is
    torch's ``left.T @ right``.
    """
    if not _host_float32(left, right):
        return left.T @ right
    # a C-order (S, m) array is the Fortran-order (m, S) matrix BLAS takes, and BLAS's Fortran-order
    # (n, m) answer right^T left is the C-order (m, n) one wanted: no copy on the way in or out
    a, b = np.ascontiguousarray(left.numpy()), np.ascontiguousarray(right.numpy())
    return torch.from_numpy(blas.sgemm(1.0, b.T, a.T, trans_b=1).T)


def self_gram(x: torch.Tensor) -> torch.Tensor:
    """(S, n) -> (n, n) x^T x, in x's dtype. CPU float32: OpenBLAS ssyrk, which computes one triangle
    (half the FLOPs of a product), mirrored into the other."""
    if not _host_float32(x):
        return x.T @ x
    upper = torch.from_numpy(blas.ssyrk(1.0, np.ascontiguousarray(x.numpy()).T))  # C = a a^T, a = x^T
    return upper + upper.triu(1).T


def _first_moment(y_dot: torch.Tensor, command: torch.Tensor) -> torch.Tensor:
    """(S, n), (S, 3) -> (n, 3) sum_i y_dot_i^u command_i^k, as the (3, S) @ (S, n) product: torch's
    ``y_dot.T @ command`` of this thin shape takes a slow path (benchmarks/README.md)."""
    return (command.T.contiguous() @ y_dot).T


class HebbianAccumulator(nn.Module):
    """Buffers (all float64): M_sum, N_sum (n, 3, n) [u, k, s]; y_sum (n,), yy_sum (n, n); weights."""

    def __init__(self, n: int, decay: float = 1.0):
        super().__init__()
        self.n, self.decay = n, decay
        f64 = torch.float64
        self.register_buffer("M_sum", torch.zeros(n, 3, n, dtype=f64))
        self.register_buffer("N_sum", torch.zeros(n, 3, n, dtype=f64))
        self.register_buffer("M_weight", torch.zeros((), dtype=f64))
        self.register_buffer("N_weight", torch.zeros((), dtype=f64))
        self.register_buffer("y_sum", torch.zeros(n, dtype=f64))
        self.register_buffer("yy_sum", torch.zeros(n, n, dtype=f64))
        self.register_buffer("y_weight", torch.zeros((), dtype=f64))
        # first moments of a^k y_dot^u, to centre M on the image mean (see ``M``)
        self.register_buffer("My_sum", torch.zeros(n, 3, dtype=f64))
        self.register_buffer("Ny_sum", torch.zeros(n, 3, dtype=f64))
        self._scratch: torch.Tensor | None = None  # (S, n, 3) of ``correlation``, kept between batches

    def correlation(self, command: torch.Tensor, y_dot: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """(S, 3), (S, n), (S, n) samples -> (n, 3, n) sum_i command_i^k y_dot_i^u y_i^s.

        One (3n x S) @ (S x n) product (``gram``) in the images' dtype (float32: the fast path), summed
        into float64 by the caller.
        """
        n, factors = y.shape[-1], (y_dot[:, :, None], command[:, None, :])
        if _host_float32(*factors):
            # into a kept buffer: a fresh one (86 MB for the fly's eye) page-faults on every write
            shape = (len(y_dot), n, 3)
            if self._scratch is None or self._scratch.shape != shape:
                self._scratch = torch.empty(shape)
            left = torch.mul(*factors, out=self._scratch)
        else:
            left = factors[0] * factors[1]
        return gram(left.reshape(-1, n * 3), y).reshape(n, 3, n)  # left (S, 3n): [u, k]

    @torch.no_grad()
    def update(
        self,
        y: torch.Tensor,
        y_dot: torch.Tensor,
        torque: torch.Tensor | None = None,
        force: torch.Tensor | None = None,
        weight: float = 1.0,
    ) -> None:
        """Add S samples (S, n) images and image motion with their commands (S, 3), each of ``weight``
        (the step dt: the sums are then the time integrals of Algorithm 1). Pass all steps of a batch
        at once: one large float32 product, folded into the float64 sums once."""
        self.add(self.batch_sums(y, y_dot, torque, force), weight)

    @torch.no_grad()
    def batch_sums(
        self,
        y: torch.Tensor,
        y_dot: torch.Tensor,
        torque: torch.Tensor | None = None,
        force: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """The sums of one batch of samples (see ``update``) by buffer name, the buffers untouched: the
        costly part of an update, which may be cut short (Ctrl-C) without harm."""
        count = torch.tensor(float(y.shape[0]), dtype=torch.float64)
        sums = {}
        for name, command in (("M", torque), ("N", force)):
            if command is not None:
                sums[f"{name}_sum"] = self.correlation(command, y_dot, y)
                sums[f"{name}y_sum"] = _first_moment(y_dot, command)
                sums[f"{name}_weight"] = count
        sums.update(y_sum=y.sum(0), yy_sum=self_gram(y), y_weight=count)
        return sums

    @torch.no_grad()
    def add(self, sums: dict[str, torch.Tensor], weight: float = 1.0) -> None:
        """Fold ``batch_sums`` into the float64 buffers, each sample of ``weight`` (after the decay)."""
        for name, batch in sums.items():
            total = getattr(self, name)
            if self.decay != 1.0:  # a full pass over a 47 MB buffer: skip it for plain means
                total.mul_(self.decay)
            total.add_(batch, alpha=weight)  # float32 into float64: exact, and no 47 MB temporary

    # ---- the means ---------------------------------------------------------------------------------
    def M(self, centered: bool = True) -> torch.Tensor:
        """(n, 3, n) float64 running mean of a^k y_dot^u y_s; ``centered``: of a^k y_dot^u (y_s - ybar_s).

        Why centre: E[a y_dot] is zero in expectation, but its estimate is not, and multiplied by the
        large mean image (~0.5) it is a rank-one error as big as the signal; the centred correlation
        (a covariance) removes it at no cost.
        """
        m = self.M_sum / self.M_weight.clamp(min=1e-300)
        if centered:
            m = m - torch.einsum(
                "uk,s->uks", self.My_sum / self.M_weight.clamp(min=1e-300), self.mean_image()
            )
        return m

    def N(self, centered: bool = True) -> torch.Tensor:
        """(n, 3, n) float64 running mean of b^k y_dot^u y_s (centred as ``M``)."""
        m = self.N_sum / self.N_weight.clamp(min=1e-300)
        if centered:
            m = m - torch.einsum(
                "uk,s->uks", self.Ny_sum / self.N_weight.clamp(min=1e-300), self.mean_image()
            )
        return m

    def P(self) -> torch.Tensor:
        """(n, n) float64 covariance of the image."""
        w = self.y_weight.clamp(min=1e-300)
        mean = self.y_sum / w
        return self.yy_sum / w - torch.outer(mean, mean)

    def mean_image(self) -> torch.Tensor:
        return self.y_sum / self.y_weight.clamp(min=1e-300)

    def normalizer(self, normalization: str = "covariance", ridge: float = 1e-3) -> torch.Tensor | None:
        """(n, n) matrix of step 5: P (Algorithm 1), P^-1 regularized by ``ridge`` times the mean variance
        (the whitening of Censi & Murray's bilinear bootstrapping), or None (``"none"``: A = M)."""
        if normalization == "none":
            return None
        p = self.P()
        if normalization == "inverse-covariance":
            reg = ridge * p.diagonal().mean().clamp(min=1e-12)
            return torch.linalg.inv(p + reg * torch.eye(self.n, dtype=p.dtype, device=p.device))
        if normalization != "covariance":
            raise ValueError(f"normalization = {normalization!r}: covariance, inverse-covariance or none")
        return p

    def tensors(
        self, normalization: str = "covariance", ridge: float = 1e-3, centered: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Step 5 of Algorithm 1: (A, B) (n, 3, n) float64, A^{uk}_v = sum_s Q_vs M^{uk}_s (Q: normalizer)."""
        q = self.normalizer(normalization, ridge)
        m, nn = self.M(centered), self.N(centered)
        return (m, nn) if q is None else (m @ q, nn @ q)  # Q symmetric: sum_s M[u, k, s] Q[s, v]

    def reduced(self) -> HebbianAccumulator:
        """A copy whose sums are summed over the processes of torch.distributed (a plain copy when not
        distributed): each rank keeps accumulating its own share, so nothing is counted twice."""
        out = HebbianAccumulator(self.n, self.decay).to(self.M_sum.device)
        out.load_state_dict(self.state_dict())
        if dist.is_available() and dist.is_initialized():
            for buf in out.buffers():
                dist.all_reduce(buf)
        return out
