"""The ``Learner`` protocol: what the one training loop (``hebbvision.programs.train``) drives.

A learner numbers its batches of episodes j = 0, 1, ...; the loop asks it to ``fly`` batch j (through the
episode runner) and ``learn`` from it, and, every so often, for a ``snapshot`` of its tensors (a collective
for Hebbian bootstrapping: the sums of every torch.distributed rank are added), the controller those
tensors make, held-out scalars, and the state a checkpoint must hold to resume exactly. Implemented by
``Bootstrapper`` (Hebbian, Algorithm 1) and the two gradient recipes of ``learning/backprop/``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol

import torch

from ..config import Config
from ..control import TensorController
from ..sim.simulator import Simulator

__all__ = ["Learner", "Snapshot"]


@dataclass
class Snapshot:
    """The learned tensors at one moment.

    tensors: "A", "B" (n, 3, n) calibrated tensors in eq. 10's index order (dense, or sparse COO for a
             law of masked statistics: its mask's entries only), "y_offset" (n,) or None,
             "c_a", "c_b" the calibration factors (1.0 where none was needed)
    extra:   what the learner itself needs to score or save them (Hebbian: the reduced accumulator and
             the merged calibration reservoirs)
    """

    tensors: dict[str, Any]
    extra: dict[str, Any] = field(default_factory=dict)


class Learner(Protocol):
    """One learning rule behind the training loop (see the module docstring)."""

    kind: ClassVar[str]
    """The checkpoint kind: "hebbian" or "backprop"."""
    law: ClassVar[str]
    """The learned controller's name in checkpoints ("bootstrapped", "backprop")."""
    cfg: Config
    sim: Simulator
    episodes_done: int
    next_batch: int
    total_batches: int

    @property
    def name(self) -> str:
        """Progress-bar label."""

    def remaining_batches(self) -> list[int]:
        """This process's batch indices still to run (after a resume: from where it stopped)."""

    def fly(self, j: int) -> Any:
        """Fly batch j's episodes (from batch j's own generator, so a resumed or split run sees the same)."""

    def learn(self, j: int, batch: Any) -> dict[str, float]:
        """Learn from a flown batch; returns training scalars (TensorBoard tag -> value), maybe none."""

    def snapshot(self) -> Snapshot:
        """The current tensors (every rank must call it: it may be a collective)."""

    def controller(self, snapshot: Snapshot) -> TensorController:
        """The learned controller of a snapshot."""

    def scalars(self, snapshot: Snapshot) -> dict[str, float]:
        """Held-out scalars of this learner beyond the common ones (validation losses, Prop. 9)."""

    def histograms(self, snapshot: Snapshot) -> dict[str, torch.Tensor]:
        """Extra TensorBoard histograms (tag -> values)."""

    def state(self, snapshot: Snapshot) -> tuple[dict[str, torch.Tensor], dict]:
        """Checkpoint tensors and JSON meta to resume exactly (beyond A, B, y_offset and the common meta)."""

    def load_state(self, tensors: dict[str, torch.Tensor], meta: dict) -> None:
        """Continue from a checkpoint's tensors and meta."""

    def summary(self, scalars: dict[str, float]) -> dict:
        """This learner's entries of summary.json, from the final scalars."""

    def hparams(self) -> tuple[dict, list[str]]:
        """TensorBoard hparams: the settings, and which summary keys are their metrics."""
