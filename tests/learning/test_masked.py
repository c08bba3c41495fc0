"""Masked Hebbian statistics (large eyes): the masked sums against the dense reference on the masked
entries, the mask from image blocks against the dense covariance's, the uncalibrated-eye (permutation)
invariance, the sparse law's calibration, controller, checkpoint, resume and TensorBoard images."""

import pytest
import torch
from conftest import TINY

from hebbvision import load_config
from hebbvision.config import ConfigError
from hebbvision.control import DenseTensor
from hebbvision.control.tensors import law_entries, law_from_entries, sparse_from_dense
from hebbvision.learning import Bootstrapper, HebbianAccumulator, calibration_factor, locality_mask
from hebbvision.learning import masked as masked_module
from hebbvision.learning.masked import (
    MaskedHebbianAccumulator,
    calibration_capacity,
    mask_from_images,
    masked_correlation,
    masked_second_moment,
    statistics_mode,
)
from hebbvision.learning.pair_kernel import pair_sums
from hebbvision.programs.train import resume_from, save_learner_checkpoint
from hebbvision.runs.checkpoint import CheckpointError, load_checkpoint, load_controller
from hebbvision.runs.tensorboard import receptive_field_images
from hebbvision.sim.simulator import Simulator


def smooth_images(s: int, n: int, seed: int) -> torch.Tensor:
    """(s, n) images of a 1-D smooth random field (neighbours correlate), in [0, 1]."""
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(s, n + 8, generator=gen).cumsum(1)
    return torch.sigmoid(x[:, 4:-4] - x.mean(1, keepdim=True) + 0.1 * torch.randn(s, n, generator=gen))


def test_mask_from_image_blocks_is_the_dense_covariances_mask(monkeypatch):
    monkeypatch.setattr(masked_module, "_CHUNK_ELEMENTS", 300)  # blocks of 5 rows: many blocks
    y = smooth_images(400, 60, 0)
    y[:, 17] = 0.5  # a dead ommatidium: no variance
    rows, cols = mask_from_images(y, 7)
    dense = locality_mask(torch.cov(y.double().T, correction=0), 7)
    assert torch.equal(torch.stack([rows, cols]), dense.nonzero().T)  # the same pairs, sorted the same
    assert len(rows) < 60 * 14 and bool((rows == cols).sum() == 60)


def test_masked_sums_are_the_dense_sums_on_the_masked_entries():
    gen = torch.Generator().manual_seed(3)
    y, n = smooth_images(90, 40, 1).double(), 40  # float64: both sums exact to rounding
    yd = torch.randn(90, n, generator=gen, dtype=torch.float64)
    tau, f = (torch.randn(90, 3, generator=gen, dtype=torch.float64) for _ in range(2))
    dense, masked = HebbianAccumulator(n, decay=0.9), MaskedHebbianAccumulator(n, 5, decay=0.9)
    for acc in (dense, masked):
        acc.update(y[:40], yd[:40], torque=tau[:40], weight=0.01)
        acc.update(y[40:], yd[40:], torque=tau[40:], force=f[40:], weight=0.01)
    r, c = masked.rows, masked.cols
    assert torch.equal(
        locality_mask(torch.cov(y[:40].double().T, correction=0), 5).nonzero().T, torch.stack([r, c])
    )  # (the first batch's images learned the mask)
    for centered in (True, False):
        torch.testing.assert_close(masked.M(centered), dense.M(centered)[r, :, c], rtol=1e-9, atol=1e-14)
        torch.testing.assert_close(masked.N(centered), dense.N(centered)[r, :, c], rtol=1e-9, atol=1e-14)
    torch.testing.assert_close(masked.P(), dense.P()[r, c], rtol=1e-9, atol=1e-14)
    torch.testing.assert_close(masked.variances(), dense.P().diagonal(), rtol=1e-9, atol=1e-14)
    torch.testing.assert_close(masked.mean_image(), dense.mean_image())
    with pytest.raises(RuntimeError, match="fixed"):
        masked.set_mask(r, c)


