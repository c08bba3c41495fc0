"""The train program (``hebbvision-train``): one training loop for every learning rule.

It drives a ``Learner`` (``hebbvision.learning``: Hebbian bootstrapping, or a backprop recipe) batch by
batch, with a progress bar, TensorBoard (training scalars every batch; held-out cosines to the
known-geometry law, the learner's own scalars, receptive-field images and histograms every
``bootstrap.log_every`` batches), atomic checkpoints every ``bootstrap.checkpoint_every`` batches, at
the end and on a stop (Ctrl-C, SIGTERM, SIGUSR1: ``hebbvision.util.interrupts``), exact resume, summary.json
and torch.distributed (torchrun: Hebbian sums add across ranks; every rank snapshots at the same batch
counts, rank 0 writes). A write that fails (a full disk) is a ``WriteError`` saying how to go on: resume
from the last checkpoint, or, when the run had none yet, run again (the run's files are then removed).
"""

from __future__ import annotations

import json
import os
import shlex
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tqdm import tqdm

from ..config import Config, ConfigError, config_yaml, with_subrays
from ..control import law_entries, law_from_config, warn_if_unobservable
from ..learning import HeldOut, Learner, Snapshot, known_geometry_cosines, make_learner, velocity_cosines
from ..runs.checkpoint import (
    CheckpointError,
    library_versions,
    load_checkpoint,
    require_meta,
    save_checkpoint,
)
from ..runs.processes import distributed, sum_over_ranks
from ..runs.rundir import RunDir, claimed, deferred_interrupts, open_writer, write_json
from ..runs.tensorboard import raised_by_tensorboard, receptive_field_images
from ..sim.simulator import Simulator
from ..util.atomic import WriteError, disk_error
from ..util.interrupts import stop_name, stop_status
from .options import parse_program
from .resume import check_resume

__all__ = [
    "CHECKPOINT",
    "OUTPUTS",
    "PROG",
    "TrainOptions",
    "main",
    "resume_from",
    "save_learner_checkpoint",
    "train",
]

PROG = "hebbvision-train"
CHECKPOINT = "checkpoint.safetensors"
HELD_BACK = "finishing the checkpoint and summary.json first"
OUTPUTS = (CHECKPOINT, "summary.json", "config.yaml", "run.json", "tb")
"""What a training run writes in its directory."""


@dataclass
class TrainOptions:
    """Options of hebbvision-train besides the config."""

    out: str | None = None
    """Run directory: checkpoint.safetensors, summary.json, config.yaml, run.json, tb/. Default: a fresh
    runs/train-N (with --resume: the checkpoint's own directory, where the run continues). A directory
    that holds another run is refused unless --overwrite."""
    resume: str | None = None
    """Continue from this checkpoint.safetensors (its running sums continue exactly)."""
    overwrite: bool = False
    """Replace the earlier training run in --out (its files are removed once this run has started)."""
    allow_changes: list[str] = field(default_factory=list)
    """With --resume: config keys that may differ from the checkpoint's, e.g. "[bootstrap.episodes]" to
    train on for longer (only keys that do not define what is learned; docs: guides, training)."""
    progress: bool = True
    """Show a progress bar."""


def save_learner_checkpoint(
    path: Path, learner: Learner, snap: Snapshot, seconds: float, extra: dict
) -> None:
    """The controller's tensors (A, B, y_offset: what ``load_controller`` reads) and everything the
    learner needs to resume, with the config, the eye's identity, gains and counters; Ctrl-C waits."""
    cfg, eye, t = learner.cfg, learner.sim.eye, snap.tensors
    data = {**law_entries("A", t["A"]), **law_entries("B", t["B"])}  # a masked law: its entries only
    if t["y_offset"] is not None:
        data["y_offset"] = t["y_offset"].float()
    state, own_meta = learner.state(snap)
    data.update(state)
    meta = {
        "kind": learner.kind,
        "law": learner.law,
        "n": eye.n,
        "eye_name": eye.name,
        "eye_identity": eye.identity(),
        "eye_nominal_identity": eye.nominal_identity(),
        "eye_faults": [list(f) for f in eye.faults],
        "config": config_yaml(cfg),
        "calibration": {"c_a": t["c_a"], "c_b": t["c_b"]},
        "motion_saturation": t.get("motion_saturation"),  # part of the law: load_controller applies it
        "gains": {"k_p": cfg.control.k_p, "k_d": cfg.control.k_d},
        "next_batch": learner.next_batch,
        "episodes": learner.episodes_done,
        "seconds": seconds,
        "world_size": getattr(learner, "world_size", 1),  # the backprop recipes run in one process
        "versions": library_versions(),
        **own_meta,
        **extra,
    }
    with deferred_interrupts():
        save_checkpoint(path, data, meta)


