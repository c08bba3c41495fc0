"""Algorithm 1, batched: episodes of constant random commands from rest, Hebbian accumulation,
A = P M and B = P N, calibration, Prop. 9 diagnostics; the Hebbian ``Learner``.

Batches of ``sim.batch_size`` episodes are numbered j = 0, 1, ...; batch j's randomness (poses,
commands, its world) comes from a generator seeded by (run.seed, j) alone, so a run split over
torch.distributed ranks (rank r takes j = r, r + R, ...) or resumed from a checkpoint sees exactly the
same episodes as one uninterrupted process. Torque and force batches alternate while both remain.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..body.dynamics import BodyParams, BodyState, RigidBody
from ..config import Config, ConfigError
from ..control import TensorController, learned_controller
from ..sim.episodes import Start, constant, fly
from ..sim.simulator import Simulator
from ..util.interrupts import deferred_interrupts
from .calibration import Reservoir
from .forming import form_masked_tensors, form_tensors, masked_prop9_correlations, prop9_correlations
from .hebbian import HebbianAccumulator
from .learner import Snapshot
from .masked import MaskedHebbianAccumulator, calibration_capacity, statistics_mode
from .worlds import EpisodeWorlds

__all__ = ["Bootstrapper", "Episodes", "Plan", "batch_generator"]


@dataclass(frozen=True)
class Plan:
    """Which batches exist: ``torque`` batches learn M, ``force`` batches learn N."""

    torque_batches: int
    force_batches: int

    @staticmethod
    def from_config(cfg: Config) -> Plan:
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
    """The generator of batch j of a run of seed ``seed``: its only source of randomness."""
    return torch.Generator().manual_seed(int(seed) * 1_000_003 + j)


@dataclass(frozen=True)
class Episodes:
    """One batch of episodes, every step a sample (S = episodes x steps, time-major).

    kind: "torque" | "force"; y, y_dot (S, n); signal (S, 3): the command (or with Remark 2 the sensed
    velocity) each sample is correlated with; std: the commands' sigma; samples: the calibration
    reservoir's candidates (y, y_dot, predicted velocity, keys), kept only when the batch is learned
    (``Bootstrapper.keep_samples``), so that a batch abandoned by a stop leaves no trace of itself.
    """

    kind: str
    episodes: int
    y: torch.Tensor
    y_dot: torch.Tensor
    signal: torch.Tensor
    std: float
    samples: tuple = ()


class Bootstrapper:
    """Algorithm 1 on a Simulator, as a ``Learner`` (``accumulate=False``: only fly the episodes and fill
    the calibration reservoirs, for the backprop forward-model recipe, without 94 MB of sums)."""

    kind = "hebbian"
    law = "bootstrapped"
    name = "bootstrap"

    def __init__(
        self, cfg: Config, sim: Simulator, rank: int = 0, world_size: int = 1, accumulate: bool = True
    ):
        self.cfg, self.sim, self.rank, self.world_size = cfg, sim, rank, world_size
        self.plan = Plan.from_config(cfg)
        self.total_batches = self.plan.total
        self.worlds = EpisodeWorlds(cfg, sim.world)
        b, n = cfg.bootstrap, sim.eye.n
        self.statistics = statistics_mode(b, n, world_size) if accumulate else "dense"
        self.masked = self.statistics == "masked"  # sums on the locality mask (large eyes)
        if not accumulate:
            self._acc = None
        elif self.masked:
            self._acc = MaskedHebbianAccumulator(n, b.locality, b.decay)
        else:
            self._acc = HebbianAccumulator(n, b.decay)
        self._pending: Episodes | None = None  # a learned batch whose update is not yet in the sums
        cap = cfg.bootstrap.calibration_samples
        cap = calibration_capacity(cap, n) if self.masked else cap  # a large eye: ~100 MB of reservoirs
        self.reservoirs = {"torque": Reservoir(cap, sim.eye.n), "force": Reservoir(cap, sim.eye.n)}
        # the agent's model of its own body: predicts its velocity from its commands (efference copy)
        params = BodyParams.from_config(cfg.dynamics, sim.dtype, sim.device)
        self.body_model = RigidBody(params, cfg.dynamics.dt, check=cfg.dynamics.check_finite)
        self.next_batch = 0
        self.episodes_done = 0
        self._started = False  # the renderers' workers, before the first batch

    @property
    def acc(self) -> HebbianAccumulator | None:
        """The Hebbian sums, with every batch given to ``learn`` so far in them."""
        self.fold_pending()
        return self._acc

    def fold_pending(self) -> None:
        """Add the pending batch's sums: computed first (a Ctrl-C there changes nothing and leaves the
        batch pending), then folded with Ctrl-C held back, so the sums never hold part of a batch."""
        if self._pending is None:
            return
        ep = self._pending
        torque, force = (ep.signal, None) if ep.kind == "torque" else (None, ep.signal)
        sums = self._acc.batch_sums(ep.y, ep.y_dot, torque=torque, force=force)
        with deferred_interrupts():
            self._acc.add(sums, weight=self.sim.dt)
            self._pending = None

    # ---- one batch ---------------------------------------------------------------------------------
    def fly(self, j: int) -> Episodes:
        """Fly batch j's episodes (its world, poses and commands from its generator alone) and draw the
        calibration reservoir's candidates (kept by ``learn``); returns every step's samples. Shared by
        Hebbian and backprop learning, so both see exactly the same data at equal episodes. The previous
        batch's Hebbian update, if still pending (``learn``), is done while the workers render this
        batch."""
        cfg, sim, b = self.cfg, self.sim, self.cfg.bootstrap
        kind, index = self.plan.kind(j)
        sim.set_world(self.worlds.world(kind, index))
        if not self._started:  # workers forked while this process is small pay little copy-on-write
            self._started = True
            sim.renderer.start_workers()
            self._prepare_after(j)
        gen = batch_generator(cfg.run.seed, j)
        total = b.episodes if kind == "torque" else b.force_episodes
        size = min(cfg.sim.batch_size, total - index * cfg.sim.batch_size)
        r, p = sim.random_free_poses(size, gen)
        std = b.torque_std if kind == "torque" else b.force_std
        command = std * torch.randn(size, 3, generator=gen, dtype=sim.dtype).to(sim.device)
        zero = torch.zeros_like(command)
        tau, force = (command, zero) if kind == "torque" else (zero, command)
        steps = max(1, round(b.duration / sim.dt))
        kept = (steps // 2, steps - 1)  # the steps whose samples the calibration reservoir may keep
        predicted: dict[int, torch.Tensor] = {}  # step -> the efference copy's velocity there
        candidates = []  # for the reservoir, once the batch is learned

        def predict() -> None:
            if not predicted:
                predicted.update(self._efference_copy(kind, tau, force, steps, kept))

        def alongside() -> None:  # while the workers render: the last batch's update, the prediction,
            self.fold_pending()  # and the next batch's world, its renderer and workers
            predict()
            self._prepare_after(j)

        def observe(t: int, obs) -> None:
            if t == 0:
                return
            keys = torch.rand(size, generator=gen, dtype=torch.float64)  # drawn every step: determinism
            if t - 1 in kept:
                predict()
                candidates.append((obs.y.clone(), obs.y_dot.clone(), predicted[t - 1], keys))

        sensed = "omega" if kind == "torque" else "v"
        keep = ("y", "y_dot", sensed) if b.remark2 else ("y", "y_dot")
        flight = fly(
            sim, Start(r, p), steps, constant(tau, force), keep=keep, observe=observe, alongside=alongside
        )
        if bool(flight.diverged.any()):
            raise ConfigError(
                f"bootstrap: {int(flight.diverged.sum())} of {size} {kind} episodes of batch {j} diverged "
                f"(a non-finite or runaway state): bootstrap.{kind}_std = {std} with dynamics.dt = "
                f"{sim.dt} and bootstrap.duration = {b.duration} is not a usable setting; lower them"
            )
        n = sim.eye.n
        signal = flight.records[sensed].reshape(-1, 3) if b.remark2 else command.repeat(steps, 1)
        y, y_dot = flight.records["y"].reshape(-1, n), flight.records["y_dot"].reshape(-1, n)
        return Episodes(kind, size, y, y_dot, signal, std, tuple(candidates))

    def keep_samples(self, ep: Episodes) -> None:
        """Add a flown batch's reservoir candidates to its kind's calibration reservoir."""
        for y, y_dot, velocity, keys in ep.samples:
            self.reservoirs[ep.kind].add(y, y_dot, velocity, keys)

    def _prepare_after(self, j: int) -> None:
        """Have the world of this rank's batch after j ready to fly (``Simulator.prepare_world``)."""
        if j + self.world_size < self.plan.total:
            self.sim.prepare_world(self.worlds.world(*self.plan.kind(j + self.world_size)))

    def _efference_copy(self, kind: str, tau, force, steps: int, at: tuple[int, ...]) -> dict:
        """The agent's model of its own body from rest under constant commands (B, 3), (B, 3), pose-free:
        its predicted angular (torque batches) or linear velocity (B, 3) after steps t + 1, t in ``at``."""
        identity = torch.tensor([[1.0, 0, 0, 0]]).expand(len(tau), 4).to(tau)
        state = BodyState.at_rest(identity, torch.zeros_like(tau))
        out = {}
        for t in range(steps):
            state = self.body_model.step(state, tau, force)
            if t in at:
                out[t] = state.omega if kind == "torque" else state.v
        return out

    def learn(self, j: int, ep: Episodes) -> dict[str, float]:
        """The Hebbian update of one flown batch (Algorithm 1, steps 2-4), deferred: it is done while the
        next batch's views render (``fly``), or as soon as the sums are read (``acc``), whichever comes
        first; the same sums, bit for bit, as an update done here."""
        self.fold_pending()  # at most one batch pending
        with deferred_interrupts():  # the batch is taken whole (a stop waits): samples, sums, counters
            self.keep_samples(ep)
            self._pending = ep
            self.episodes_done += ep.episodes
            self.next_batch = j + self.world_size
        return {}

    def remaining_batches(self) -> list[int]:
        """This rank's remaining batch indices."""
        start = self.next_batch if self.next_batch else self.rank
        return list(range(start, self.plan.total, self.world_size))

    # ---- results -----------------------------------------------------------------------------------
    def snapshot(self) -> Snapshot:
        """The tensors of the sums and reservoirs of every rank (a collective when distributed)."""
        acc = self.acc.reduced()
        reservoirs = {kind: res.merged() for kind, res in self.reservoirs.items()}
        return Snapshot(self.tensors(acc, reservoirs), {"acc": acc, "reservoirs": reservoirs})

    def tensors(self, acc: HebbianAccumulator | None = None, reservoirs: dict | None = None) -> dict:
        """Learned tensors from the (reduced) accumulator and (merged) reservoirs: raw A, B, calibration
        factors, calibrated A, B (``finish_tensors``)."""
        acc = acc or self.acc
        res = reservoirs or self.reservoirs
        b = self.cfg.bootstrap
        if self.masked:
            return form_masked_tensors(
                acc,
                res,
                self.sim.eye.directions,
                remark3=b.remark3,
                centered=b.centered,
                motion_saturation=b.motion_saturation,
            )
        return form_tensors(
            acc,
            res,
            self.sim.eye.directions,
            normalization=b.normalization,
            ridge=b.ridge,
            locality=b.locality,
            remark3=b.remark3,
            centered=b.centered,
            motion_saturation=b.motion_saturation,
        )

    def controller(self, snapshot: Snapshot | None = None) -> TensorController:
        t = (snapshot or self.snapshot()).tensors
        return learned_controller(
            t["A"], t["B"], self.cfg, y_offset=t["y_offset"], motion_saturation=t["motion_saturation"]
        )

    def scalars(self, snapshot: Snapshot) -> dict[str, float]:
        correlations = masked_prop9_correlations if self.masked else prop9_correlations
        corr_m, corr_n = correlations(snapshot.extra["acc"], self.sim.eye)
        return {"prop9/corr_M": corr_m, "prop9/corr_N": corr_n}

    def histograms(self, snapshot: Snapshot) -> dict[str, torch.Tensor]:
        acc = snapshot.extra["acc"]
        return {"tensors/P_diagonal": (acc.variances() if self.masked else acc.P().diagonal()).float()}

    # ---- checkpoints -------------------------------------------------------------------------------
    def state(self, snapshot: Snapshot) -> tuple[dict[str, torch.Tensor], dict]:
        acc = snapshot.extra["acc"]
        data = {"P.values" if self.masked else "P": acc.P().float()}  # masked: P at the pairs acc.rows, cols
        data.update({f"acc.{k}": v for k, v in acc.state_dict().items()})
        for kind, res in snapshot.extra["reservoirs"].items():
            data.update({f"reservoir.{kind}.{k}": v for k, v in res.state().items()})
        samples = {"M": float(acc.M_weight), "N": float(acc.N_weight), "y": float(acc.y_weight)}
        return data, {"samples": samples}

    def load_state(self, tensors: dict[str, torch.Tensor], meta: dict) -> None:
        self._pending = None  # the checkpoint's sums replace whatever was learned here
        sums = {k[4:]: v for k, v in tensors.items() if k.startswith("acc.")}
        if self.masked != ("rows" in sums):
            have = "masked" if "rows" in sums else "dense"
            raise ValueError(
                f"it holds {have} Hebbian sums, this run keeps {self.statistics} ones "
                f"(bootstrap.statistics): resume with bootstrap.statistics {have}"
            )
        (self._acc.load_sums if self.masked else self._acc.load_state_dict)(sums)
        for kind, res in self.reservoirs.items():
            prefix = f"reservoir.{kind}."
            res.load({k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)})
        self.next_batch, self.episodes_done = meta["next_batch"], meta["episodes"]

    def summary(self, scalars: dict[str, float]) -> dict:
        return {"prop9_corr_M": scalars["prop9/corr_M"], "prop9_corr_N": scalars["prop9/corr_N"]}

    def hparams(self) -> tuple[dict, list[str]]:
        b = self.cfg.bootstrap
        settings = {
            "episodes": b.episodes,
            "force_episodes": b.force_episodes,
            "duration": b.duration,
            "subrays": self.cfg.optics.subrays,
        }
        return settings, ["cosine_tau", "cosine_f", "prop9_corr_M", "prop9_corr_N"]