@pytest.mark.parametrize(("n", "samples"), [(37, 100), (2100, 300), (40000, 50)])  # tiles of 128, 128, 26:
def test_pair_kernel_matches_the_torch_reference(n, samples):  # one; three, the last partial; two
    gen = torch.Generator().manual_seed(n)
    y, yd, c = (torch.randn(samples, m, generator=gen) for m in (n, n, 3))
    rows = torch.sort(torch.randint(0, n, (500,), generator=gen)).values
    cols = torch.randint(0, n, (500,), generator=gen)
    m, yy = pair_sums(y, yd, c, rows, cols)
    assert m.dtype == torch.float32 and m.shape == (500, 3) and yy.shape == (500,)
    m_ref = masked_correlation(c.double(), yd.double(), y.double(), rows, cols)
    torch.testing.assert_close(m.double(), m_ref, rtol=1e-4, atol=1e-4 * float(m_ref.abs().max()))
    yy_ref = masked_second_moment(y.double(), rows, cols)
    torch.testing.assert_close(yy.double(), yy_ref, rtol=1e-4, atol=1e-4 * float(yy_ref.abs().max()))
    alone = pair_sums(y, yd, None, rows, cols)
    assert alone[0] is None
    torch.testing.assert_close(alone[1].double(), yy_ref, rtol=1e-4, atol=1e-4 * float(yy_ref.abs().max()))


def test_statistics_mode_resolves_auto_and_refuses_what_masked_sums_cannot_serve():
    b = load_config("configs/forest.yaml").bootstrap
    assert statistics_mode(b, 1398) == "dense" and statistics_mode(b, 8600) == "masked"
    dense = load_config("configs/forest.yaml", ["--bootstrap.locality", "null"]).bootstrap
    assert statistics_mode(dense, 30000) == "dense"
    for args, message in (
        (["--bootstrap.normalization", "covariance"], "normalization none"),
        (["--bootstrap.locality", "null"], "locality"),
    ):
        b = load_config("configs/forest.yaml", ["--bootstrap.statistics", "masked", *args]).bootstrap
        with pytest.raises(ConfigError, match=message):
            statistics_mode(b, 1398)
    with pytest.raises(ConfigError, match="one process"):
        statistics_mode(load_config("configs/forest.yaml").bootstrap, 8600, world_size=2)
    assert [calibration_capacity(2048, n) for n in (1398, 2500, 8600, 30000)] == [2048, 2048, 595, 256]
    assert calibration_capacity(100, 30000) == 100  # never more than asked


def run(cfg, eye=None):
    sim = Simulator(cfg, eye=eye)
    boot = Bootstrapper(cfg, sim)
    for j in boot.remaining_batches():
        boot.learn(j, boot.fly(j))
    return boot, sim


@pytest.fixture(scope="module")
def masked_run():
    cfg = load_config("configs/smoke.yaml", [*TINY, "--bootstrap.statistics", "masked"])
    boot, sim = run(cfg)
    yield cfg, boot, sim, boot.snapshot()
    sim.close()


def test_permuted_eye_learns_the_permuted_mask_and_law(masked_run):
    """No geometry in the masked statistics either: the shuffled eye learns the shuffled mask and law."""
    cfg, _boot, sim, snap = masked_run
    perm_eye = sim.eye.permuted(11)
    boot_p, sim_p = run(cfg, eye=perm_eye)
    perm = perm_eye.permutation
    t, tp = snap.tensors, boot_p.snapshot().tensors
    for key in ("A", "B"):
        mine = tp[key].coalesce()
        u, k, v = mine.indices()
        moved = torch.sparse_coo_tensor(
            torch.stack([perm[u], k, perm[v]]), mine.values(), mine.shape, check_invariants=True
        )
        ref = t[key].coalesce()
        moved = moved.coalesce()
        assert torch.equal(moved.indices(), ref.indices())
        scale = float(ref.values().abs().max())
        torch.testing.assert_close(moved.values(), ref.values(), rtol=1e-3, atol=1e-4 * scale)
    assert tp["c_a"] == pytest.approx(t["c_a"], rel=1e-4) and tp["c_b"] == pytest.approx(t["c_b"], rel=1e-4)
    sim_p.close()