def resume_from(path: Path, learner: Learner) -> float:
    """Load a checkpoint of the same kind and eye into ``learner``; returns its seconds of training."""
    tensors, meta = load_checkpoint(path)
    if meta.get("kind") != learner.kind:
        raise CheckpointError(
            f"{path} is a {meta.get('kind')!r} checkpoint; bootstrap.method = "
            f"{learner.cfg.bootstrap.method!r} needs a checkpoint of that kind: resume with the config it "
            "was trained with (its run directory's config.yaml)"
        )
    if meta.get("eye_identity") != learner.sim.eye.identity():
        raise CheckpointError(
            f"{path} was learned with another eye map ({meta.get('eye_name')}); resume with its config"
        )
    require_meta(path, meta, {"next_batch": int, "episodes": int, "seconds": (int, float)})
    # rank 0's counter runs up to the last batch plus the world size it was written with
    last = learner.total_batches - 1 + meta.get("world_size", 1)
    if meta["next_batch"] > last:
        raise CheckpointError(
            f"{path}: its metadata 'next_batch' = {meta['next_batch']} is past the end of the run "
            f"({learner.total_batches} batches; edited?): resume from an unedited checkpoint, or start a "
            "new run"
        )
    try:
        learner.load_state(tensors, meta)
    except CheckpointError as err:
        raise CheckpointError(f"{path}: {err}") from None
    except (KeyError, ValueError, RuntimeError) as err:  # a tensor or entry missing, or of another shape
        raise CheckpointError(
            f"{path}: cannot be resumed ({type(err).__name__}: {err}); it was edited or written by another "
            "version: resume from an unedited checkpoint, or start a new run"
        ) from None
    return float(meta["seconds"])


def _log(writer, learner: Learner, snap: Snapshot, heldout: dict, step: int, previous, logs=None) -> dict:
    """Held-out scalars (common cosines, velocity estimates, calibration, tensor change, the learner's own)
    and, on rank 0, TensorBoard scalars, receptive-field images and histograms; returns the scalars."""
    t, eye, cfg = snap.tensors, learner.sim.eye, learner.cfg
    scalars = dict(logs or {})
    scalars.update(learner.scalars(snap))
    controller = learner.controller(snap)
    cos_tau, cos_f = known_geometry_cosines(cfg, eye, heldout["both"], controller)
    scalars.update({"eval/cosine_tau": cos_tau, "eval/cosine_f": cos_f})
    # the force law alone: pure-translation states (no rotation in y_dot or g - y)
    scalars["eval/cosine_f_translation"] = known_geometry_cosines(
        cfg, eye, heldout["translation"], controller
    )[1]
    w, v = velocity_cosines(controller, heldout["rotation"], heldout["translation"])
    scalars.update({"eval/omega_estimate_cosine": w, "eval/v_estimate_cosine": v})
    scalars.update({"train/calibration_a": t["c_a"], "train/calibration_b": t["c_b"]})
    if previous is not None:
        for key in ("A", "B"):
            change = (t[key] - previous[key]).norm() / t[key].norm().clamp(min=1e-300)
            scalars[f"train/tensor_change_{key}"] = float(change)
    if writer is None:
        return scalars
    for tag, value in scalars.items():
        writer.add_scalar(tag, value, step)
    frontal = int(eye.directions[:, 0].argmax())
    for key in ("A", "B"):
        for tag, image in receptive_field_images(eye, t[key], frontal, key):
            writer.add_image(tag, image, step, dataformats="HWC")
        values = t[key].coalesce().values() if t[key].is_sparse else t[key]  # a masked law: its entries
        writer.add_histogram(f"tensors/{key}", values.float(), step)
    for tag, values in learner.histograms(snap).items():
        writer.add_histogram(tag, values, step)
    return scalars


def _velocity_summary(scalars: dict, learner: Learner, heldout: dict) -> dict:
    """The learned and the known-geometry velocity estimates' cosines to the truth, and the learned force
    law's cosine to the known-geometry one with translation alone."""
    cfg = learner.cfg
    reference = law_from_config(cfg, learner.sim.eye, "pd" if cfg.dynamics.order == "second" else "flow")
    w, v = velocity_cosines(reference, heldout["rotation"], heldout["translation"])
    return {
        "omega_cosine_pure_rotation": scalars["eval/omega_estimate_cosine"],
        "v_cosine_pure_translation": scalars["eval/v_estimate_cosine"],
        "cosine_f_pure_translation": scalars["eval/cosine_f_translation"],
        "known_geometry_omega_cosine_pure_rotation": w,
        "known_geometry_v_cosine_pure_translation": v,
    }


