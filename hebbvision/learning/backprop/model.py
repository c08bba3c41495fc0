"""Backprop recipe (b), forward-model regression: the bilinear model y_dot ~ W (a (x) (y - ybar)) fitted
by gradient descent on exactly the Hebbian episodes, then A, B formed as Algorithm 1 forms them (see
``hebbvision.learning.backprop.common``)."""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

from ...config import Config, ConfigError
from ...sim.simulator import Simulator
from ...util.interrupts import deferred_interrupts
from ..bootstrap import Bootstrapper, Episodes, Plan
from ..forming import finish_tensors
from .common import GradientLearner

__all__ = ["ForwardModelRegression"]


class ForwardModelRegression(GradientLearner):
    """Recipe (b): the bilinear forward model y_dot ~ W (a (x) (y - ybar)) on the Hebbian episodes."""

    recipe = "model"

    def __init__(self, cfg: Config, sim: Simulator, world_size: int = 1, flights: Bootstrapper | None = None):
        if cfg.bootstrap.remark3:
            raise ConfigError(
                "bootstrap.remark3 = True is not allowed with bootstrap.method = backprop: Remark 3 builds N "
                "from M and the known directions, a Hebbian shortcut; the forward model fits N itself"
            )
        super().__init__(cfg, sim, Plan.from_config(cfg).total, world_size)
        # the same episodes as Hebbian bootstrapping: fly them with a (non-accumulating) Bootstrapper, or
        # share ``flights`` (the comparison gives both learners each flown batch)
        self.boot = flights or Bootstrapper(cfg, sim, accumulate=False)
        n = sim.eye.n
        self.W_M = nn.Parameter(torch.zeros(n, 3, n, device=sim.device))
        self.W_N = nn.Parameter(torch.zeros(n, 3, n, device=sim.device))
        f64 = torch.float64
        self.y_sum, self.yy_sum, self.count = torch.zeros(n, dtype=f64), torch.zeros(n, dtype=f64), 0.0
        self._make_optimizer()

    def parameters(self) -> dict[str, nn.Parameter]:
        return {"W_M": self.W_M, "W_N": self.W_N}

    @property
    def reservoirs(self) -> dict:
        return self.boot.reservoirs

    def mean_image(self) -> torch.Tensor:
        return (self.y_sum / max(self.count, 1.0)).float()

    def mean_variance(self) -> float:
        c = max(self.count, 1.0)
        return float((self.yy_sum / c - (self.y_sum / c) ** 2).mean().clamp(min=1e-12))

    def centred(self, y: torch.Tensor) -> torch.Tensor:
        """y - ybar (the running mean image) when bootstrap.centered, else y; float32."""
        return y.float() - self.mean_image().to(y.device) if self.cfg.bootstrap.centered else y.float()

    def observe(self, y: torch.Tensor) -> None:
        """Add images to the running mean image and variance (what the Hebbian P also sees)."""
        y = y.double().cpu()
        self.y_sum += y.sum(0)
        self.yy_sum += (y * y).sum(0)
        self.count += y.shape[0]

    def predict(self, w: torch.Tensor, y: torch.Tensor, command: torch.Tensor) -> torch.Tensor:
        """(n, 3, n) W, (S, n) centred images, (S, 3) unit commands -> (S, n) predicted y_dot."""
        n = w.shape[0]
        z = y @ w.reshape(n * 3, n).T  # (S, 3n): sum_s W[u, k, s] y_s
        return (z.reshape(-1, n, 3) * command[:, None, :]).sum(-1)

    def losses(self, w, y, y_dot, command, penalty: bool = True) -> dict[str, torch.Tensor]:
        err = ((self.predict(w, y, command) - y_dot) ** 2).mean()
        out = {"loss": err, "relative": err / (y_dot**2).mean()}
        lam = self.cfg.backprop.weight_decay * self.mean_variance()
        out["total"] = err + lam * (w * w).sum() / w.shape[0] if penalty and lam > 0 else err
        return out

    def fly(self, j: int) -> Episodes:
        return self.boot.fly(j)

    def learn(self, j: int, ep: Episodes) -> dict[str, float]:
        """Optimizer steps on one batch of Episodes (already flown), after updating the statistics."""
        self.observe(ep.y)
        name = "M" if ep.kind == "torque" else "N"
        w = self.W_M if ep.kind == "torque" else self.W_N
        unit = ep.signal.float() / (1.0 if self.cfg.bootstrap.remark2 else ep.std)
        y = self.centred(ep.y)
        y_dot = ep.y_dot.float()
        if not float(self.scale[0]):
            n = self.sim.eye.n
            self.set_scale(float(y_dot.pow(2).mean().sqrt()), self.mean_variance(), 3 * n, n)

        def loss_fn(idx):
            out = self.losses(w, y[idx], y_dot[idx], unit[idx])
            return out["total"], {
                f"loss/model_{name}": float(out["loss"].detach()),
                f"loss/model_{name}_relative": float(out["relative"].detach()),
            }

        logs = self._descend(loss_fn, y.shape[0], j)
        with deferred_interrupts():  # the batch's calibration samples and counters go in together
            self.boot.keep_samples(ep)
            self.episodes_done += ep.episodes
            self.next_batch = j + 1
        return logs

    def validation_set(self) -> dict:
        """One torque and one force batch of val_episodes from their own seeds (their own reservoirs);
        the simulator is returned to the main world."""
        bp = self.cfg.bootstrap
        size = self.cfg.backprop.val_episodes
        cfg = dataclasses.replace(
            self.cfg,
            run=dataclasses.replace(self.cfg.run, seed=self.cfg.run.seed + 7_777_777),
            bootstrap=dataclasses.replace(bp, episodes=size, force_episodes=size),
            sim=dataclasses.replace(self.cfg.sim, batch_size=size),
        )
        self.sim.set_world(self.boot.worlds.main)  # the validation batches' main world is the run's
        val_boot = Bootstrapper(cfg, self.sim, accumulate=False)
        out = {ep.kind: ep for ep in (val_boot.fly(0), val_boot.fly(1))}
        self.sim.set_world(self.boot.worlds.main)
        return out

    def validate(self, val: dict) -> dict[str, float]:
        out = {}
        with torch.no_grad():
            for kind, w, name in (("torque", self.W_M, "M"), ("force", self.W_N, "N")):
                ep = val[kind]
                unit = ep.signal.float() / (1.0 if self.cfg.bootstrap.remark2 else ep.std)
                y = self.centred(ep.y)
                losses = self.losses(w, y, ep.y_dot.float(), unit, penalty=False)
                out[f"loss/val_model_{name}"] = float(losses["loss"])
                out[f"loss/val_model_{name}_relative"] = float(losses["relative"])
        return out

    def tensors(self) -> dict:
        """A, B formed from the fitted model as Algorithm 1 forms them from M P^-1 (swap, calibration)."""
        y_offset = self.mean_image() if self.cfg.bootstrap.centered else None
        w_m, w_n = self.W_M.detach().cpu().clone(), self.W_N.detach().cpu().clone()
        return finish_tensors(w_m, w_n, y_offset, self.reservoirs)

    def _stats(self) -> dict[str, torch.Tensor]:
        data = {
            "y_sum": self.y_sum.clone(),
            "yy_sum": self.yy_sum.clone(),
            "count": torch.tensor(self.count, dtype=torch.float64),
            "lr_scale": self.scale,
        }
        for kind, res in self.reservoirs.items():
            data.update({f"reservoir.{kind}.{k}": v for k, v in res.state().items()})
        return data

    def _load_stats(self, stats: dict[str, torch.Tensor]) -> None:
        self.y_sum, self.yy_sum, self.count = stats["y_sum"], stats["yy_sum"], float(stats["count"])
        self.scale = stats["lr_scale"]
        for kind, res in self.reservoirs.items():
            prefix = f"reservoir.{kind}."
            res.load({k[len(prefix) :]: v for k, v in stats.items() if k.startswith(prefix)})
