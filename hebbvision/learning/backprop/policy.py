"""Backprop recipe (a), supervised policy regression: the controller itself, A and B as parameters,
regressed on a true-state PD teacher near the goal (see ``hebbvision.learning.backprop.common``)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from ...body.geometry import DEG, random_poses_around, so3_log
from ...config import Config, ConfigError
from ...control import learned_controller
from ...sim.episodes import Start, constant, fly
from ...sim.simulator import Goal, Simulator
from ..bootstrap import batch_generator
from ..heldout import mean_cosine
from .common import GradientLearner, seeded

__all__ = ["PolicyRegression", "PolicySamples", "fly_policy_batch", "teacher_velocities"]

_FIELDS = ("y", "y_dot", "target_a", "target_b")


def teacher_velocities(state, goal, k_p: float, k_d: float) -> tuple[torch.Tensor, torch.Tensor]:
    """True-state PD teacher in velocity units: (S, 3) -k_p phi - k_d omega and -k_p p_b - k_d v, all in
    the body frame (phi = Log(r_goal^T r), p_b = r^T (p - p_goal))."""
    r = state.rotation
    phi = so3_log(goal.rotation.to(r).transpose(-1, -2) @ r)
    p_body = (r.transpose(-1, -2) @ (state.p - goal.position.to(r))[..., None])[..., 0]
    return -k_p * phi - k_d * state.omega, -k_p * p_body - k_d * state.v


@dataclass(frozen=True)
class PolicySamples:
    """Samples of policy episodes (S = kept steps x episodes): y, y_dot (S, n); teacher targets (S, 3)
    for tau/||I|| (target_a) and f/m (target_b)."""

    episodes: int
    y: torch.Tensor
    y_dot: torch.Tensor
    target_a: torch.Tensor
    target_b: torch.Tensor


def fly_policy_batch(
    cfg: Config, sim: Simulator, goal: Goal, size: int, gen: torch.Generator, k_p: float, k_d: float
) -> PolicySamples:
    """``size`` policy episodes near the goal, coasting (second order: zero command; first order: the
    sampled velocities commanded) for bootstrap.duration through the simulator -> PolicySamples."""
    bp = cfg.backprop
    r, p = random_poses_around(
        goal.rotation, goal.position, size, bp.rot_range_deg * DEG, bp.trans_range, exact=False, generator=gen
    )
    omega = bp.omega_std * torch.randn(size, 3, generator=gen, dtype=sim.dtype)
    v = bp.v_std * torch.randn(size, 3, generator=gen, dtype=sim.dtype)
    omega, v = omega.to(sim.device), v.to(sim.device)
    second = cfg.dynamics.order == "second"
    command = (torch.zeros_like(omega), torch.zeros_like(v)) if second else (omega, v)
    kept: dict[str, list[torch.Tensor]] = {"y": [], "y_dot": [], "a": [], "b": []}

    def observe(t: int, obs) -> None:
        if t > bp.settle_steps:  # the photoreceptor filter (reset to rest) has caught up with the motion
            a, b = teacher_velocities(obs.state, goal, k_p, k_d)
            for key, value in zip(kept, (obs.y, obs.y_dot, a, b)):
                kept[key].append(value)

    steps = max(1, round(cfg.bootstrap.duration / sim.dt))
    fly(sim, Start(r, p, omega, v), steps, constant(*command), observe=observe)
    return PolicySamples(size, *(torch.cat(x).float() for x in kept.values()))


class PolicyRegression(GradientLearner):
    """Recipe (a): the controller itself, A and B as parameters, regressed on the true-state teacher."""

    recipe = "policy"

    def __init__(self, cfg: Config, sim: Simulator, world_size: int = 1):
        total = cfg.bootstrap.episodes + cfg.bootstrap.force_episodes
        super().__init__(cfg, sim, -(-total // cfg.sim.batch_size), world_size)
        self.total_episodes = total
        bp, c = cfg.backprop, cfg.control
        if round(cfg.bootstrap.duration / sim.dt) <= bp.settle_steps:
            raise ConfigError(
                f"backprop.settle_steps = {bp.settle_steps} is not allowed: it must be fewer than the "
                f"{round(cfg.bootstrap.duration / sim.dt)} steps of an episode (bootstrap.duration / dt)"
            )
        second = cfg.dynamics.order == "second"
        self.k_p = c.k_p if bp.teacher_k_p is None else bp.teacher_k_p
        self.k_d = (c.k_d if second else 0.0) if bp.teacher_k_d is None else bp.teacher_k_d
        self.goal = sim.goal()
        n = sim.eye.n
        zero = torch.zeros(n, 3, n)
        self.module = learned_controller(zero, zero, cfg, name="backprop", trainable=True).to(sim.device)
        # frozen from the first batch: the mean image (centring) and the feature scale of the penalty
        self.feature_scale = torch.zeros(())
        self.y_mean_set = torch.zeros((), dtype=torch.bool)
        self._make_optimizer()

    def parameters(self) -> dict[str, nn.Parameter]:
        return {"A": self.module.A.tensor, "B": self.module.B.tensor}

    def fly(self, j: int) -> PolicySamples:
        """Training batch j's episodes, from batch j's generator alone (so resume sees the same data)."""
        size = min(self.cfg.sim.batch_size, self.total_episodes - j * self.cfg.sim.batch_size)
        gen = batch_generator(self.cfg.run.seed, j)
        return fly_policy_batch(self.cfg, self.sim, self.goal, size, gen, self.k_p, self.k_d)

    def validation_set(self) -> PolicySamples:
        """val_episodes episodes from their own seeds (stream 2), in batches of sim.batch_size."""
        parts, left, i = [], self.cfg.backprop.val_episodes, 0
        while left > 0:
            size = min(left, self.cfg.sim.batch_size)
            gen = seeded(self.cfg.run.seed, i, 2)
            parts.append(fly_policy_batch(self.cfg, self.sim, self.goal, size, gen, self.k_p, self.k_d))
            left, i = left - size, i + 1
        return PolicySamples(
            self.cfg.backprop.val_episodes, *(torch.cat([getattr(s, k) for s in parts]) for k in _FIELDS)
        )

    def _features(self, samples: PolicySamples) -> None:
        """First batch: fix the mean image and the mean squared feature E[(e^v (y_u - ybar_u))^2]."""
        m = self.module
        with torch.no_grad():
            m.y_offset.copy_(samples.y.mean(0))
            e = m.error_signal(samples.y, samples.y_dot, self.goal.y.float().expand_as(samples.y))
            yc = samples.y - m.y_offset
            self.feature_scale = ((e * e).mean(1) * (yc * yc).mean(1)).mean()
            target_rms = float(torch.cat([samples.target_a, samples.target_b]).pow(2).mean().sqrt())
        self.set_scale(target_rms, float(self.feature_scale), self.sim.eye.n**2, 3)
        self.y_mean_set = torch.ones((), dtype=torch.bool)

    def losses(self, samples: PolicySamples, idx=None, penalty: bool = True) -> dict[str, torch.Tensor]:
        """Mean squared errors in velocity units, their values relative to the teacher's mean square, and
        the total (with the L2 penalty) to minimize."""
        s = samples if idx is None else PolicySamples(0, *(getattr(samples, k)[idx] for k in _FIELDS))
        g = self.goal.y.float().expand_as(s.y)
        a, b = self.module(s.y, s.y_dot, g)
        gains = self.module.gains
        err_a = ((a / gains.scale_a - s.target_a) ** 2).mean()
        err_b = ((b / gains.scale_b - s.target_b) ** 2).mean()
        out = {
            "loss/tau": err_a,
            "loss/f": err_b,
            "loss/tau_relative": err_a / (s.target_a**2).mean(),
            "loss/f_relative": err_b / (s.target_b**2).mean(),
        }
        total = err_a + err_b
        lam = self.cfg.backprop.weight_decay * self.feature_scale
        if penalty and lam > 0:
            total = total + lam * sum((p * p).sum() for p in self.parameters().values()) / 3
        out["loss/total"] = total
        return out

    def learn(self, j: int, samples: PolicySamples) -> dict[str, float]:
        if not bool(self.y_mean_set):
            self._features(samples)

        def loss_fn(idx):
            out = self.losses(samples, idx)
            return out["loss/total"], {k: float(v.detach()) for k, v in out.items()}

        logs = self._descend(loss_fn, samples.y.shape[0], j)
        self.episodes_done += samples.episodes
        self.next_batch = j + 1
        return logs

    def validate(self, val: PolicySamples) -> dict[str, float]:
        with torch.no_grad():
            out = {k.replace("loss/", "loss/val_"): float(v) for k, v in self.losses(val).items()}
            a, b = self.module(val.y, val.y_dot, self.goal.y.float().expand_as(val.y))
            out["eval/cosine_teacher_tau"] = mean_cosine(a, val.target_a)
            out["eval/cosine_teacher_f"] = mean_cosine(b, val.target_b)
        out.pop("loss/val_total")
        return out

    def tensors(self) -> dict:
        m = self.module
        return {
            "A": m.A.tensor.detach().cpu().clone(),
            "B": m.B.tensor.detach().cpu().clone(),
            "y_offset": m.y_offset.cpu().clone(),
            "c_a": 1.0,
            "c_b": 1.0,
        }

    def _stats(self) -> dict[str, torch.Tensor]:
        return {
            "y_offset": self.module.y_offset.clone(),
            "feature_scale": self.feature_scale.reshape(()),
            "y_mean_set": self.y_mean_set,
            "lr_scale": self.scale,
        }

    def _load_stats(self, stats: dict[str, torch.Tensor]) -> None:
        self.module.y_offset.copy_(stats["y_offset"])
        self.feature_scale = stats["feature_scale"]
        self.y_mean_set = stats["y_mean_set"]
        self.scale = stats["lr_scale"]