def train(
    cfg: Config,
    out: str | os.PathLike | RunDir | None = None,
    resume: str | os.PathLike | None = None,
    progress: bool = True,
    overwrite: bool = False,
    allow_changes: list[str] | tuple[str, ...] = (),
) -> dict:
    """Learn A and B with ``bootstrap.method``; writes DIR/checkpoint.safetensors, DIR/summary.json,
    DIR/config.yaml, DIR/tb (rank 0) and returns the summary ({} on other ranks).

    ``out``: the run directory (see ``hebbvision.runs.rundir.RunDir``; None: a fresh runs/train-N, or with
    ``resume`` the checkpoint's directory, where the run continues); ``overwrite`` replaces an earlier
    training run there. ``resume`` is refused when ``cfg`` differs from the checkpoint's config in what
    defines the learned statistics, or in the keys that may change only when named in ``allow_changes``
    (``hebbvision.programs.resume``). RunDirError / CheckpointError / ConfigError before any work.
    """
    if resume is not None:
        check_resume(resume, cfg, allow_changes)
    elif allow_changes:
        raise ConfigError(f"--allow_changes {list(allow_changes)} applies to --resume only: drop it")
    if out is None and resume is not None:
        out = Path(resume).parent
    continuing = resume is not None and _same_directory(Path(resume).parent, out)
    with claimed(out, PROG, OUTPUTS, overwrite=overwrite, continuing=continuing) as run:
        try:
            return _set_up_and_train(cfg, run, resume, progress)
        except OSError as err:
            failed = disk_error(err, run / "tb" if raised_by_tensorboard(err) else run.path)
            if failed is None:
                raise
            raise _write_failed(failed, run) from None


def _write_failed(err: WriteError, run: RunDir) -> WriteError:
    """``err`` with the way to go on: resume from the run's checkpoint (the last one written is whole),
    or, when it has none, run again: the run's files are removed, so the directory is free for it."""
    checkpoint = run / CHECKPOINT
    if checkpoint.is_file():
        return err.with_hint(f"{err.hint}; then resume with: {resume_command(run.path)}")
    run.abandon()
    return err.with_hint(f"{err.hint}; then run the same command again (this run's files were removed)")


def resume_command(directory: Path) -> str:
    """The command that continues the training run in ``directory`` (shell-quoted paths)."""
    config, checkpoint = shlex.quote(str(directory / "config.yaml")), shlex.quote(str(directory / CHECKPOINT))
    return f"{PROG} --config {config} --resume {checkpoint}"


def _set_up_and_train(cfg: Config, run: RunDir, resume, progress: bool) -> dict:
    """The simulator, learner and held-out states, then ``run.start`` and the training loop."""
    rank, world_size = distributed()
    with Simulator(with_subrays(cfg, cfg.bootstrap.subrays)) as sim:
        goal = sim.goal()  # Prop. 1 at the goal, before any episode: a world the eye cannot servo in
        warn_if_unobservable(sim.eye, goal.y, goal.mu, f"{PROG}: {cfg.world.path or cfg.world.name}")
        learner = make_learner(cfg, sim, rank, world_size)
        heldout = HeldOut.sample_sets(sim, cfg.bootstrap.heldout_states, cfg.run.seed)  # main world
        seconds_before = resume_from(Path(resume), learner) if resume else 0.0
        # episodes start at random free poses: a world without room for them (sim.clearance too
        # large) fails here, before the run starts, not in its first batch
        sim.random_free_poses(min(8, cfg.sim.batch_size), torch.Generator().manual_seed(cfg.run.seed))
        run.start(cfg)  # only now: a run that fails to set up leaves the directory as it was
        writer = open_writer(run / "tb", cfg, sim.eye, goal.y) if rank == 0 else None
        return _train_loop(learner, heldout, run.path, writer, rank, world_size, seconds_before, progress)


def _same_directory(a: Path, b: str | os.PathLike | None) -> bool:
    return b is not None and a.resolve() == Path(b).resolve()


