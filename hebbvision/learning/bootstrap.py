"""Algorithm 1, batched: episodes of constant random commands from rest, Hebbian accumulation,
A = P M and B = P N, calibration, Prop. 9 diagnostics.

Batches of ``sim.batch_size`` episodes are numbered j = 0, 1, ...; batch j's randomness (poses,
commands, its world) comes from a generator seeded by (run.seed, j) alone, so a run split over
torch.distributed ranks (rank r takes j = r, r + R, ...) or resumed from a checkpoint sees exactly the
same episodes as one uninterrupted process. Torque and force batches alternate while both remain.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..control import DenseTensor, Gains, TensorController, compute_dtype, law_from_config
from ..dynamics import BodyState
from ..geometry import DEG, quat_to_matrix, random_poses_around, se3_exp
from .calibration import Reservoir, calibration_factor
from .hebbian import HebbianAccumulator

__all__ = [
    "Bootstrapper",
    "Episodes",
    "HeldOut",
    "Plan",
    "finish_tensors",
    "known_geometry_cosines",
    "learned_controller",
    "prop9_correlations",
]


@dataclass(frozen=True)
class Plan:
    """Which batches exist: ``torque`` batches learn M, ``force`` batches learn N."""

    torque_batches: int
    force_batches: int

    @staticmethod
    def from_config(cfg) -> Plan:
        b, size = cfg.bootstrap, cfg.sim.batch_size
        return Plan(-(-b.episodes // size), -(-b.force_episodes // size))

    @property
    def total(self) -> int:
        return self.torque_batches + self.force_batches

    def kind(self, j: int) -> tuple[str, int]:
        """Batch j -> ("torque" | "force", index among batches of that kind); alternating while both last."""
        both = 2 * min(self.torque_batches, self.force_batches)
        if j < both:
            return ("torque", j // 2) if j % 2 == 0 else ("force", j // 2)
        rest = j - both
        return (
            ("torque", both // 2 + rest)
            if self.torque_batches > self.force_batches
            else ("force", both // 2 + rest)
        )


def batch_generator(seed: int, j: int) -> torch.Generator:
    return torch.Generator().manual_seed(int(seed) * 1_000_003 + j)


@dataclass
class HeldOut:
    """States near the goal of the main world, for comparing laws on identical inputs (no filter).

    y (S, n), y_dot (S, n), g (n,), mu (S, n)
    """

    y: torch.Tensor
    y_dot: torch.Tensor
    g: torch.Tensor
    mu: torch.Tensor

    @staticmethod
    def sample(sim, count: int, seed: int) -> HeldOut:
        gen = torch.Generator().manual_seed(seed + 7919)
        goal = sim.goal()
        r, p = random_poses_around(
            goal.rotation, goal.position, count, 10 * DEG, 0.2, exact=False, generator=gen
        )
        xi = torch.cat(
            [0.5 * torch.randn(count, 3, generator=gen), 0.1 * torch.randn(count, 3, generator=gen)], -1
        )
        dq, dp = se3_exp(sim.dt * xi.to(r.dtype))
        r1, p1 = r @ quat_to_matrix(dq), p + (r @ dp[..., None])[..., 0]
        v0, v1 = sim.renderer.render(r, p), sim.renderer.render(r1, p1)
        return HeldOut(v1.y, (v1.y - v0.y) / sim.dt, goal.y, v1.mu)


def mean_cosine(a: torch.Tensor, b: torch.Tensor) -> float:
    """Mean over rows of the cosine of (S, 3) vectors; scale-free (torch's cosine_similarity clamps the
    norm product at 1e-8, which zeroes fly-scale torques of ~1e-13 N m)."""
    a, b = a.double(), b.double()
    a = a / a.norm(dim=-1, keepdim=True).clamp(min=1e-300)
    b = b / b.norm(dim=-1, keepdim=True).clamp(min=1e-300)
    return float((a * b).sum(-1).mean())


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


def cross_with_directions(m: torch.Tensor, directions: torch.Tensor) -> torch.Tensor:
    """Remark 3: N^{u.}_s = s_u x M^{u.}_s (cross product over the k index). Uses the directions."""
    s = directions.to(m.dtype)[:, None, :].expand(-1, m.shape[2], -1)  # (n, n_s, 3)
    return torch.linalg.cross(s, m.transpose(1, 2)).transpose(1, 2)


def learned_controller(
    a_tensor: torch.Tensor,
    b_tensor: torch.Tensor,
    cfg,
    name: str = "bootstrapped",
    y_offset: torch.Tensor | None = None,
    trainable: bool = False,
    device: str | torch.device | None = None,
):
    """The tensor controller with learned, calibrated tensors (n, 3, n) and the config's gains
    (``trainable``: the tensors are ``nn.Parameter``s, for the backprop comparison; ``device``: where it
    will run, default ``run.device``, which resolves ``control.precision: auto``).

    Calibrated tensors estimate velocities in physical units, so the body scales are ||I|| and m
    (second order) or 1 and 1 (first order), without alpha: the learned law approximates
    -k_p phi - k_d omega and -k_p p - k_d v directly.
    """
    d, c = cfg.dynamics, cfg.control
    inertia_norm = d.body_params().inertia_norm
    second = d.order == "second"
    gains = Gains(c.k_p, c.k_d if second else 0.0, inertia_norm if second else 1.0, d.mass if second else 1.0)
    compute = compute_dtype(c.precision, cfg.run.device if device is None else device)
    return TensorController(
        DenseTensor(a_tensor.float(), trainable, compute_dtype=compute),
        DenseTensor(b_tensor.float(), trainable, compute_dtype=compute),
        gains,
        d.order,
        name=name,
        y_offset=y_offset,
    )


@dataclass(frozen=True)
class Episodes:
    """One batch of episodes, every step a sample (S = episodes x steps, time-major).

    kind: "torque" | "force"; y, y_dot (S, n); signal (S, 3): the command (or with Remark 2 the sensed
    velocity) each sample is correlated with; std: the commands' sigma.
    """

    kind: str
    episodes: int
    y: torch.Tensor
    y_dot: torch.Tensor
    signal: torch.Tensor
    std: float


def finish_tensors(a_raw: torch.Tensor, b_raw: torch.Tensor, y_offset, reservoirs: dict) -> dict:
    """Learned (n, 3, n) estimates [u = y_dot's index, k, s = y's index] -> the controller's tensors:
    the index swap into eq. 10's order, then the sign-and-scale calibration on the reservoirs.

    Returns raw A, B (swapped), calibration factors, calibrated A, B and y_offset. Used by Hebbian
    bootstrapping and by the backprop forward-model recipe alike.
    """
    a_raw, b_raw = a_raw.permute(2, 1, 0).contiguous(), b_raw.permute(2, 1, 0).contiguous()
    torque, force = reservoirs["torque"], reservoirs["force"]
    c_a = calibration_factor(DenseTensor(a_raw), torque, y_offset) if torque.filled() else 1.0
    c_b = calibration_factor(DenseTensor(b_raw), force, y_offset) if force.filled() else 1.0
    return {
        "A_raw": a_raw,
        "B_raw": b_raw,
        "c_a": c_a,
        "c_b": c_b,
        "A": c_a * a_raw,
        "B": c_b * b_raw,
        "y_offset": y_offset,
    }


class Bootstrapper:
    """Runs Algorithm 1 on a Simulator; ``state()``/``load_state()`` for checkpoints and resume."""

    def __init__(self, cfg, sim, rank: int = 0, world_size: int = 1, accumulate: bool = True):
        self.cfg, self.sim, self.rank, self.world_size = cfg, sim, rank, world_size
        self.plan = Plan.from_config(cfg)
        self.main_world = sim.world
        # accumulate=False: only fly episodes (the backprop forward-model recipe), no 94 MB of sums
        self.acc = HebbianAccumulator(sim.eye.n, cfg.bootstrap.decay) if accumulate else None
        cap = cfg.bootstrap.calibration_samples
        self.reservoirs = {
            "torque": Reservoir(cap, sim.eye.n),
            "force": Reservoir(cap, sim.eye.n),
        }
        self.next_batch = 0
        self.episodes_done = 0
        self._collection = None
        self._world_key = "main"

    # ---- worlds ------------------------------------------------------------------------------------
    def _use_world(self, kind: str, index: int) -> None:
        want_main = kind == "torque" or self.cfg.bootstrap.force_worlds == "main"
        key = "main" if want_main else index % self.cfg.bootstrap.collection_size
        if key == self._world_key:
            return
        if want_main:
            world = self.main_world
        else:
            if self._collection is None:
                from ..scenes import WorldCollection

                self._collection = WorldCollection(
                    seed=self.cfg.world.seed + 1, size=self.cfg.bootstrap.collection_size
                )
            world = self._collection[key]
        self.sim.set_world(world)
        self._world_key = key

    # ---- one batch ---------------------------------------------------------------------------------
    def fly_batch(self, j: int) -> Episodes:
        """Fly batch j's episodes (its world, poses and commands from its generator alone) and fill the
        calibration reservoir; returns every step's samples. Shared by Hebbian and backprop learning, so
        both see exactly the same data at equal episodes."""
        cfg, sim, b = self.cfg, self.sim, self.cfg.bootstrap
        kind, index = self.plan.kind(j)
        self._use_world(kind, index)
        gen = batch_generator(cfg.run.seed, j)
        total = b.episodes if kind == "torque" else b.force_episodes
        size = min(cfg.sim.batch_size, total - index * cfg.sim.batch_size)
        r, p = sim.random_free_poses(size, gen)
        std = b.torque_std if kind == "torque" else b.force_std
        command = std * torch.randn(size, 3, generator=gen, dtype=sim.dtype).to(sim.device)
        zero = torch.zeros_like(command)
        tau, force = (command, zero) if kind == "torque" else (zero, command)
        obs = sim.reset(r, p, nearness=False)
        efference = BodyState.at_rest(torch.tensor([[1.0, 0, 0, 0]]).expand(size, 4).to(sim.dtype), zero)
        steps = max(1, round(b.duration / sim.dt))
        ys, y_dots, signals = [], [], []
        for t in range(steps):
            obs = sim.step(tau, force, nearness=False)
            efference = sim.body.step(efference, tau, force)  # the agent's own body model, pose-free
            predicted = efference.omega if kind == "torque" else efference.v
            sensed = obs.state.omega if kind == "torque" else obs.state.v
            ys.append(obs.y)
            y_dots.append(obs.y_dot)
            signals.append(sensed if b.remark2 else command)
            keys = torch.rand(size, generator=gen, dtype=torch.float64)  # drawn every step: determinism
            if t in (steps // 2, steps - 1):
                self.reservoirs[kind].add(obs.y, obs.y_dot, predicted, keys)
        return Episodes(kind, size, torch.cat(ys), torch.cat(y_dots), torch.cat(signals), std)

    def run_batch(self, j: int) -> int:
        """Run batch j (all its episodes) and accumulate; returns the number of episodes."""
        return self.accumulate(self.fly_batch(j))

    def accumulate(self, ep: Episodes) -> int:
        """The Hebbian update of one flown batch (Algorithm 1, steps 2-4); returns its episodes."""
        self.acc.update(
            ep.y,
            ep.y_dot,
            torque=ep.signal if ep.kind == "torque" else None,
            force=ep.signal if ep.kind == "force" else None,
            weight=self.sim.dt,
        )
        return ep.episodes

    def run_batches(self, batches: list[int], callback=None) -> None:
        for j in batches:
            self.episodes_done += self.run_batch(j)
            self.next_batch = j + self.world_size
            if callback is not None:
                callback(j)

    def my_batches(self) -> list[int]:
        """This rank's remaining batch indices."""
        start = self.next_batch if self.next_batch else self.rank
        return list(range(start, self.plan.total, self.world_size))

    # ---- results -----------------------------------------------------------------------------------
    def tensors(self, acc: HebbianAccumulator | None = None, reservoirs: dict | None = None) -> dict:
        """Learned tensors from the (reduced) accumulator and (merged) reservoirs: raw A, B, calibration
        factors, calibrated A, B."""
        acc = acc or self.acc
        res = reservoirs or self.reservoirs
        b = self.cfg.bootstrap
        a_raw, b_raw = acc.tensors(b.normalization, b.ridge, b.centered)
        if b.remark3:
            q = acc.normalizer(b.normalization, b.ridge)
            b_raw = cross_with_directions(acc.M(b.centered), self.sim.eye.directions)
            b_raw = b_raw if q is None else b_raw @ q
        # Index trap (the swap in finish_tensors), decided by measurement: the learned tensor's first
        # index u is the one y_dot occupied, its last the one y occupied; eq. 10 contracts e (which plays
        # y_dot's role) with the *last* index. So swap them: then A ~ S and B ~ grad act on y and are
        # correlated with e, as in the known-geometry law. Contracted literally, A gives the law with its
        # sign flipped (S is anti-self-adjoint), but B gains a spurious term (on the sphere
        # int grad f = 2 int f s, grad is not anti-self-adjoint). Measured at paper scale: learned
        # v-estimate cosine 0.13 -> 0.22, omega 0.88 -> 0.91, servo translation 10 -> 6.5 cm median in
        # 6 s, and both calibration factors become positive.
        y_offset = acc.mean_image().float() if b.centered else None
        return finish_tensors(a_raw, b_raw, y_offset, res)

    def controller(self, tensors=None):
        t = tensors or self.tensors()
        return learned_controller(t["A"], t["B"], self.cfg, y_offset=t["y_offset"])

    def cosines(self, heldout: HeldOut, controller) -> tuple[float, float]:
        """Mean cosine of the learned law's (tau, f) to the known-geometry PD law's on held-out states."""
        return known_geometry_cosines(self.cfg, self.sim.eye, heldout, controller)


def known_geometry_cosines(cfg, eye, heldout: HeldOut, controller) -> tuple[float, float]:
    """Mean cosine of a learned law's (tau, f) to the known-geometry PD law's (flow law, first order) on
    held-out states: the common yardstick of every learning rule."""
    pd = law_from_config(cfg, eye, "pd" if cfg.dynamics.order == "second" else "flow")
    with torch.no_grad():
        a_l, b_l = controller(heldout.y, heldout.y_dot, heldout.g)
        a_g, b_g = pd(heldout.y, heldout.y_dot, heldout.g, heldout.mu)
    return mean_cosine(a_l, a_g), mean_cosine(b_l, b_g)
