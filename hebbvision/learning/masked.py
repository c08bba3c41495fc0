"""Hebbian accumulators on a locality mask: memory and per-sample cost n k, not n^2 (large eyes).

The dense accumulators (``hebbian.py``) keep M, N as (n, 3, n) and P as (n, n): 0.98 GB per sum at
n = 6,374, 21 GB at 30,000. A law of ``bootstrap.locality`` k keeps only the entries [u, k, s] of each
ommatidium u's k most correlated ommatidia s, so only those entries need accumulating. Here the mask is
learned from the images of the first batch (``mask_from_images``: the correlations of its samples, in
blocks of rows, never an n x n matrix; no eye geometry), then only the masked pairs (u, s) of M, N and P
are summed, as (nnz, 3) and (nnz,) float64 running sums with the same weights and centring as the dense
ones: on the masked entries they are the dense sums (a test checks it).
"""

from __future__ import annotations

import torch
from torch import nn

from ..config import ConfigError
from .pair_kernel import pair_sums

__all__ = [
    "MASKED_FROM",
    "MaskedHebbianAccumulator",
    "calibration_capacity",
    "mask_from_images",
    "pair_matrix",
    "statistics_mode",
]

MASKED_FROM = 2500
"""``bootstrap.statistics: auto`` keeps masked sums from this many ommatidia on (with a locality mask):
below it dense sums are small (47 MB each at the fly's 1,398) and stay the reference, bit for bit."""

CALIBRATION_VALUES = 2048 * 2500
"""A masked run's calibration reservoirs hold at most this many values per array (samples x n: what
2,048 samples are at 2,500 ommatidia), at least 256 samples: their images and motion, for torque and
force, were 1 GB of memory and of the checkpoint at n = 30,000 with 2,048 samples."""
MIN_CALIBRATION = 256


