"""The control laws in the simulator: tensor form = formulas, estimator signs, damping, convergence,
command signs against the true-state PD law, and the contrast conditions."""

import pytest
import torch
from conftest import config_path, sphere_world

from hebbvision import load_config
from hebbvision.body.geometry import DEG, random_poses_around, rotation_distance, so3_log
from hebbvision.control import (
    DenseTensor,
    alpha_range,
    contrast_matrix,
    hessian_check,
    law_from_config,
    make_law,
    modified_contrast,
    rotation_tensor,
    saturate_motion,
    translation_tensor,
)
from hebbvision.eye.registry import get_eye
from hebbvision.render.renderer import EyeRenderer
from hebbvision.sim.simulator import Simulator

FAST = ["--render.backend", "embree", "--optics.subrays", "4"]


def sim_for(world, *extra):
    return Simulator(load_config(config_path("smoke"), [*FAST, "--world.name", world, *extra]))


# ---- tensor form ---------------------------------------------------------------------------------
def test_tensor_form_equals_the_integrals_and_the_dense_tensor():
    """eq. 10 with A = w_v S_vu equals <(Sy) e> computed directly, and the dense materialization."""
    eye = get_eye("buchner71")
    gen = torch.Generator().manual_seed(0)
    y, e = torch.rand(5, eye.n, generator=gen), torch.randn(5, eye.n, generator=gen)
    w = eye.solid_angles.float()
    for tensor, op in ((rotation_tensor(eye), eye.rotation), (translation_tensor(eye), eye.gradient)):
        direct = torch.einsum("n,bn,bnk->bk", w, e, op(y))
        torch.testing.assert_close(tensor(y, e), direct, rtol=1e-5, atol=1e-6)
        dense = DenseTensor(tensor.dense())
        torch.testing.assert_close(dense(y, e), direct, rtol=1e-4, atol=1e-5)


def test_bfloat16_contraction_stays_close_to_float32():
    """The bfloat16 product (float32 accumulation) of a dense tensor: commands within 2 % (rms over the
    batch) of float32 on images of a smooth world, and the cached copy follows in-place changes."""
    eye = get_eye("buchner71")
    dense = rotation_tensor(eye).dense()
    gen = torch.Generator().manual_seed(2)
    coeff = torch.randn(4, 3, generator=gen)
    y = 0.5 + 0.2 * torch.tanh(coeff @ eye.directions.float().T)  # smooth, mean-grey images
    e = 0.05 * torch.randn(4, eye.n, generator=gen) + 0.1 * (coeff[:, :1] * eye.directions[:, 1].float())
    exact = DenseTensor(dense)(y, e)
    fast = DenseTensor(dense, compute_dtype=torch.bfloat16)
    rel = (fast(y, e) - exact).norm() / exact.norm()
    assert 0 < rel < 0.02
    fast.tensor.mul_(-2.0)  # in place: the cached bfloat16 copy must be refreshed
    rel = (fast(y, e) + 2.0 * exact).norm() / (2.0 * exact.norm())
    assert rel < 0.02


def test_precision_auto_picks_bfloat16_only_where_it_is_native():
    """control.precision: explicit names map to their dtype; auto is bfloat16 exactly where this CPU
    has a native bfloat16 product (AMX or AVX512-BF16), float32 on devices without one."""
    from hebbvision.control import compute_dtype

    assert compute_dtype("float32") is torch.float32 and compute_dtype("bfloat16") is torch.bfloat16
    native = torch.backends.mkldnn.is_available() and (
        torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported()
    )
    assert compute_dtype("auto", "cpu") is (torch.bfloat16 if native else torch.float32)
    assert compute_dtype("auto", "meta") is torch.float32


def test_pd_law_is_eq8():
    eye = get_eye("icosphere", subdivisions=2)
    law = make_law("pd", eye, k_p=1.3, k_d=0.4, alpha=0.25, inertia_norm=2.0, mass=3.0)
    gen = torch.Generator().manual_seed(1)
    y, yd, g = (torch.rand(3, eye.n, generator=gen) for _ in range(3))
    tau, f = law(y, yd, g)
    w = eye.solid_angles.float()
    sy, gy = eye.rotation(y), eye.gradient(y)
    avg = lambda a, b: torch.einsum("n,bnk,bn->bk", w, a, b)  # noqa: E731
    torch.testing.assert_close(
        tau, 2.0 * 1.3 * avg(sy, g - y) - 0.4 * 2.0 * avg(sy, yd), rtol=1e-4, atol=1e-6
    )
    torch.testing.assert_close(
        f, 0.25 * 3.0 * (1.3 * avg(gy, g - y) - 0.4 * avg(gy, yd)), rtol=1e-4, atol=1e-6
    )