def test_sparse_law_calibrates_and_controls_as_its_dense_form(masked_run):
    _cfg, boot, sim, snap = masked_run
    t = snap.tensors
    assert t["A"].is_sparse and t["A_raw"].is_sparse
    nnz = t["A"].coalesce().values().numel()
    assert nnz == 3 * len(boot.acc.rows) < 0.02 * 3 * sim.eye.n**2
    dense_raw = t["A_raw"].to_dense()
    c_dense = calibration_factor(DenseTensor(dense_raw), boot.reservoirs["torque"], t["y_offset"], 4.0)
    assert t["c_a"] == pytest.approx(c_dense, rel=1e-9)
    gen = torch.Generator().manual_seed(0)
    y, e = torch.rand(4, sim.eye.n, generator=gen), torch.randn(4, sim.eye.n, generator=gen)
    exact = DenseTensor(t["A"].to_dense().double())(y.double(), e.double())
    fast = sparse_from_dense(t["A"])(y, e).double()
    torch.testing.assert_close(fast, exact, rtol=1e-4, atol=1e-4 * float(exact.abs().max()))
    tags = receptive_field_images(sim.eye, t["B"], 5, "B")
    assert [tag for tag, _ in tags] == [f"tensors/B_receptive_field_{a}" for a in "xyz"]
    for (_, image), (_, ref) in zip(tags, receptive_field_images(sim.eye, t["B"].to_dense(), 5, "B")):
        assert (image == ref).all()


def test_masked_checkpoint_stores_entries_loads_and_resumes(masked_run, tmp_path):
    cfg, boot, sim, snap = masked_run
    path = tmp_path / "checkpoint.safetensors"
    save_learner_checkpoint(path, boot, snap, 1.0, {})
    tensors, _meta = load_checkpoint(path)
    assert "A" not in tensors and "acc.M_sum" in tensors and "P" not in tensors
    assert tensors["acc.M_sum"].shape == (len(boot.acc.rows), 3)
    ctrl = load_controller(path, eye=sim.eye)
    y = torch.rand(3, sim.eye.n)
    a, b = ctrl(y, torch.zeros_like(y), y * 0.9)
    a_ref, b_ref = boot.controller(snap)(y, torch.zeros_like(y), y * 0.9)
    torch.testing.assert_close((a, b), (a_ref, b_ref))
    again = Bootstrapper(cfg, Simulator(cfg))
    resume_from(path, again)
    for name, value in boot.acc.state_dict().items():
        assert torch.equal(again.acc.state_dict()[name], value), name
    again.sim.close()
    dense_cfg = load_config("configs/smoke.yaml", [*TINY, "--bootstrap.statistics", "dense"])
    with Simulator(dense_cfg) as dense_sim, pytest.raises(CheckpointError, match="masked Hebbian sums"):
        resume_from(path, Bootstrapper(dense_cfg, dense_sim))


def test_sparse_law_entries_round_trip_and_bad_ones_are_refused():
    t = torch.sparse_coo_tensor(
        torch.tensor([[0, 2], [1, 0], [2, 1]]), torch.tensor([1.5, -2.0]), (3, 3, 3), check_invariants=True
    )
    entries = law_entries("A", t)
    assert set(entries) == {"A.indices", "A.values"} and entries["A.indices"].dtype == torch.int32
    assert torch.equal(law_from_entries(entries, "A", 3).to_dense(), t.to_dense())
    assert law_from_entries({}, "A", 3) is None
    dense = torch.ones(3, 3, 3)
    assert law_entries("B", dense)["B"] is not None and law_from_entries({"B": dense}, "B", 3) is dense
    with pytest.raises(ValueError, match=r"within \(2, 3, 2\)"):
        law_from_entries(entries, "A", 2)