def calibration_capacity(samples: int, n: int) -> int:
    """``bootstrap.calibration_samples`` -> the samples a masked run's reservoir keeps for an eye of n."""
    return min(samples, max(MIN_CALIBRATION, CALIBRATION_VALUES // n))


MASK_SAMPLES = 1024
"""At most this many of the first batch's samples learn the mask, evenly strided (the steps of one
episode are alike): its one-time cost S n^2 is then ~2e12 FLOPs at n = 30,000, not 5,120 samples' 9e12."""
_CHUNK_ELEMENTS = 1 << 24
"""Elements (float32) of one chunk's temporaries: 64 MB, whatever n and the batch."""


def statistics_mode(b, n: int, world_size: int = 1) -> str:
    """``bootstrap`` section ``b`` for an eye of n ommatidia -> "dense" or "masked" (``statistics`` with
    auto resolved); ConfigError for a masked setting the masked sums cannot serve."""
    mode = b.statistics
    if mode == "auto":
        mode = "masked" if n >= MASKED_FROM and b.locality is not None else "dense"
    if mode == "dense":
        return mode
    fix = f"or set --bootstrap.statistics dense (n = {n}: dense sums take {2 * 24 * n * n / 1e9:.2g} GB)"
    if b.locality is None:
        raise ConfigError(f"bootstrap.statistics masked keeps bootstrap.locality's entries: set it {fix}")
    if b.normalization != "none":
        raise ConfigError(
            f"bootstrap.statistics masked forms A = M, B = N (bootstrap.normalization none), "
            f"not {b.normalization!r}: set --bootstrap.normalization none, {fix}"
        )
    if world_size != 1:
        raise ConfigError(
            f"bootstrap.statistics masked learns its mask from one process's first batch; "
            f"{world_size} processes were started: run one, {fix}"
        )
    return mode


def mask_from_images(y: torch.Tensor, neighbours: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(S, n) image samples -> the locality mask as sorted pairs (rows, cols) (nnz,) int64.

    The same mask as ``forming.locality_mask`` of these samples' covariance: for every ommatidium u the
    ``neighbours`` ommatidia whose images correlate most with its own (|Pearson correlation|, u itself
    included), made symmetric. The correlations are formed a block of rows at a time (float32,
    (block, n)) and only each row's top entries kept, so memory is S n + block n, not n^2."""
    s, n = y.shape
    k = min(neighbours, n)
    z = y.float() - (y.sum(0, dtype=torch.float64) / s).float()  # float32: S n, never S n in float64
    std = torch.linalg.vector_norm(z, dim=0, dtype=torch.float64).float()
    z /= torch.where(std > 0, std, torch.ones_like(std))  # a dead ommatidium: a zero column
    block = max(1, min(n, _CHUNK_ELEMENTS // n))
    tops = []
    for start in range(0, n, block):
        corr = (z[:, start : start + block].T @ z).abs_()  # (block, n)
        rows = torch.arange(corr.shape[0])
        corr[rows, rows + start] = float("inf")  # u itself first, whatever the rounding
        tops.append(corr.topk(k, dim=1).indices)
    top = torch.cat(tops)
    u = torch.arange(n)[:, None].expand(-1, k).reshape(-1)
    v = top.reshape(-1)
    keys = torch.unique(torch.cat([u * n + v, v * n + u]))  # sorted: by row, then column
    return keys // n, keys % n


def pair_matrix(rows: torch.Tensor, cols: torch.Tensor, values: torch.Tensor, n: int) -> torch.Tensor:
    """(nnz,) pairs and (nnz,) or (nnz, 3) values -> the (n, n) or (n, 3, n) sparse COO tensor T[u, s] or
    T[u, k, s] holding them (the masked entries; zero elsewhere), coalesced."""
    if values.dim() == 1:
        return torch.sparse_coo_tensor(
            torch.stack([rows, cols]), values, (n, n), is_coalesced=True, check_invariants=False
        )
    three = values.shape[1]
    k = torch.arange(three).repeat(len(rows))
    idx = torch.stack([rows.repeat_interleave(three), k, cols.repeat_interleave(three)])
    return torch.sparse_coo_tensor(idx, values.reshape(-1), (n, three, n), check_invariants=False).coalesce()


def masked_correlation(command, y_dot, y, rows, cols) -> torch.Tensor:
    """(S, 3), (S, n), (S, n), pairs (nnz,) -> (nnz, 3) sum_i command_i^k y_dot_i^u y_i^s at each pair
    (u, s) = (rows[p], cols[p]), in the inputs' dtype, a chunk of pairs at a time (S x chunk
    temporaries): n k S products instead of the dense n^2 S. The reference (any dtype and device) of
    ``pair_kernel.pair_sums``, the CPU float32 path."""
    chunk = max(1, _CHUNK_ELEMENTS // max(1, len(y)))
    out = [
        command.T @ (y_dot[:, rows[c : c + chunk]] * y[:, cols[c : c + chunk]])
        for c in range(0, len(rows), chunk)
    ]
    return torch.cat(out, 1).T if out else torch.zeros(0, 3, dtype=y.dtype)


def masked_second_moment(y, rows, cols) -> torch.Tensor:
    """(S, n), pairs (nnz,) -> (nnz,) sum_i y_i^u y_i^s at each pair, in y's dtype, chunked."""
    chunk = max(1, _CHUNK_ELEMENTS // max(1, len(y)))
    out = [(y[:, rows[c : c + chunk]] * y[:, cols[c : c + chunk]]).sum(0) for c in range(0, len(rows), chunk)]
    return torch.cat(out) if out else torch.zeros(0, dtype=y.dtype)


class MaskedHebbianAccumulator(nn.Module):
    """Buffers (float64 sums): locality (the neighbours per ommatidium); rows, cols (nnz,) int64 the
    mask's pairs (u, s), sorted; M_sum, N_sum (nnz, 3) [pair, k]; yy_sum (nnz,); y_sum (n,); My_sum,
    Ny_sum (n, 3); weights. The mask is empty until the first batch, whose images (at most MASK_SAMPLES
    of them) learn it (``neighbours`` per ommatidium)."""

    def __init__(self, n: int, neighbours: int, decay: float = 1.0):
        super().__init__()
        self.n, self.neighbours, self.decay = n, neighbours, decay
        f64 = torch.float64
        self.register_buffer("locality", torch.tensor(neighbours, dtype=torch.int64))  # checked on load
        self.register_buffer("rows", torch.zeros(0, dtype=torch.int64))
        self.register_buffer("cols", torch.zeros(0, dtype=torch.int64))
        self.register_buffer("M_sum", torch.zeros(0, 3, dtype=f64))
        self.register_buffer("N_sum", torch.zeros(0, 3, dtype=f64))
        self.register_buffer("yy_sum", torch.zeros(0, dtype=f64))
        for name in ("M_weight", "N_weight", "y_weight"):
            self.register_buffer(name, torch.zeros((), dtype=f64))
        self.register_buffer("y_sum", torch.zeros(n, dtype=f64))
        self.register_buffer("My_sum", torch.zeros(n, 3, dtype=f64))
        self.register_buffer("Ny_sum", torch.zeros(n, 3, dtype=f64))

    @property
    def has_mask(self) -> bool:
        return len(self.rows) > 0

    def set_mask(self, rows: torch.Tensor, cols: torch.Tensor) -> None:
        """Fix the mask's pairs (before any sum: the sums are only meaningful on one mask)."""
        if float(self.y_weight) > 0:
            raise RuntimeError("the mask of a masked accumulator is fixed once samples are in its sums")
        self.rows, self.cols = rows.to(torch.int64), cols.to(torch.int64)
        self.M_sum = torch.zeros(len(rows), 3, dtype=torch.float64)
        self.N_sum = torch.zeros(len(rows), 3, dtype=torch.float64)
        self.yy_sum = torch.zeros(len(rows), dtype=torch.float64)

    @torch.no_grad()
    def update(self, y, y_dot, torque=None, force=None, weight: float = 1.0) -> None:
        """As ``HebbianAccumulator.update``: S samples (S, n), (S, n), commands (S, 3)."""
        self.add(self.batch_sums(y, y_dot, torque, force), weight)

    @torch.no_grad()
    def batch_sums(self, y, y_dot, torque=None, force=None) -> dict[str, torch.Tensor]:
        """The sums of one batch by buffer name (the first batch also learns the mask from its images)."""
        if not self.has_mask:
            stride = -(-len(y) // MASK_SAMPLES)
            self.set_mask(*mask_from_images(y[::stride], self.neighbours))
        count = torch.tensor(float(y.shape[0]), dtype=torch.float64)
        fast = all(t.device.type == "cpu" and t.dtype == torch.float32 for t in (y, y_dot))
        sums, yy = {}, None
        for name, command in (("M", torque), ("N", force)):
            if command is not None:
                command = command.to(y.dtype)
                if fast and yy is None:  # the kernel: the correlation and the second moment in one pass
                    sums[f"{name}_sum"], yy = pair_sums(y, y_dot, command, self.rows, self.cols)
                else:
                    sums[f"{name}_sum"] = masked_correlation(command, y_dot, y, self.rows, self.cols)
                sums[f"{name}y_sum"] = (command.T @ y_dot).T
                sums[f"{name}_weight"] = count
        if yy is None:
            yy = (
                pair_sums(y, y_dot, None, self.rows, self.cols)[1]
                if fast
                else masked_second_moment(y, self.rows, self.cols)
            )
        sums.update(y_sum=y.sum(0), yy_sum=yy, y_weight=count)
        return sums

    @torch.no_grad()
    def add(self, sums: dict[str, torch.Tensor], weight: float = 1.0) -> None:
        """Fold ``batch_sums`` into the float64 buffers, each sample of ``weight`` (after the decay)."""
        for name, batch in sums.items():
            total = getattr(self, name)
            if self.decay != 1.0:
                total.mul_(self.decay)
            total.add_(batch.to(total.dtype), alpha=weight)

    # ---- the means, on the masked pairs ------------------------------------------------------------
    def mean_image(self) -> torch.Tensor:
        return self.y_sum / self.y_weight.clamp(min=1e-300)

    def _moment(self, name: str, centered: bool) -> torch.Tensor:
        w = getattr(self, f"{name}_weight").clamp(min=1e-300)
        m = getattr(self, f"{name}_sum") / w
        if centered:
            m = m - (getattr(self, f"{name}y_sum") / w)[self.rows] * self.mean_image()[self.cols, None]
        return m

    def M(self, centered: bool = True) -> torch.Tensor:
        """(nnz, 3) float64 M[u, k, s] at the pairs (u, s) (centred as ``HebbianAccumulator.M``)."""
        return self._moment("M", centered)

    def N(self, centered: bool = True) -> torch.Tensor:
        """(nnz, 3) float64 N[u, k, s] at the pairs (u, s)."""
        return self._moment("N", centered)

    def P(self) -> torch.Tensor:
        """(nnz,) float64 covariance of the image at the pairs (the diagonal among them)."""
        mean = self.mean_image()
        return self.yy_sum / self.y_weight.clamp(min=1e-300) - mean[self.rows] * mean[self.cols]

    def variances(self) -> torch.Tensor:
        """(n,) float64 the diagonal of P."""
        out = torch.zeros(self.n, dtype=torch.float64)
        diagonal = self.rows == self.cols
        out[self.rows[diagonal]] = self.P()[diagonal]
        return out

    def load_sums(self, state: dict[str, torch.Tensor]) -> None:
        """Continue from a ``state_dict`` (its mask and sums); ValueError naming what does not fit."""
        missing = sorted(set(self.state_dict()) - set(state))
        if missing:
            raise ValueError(f"no masked Hebbian sums {', '.join(missing)} (a dense-statistics checkpoint?)")
        if int(state["locality"]) != self.neighbours:
            raise ValueError(
                f"its mask keeps {int(state['locality'])} neighbours per ommatidium, not "
                f"bootstrap.locality = {self.neighbours}: a masked run keeps its mask's one"
            )
        nnz = len(state["rows"])
        for name, value in state.items():
            expected = getattr(self, name).shape[1:] if name in ("M_sum", "N_sum") else None
            if name in ("rows", "cols", "M_sum", "N_sum", "yy_sum") and (
                len(value) != nnz or (expected is not None and value.shape[1:] != expected)
            ):
                raise ValueError(f"masked Hebbian sum {name} of shape {tuple(value.shape)} for {nnz} pairs")
        for name, value in state.items():
            setattr(self, name, value.clone())

    def reduced(self) -> MaskedHebbianAccumulator:
        """A copy (the masked statistics run in one process: its mask is its own first batch's)."""
        out = MaskedHebbianAccumulator(self.n, self.neighbours, self.decay)
        out.load_sums(self.state_dict())
        return out