def test_wrong_order_and_wrong_eye_are_clear_errors():
    eye = get_eye("icosphere", subdivisions=2)
    with pytest.raises(ValueError, match=r"first-order system.*--dynamics\.order first"):
        make_law("flow", eye, order="second")
    law = make_law("pd", eye)
    with pytest.raises(ValueError, match="n = 162 ommatidia; got images of 1398"):
        law(torch.rand(1, 1398), torch.rand(1, 1398), torch.rand(1, 1398))


# ---- velocity estimators ------------------------------------------------------------------------
@pytest.mark.parametrize("world", ["forest", "house"])
def test_velocity_estimators_point_the_right_way(world):
    """omega . <(Sy) y_dot> > 0 under pure rotation, v . <(grad y) y_dot> > 0 under pure translation,
    for >= 99% of random states (y_dot: the simulator's finite difference, no filter, no quantization).

    K = 64 sub-rays: the translational estimate at fly speeds is a small signal, and the Monte Carlo
    acceptance's noise in y_dot flips it for some states at small K (measured, house, 0.6 m/s: 95%
    right at K = 16, 100% at K = 64; forest, 0.3 m/s: 79% at K = 4, 92% at K = 7, 98% at K = 16).
    """
    flags = [
        "--dynamics.order",
        "first",
        "--optics.filter",
        "none",
        "--optics.quantize",
        "false",
        "--optics.subrays",
        "64",
    ]
    with sim_for(world, *flags) as sim:
        law = make_law("flow", sim.eye, order="first")
        gen = torch.Generator().manual_seed(2)
        r, p = sim.random_free_poses(100, gen)
        w = torch.nn.functional.normalize(torch.randn(100, 3, generator=gen), dim=-1)  # 1 rad/s
        v = 0.6 * torch.nn.functional.normalize(torch.randn(100, 3, generator=gen), dim=-1)  # 0.6 m/s
        zero = torch.zeros(100, 3)
        fractions = []
        for omega, vel, idx in ((w, zero, 0), (zero, v, 1)):
            obs0 = sim.reset(r, p)
            obs = sim.step(omega, vel)
            est = law.velocity_estimates(obs0.y, obs.y_dot)[idx]
            truth = omega if idx == 0 else vel
            fractions.append(float(((est * truth).sum(-1) > 0).float().mean()))
    assert fractions[0] >= 0.99 and fractions[1] >= 0.99, fractions


def test_damping_laws_stop_the_body_faster_than_natural_damping():
    """Second order, random initial velocities: |omega| and |v| after 1 s, damping law vs none."""
    with sim_for("forest", "--control.k_d", "0.5") as sim:
        gen = torch.Generator().manual_seed(3)
        r, p = sim.random_free_poses(8, gen)
        w0, v0 = torch.randn(8, 3, generator=gen), 0.2 * torch.randn(8, 3, generator=gen)
        speeds = {}
        for name in ("none", "damping"):
            law = law_from_config(sim.cfg, sim.eye, name)
            obs = sim.reset(r, p)
            sim.state = sim.state.replace(omega=w0.clone(), v=v0.clone())
            for _ in range(int(1.0 / sim.dt)):
                obs = sim.step(*law(obs.y, obs.y_dot, obs.y))
            speeds[name] = (obs.state.omega.norm(dim=-1).mean(), obs.state.v.norm(dim=-1).mean())
    assert speeds["damping"][0] < 0.5 * speeds["none"][0], speeds
    assert speeds["damping"][1] < speeds["none"][1], speeds


# ---- convergence ---------------------------------------------------------------------------------
def servo(sim, law, steps, rot_error=5 * DEG, trans_error=0.1, n=4, seed=4):
    goal = sim.goal()
    r, p = random_poses_around(
        goal.rotation, goal.position, n, rot_error, trans_error, generator=torch.Generator().manual_seed(seed)
    )
    obs = sim.reset(r, p)
    for _ in range(steps):
        obs = sim.step(*law(obs.y, obs.y_dot, goal.y, obs.mu))
    rot = rotation_distance(goal.rotation.expand(n, 3, 3), obs.state.rotation) / DEG
    return rot, (obs.state.p - goal.position).norm(dim=-1)


