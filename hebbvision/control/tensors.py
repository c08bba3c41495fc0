"""Control tensors: the n x 3 x n objects of eq. 10, dense or structured, behind one contraction.

    out^k = sum_{u, v} T^{uk}_v e^v y_u          (k = 1..3)

``DenseTensor`` stores T (n, 3, n) as a tensor (learned laws: Hebbian or backprop). ``GeometricTensor``
is the known-geometry law's tensor ``T^{uk}_v = w_v O^k_{vu}`` for a sparse operator O (S or grad) and
weights w (solid angles), stored as the operator: the contraction is then
``sum_v w_v e_v (O y)^k_v`` = ``<(O y) e>``, O(nnz) instead of O(n^2). Both are ``nn.Module``s whose
tensors are registered buffers (plastic, not trained) unless made parameters for backprop.
"""

from __future__ import annotations

import torch
from torch import nn

from ..eye.operators import flatten_operator

__all__ = [
    "ControlTensor",
    "DenseTensor",
    "GeometricTensor",
    "compute_dtype",
    "law_entries",
    "law_from_entries",
    "sparse_from_dense",
]


def compute_dtype(precision: str, device: str | torch.device = "cpu") -> torch.dtype:
    """``control.precision`` -> the dtype of a dense law's product on ``device``.

    "auto" is bfloat16 where that product is native and several times faster (CPUs with AMX or
    AVX512-BF16; CUDA GPUs of compute capability >= 8.0), float32 elsewhere: emulated bfloat16 would be
    slower than float32 and gain nothing.
    """
    if precision != "auto":
        return getattr(torch, precision)
    device = torch.device(device)
    if device.type == "cuda":
        fast = torch.cuda.is_available() and torch.cuda.get_device_capability(device) >= (8, 0)
    elif device.type == "cpu":
        fast = torch.backends.mkldnn.is_available() and (
            torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported()
        )
    else:
        fast = False
    return torch.bfloat16 if fast else torch.float32


class ControlTensor(nn.Module):
    """Interface: ``forward(y (B, n), e (B, n), weights=None) -> (B, 3)``; ``dense() -> (n, 3, n)``."""

    n: int

    def dense(self) -> torch.Tensor:
        raise NotImplementedError

    @property
    def dtype(self) -> torch.dtype:
        """The dtype its entries are stored in (without materializing a dense tensor)."""
        raise NotImplementedError


