"""Physics of the batched rigid body (eq. 1): conservation laws, dissipation, symmetry, accuracy."""

import math

import pytest
import torch

from hebbvision import BodyParams, BodyState, NonFiniteStateError, RigidBody
from hebbvision.body.geometry import quat_normalize, rotation_distance

F64 = torch.float64
# A deliberately anisotropic, non-diagonal inertia: (I w) x w is then nonzero and precesses w.
INERTIA = torch.tensor([[2.0, 0.3, 0.1], [0.3, 3.0, 0.2], [0.1, 0.2, 4.0]], dtype=F64)


def random_state(n, gen, dtype=F64, speed=2.0):
    q = quat_normalize(torch.randn(n, 4, generator=gen, dtype=F64))
    p = torch.randn(n, 3, generator=gen, dtype=F64)
    w = speed * torch.randn(n, 3, generator=gen, dtype=F64)
    v = torch.randn(n, 3, generator=gen, dtype=F64)
    return BodyState(q.to(dtype), p.to(dtype), w.to(dtype), v.to(dtype))


def body(damping=(0.0, 0.0), inertia=INERTIA, dtype=F64, dt=0.01, mass=1.5):
    return RigidBody(BodyParams(inertia.to(dtype), mass, *damping), dt)


def zeros_like_input(s):
    return torch.zeros_like(s.omega), torch.zeros_like(s.v)


def test_free_body_conserves_energy_and_world_momenta(gen):
    """No input, no damping: kinetic energy, world angular and linear momentum are invariants.

    Tolerances are the truncation error of a 4th-order method, not rounding (float64): over 20 s at
    dt = 0.01 s, |w| <~ 3 rad/s the measured worst relative drifts are 1.6e-9 (energy), 1.1e-6
    (angular momentum about the origin, which the bodies drift 20 m away from), 3.7e-7 (linear
    momentum); halving dt divides the momentum drifts by 16 = 2^4, as a 4th-order method must.
    """
    b, s = body(), random_state(32, gen, speed=1.0)
    e0, l0, k0 = b.kinetic_energy(s), b.world_angular_momentum(s), b.world_linear_momentum(s)
    tau, f = zeros_like_input(s)
    for _ in range(2000):
        s = b.step(s, tau, f)
    assert ((b.kinetic_energy(s) - e0).abs() / e0).max() < 1e-8
    assert ((b.world_angular_momentum(s) - l0).norm(dim=-1) / l0.norm(dim=-1)).max() < 3e-6
    assert ((b.world_linear_momentum(s) - k0).norm(dim=-1) / k0.norm(dim=-1)).max() < 1e-6


def test_damped_free_body_loses_energy_monotonically(gen):
    b, s = body(damping=(2.0, 1.5)), random_state(16, gen)
    tau, f = zeros_like_input(s)
    energies = [b.kinetic_energy(s)]
    for _ in range(500):
        s = b.step(s, tau, f)
        energies.append(b.kinetic_energy(s))
    e = torch.stack(energies)
    assert (e[1:] < e[:-1]).all()
    assert (e[-1] < 0.2 * e[0]).all()


def test_constant_torque_from_rest_keeps_omega_parallel(gen):
    """Isotropic inertia: (I w) x w = 0, so w(t) stays on the line of tau (also with damping)."""
    b = body(damping=(0.2, 0.1), inertia=2.5 * torch.eye(3, dtype=F64))
    s = random_state(8, gen).replace(omega=torch.zeros(8, 3, dtype=F64), v=torch.zeros(8, 3, dtype=F64))
    tau = torch.randn(8, 3, generator=gen, dtype=F64)
    for _ in range(300):
        s = b.step(s, tau, torch.zeros_like(tau))
        sin = torch.linalg.cross(s.omega, tau).norm(dim=-1) / (s.omega.norm(dim=-1) * tau.norm(dim=-1))
        assert sin.max() < 1e-12
        assert ((s.omega * tau).sum(-1) > 0).all()
    # and its magnitude follows the first-order response tau/eps (1 - exp(-eps t / I))
    t = 300 * b.dt
    expected = tau.norm(dim=-1) / 0.2 * (1 - math.exp(-0.2 * t / 2.5))
    assert torch.allclose(s.omega.norm(dim=-1), expected, rtol=1e-9)