@pytest.mark.parametrize("world", ["forest", "house"])
@pytest.mark.parametrize(
    ("law", "order", "steps", "k_p"),
    [("pd", "second", 800, 1.0), ("flow", "first", 400, 3.0), ("flow-exact", "first", 400, 3.0)],
)
def test_laws_converge_from_small_offsets(world, law, order, steps, k_p):
    """5 deg and 10 cm off the goal, K = 4: final rotation error <= 1 deg (measured 0.1-0.4 deg) and the
    translation error down to <= 6.5 cm (measured 1-6 cm; translation is the slow, weakly observable
    direction: C's translational eigenvalues are ~40x smaller than the rotational ones)."""
    with sim_for(world, "--dynamics.order", order, "--control.k_p", str(k_p)) as sim:
        rot, trans = servo(sim, law_from_config(sim.cfg, sim.eye, law), steps)
    assert rot.max() <= 1.0, rot
    assert trans.max() <= 0.065, trans


@pytest.mark.parametrize("world", ["forest", "house"])
def test_photometric_baseline_converges(world):
    with sim_for(world, "--dynamics.order", "first", "--control.k_p", "2.0") as sim:
        rot, trans = servo(sim, law_from_config(sim.cfg, sim.eye, "photometric"), 300)
    assert rot.max() <= 1.0 and trans.max() <= 0.02, (rot, trans)


def _states_near_goal(sim, n, gen, rotate: bool, translate: bool):
    goal = sim.goal()
    r, p = random_poses_around(
        goal.rotation,
        goal.position,
        n,
        5 * DEG if rotate else 0.0,
        0.1 if translate else 0.0,
        exact=False,
        generator=gen,
    )
    w = 0.3 * torch.randn(n, 3, generator=gen) if rotate else torch.zeros(n, 3)
    v = 0.05 * torch.randn(n, 3, generator=gen) if translate else torch.zeros(n, 3)
    sim.reset(r, p)
    obs = sim.step(w, v)  # first order: y_dot is the image motion of exactly this velocity
    return goal, obs


@pytest.mark.parametrize("law", ["pd", "photometric", "damping"])
def test_commands_agree_with_the_true_state_pd_law(law):
    """tau . (-k_p phi - k_d omega) > 0 with rotation offsets and f . (-k_p p - k_d v) > 0 with
    translation offsets, for most states near the goal (forest, no photoreceptor filter so y_dot is
    the current image motion). With both offsets at once the rotation-translation coupling of C mixes
    the two; that fraction is printed, not asserted."""
    flags = ["--dynamics.order", "first", "--optics.filter", "none"]
    with sim_for("forest", *flags) as sim:
        ctrl = make_law(law, sim.eye, k_d=0.5, order="second")
        gen = torch.Generator().manual_seed(5)
        fractions = {}
        for case, rotate, translate in (("rot", True, False), ("trans", False, True), ("both", True, True)):
            goal, obs = _states_near_goal(sim, 64, gen, rotate, translate)
            tau, f = ctrl(obs.y, obs.y_dot, goal.y, obs.mu)
            s = obs.state
            phi = so3_log(goal.rotation.expand(64, 3, 3).transpose(1, 2) @ s.rotation)
            p_body = (s.rotation.transpose(1, 2) @ (s.p - goal.position)[..., None])[..., 0]
            agree_tau = ((tau * (-phi - 0.5 * s.omega)).sum(-1) > 0).float().mean()
            agree_f = ((f * (-p_body - 0.5 * s.v)).sum(-1) > 0).float().mean()
            fractions[case] = (round(float(agree_tau), 3), round(float(agree_f), 3))
    print(law, fractions)
    if law != "damping":  # pure damping has no proportional term to agree with phi or p
        # measured (pd): rot 1.00, trans 0.875, both 1.00 / 0.45
        assert fractions["rot"][0] >= 0.9 and fractions["trans"][1] >= 0.8, fractions
    else:
        assert fractions["rot"][0] >= 0.5 and fractions["trans"][1] >= 0.5, fractions


