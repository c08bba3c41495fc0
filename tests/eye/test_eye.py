"""Eye maps and the discrete ∇ / S operators, checked against analytic references."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial import Delaunay

from hebbvision.eye import operators as ops
from hebbvision.eye.registry import EyeError, available_eyes, get_eye

A = torch.tensor([0.3, -0.7, 0.5], dtype=torch.float64)


def _rel_err(est: torch.Tensor, ref: torch.Tensor) -> float:
    """Median over ommatidia of |est − ref| / |ref|, where ref does not vanish.

    Where it does (x·y's gradient at the poles, which an icosphere has as vertices) the ratio is 0/0 or
    inf, and one NaN makes torch's median NaN.
    """
    size = ref.norm(dim=-1)
    keep = size > 1e-9 * float(size.max())
    return float(((est - ref).norm(dim=-1)[keep] / size[keep]).median())


def _linear(s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """y = a·s and its tangent gradient a − (a·s)s."""
    y = s @ A
    return y, A - y[:, None] * s


def _harmonic_xy(s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """y = x·y (a degree-2 spherical harmonic) and its tangent gradient (y, x, 0) − 2xy s."""
    y = s[:, 0] * s[:, 1]
    ambient = torch.stack([s[:, 1], s[:, 0], torch.zeros_like(y)], dim=1)
    return y, ambient - 2.0 * y[:, None] * s


@pytest.fixture(scope="module")
def buchner():
    return get_eye("buchner71")


@pytest.fixture(scope="module")
def ico3():
    return get_eye("icosphere", subdivisions=3)


def test_registry_lists_entries_and_rejects_unknown_names():
    assert {"buchner71", "icosphere", "fibonacci", "pinhole", "csv", "compoundray"} <= set(available_eyes())
    with pytest.raises(ValueError, match=r"available: .*buchner71"):
        get_eye("no-such-eye")


def test_buchner71_matches_the_data_note(buchner):
    assert buchner.n == 1398
    assert torch.allclose(buchner.directions.norm(dim=1), torch.ones(1398, dtype=torch.float64))
    # The right eye is the left eye mirrored (y -> -y).
    mirrored = buchner.directions[:699] * torch.tensor([1.0, -1.0, 1.0], dtype=torch.float64)
    assert torch.allclose(buchner.directions[699:], mirrored)
    # fsee's acceptance: 1.1 × mean (per-eye Delaunay) interommatidial angle, 6.54° on average.
    assert math.degrees(float(buchner.acceptance_fwhm.mean())) == pytest.approx(6.54, abs=0.01)
    assert math.degrees(float(buchner.acceptance_fwhm.mean())) / 1.1 == pytest.approx(5.95, abs=0.01)
    # Operator neighbours span both eyes with long edges dropped: somewhat shorter on average.
    assert 5.5 < math.degrees(float(buchner.neighbor_angles().mean())) < 6.0


def test_buchner71_per_eye_delaunay_reproduces_5_95_degrees(buchner):
    """The data note's statistic, recomputed independently from the raw stereographic digitisation."""
    import importlib.resources

    text = importlib.resources.files("hebbvision").joinpath("data/buchner71_stereographic_xy_left_eye.csv")
    xy = np.loadtxt(text.read_text().splitlines(), delimiter=",", comments="#")
    tri = Delaunay(xy).simplices
    edges = ops.symmetric_edges(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]))
    per = ops.mean_neighbor_angles(buchner.directions[:699].numpy(), edges)
    assert math.degrees(per.mean()) == pytest.approx(5.95, abs=0.01)
    assert math.degrees(per.min()) == pytest.approx(3.84, abs=0.01)


def test_buchner71_solid_angles_cover_the_eye_but_not_the_blind_spot(buchner):
    w = buchner.solid_angles
    total = float(w.sum()) / (4 * math.pi)
    # ≥ the 91.8% within 5° of an axis; < 1: the blind spot behind the fly is not swallowed.
    assert 0.918 < total < 0.97
    # Clip property: no cell exceeds the cap of radius 1.5 × local spacing around its axis.
    r_max = ops.CELL_CLIP_RATIO * buchner.neighbor_angles()
    assert torch.all(w <= 2 * math.pi * (1 - torch.cos(r_max)) + 1e-12)
    assert torch.all(w > 0)