def test_integrator_is_fourth_order(gen):
    """Halving dt divides the pose and velocity error by ~16 (2^4) against a fine reference."""
    s0 = random_state(4, gen)
    tau = torch.randn(4, 3, generator=gen, dtype=F64)
    f = torch.randn(4, 3, generator=gen, dtype=F64)

    def run(dt):
        b, s = body(damping=(0.3, 0.2), dt=dt), s0
        for _ in range(round(1.0 / dt)):
            s = b.step(s, tau, f)
        return s

    ref = run(1 / 1280)
    errs = []
    for dt in (0.1, 0.05):
        s = run(dt)
        errs.append(rotation_distance(s.rotation, ref.rotation).max() + (s.p - ref.p).norm(dim=-1).max())
    order = math.log2(float(errs[0] / errs[1]))
    assert 3.6 < order < 4.6, order


@pytest.mark.slow
def test_attitude_stays_orthonormal_for_3000_steps(gen):
    """float32, 3,000 second-order steps (30 s) of a tumbling body: ||r^T r - I|| <= 1e-6. The quaternion
    is renormalized every step, so the error does not grow with the step count (1e5 steps took minutes
    of per-op dispatch and held the same bound)."""
    b = body(dtype=torch.float32, dt=0.01)
    b.check = False  # the finite checks are tested below; here only the attitude update matters
    s = random_state(2, gen, torch.float32, speed=5.0)
    tau, f = zeros_like_input(s)
    for _ in range(3_000):
        s = b.step(s, tau, f)
    r = s.rotation
    err = (r.transpose(-1, -2) @ r - torch.eye(3)).abs().max()
    assert err <= 1e-6, err
    assert torch.allclose(torch.linalg.det(r), torch.ones(2), atol=1e-6)


def test_batch_equals_single_bodies(gen):
    b, s = body(damping=(0.1, 0.1)), random_state(6, gen)
    tau = torch.randn(6, 3, generator=gen, dtype=F64)
    f = torch.randn(6, 3, generator=gen, dtype=F64)
    batch = s
    singles = [s[i] for i in range(6)]
    for _ in range(100):
        batch = b.step(batch, tau, f)
        singles = [b.step(x, tau[i : i + 1], f[i : i + 1]) for i, x in enumerate(singles)]
    joined = BodyState.cat(singles)
    for k in ("q", "p", "omega", "v"):
        assert torch.allclose(getattr(batch, k), getattr(joined, k), atol=1e-14, rtol=0)


def test_float32_agrees_with_float64(gen):
    s64 = random_state(8, gen)
    s32 = BodyState(*(getattr(s64, k).float() for k in ("q", "p", "omega", "v")))
    tau = torch.randn(8, 3, generator=gen, dtype=F64)
    b64, b32 = body(damping=(0.1, 0.1)), body(damping=(0.1, 0.1), dtype=torch.float32)
    for _ in range(200):
        s64 = b64.step(s64, tau, tau)
        s32 = b32.step(s32, tau.float(), tau.float())
    # 200 steps, each adding ~1e-7 relative rounding: 1e-4 leaves room for growth through coupling.
    assert rotation_distance(s32.rotation.double(), s64.rotation).max() < 1e-4
    assert (s32.p.double() - s64.p).abs().max() < 1e-4
    assert (s32.omega.double() - s64.omega).abs().max() < 1e-4


def test_first_order_moves_with_the_commanded_twist(gen):
    """Constant (w, v) for 1 s in 100 steps equals one exact SE(3) exponential."""
    b, s = body(dt=0.01), random_state(5, gen)
    w, v = torch.randn(5, 3, generator=gen, dtype=F64), torch.randn(5, 3, generator=gen, dtype=F64)
    s_many, s_one = s, RigidBody(b.params, 1.0).step_velocity(s, w, v)
    for _ in range(100):
        s_many = b.step_velocity(s_many, w, v)
    assert rotation_distance(s_many.rotation, s_one.rotation).max() < 1e-12
    assert torch.allclose(s_many.p, s_one.p, atol=1e-12)


@pytest.mark.parametrize("where", ["input", "state"])
def test_non_finite_names_the_bad_bodies(where, gen):
    b, s = body(), random_state(10, gen)
    tau, f = zeros_like_input(s)
    if where == "input":
        tau[3, 1] = float("nan")
        tau[7, 0] = float("inf")
    else:
        s = s.replace(omega=s.omega.clone())
        s.omega[3, 1] = float("nan")
        s.omega[7, 0] = float("inf")
    with pytest.raises(NonFiniteStateError, match=r"indices \[3, 7\]") as info:
        b.step(s, tau, f)
    assert info.value.bodies == [3, 7]


def test_rejects_bad_dt():
    with pytest.raises(ValueError, match="dt"):
        RigidBody(BodyParams(INERTIA, 1.0, 0.0, 0.0), 0.0)