class DenseTensor(ControlTensor):
    """T (n, 3, n) held as a buffer (``trainable=False``) or an ``nn.Parameter`` (backprop).

    ``compute_dtype=torch.bfloat16`` runs the (B, n) @ (n, 3n) product in bfloat16 with float32
    accumulation (a frozen tensor's product matrix, in the compute dtype, is cached until the tensor
    changes): on CPUs with AMX or AVX512-BF16, and on recent GPUs, several times faster than float32,
    at ~0.4 % rounding per entry (tests bound the command's error). Trainable tensors always use their
    own dtype.
    """

    def __init__(
        self, tensor: torch.Tensor, trainable: bool = False, compute_dtype: torch.dtype | None = None
    ):
        super().__init__()
        if tensor.dim() != 3 or tensor.shape[1] != 3 or tensor.shape[0] != tensor.shape[2]:
            raise ValueError(f"a control tensor is (n, 3, n); got {tuple(tensor.shape)}")
        self.n = tensor.shape[0]
        self.compute_dtype = compute_dtype
        if trainable:
            self.tensor = nn.Parameter(tensor.clone())
        else:
            self.register_buffer("tensor", tensor.clone())

    def _matrix(self, like: torch.Tensor) -> torch.Tensor:
        """(n, 3n) T[u, k, v] with columns (u, k), contiguous, in the compute dtype.

        A frozen tensor's copy is cached until the tensor changes (in-place edits bump ``_version``):
        the product with a contiguous right operand is faster than with the transposed view
        (benchmarks/README.md). A trainable tensor is used as is, in
        its own dtype, so gradients flow into it.
        """
        flat = self.tensor.reshape(self.n * 3, self.n)
        if self.tensor.requires_grad:
            return flat.T.to(like.dtype)  # a no-op in its own dtype, so gradients flow into it
        cd = self.compute_dtype or like.dtype
        key = (cd, flat.device, flat.data_ptr(), self.tensor._version)
        cache = self.__dict__.setdefault("_cast_cache", {})
        if key not in cache:
            cache.clear()
            cache[key] = flat.T.to(cd).contiguous()
        return cache[key]

    def forward(self, y: torch.Tensor, e: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
        """(B, n), (B, n) -> (B, 3): one (B, n) @ (n, 3n) product, then the y-weighted sum over u.

        ``weights`` (B, n), if given, multiply e first (used by the nearness-weighted oracle laws).
        """
        if weights is not None:
            e = e * weights
        n = self.n
        matrix = self._matrix(e)
        z = (e.to(matrix.dtype) @ matrix).to(y.dtype)  # (B, 3n): sum_v T[u, k, v] e_v
        return torch.bmm(y[:, None, :], z.reshape(-1, n, 3))[:, 0]

    def dense(self) -> torch.Tensor:
        return self.tensor

    @property
    def dtype(self) -> torch.dtype:
        return self.tensor.dtype


class GeometricTensor(ControlTensor):
    """T^{uk}_v = w_v O^k_{vu} from an eye's sparse operator (3, n, n) (S or grad) and weights (n,)."""

    def __init__(self, operator: torch.Tensor, weights: torch.Tensor):
        super().__init__()
        self.n = operator.shape[1]
        flat = flatten_operator(operator.coalesce()).to_sparse_coo().coalesce()
        # the sparse operator as index/value buffers, so .to(device, dtype) and state_dict work
        self.register_buffer("indices", flat.indices())
        self.register_buffer("values", flat.values())
        self.register_buffer("weights", weights.clone())

    def operator(self, like: torch.Tensor) -> torch.Tensor:
        """(3n, n) sparse CSR in ``like``'s dtype and device, built once per (dtype, device, buffer)."""
        values = self.values.to(like.dtype)
        key = (like.dtype, like.device, self.values.data_ptr())
        cache = self.__dict__.setdefault("_csr_cache", {})
        if key not in cache:
            cache.clear()  # buffers moved or changed: older entries are stale
            coo = torch.sparse_coo_tensor(self.indices, values, (3 * self.n, self.n), check_invariants=False)
            cache[key] = coo.coalesce().to_sparse_csr()
        return cache[key]

    def apply(self, y: torch.Tensor) -> torch.Tensor:
        """(B, n) -> (B, n, 3): the operator applied to each image."""
        out = self.operator(y) @ y.T.contiguous()  # (3n, B)
        return out.T.reshape(-1, 3, self.n).transpose(1, 2)

    def forward(self, y: torch.Tensor, e: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
        """(B, n), (B, n) -> (B, 3) = sum_v w_v e_v (O y)_v  (= <(O y) e>)."""
        w = self.weights.to(e.dtype) * e
        if weights is not None:
            w = w * weights
        o = (self.operator(y) @ y.T.contiguous()).reshape(3, self.n, -1)  # [k, v, b] = (O y)^k_v
        # an elementwise product and a sum in o's own layout: einsum's path for it and bmm over a
        # permuted view are slower (benchmarks/README.md)
        return (o * w.T[None]).sum(1).T

    def dense(self) -> torch.Tensor:
        """(n, 3, n) T[u, k, v] = w_v O[k, v, u] materialized (for comparison with learned tensors)."""
        shape = (3 * self.n, self.n)
        op = torch.sparse_coo_tensor(self.indices, self.values, shape, check_invariants=False).to_dense()
        op = op.reshape(3, self.n, self.n)  # [k, v, u]
        return (op * self.weights[None, :, None]).permute(2, 0, 1).contiguous()

    @property
    def dtype(self) -> torch.dtype:
        return self.values.dtype


def sparse_from_dense(tensor: torch.Tensor, dtype: torch.dtype = torch.float32) -> GeometricTensor:
    """A (n, 3, n) tensor T[u, k, v] with few non-zeros (a locality-masked learned tensor, dense or sparse
    COO) as the sparse contraction of ``GeometricTensor``: O^k_{vu} = T[u, k, v] with unit weights, so that
    sum_{u,v} T^{uk}_v e^v y_u = sum_v e_v (O y)^k_v, O(nnz) instead of O(n^2) (in ``dtype``, exact)."""
    n = tensor.shape[0]
    if tensor.is_sparse:  # every stored entry kept, zero or not: a masked law's pattern is its mask
        tensor = tensor.coalesce()
        idx, values = tuple(tensor.indices()), tensor.values()
    else:
        idx = tensor.nonzero(as_tuple=True)  # (u, k, v)
        values = tensor[idx]
    indices = torch.stack([idx[1], idx[2], idx[0]])  # [k, v, u]
    op = torch.sparse_coo_tensor(indices, values.to(dtype), (3, n, n), check_invariants=True).coalesce()
    return GeometricTensor(op, torch.ones(n, dtype=dtype))


def law_entries(name: str, tensor: torch.Tensor) -> dict[str, torch.Tensor]:
    """A learned (n, 3, n) tensor as checkpoint entries: dense -> {name: float32 tensor}; sparse COO (a
    masked law) -> {name.indices: (3, nnz) int32 [u, k, v], name.values: (nnz,) float32}: its entries
    only (n = 30,000, k = 7: ~10 MB instead of 10.8 GB)."""
    if not tensor.is_sparse:
        return {name: tensor.float()}
    tensor = tensor.coalesce()
    return {f"{name}.indices": tensor.indices().to(torch.int32), f"{name}.values": tensor.values().float()}


def law_from_entries(entries: dict[str, torch.Tensor], name: str, n: int) -> torch.Tensor | None:
    """The (n, 3, n) tensor ``name`` of checkpoint ``entries`` (``law_entries``'s inverse: dense, or sparse
    COO from its indices and values); None if neither form is there; ValueError if it does not fit n."""
    if name in entries:
        return entries[name]
    idx, values = entries.get(f"{name}.indices"), entries.get(f"{name}.values")
    if idx is None or values is None:
        return None
    idx = idx.long()
    bounds = torch.tensor([n, 3, n])[:, None]
    if (
        idx.dim() != 2
        or idx.shape[0] != 3
        or values.shape != (idx.shape[1],)
        or (idx.numel() and bool(((idx < 0) | (idx >= bounds)).any()))
    ):
        raise ValueError(
            f"its sparse tensor {name} ({tuple(idx.shape)} indices, {tuple(values.shape)} "
            f"values) is not a (3, nnz) index set within ({n}, 3, {n}) with nnz values"
        )
    return torch.sparse_coo_tensor(idx, values, (n, 3, n), check_invariants=False).coalesce()