@pytest.mark.parametrize("name,kwargs", [("icosphere", {"subdivisions": 3}), ("fibonacci", {"n": 1000})])
def test_full_sphere_solid_angles_sum_to_4pi(name, kwargs):
    w = get_eye(name, **kwargs).solid_angles
    assert float(w.sum()) == pytest.approx(4 * math.pi, rel=1e-6)
    assert float(w.max() / w.min()) < 1.5  # near-uniform eyes, near-uniform cells


def test_operator_rows_sum_to_zero_and_are_tangent(buchner):
    g = buchner.gradient_operator().to_dense()  # (3, n, n)
    assert torch.allclose(g.sum(dim=2), torch.zeros(3, buchner.n, dtype=torch.float64), atol=1e-9)
    # Every coefficient vector ∇_iu lies in the tangent plane at s_i, so ∇y ⟂ s for any y.
    radial = torch.einsum("kiu,ik->iu", g, buchner.directions)
    assert float(radial.abs().max()) < 1e-9
    constant = torch.full((2, buchner.n), 0.7, dtype=torch.float64)
    assert float(buchner.gradient(constant).abs().max()) < 1e-9


@pytest.mark.parametrize(
    "name,key,sizes,linear_bounds,harmonic_bounds",
    [
        ("icosphere", "subdivisions", [2, 3, 4], [0.03, 0.01, 0.003], [0.08, 0.025, 0.007]),
        ("fibonacci", "n", [500, 2000, 8000], [0.012, 0.004, 0.001], [0.04, 0.01, 0.003]),
    ],
)
def test_gradient_converges_with_resolution(name, key, sizes, linear_bounds, harmonic_bounds):
    """Median relative error against the analytic tangent gradient, for a·s and for x·y."""
    eyes = [get_eye(name, **{key: size}) for size in sizes]
    for function, bounds in ((_linear, linear_bounds), (_harmonic_xy, harmonic_bounds)):
        errors = []
        for eye in eyes:
            y, ref = function(eye.directions)
            errors.append(_rel_err(eye.gradient(y), ref))
        assert all(e < b for e, b in zip(errors, bounds)), (function.__name__, errors)
        # At least first order in the spacing (which halves per step here): error ratio > 2 per step.
        assert errors[0] > 2 * errors[1] > 4 * errors[2], (function.__name__, errors)


def test_rotation_operator_on_linear_function_is_s_cross_a(ico3):
    s = ico3.directions
    y, _ = _linear(s)
    sy = ico3.rotation(y)
    ref = torch.linalg.cross(s, A.expand_as(s))
    assert _rel_err(sy, ref) < 0.01
    # S is s × ∇ entry by entry.
    assert torch.allclose(sy, torch.linalg.cross(s, ico3.gradient(y)), atol=1e-12)


def test_sphere_integral_identities(ico3):
    """⟨∇y⟩ = 2⟨y s⟩ = (8π/3) a, ⟨Sy⟩ = 0, ⟨Sy Syᵀ⟩ = (4π/3)(|a|² I − a aᵀ) for y = a·s."""
    w = ico3.solid_angles
    y, _ = _linear(ico3.directions)
    grad, rot = ico3.gradient(y), ico3.rotation(y)
    assert torch.allclose(w @ grad, (8 * math.pi / 3) * A, rtol=0.01, atol=0.0)
    assert float((w @ rot).norm()) < 0.02
    contrast = torch.einsum("i,ik,il->kl", w, rot, rot)
    ref = (4 * math.pi / 3) * (A.dot(A) * torch.eye(3, dtype=torch.float64) - torch.outer(A, A))
    assert torch.allclose(contrast, ref, atol=0.02 * float(ref.abs().max()))