# ---- observability ---------------------------------------------------------------------------------
def test_contrast_is_the_hessian_in_a_smooth_world():
    """Inside the smooth sphere the finite-difference Hessian of J equals C(g, mu_g) closely, also
    off centre where mu varies and the rotation-translation blocks are nonzero."""
    eye = get_eye("buchner71")
    with EyeRenderer(sphere_world(), eye, subrays=1, backend="embree", dtype=torch.float64) as rend:
        r, p = torch.eye(3, dtype=torch.float64), torch.tensor([3.0, -2.0, 1.0], dtype=torch.float64)
        hess, c = hessian_check(rend, r, p, 1e-3, 1e-3)
    assert (hess - c).norm() / hess.norm() < 0.05
    assert c[:3, 3:].abs().max() > 0.01 * c.abs().max()  # the coupling blocks are exercised


def test_modified_contrast_equals_contrast_for_constant_nearness():
    eye = get_eye("buchner71")
    y = torch.rand(eye.n, generator=torch.Generator().manual_seed(6), dtype=torch.float64)
    mu = torch.full_like(y, 0.25)
    torch.testing.assert_close(modified_contrast(eye, y, mu, 0.25), contrast_matrix(eye, y, mu))


@pytest.mark.parametrize("world", ["forest", "house"])
def test_full_contrast_and_condition_3_hold_at_the_default_goal(world):
    with sim_for(world) as sim:
        goal = sim.goal()
        c = contrast_matrix(sim.eye, goal.y, goal.mu)
        assert torch.linalg.eigvalsh(c).min() > 0  # Condition 1
        lo_hi = alpha_range(sim.eye, goal.y, goal.mu)
        assert lo_hi is not None and lo_hi[0] < sim.cfg.control.alpha < lo_hi[1]  # Condition 3 at the default


# ---- motion saturation ------------------------------------------------------------------------------
def test_motion_saturation_is_homogeneous_and_tames_only_the_spikes():
    gen = torch.Generator().manual_seed(0)
    y_dot = 0.01 * torch.randn(5, 200, generator=gen)
    y_dot[:, 7] = 5.0  # an edge crossing: 500x the smooth flow
    alpha = 4.0
    out = saturate_motion(y_dot, alpha)
    c = alpha * y_dot.abs().mean(-1, keepdim=True)
    assert bool((out.abs() <= c).all()) and float(out[:, 7].max()) < 0.2  # the spike is cut to ~c
    small = y_dot.abs() < 0.1 * c
    torch.testing.assert_close(out[small], y_dot[small], rtol=4e-3, atol=0)  # the flow passes unchanged
    torch.testing.assert_close(saturate_motion(3.0 * y_dot, alpha), 3.0 * out)  # degree-1 homogeneous
    torch.testing.assert_close(saturate_motion(-y_dot, alpha), -out)  # odd
    zero = torch.zeros(2, 200)
    assert saturate_motion(zero, alpha).eq(0).all() and saturate_motion(y_dot, None) is y_dot


def test_motion_saturation_sharpens_the_translation_estimate_in_the_forest():
    """The known-geometry estimator <(grad y) y_dot> under pure translation at K = 4 in the forest: a
    few ommatidia where silhouette edges cross dominate it; saturating y_dot (alpha 4) lets the whole
    eye vote. Measured on these 100 states: mean cosine to v 0.58 -> 0.86; the rotation estimate
    under pure rotation 0.91 -> 0.92."""
    flags = ["--dynamics.order", "first", "--optics.filter", "none", "--optics.quantize", "false"]
    with sim_for("forest", *flags) as sim:
        law = make_law("flow", sim.eye, order="first")
        goal = sim.goal()
        gen = torch.Generator().manual_seed(5)
        r, p = random_poses_around(
            goal.rotation, goal.position, 100, 10 * DEG, 0.2, exact=False, generator=gen
        )
        w = 0.5 * torch.randn(100, 3, generator=gen)
        v = 0.1 * torch.randn(100, 3, generator=gen)
        zero = torch.zeros(100, 3)
        cosines = {}
        for name, omega, vel, idx in (("w", w, zero, 0), ("v", zero, v, 1)):
            obs0 = sim.reset(r, p)
            y_dot = sim.step(omega, vel).y_dot
            truth = omega if idx == 0 else vel
            for alpha in (None, 4.0):
                law.motion_saturation = alpha
                est = law.velocity_estimates(obs0.y, y_dot)[idx]
                cosines[name, alpha] = float(torch.nn.functional.cosine_similarity(est, truth, dim=-1).mean())
    assert cosines["v", 4.0] > cosines["v", None] + 0.15, cosines
    assert cosines["w", 4.0] > cosines["w", None] - 0.05, cosines