def _train_loop(learner: Learner, heldout, out: Path, writer, rank, world_size, seconds_before, progress):
    b = learner.cfg.bootstrap
    batches = learner.remaining_batches()
    # every rank snapshots at the same local batch counts (collectives must match): multiples of the
    # intervals up to the smallest rank's share
    common = learner.total_batches // world_size if world_size > 1 else len(batches)
    start, previous, logs, interrupted = time.perf_counter(), None, {}, False
    episodes_before = learner.episodes_done
    bar = tqdm(total=len(batches), unit="batch", disable=not progress or rank != 0, desc=learner.name)
    # the first Ctrl-C stops the batches; a later one waits until the checkpoint, summary.json and
    # TensorBoard are written (the handler switches, so none falls in between)
    with deferred_interrupts(HELD_BACK, first_stops=True) as guard:
        try:
            for done, j in enumerate(batches, 1):
                batch_logs = learner.learn(j, learner.fly(j))
                logs.update(batch_logs)  # the latest value of every tag (model: M and N batches alternate)
                rate = (learner.episodes_done - episodes_before) / max(time.perf_counter() - start, 1e-9)
                bar.update(1)
                main_loss = next((f"{v:.4g}" for k, v in batch_logs.items() if k.startswith("loss/")), None)
                bar.set_postfix(episodes_per_s=f"{rate:.1f}", **({"loss": main_loss} if main_loss else {}))
                if writer is not None:
                    for tag, value in batch_logs.items():  # training scalars every batch: cheap
                        writer.add_scalar(tag, value, learner.next_batch)
                log_now, save_now = done % b.log_every == 0, done % b.checkpoint_every == 0
                # the last common batch is logged and saved by _finish (doing both here too cost a third
                # of a short run); ``common`` is the same on every rank, so the collectives still match
                if done < common and (log_now or save_now):
                    snap = learner.snapshot()
                    if log_now:
                        _log(writer, learner, snap, heldout, learner.next_batch, previous)
                        previous = {k: snap.tensors[k] for k in ("A", "B")}
                        if writer is not None:
                            writer.add_scalar("perf/episodes_per_second", rate, learner.next_batch)
                    if save_now and rank == 0:
                        seconds = seconds_before + time.perf_counter() - start
                        save_learner_checkpoint(out / CHECKPOINT, learner, snap, seconds, {})
        except KeyboardInterrupt as err:
            interrupted = getattr(err, "signum", signal.SIGINT)
            guard.hold()  # also when the KeyboardInterrupt came from elsewhere than this guard
            print(
                f"\ninterrupted after {learner.episodes_done} episodes ({stop_name(interrupted)}): writing a "
                f"checkpoint; resume with: {resume_command(out)}",
                file=sys.stderr,
                flush=True,
            )
        finally:
            bar.close()
        seconds = seconds_before + time.perf_counter() - start
        return _finish(learner, heldout, out, writer, rank, world_size, seconds, previous, logs, interrupted)


def _finish(learner, heldout, out: Path, writer, rank, world_size, seconds, previous, logs, interrupted):
    """The final checkpoint (first: it is what a run must not lose), held-out scalars and summary.json."""
    snap = learner.snapshot()
    episodes = sum_over_ranks(learner.episodes_done)
    if rank != 0:
        return {}
    save_learner_checkpoint(out / CHECKPOINT, learner, snap, seconds, {"interrupted": bool(interrupted)})
    scalars = _log(writer, learner, snap, heldout, learner.next_batch, previous, logs)
    summary = {
        "episodes": episodes,
        "seconds": round(seconds, 3),
        "episodes_per_second": round(episodes / max(seconds, 1e-9), 3),
        "cosine_tau": scalars["eval/cosine_tau"],
        "cosine_f": scalars["eval/cosine_f"],
        **learner.summary(scalars),
        "calibration": {"c_a": snap.tensors["c_a"], "c_b": snap.tensors["c_b"]},
        "interrupted": bool(interrupted),
        **({"stopped_by": stop_name(interrupted)} if interrupted else {}),
        "world_size": world_size,
        "checkpoint": str(out / CHECKPOINT),
        "eye_identity": learner.sim.eye.identity(),
    }
    summary["velocity_estimates"] = _velocity_summary(scalars, learner, heldout)
    write_json(out / "summary.json", summary)
    settings, metrics = learner.hparams()
    writer.add_hparams(settings, {f"hparam/{k}": summary[k] for k in metrics}, run_name="hparams")
    writer.close()
    return summary


def main(argv: list[str] | None = None) -> int:
    """Bootstrap the control tensors (Algorithm 1) in a simulated world (docs: guides, training)."""
    cfg, options = parse_program(argv, PROG, main.__doc__, TrainOptions)
    summary = train(
        cfg,
        options.out,
        options.resume,
        progress=options.progress,
        overwrite=options.overwrite,
        allow_changes=options.allow_changes,
    )
    if summary:
        print(json.dumps(summary, indent=2))
        print(
            f"tensorboard --logdir {shlex.quote(str(Path(summary['checkpoint']).parent / 'tb'))}",
            file=sys.stderr,
        )
    return stop_status(summary["stopped_by"]) if summary.get("interrupted") else 0
