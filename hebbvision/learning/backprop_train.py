"""The train program for bootstrap.method = backprop: the same run directory, progress bar, TensorBoard
layout, checkpoint file and format, resume and Ctrl-C behaviour as Hebbian bootstrapping (train.py),
for the two gradient-descent recipes of ``hebbvision.learning.backprop``."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from ..checkpoint import CheckpointError, library_versions, load_checkpoint, save_checkpoint
from ..config import ConfigError, atomic_write_text, config_yaml
from ..simulator import Simulator
from .backprop import make_learner
from .bootstrap import HeldOut, known_geometry_cosines
from .compare import peak_rss_mb

__all__ = ["train_backprop"]

CHECKPOINT = "checkpoint.safetensors"


def save_backprop_checkpoint(path: Path, learner, seconds: float, extra: dict, tensors: dict | None = None):
    """The controller's tensors (A, B, y_offset: what ``load_controller`` reads, as for Hebbian runs)
    plus everything to resume: parameters, optimizer state, statistics, counters."""
    cfg, sim = learner.cfg, learner.sim
    t = tensors or learner.tensors()
    data = {"A": t["A"].float(), "B": t["B"].float()}
    if t["y_offset"] is not None:
        data["y_offset"] = t["y_offset"].float()
    state, progress = learner.state()
    data.update(state)
    meta = {
        "kind": "backprop",
        "recipe": learner.recipe,
        "law": "backprop",
        "n": sim.eye.n,
        "eye_name": sim.eye.name,
        "eye_identity": sim.eye.identity(),
        "config": config_yaml(cfg),
        "calibration": {"c_a": t["c_a"], "c_b": t["c_b"]},
        "gains": {"k_p": cfg.control.k_p, "k_d": cfg.control.k_d},
        "optimizer": cfg.backprop.optimizer,
        "seconds": seconds,
        "versions": library_versions(),
        **progress,
        **extra,
    }
    save_checkpoint(path, data, meta)


def resume_backprop(path: Path, learner) -> float:
    """Load a backprop checkpoint of the same recipe and eye into ``learner``; returns its seconds."""
    tensors, meta = load_checkpoint(path)
    if meta.get("kind") != "backprop" or meta.get("recipe") != learner.recipe:
        raise CheckpointError(
            f"{path} is a {meta.get('kind')!r} checkpoint (recipe {meta.get('recipe')!r}); resuming "
            f"backprop recipe {learner.recipe!r} needs a checkpoint of that recipe: resume with the "
            "config it was trained with (its run directory's config.yaml)"
        )
    if meta["eye_identity"] != learner.sim.eye.identity():
        raise CheckpointError(
            f"{path} was learned with another eye map ({meta['eye_name']}); resume with its config"
        )
    learner.load_state(tensors, meta)
    return float(meta["seconds"])


def _log(writer, learner, heldout, val, logs: dict, step: int) -> dict:
    """Validation losses and held-out cosines (plus ``logs``), written to TensorBoard; returns them all."""
    scalars = dict(logs)
    scalars.update(learner.validate(val))
    tensors = learner.tensors()
    cos_tau, cos_f = known_geometry_cosines(
        learner.cfg, learner.sim.eye, heldout, learner.controller(tensors)
    )
    scalars["eval/cosine_tau"], scalars["eval/cosine_f"] = cos_tau, cos_f
    scalars["train/calibration_a"], scalars["train/calibration_b"] = tensors["c_a"], tensors["c_b"]
    if writer is not None:
        for tag, value in scalars.items():
            writer.add_scalar(tag, value, step)
        writer.add_histogram("tensors/A", tensors["A"].float(), step)
        writer.add_histogram("tensors/B", tensors["B"].float(), step)
    return scalars


def train_backprop(
    cfg, out: str | os.PathLike, resume: str | os.PathLike | None = None, progress: bool = True
) -> dict:
    """Learn A and B by gradient descent; writes DIR/checkpoint.safetensors, DIR/summary.json, DIR/tb;
    returns the summary (the Hebbian summary's keys where they mean the same, plus final losses)."""
    from torch.utils.tensorboard import SummaryWriter
    from tqdm import tqdm

    from .train import learning_config

    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        raise ConfigError(
            "bootstrap.method = backprop runs in one process: torchrun splits only Hebbian bootstrapping "
            "(its sums add across ranks; Adam's steps do not); run hebbvision-train without torchrun"
        )
    out = Path(out)
    sim = Simulator(learning_config(cfg))
    learner = make_learner(cfg, sim)
    heldout = HeldOut.sample(sim, cfg.bootstrap.heldout_states, cfg.run.seed)  # main world, before flying
    val = learner.validation_set()
    seconds_before = resume_backprop(Path(resume), learner) if resume else 0.0
    writer = SummaryWriter(str(out / "tb"))
    from ..tb import eye_image

    writer.add_text("config", "```yaml\n" + config_yaml(cfg) + "\n```")
    writer.add_image(
        "eye/goal_view", eye_image(sim.eye, sim.goal().y, title="goal image"), 0, dataformats="HWC"
    )
    batches = learner.remaining_batches()
    b = cfg.bootstrap
    start, scalars, logs, interrupted, done = time.perf_counter(), {}, {}, False, 0
    episodes_before = learner.episodes_done
    bar = tqdm(total=len(batches), unit="batch", disable=not progress, desc=f"backprop-{learner.recipe}")
    try:
        for j in batches:
            batch_logs = learner.run_batch(j)
            logs.update(batch_logs)  # the latest value of every tag (model: M and N batches alternate)
            done += 1
            elapsed = time.perf_counter() - start
            rate = (learner.episodes_done - episodes_before) / max(elapsed, 1e-9)
            bar.update(1)
            main_loss = next((v for k, v in batch_logs.items() if k.startswith("loss/")), float("nan"))
            bar.set_postfix(loss=f"{main_loss:.4g}", episodes_per_s=f"{rate:.1f}")
            for tag, value in batch_logs.items():  # training losses every batch: cheap, and both kinds
                writer.add_scalar(tag, value, learner.next_batch)
            if done % b.log_every == 0:
                scalars = _log(writer, learner, heldout, val, {}, learner.next_batch)
                writer.add_scalar("perf/episodes_per_second", rate, learner.next_batch)
            if done % b.checkpoint_every == 0:
                save_backprop_checkpoint(out / CHECKPOINT, learner, seconds_before + elapsed, {})
    except KeyboardInterrupt:
        interrupted = True
        print(
            f"\ninterrupted after {learner.episodes_done} episodes: writing a checkpoint "
            "(resume with --resume)"
        )
    finally:
        bar.close()
    elapsed = time.perf_counter() - start
    scalars = _log(writer, learner, heldout, val, logs, learner.next_batch)
    tensors = learner.tensors()
    save_backprop_checkpoint(
        out / CHECKPOINT, learner, seconds_before + elapsed, {"interrupted": interrupted}, tensors
    )
    seconds = seconds_before + elapsed
    summary = {
        "method": "backprop",
        "recipe": learner.recipe,
        "episodes": learner.episodes_done,
        "seconds": round(seconds, 3),
        "episodes_per_second": round(learner.episodes_done / max(seconds, 1e-9), 3),
        "cosine_tau": scalars["eval/cosine_tau"],
        "cosine_f": scalars["eval/cosine_f"],
        "losses": {k: v for k, v in scalars.items() if k.startswith("loss/")},
        "cosine_teacher": {k: v for k, v in scalars.items() if k.startswith("eval/cosine_teacher")},
        "optimizer_steps": learner.steps_done,
        "peak_rss_mb": peak_rss_mb(),
        "calibration": {"c_a": tensors["c_a"], "c_b": tensors["c_b"]},
        "interrupted": interrupted,
        "world_size": 1,
        "checkpoint": str(out / CHECKPOINT),
        "eye_identity": sim.eye.identity(),
    }
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    writer.add_hparams(
        {
            "recipe": learner.recipe,
            "episodes": b.episodes,
            "force_episodes": b.force_episodes,
            "lr": cfg.backprop.lr,
            "steps_per_batch": cfg.backprop.steps_per_batch,
        },
        {"hparam/cosine_tau": summary["cosine_tau"], "hparam/cosine_f": summary["cosine_f"]},
        run_name="hparams",
    )
    writer.close()
    sim.close()
    return summary