def test_batched_application_matches_dense_operator(ico3):
    y = torch.randn(4, ico3.n, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    dense = ico3.gradient_operator().to_dense()
    assert torch.allclose(ico3.gradient(y), torch.einsum("kiu,bu->bik", dense, y), atol=1e-12)
    y32 = y.float()
    out = ico3.to(dtype=torch.float32).gradient(y32)
    assert out.dtype == torch.float32 and torch.allclose(out.double(), ico3.gradient(y), atol=1e-4)


def test_permuted_eye_keeps_the_set_and_permutes_operators(ico3):
    p = ico3.permuted(seed=7)
    perm = p.permutation
    assert p.identity_set() == ico3.identity_set() and p.identity() != ico3.identity()
    assert p.identity() == ico3.permuted(seed=7).identity()  # seeded
    assert torch.equal(p.directions, ico3.directions[perm])
    assert torch.equal(p.solid_angles, ico3.solid_angles[perm])
    assert torch.equal(p.acceptance_fwhm, ico3.acceptance_fwhm[perm])
    for new, old in (
        (p.gradient_operator(), ico3.gradient_operator()),
        (p.rotation_operator(), ico3.rotation_operator()),
    ):
        expected = old.to_dense()[:, perm][:, :, perm]  # P ∇ Pᵀ
        assert torch.allclose(new.to_dense(), expected, atol=1e-12)
    twice = p.permuted(seed=3)
    assert torch.equal(twice.directions, ico3.directions[twice.permutation])


def test_csv_round_trip_and_malformed_lines(tmp_path, ico3):
    raw = ico3.directions.numpy() * np.linspace(0.5, 2.0, ico3.n)[:, None]  # loader must normalise
    path = tmp_path / "eye.csv"
    path.write_text("x,y,z\n" + "\n".join(",".join(repr(float(v)) for v in row) for row in raw) + "\n")
    eye = get_eye("csv", path=path)
    assert torch.allclose(eye.directions, ico3.directions, atol=1e-15)
    assert eye.identity() == get_eye("csv", path=path).identity()
    for bad, line in (("1,2\n", 3), ("1,2,banana\n", 3), ("0,0,0\n", 3)):
        broken = tmp_path / "broken.csv"
        broken.write_text("x,y,z\n1,0,0\n" + bad + "0,1,0\n0,0,1\n-1,0,0\n")
        with pytest.raises(ValueError, match=f"line {line}"):
            get_eye("csv", path=broken)


def test_compoundray_round_trip_and_malformed_lines(tmp_path, ico3):
    d = ico3.directions.numpy()
    acceptance = np.linspace(0.05, 0.1, ico3.n)
    rows = np.concatenate([d * 0.3, d, acceptance[:, None], np.zeros((ico3.n, 1))], axis=1)
    path = tmp_path / "fly.eye"
    path.write_text("\n".join(" ".join(repr(float(v)) for v in row) for row in rows) + "\n")
    eye = get_eye("compoundray", path=path)
    assert torch.allclose(eye.directions, ico3.directions, atol=1e-15)
    assert torch.allclose(eye.acceptance_fwhm, torch.from_numpy(acceptance))
    lines = path.read_text().splitlines()
    lines[4] = "1 2 3 4 5 6 7"  # one column short, on line 5
    path.write_text("\n".join(lines))
    with pytest.raises(ValueError, match="line 5"):
        get_eye("compoundray", path=path)


def test_pinhole_geometry_and_operators():
    width, height, fov = 40, 30, 90.0
    eye = get_eye("pinhole", width=width, height=height, fov_deg=fov)
    assert eye.n == width * height
    assert eye.neighbors.shape[1] == 2 * (2 * width * height - width - height)
    # Exact pixel solid angles sum to the pyramid's: 4 asin(sin(α/2) sin(β/2)), α, β full apex angles.
    half_h = math.radians(fov) / 2
    half_v = math.atan(math.tan(half_h) * height / width)
    assert float(eye.solid_angles.sum()) == pytest.approx(4 * math.asin(math.sin(half_h) * math.sin(half_v)))
    top_left = eye.directions[0]
    assert top_left[1] > 0 and top_left[2] > 0  # +Y left, +Z up, row 0 at the top
    assert math.degrees(math.atan2(float(top_left[1]), float(top_left[0]))) < fov / 2
    y, ref = _linear(eye.directions)
    assert _rel_err(eye.gradient(y), ref) < 1e-3
    y2, ref2 = _harmonic_xy(eye.directions)
    assert _rel_err(eye.gradient(y2), ref2) < 5e-3


def test_duplicate_directions_are_rejected(tmp_path):
    path = tmp_path / "dup.csv"
    path.write_text("1,0,0\n0,1,0\n0,0,1\n-1,0,0\n0,-1,0\n2,0,0\n")
    with pytest.raises(EyeError, match="lines 1 and 6 are the same direction: remove one"):
        get_eye("csv", path=path)
