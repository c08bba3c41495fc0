"""The Hebbian sums: the accumulators against brute force, the BLAS Gram products against torch's, and
the bootstrap plan's batches."""

import torch

from hebbvision.learning import HebbianAccumulator, Plan
from hebbvision.learning.hebbian import gram, self_gram


def test_accumulator_matches_brute_force():
    gen = torch.Generator().manual_seed(0)
    n, s = 7, 50
    y, yd, tau, f = (
        torch.rand(s, n, generator=gen),
        torch.randn(s, n, generator=gen),
        torch.randn(s, 3, generator=gen),
        torch.randn(s, 3, generator=gen),
    )
    acc = HebbianAccumulator(n)
    acc.update(y[:20], yd[:20], torque=tau[:20], weight=0.01)
    acc.update(y[20:], yd[20:], torque=tau[20:], force=f[20:], weight=0.01)
    m = torch.einsum("ik,iu,is->uks", tau.double(), yd.double(), y.double()) / s
    n_mean = torch.einsum("ik,iu,is->uks", f[20:].double(), yd[20:].double(), y[20:].double()) / 30
    torch.testing.assert_close(acc.M(centered=False), m)
    torch.testing.assert_close(acc.N(centered=False), n_mean)
    ybar = y.double().mean(0)  # the centring uses the mean image over all samples
    m_c = torch.einsum("ik,iu,is->uks", tau.double(), yd.double(), y.double() - ybar) / s
    torch.testing.assert_close(acc.M(), m_c)
    torch.testing.assert_close(acc.P(), torch.cov(y.double().T, correction=0))
    a, _b = acc.tensors("covariance")
    torch.testing.assert_close(a, torch.einsum("uks,sv->ukv", m_c, acc.P()))
    a_none, _ = acc.tensors("none", centered=False)
    torch.testing.assert_close(a_none, m)
    a_inv, _ = acc.tensors("inverse-covariance", ridge=1e-3)
    assert a_inv.shape == (n, 3, n) and torch.isfinite(a_inv).all()


def test_blas_grams_match_torch_products():
    """The CPU float32 path (OpenBLAS sgemm / ssyrk) against float64 torch products, on contiguous and
    strided inputs; other dtypes and autograd inputs take torch's product itself."""
    gen = torch.Generator().manual_seed(1)
    s = torch.rand(300, 41, generator=gen)
    t = torch.randn(300, 17, generator=gen)
    for left, right in ((s, t), (s[:, ::2], t[::1, 3:]), (s.T.contiguous().T, t)):
        ref = left.double().T @ right.double()
        out = gram(left, right)
        assert out.dtype == torch.float32 and out.shape == ref.shape and out.is_contiguous()
        torch.testing.assert_close(out.double(), ref, rtol=1e-5, atol=1e-4)
        sym = self_gram(left)
        torch.testing.assert_close(sym.double(), left.double().T @ left.double(), rtol=1e-5, atol=1e-4)
        assert torch.equal(sym, sym.T)
    assert gram(s.double(), t.double()).dtype == torch.float64
    torch.testing.assert_close(gram(s.double(), t.double()), s.double().T @ t.double())
    grad = s.clone().requires_grad_()
    assert gram(grad, t).requires_grad and self_gram(grad).requires_grad


def test_plan_alternates_and_covers_every_batch():
    plan = Plan(5, 3)
    kinds = [plan.kind(j) for j in range(plan.total)]
    assert kinds[:6] == [
        ("torque", 0),
        ("force", 0),
        ("torque", 1),
        ("force", 1),
        ("torque", 2),
        ("force", 2),
    ]
    assert sorted(k for k in kinds if k[0] == "torque") == [("torque", i) for i in range(5)]
    assert sorted(k for k in kinds if k[0] == "force") == [("force", i) for i in range(3)]
