"""The train program's engine: Hebbian bootstrapping with progress, TensorBoard, checkpoints, resume,
a clean stop on Ctrl-C, and torch.distributed (torchrun) across processes and machines."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import torch

from ..checkpoint import library_versions, load_checkpoint, save_checkpoint
from ..config import atomic_write_text, config_yaml
from ..simulator import Simulator
from .bootstrap import Bootstrapper, HeldOut, prop9_correlations

__all__ = ["train"]

CHECKPOINT = "checkpoint.safetensors"


def distributed() -> tuple[int, int]:
    """(rank, world size); initializes torch.distributed when launched by torchrun (gloo on CPU)."""
    import torch.distributed as dist

    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def learning_config(cfg):
    """The config the learning simulator runs with: optics.subrays replaced by bootstrap.subrays."""
    import dataclasses

    if cfg.bootstrap.subrays is None or cfg.bootstrap.subrays == cfg.optics.subrays:
        return cfg
    return dataclasses.replace(cfg, optics=dataclasses.replace(cfg.optics, subrays=cfg.bootstrap.subrays))


def _sum_over_ranks(value: int) -> int:
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        t = torch.tensor([value], dtype=torch.int64)
        dist.all_reduce(t)
        return int(t)
    return int(value)


def _merged(boot: Bootstrapper) -> tuple:
    """The accumulator and reservoirs summed/merged over ranks (collectives: every rank calls this)."""
    return boot.acc.reduced(), {kind: res.merged() for kind, res in boot.reservoirs.items()}


def _checkpoint(
    path: Path,
    boot: Bootstrapper,
    acc,
    tensors: dict,
    seconds: float,
    extra: dict,
    reservoirs: dict | None = None,
) -> None:
    cfg = boot.cfg
    data = {"A": tensors["A"].float(), "B": tensors["B"].float(), "P": acc.P().float()}
    if tensors["y_offset"] is not None:
        data["y_offset"] = tensors["y_offset"].float()
    data.update({f"acc.{k}": v for k, v in acc.state_dict().items()})
    for kind, res in (reservoirs or boot.reservoirs).items():
        data.update({f"reservoir.{kind}.{k}": v for k, v in res.state().items()})
    meta = {
        "kind": "hebbian",
        "law": "bootstrapped",
        "n": boot.sim.eye.n,
        "eye_name": boot.sim.eye.name,
        "eye_identity": boot.sim.eye.identity(),
        "config": config_yaml(cfg),
        "calibration": {"c_a": tensors["c_a"], "c_b": tensors["c_b"]},
        "gains": {"k_p": cfg.control.k_p, "k_d": cfg.control.k_d},
        "samples": {"M": float(acc.M_weight), "N": float(acc.N_weight), "y": float(acc.y_weight)},
        "next_batch": boot.next_batch,
        "episodes": boot.episodes_done,
        "seconds": seconds,
        "versions": library_versions(),
        **extra,
    }
    save_checkpoint(path, data, meta)


def _resume(path: Path, boot: Bootstrapper) -> float:
    tensors, meta = load_checkpoint(path)
    if meta["eye_identity"] != boot.sim.eye.identity():
        raise ValueError(
            f"{path} was learned with another eye map ({meta['eye_name']}); resume with its config"
        )
    boot.acc.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("acc.")})
    for kind, res in boot.reservoirs.items():
        prefix = f"reservoir.{kind}."
        res.load({k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)})
    boot.next_batch, boot.episodes_done = meta["next_batch"], meta["episodes"]
    return float(meta["seconds"])


def _log(writer, boot: Bootstrapper, heldout: HeldOut, tensors: dict, acc, step: int, previous: dict | None):
    from ..tb import receptive_field_images

    eye = boot.sim.eye
    ctrl = boot.controller(tensors)
    cos_tau, cos_f = boot.cosines(heldout, ctrl)
    corr_m, corr_n = prop9_correlations(acc, eye)
    scalars = {
        "eval/cosine_tau": cos_tau,
        "eval/cosine_f": cos_f,
        "prop9/corr_M": corr_m,
        "prop9/corr_N": corr_n,
        "train/calibration_a": tensors["c_a"],
        "train/calibration_b": tensors["c_b"],
    }
    if previous is not None:
        for key in ("A", "B"):
            change = (tensors[key] - previous[key]).norm() / tensors[key].norm().clamp(min=1e-300)
            scalars[f"train/tensor_change_{key}"] = float(change)
    if writer is not None:
        for tag, value in scalars.items():
            writer.add_scalar(tag, value, step)
        frontal = int(torch.argmax(eye.directions[:, 0]))
        for tag, image in receptive_field_images(eye, tensors["A"], frontal, "A") + receptive_field_images(
            eye, tensors["B"], frontal, "B"
        ):
            writer.add_image(tag, image, step, dataformats="HWC")
        writer.add_histogram("tensors/A", tensors["A"].float(), step)
        writer.add_histogram("tensors/B", tensors["B"].float(), step)
        writer.add_histogram("tensors/P_diagonal", acc.P().diagonal().float(), step)
    return scalars


def train(
    cfg, out: str | os.PathLike, resume: str | os.PathLike | None = None, progress: bool = True
) -> dict:
    """Bootstrap A and B; writes DIR/checkpoint.safetensors, DIR/summary.json, DIR/tb; returns the summary."""
    if cfg.bootstrap.method == "backprop":  # the comparison's gradient-descent recipes, same outputs
        from .backprop_train import train_backprop

        return train_backprop(cfg, out, resume, progress)
    from torch.utils.tensorboard import SummaryWriter
    from tqdm import tqdm

    out = Path(out)
    rank, world_size = distributed()
    sim = Simulator(learning_config(cfg))
    boot = Bootstrapper(cfg, sim, rank, world_size)
    seconds_before = _resume(Path(resume), boot) if resume else 0.0
    heldout = HeldOut.sample(sim, cfg.bootstrap.heldout_states, cfg.run.seed)
    writer = SummaryWriter(str(out / "tb")) if rank == 0 else None
    if writer is not None:
        from ..tb import eye_image

        writer.add_text("config", "```yaml\n" + config_yaml(cfg) + "\n```")
        writer.add_image(
            "eye/goal_view", eye_image(sim.eye, sim.goal().y, title="goal image"), 0, dataformats="HWC"
        )
    batches = boot.my_batches()
    # every rank reduces at the same local batch counts (collectives must match): multiples of the interval
    # up to the smallest rank's share
    common = boot.plan.total // world_size if world_size > 1 else len(batches)
    start, previous, scalars, interrupted = time.perf_counter(), None, {}, False
    bar = tqdm(total=len(batches), unit="batch", disable=not progress or rank != 0, desc="bootstrap")
    done_local = 0
    try:
        for j in batches:
            boot.run_batches([j])
            done_local += 1
            elapsed = time.perf_counter() - start
            bar.update(1)
            bar.set_postfix(episodes_per_s=f"{boot.episodes_done / max(elapsed, 1e-9):.1f}")
            at_common = done_local <= common
            if at_common and (
                done_local % cfg.bootstrap.log_every == 0 or done_local % cfg.bootstrap.checkpoint_every == 0
            ):
                acc, reservoirs = _merged(boot)
                tensors = boot.tensors(acc, reservoirs)
                if done_local % cfg.bootstrap.log_every == 0:
                    scalars = _log(writer, boot, heldout, tensors, acc, boot.next_batch, previous)
                    previous = {k: tensors[k] for k in ("A", "B")}
                    if writer is not None:
                        writer.add_scalar(
                            "perf/episodes_per_second", boot.episodes_done / elapsed, boot.next_batch
                        )
                if rank == 0 and done_local % cfg.bootstrap.checkpoint_every == 0:
                    _checkpoint(
                        out / CHECKPOINT, boot, acc, tensors, seconds_before + elapsed, {}, reservoirs
                    )
    except KeyboardInterrupt:
        interrupted = True
        print(
            f"\ninterrupted after {boot.episodes_done} episodes: writing a checkpoint (resume with --resume)"
        )
    finally:
        bar.close()
    elapsed = time.perf_counter() - start
    acc, reservoirs = _merged(boot)
    tensors = boot.tensors(acc, reservoirs)
    episodes = _sum_over_ranks(boot.episodes_done)
    summary = {}
    if rank == 0:
        scalars = _log(writer, boot, heldout, tensors, acc, boot.next_batch, previous)
        _checkpoint(
            out / CHECKPOINT,
            boot,
            acc,
            tensors,
            seconds_before + elapsed,
            {"interrupted": interrupted},
            reservoirs,
        )
        summary = {
            "episodes": episodes,
            "seconds": round(seconds_before + elapsed, 3),
            "episodes_per_second": round(episodes / max(seconds_before + elapsed, 1e-9), 3),
            "cosine_tau": scalars["eval/cosine_tau"],
            "cosine_f": scalars["eval/cosine_f"],
            "prop9_corr_M": scalars["prop9/corr_M"],
            "prop9_corr_N": scalars["prop9/corr_N"],
            "calibration": {"c_a": tensors["c_a"], "c_b": tensors["c_b"]},
            "interrupted": interrupted,
            "world_size": world_size,
            "checkpoint": str(out / CHECKPOINT),
            "eye_identity": sim.eye.identity(),
        }
        atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
        writer.add_hparams(
            {
                "episodes": cfg.bootstrap.episodes,
                "force_episodes": cfg.bootstrap.force_episodes,
                "duration": cfg.bootstrap.duration,
                "subrays": cfg.optics.subrays,
            },
            {f"hparam/{k}": summary[k] for k in ("cosine_tau", "cosine_f", "prop9_corr_M", "prop9_corr_N")},
            run_name="hparams",
        )
        writer.close()
    sim.close()
    return summary
