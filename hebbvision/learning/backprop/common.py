"""The backprop comparison: the same controller's tensors A, B learned by gradient descent.

Two recipes on the same simulator, worlds and ``TensorController`` (dense tensors as ``nn.Parameter``s):

**policy** (supervised policy regression, the CDC 2009 prior work's kind of training). Episodes start
near the goal of the main world (attitude offset uniform in geodesic distance up to
``backprop.rot_range_deg``, position uniform in a ball of ``trans_range``, body velocities Gaussian) and
coast for ``bootstrap.duration`` through the simulator's own step, so the photoreceptor filter and the
8-bit quantization are exactly what the closed loop sees (the first ``settle_steps`` samples, while the
filter catches up with the motion, are dropped). A teacher that sees the true state commands, in
velocity units (the controller's outputs divided by its scales ||I||, m),

    tau*/||I|| = -k_p phi - k_d omega,   phi = Log(r_goal^T r)^v   (body frame: r = r_goal Exp(phi))
    f*/m       = -k_p p_b - k_d v,       p_b = r^T (p - p_goal)   (the position error in the body frame)

and the student, which sees only y, y_dot and g, minimizes

    L_tau = mean_i mean_k (tau_i^k/||I|| - tau*_i^k/||I||)^2 + lambda s_A^2 |A|^2 / 3      (rad/s)^2

(likewise L_f for B), s_A^2 the mean squared feature (e^v (y_u - ybar_u))^2 of the first batch.

**model** (forward-model regression). On exactly the Hebbian episodes (``Bootstrapper.fly_batch``: the
same poses, commands and worlds at equal episodes), W_M, W_N (n, 3, n) [u, k, s] fit

    L_M = mean_i mean_u (y_dot_i^u - sum_{k,s} W_M^{uk}_s a_i^k (y_i - ybar)_s)^2 + lambda s_y^2 |W_M|^2 / n

with a = tau / sigma (unit-variance commands) in torque episodes (L_N with forces in force episodes),
ybar and s_y^2 = mean diag P the running mean image and variance. Its stationary point is
W (C + lambda s_y^2) = E[y_dot (a (x) (y - ybar))], and with isotropic commands independent of the image
C = I_3 (x) P, so W_M = M (P + lambda s_y^2 I)^-1 / sigma: the Hebbian estimate with P^-1 normalization
(ridge = lambda) up to the factor 1/sigma that calibration removes. A, B are formed from W as Algorithm 1
forms them from M P^-1 (``finish_tensors``: index swap, efference-copy calibration).

Budgets: an episode is one start state flown for bootstrap.duration (T/dt samples), for every method, so
equal episodes are equal simulator cost. Both recipes start from zero tensors; the first gradient of
either loss at zero is itself a Hebbian correlation (of the teacher's command with e (x) y, or of y_dot
with a (x) y), and the descent then whitens it step by step, which Algorithm 1 does in closed form
with P^-1; on this ill-conditioned problem (the ridged image covariance P + 0.01 <var> I has condition
number ~1e4 in the forest, measured) that takes many steps, hence backprop.steps_per_batch.

Files: this module (the shared optimizer, schedule, minibatches, checkpoint state and the rest of the
``Learner`` protocol), ``policy.py``, ``model.py``; the train program is ``hebbvision.programs.train``
(the same loop as Hebbian bootstrapping) and the learning-curve comparison ``hebbvision.programs.compare``.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from ...config import Config, ConfigError
from ...control import TensorController, learned_controller
from ...runs.checkpoint import CheckpointError
from ...runs.processes import peak_rss_mb
from ...sim.simulator import Simulator
from ..learner import Snapshot

__all__ = ["DEFAULT_LR", "GradientLearner", "seeded"]

_OPTIMIZERS = {
    "adam": lambda params, lr: torch.optim.Adam(params, lr=lr),
    "sgd": lambda params, lr: torch.optim.SGD(params, lr=lr, momentum=0.9, nesterov=True),
}


DEFAULT_LR = {"policy": 3.0, "model": 1.0}
"""backprop.lr = None: the dimensionless peak rate per recipe (measured; docs: guides, backprop)."""


def seeded(seed: int, j: int, salt: int) -> torch.Generator:
    """A generator for (run seed, batch j) in its own stream ``salt`` (shuffles, validation episodes)."""
    return torch.Generator().manual_seed(int(seed) * 1_000_003 + j + salt * 100_000_007)


class GradientLearner:
    """What both recipes share: the optimizer and its learning-rate schedule, minibatches, counters, and
    the ``Learner`` protocol around them (snapshots, checkpoint state, summary)."""

    kind = "backprop"
    law = "backprop"
    recipe = ""

    def __init__(self, cfg: Config, sim: Simulator, batches: int, world_size: int = 1):
        if world_size > 1:
            raise ConfigError(
                "bootstrap.method = backprop runs in one process: torchrun splits only Hebbian "
                "bootstrapping (its sums add across ranks; Adam's steps do not); run hebbvision-train "
                "without torchrun"
            )
        self.cfg, self.sim = cfg, sim
        self.total_batches = batches
        self.next_batch = 0
        self.episodes_done = 0
        self.optimizer: torch.optim.Optimizer | None = None
        self.steps_done = 0
        # natural step sizes, fixed from the first batch (see ``set_scale``); 0 = not yet set
        self.scale = torch.zeros(2, dtype=torch.float64)
        self._validation = None  # the validation set, flown on first use

    def parameters(self) -> dict[str, nn.Parameter]:
        raise NotImplementedError

    def _make_optimizer(self) -> None:
        self.optimizer = _OPTIMIZERS[self.cfg.backprop.optimizer](list(self.parameters().values()), self.lr())

    def set_scale(self, target_rms: float, feature_ms: float, features: int, outputs: int) -> None:
        """Make backprop.lr dimensionless, from the first batch: for Adam (steps of about lr per entry)
        the unit is target_rms / (feature_rms * features), the step that moves an output by its rms if all
        its features agreed; for SGD it is outputs / (2 features feature_ms), the inverse of the bound
        trace(Hessian) on the loss's largest curvature (stable for lr < 1)."""
        adam = target_rms / (math.sqrt(feature_ms) * features)
        sgd = outputs / (2.0 * features * feature_ms)
        self.scale = torch.tensor([adam, sgd], dtype=torch.float64)

    def lr(self) -> float:
        bp = self.cfg.backprop
        peak = (bp.lr if bp.lr is not None else DEFAULT_LR[self.recipe]) * float(
            self.scale[0 if bp.optimizer == "adam" else 1]
        )
        if bp.lr_schedule == "constant":
            return peak
        progress = min(1.0, self.steps_done / max(1, self.total_batches * bp.steps_per_batch - 1))
        return peak * (bp.lr_final + (1 - bp.lr_final) * 0.5 * (1 + math.cos(math.pi * progress)))

    def minibatches(self, count: int, j: int):
        """steps_per_batch index tensors into ``count`` samples: shuffled passes, seeded by batch j."""
        bp = self.cfg.backprop
        gen = seeded(self.cfg.run.seed, j, 1)
        size = min(bp.minibatch, count)
        passes = -(-(bp.steps_per_batch * size) // count)
        order = torch.cat([torch.randperm(count, generator=gen) for _ in range(passes)])
        return [order[i * size : (i + 1) * size] for i in range(bp.steps_per_batch)]

    def _descend(self, loss_fn, count: int, j: int) -> dict[str, float]:
        """Run the batch's optimizer steps; loss_fn(idx) -> (total, {name: value}); returns mean logs."""
        sums: dict[str, float] = {}
        for idx in self.minibatches(count, j):
            for group in self.optimizer.param_groups:
                group["lr"] = self.lr()
            self.optimizer.zero_grad(set_to_none=True)
            total, logs = loss_fn(idx)
            total.backward()
            for name, param in self.parameters().items():
                if param.grad is not None:
                    logs[f"grad_norm/{name}"] = float(param.grad.norm())
            self.optimizer.step()
            self.steps_done += 1
            for key, value in logs.items():
                sums[key] = sums.get(key, 0.0) + float(value)
        steps = self.cfg.backprop.steps_per_batch
        return {k: v / steps for k, v in sums.items()} | {"train/lr": self.lr()}

    @property
    def name(self) -> str:
        return f"backprop-{self.recipe}"

    def remaining_batches(self) -> list[int]:
        return list(range(self.next_batch, self.total_batches))

    def snapshot(self) -> Snapshot:
        return Snapshot(self.tensors())

    def controller(self, snapshot: Snapshot | None = None) -> TensorController:
        t = (snapshot or self.snapshot()).tensors
        return learned_controller(t["A"], t["B"], self.cfg, name="backprop", y_offset=t["y_offset"])

    def scalars(self, snapshot: Snapshot) -> dict[str, float]:
        """Validation losses on held-out episodes (flown on first use, from their own seeds)."""
        if self._validation is None:
            self._validation = self.validation_set()
        return self.validate(self._validation)

    def histograms(self, snapshot: Snapshot) -> dict[str, torch.Tensor]:
        return {}

    def summary(self, scalars: dict[str, float]) -> dict:
        return {
            "method": "backprop",
            "recipe": self.recipe,
            "losses": {k: v for k, v in scalars.items() if k.startswith("loss/")},
            "cosine_teacher": {k: v for k, v in scalars.items() if k.startswith("eval/cosine_teacher")},
            "optimizer_steps": self.steps_done,
            "peak_rss_mb": peak_rss_mb(),
        }

    def hparams(self) -> tuple[dict, list[str]]:
        b, bp = self.cfg.bootstrap, self.cfg.backprop
        settings = {
            "recipe": self.recipe,
            "episodes": b.episodes,
            "force_episodes": b.force_episodes,
            "lr": bp.lr,
            "steps_per_batch": bp.steps_per_batch,
        }
        return settings, ["cosine_tau", "cosine_f"]

    # ---- checkpoints ------------------------------------------------------------------------------
    def state(self, snapshot: Snapshot | None = None) -> tuple[dict[str, torch.Tensor], dict]:
        """Tensors and JSON meta to resume: parameters, optimizer state, statistics, counters."""
        data = {f"param.{k}": v.detach() for k, v in self.parameters().items()}
        opt = self.optimizer.state_dict()
        for index, entry in opt["state"].items():
            for key, value in entry.items():
                data[f"optim.{index}.{key}"] = torch.as_tensor(value)
        data.update({f"stats.{k}": v for k, v in self._stats().items()})
        meta = {
            "recipe": self.recipe,
            "optimizer": self.cfg.backprop.optimizer,
            "param_groups": opt["param_groups"],
            "optimizer_steps": self.steps_done,
        }
        return data, meta

    def load_state(self, tensors: dict[str, torch.Tensor], meta: dict) -> None:
        if meta.get("recipe") != self.recipe:
            raise CheckpointError(
                f"the checkpoint is of backprop recipe {meta.get('recipe')!r}; resuming recipe "
                f"{self.recipe!r} needs a checkpoint of that recipe: resume with the config it was "
                "trained with (its run directory's config.yaml)"
            )
        with torch.no_grad():
            for key, param in self.parameters().items():
                param.copy_(tensors[f"param.{key}"])
        state: dict[int, dict] = {}
        for key, value in tensors.items():
            if key.startswith("optim."):
                _, index, name = key.split(".", 2)
                state.setdefault(int(index), {})[name] = value
        self.optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
        self._load_stats({k[6:]: v for k, v in tensors.items() if k.startswith("stats.")})
        self.next_batch, self.episodes_done = meta["next_batch"], meta["episodes"]
        self.steps_done = meta["optimizer_steps"]
