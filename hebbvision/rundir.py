"""Run directories: what every program writes and how, in one place.

- ``write_json`` / ``atomic_write_text``: summaries, tables and configs written atomically (the same
  ``hebbvision.atomic`` writes that checkpoints use);
- ``open_writer``: the TensorBoard writer of a run, with the resolved config as text (and the goal image);
- ``deferred_interrupts``: Ctrl-C held back while a file that matters is written;
- ``peak_rss_mb``: peak memory of the process;
- ``distributed``, ``sum_over_ranks``, ``gather_objects``: torch.distributed (torchrun) helpers.
"""

from __future__ import annotations

import contextlib
import json
import os
import resource
import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import torch
import torch.distributed as dist

from .atomic import atomic_path, atomic_write_text
from .config import Config, config_yaml
from .tb import eye_image

__all__ = [
    "atomic_path",
    "atomic_write_text",
    "deferred_interrupts",
    "distributed",
    "gather_objects",
    "open_writer",
    "peak_rss_mb",
    "sum_over_ranks",
    "write_json",
]


def write_json(path: str | os.PathLike, data: dict) -> Path:
    """``data`` as indented JSON (summary.json, compare.json), atomically."""
    return atomic_write_text(path, json.dumps(data, indent=2) + "\n")


def open_writer(directory: str | os.PathLike, cfg: Config, eye=None, goal_y: torch.Tensor | None = None):
    """A TensorBoard ``SummaryWriter`` on ``directory`` with the config as text (tag ``config``) and, if
    given, the goal image on the eye map (tag ``eye/goal_view``)."""
    # tensorboard is imported here, not at the top: it costs ~1 s and only programs that log need it
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(directory))
    writer.add_text("config", "```yaml\n" + config_yaml(cfg) + "\n```")
    if eye is not None and goal_y is not None:
        writer.add_image("eye/goal_view", eye_image(eye, goal_y, title="goal image"), 0, dataformats="HWC")
    return writer


@contextlib.contextmanager
def deferred_interrupts() -> Iterator[None]:
    """Hold Ctrl-C (SIGINT) back until the block is done, then raise it: a checkpoint or summary being
    written is finished, not left behind as a temporary file. A no-op outside the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: received.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if received:
        raise KeyboardInterrupt


def peak_rss_mb() -> float:
    """Peak resident memory of this process (the renderer's worker processes not included), MB."""
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # kilobytes on Linux, bytes on macOS
    return round(kb / (1024.0 if sys.platform != "darwin" else 1024.0**2), 1)


def distributed() -> tuple[int, int]:
    """(rank, world size); initializes torch.distributed when launched by torchrun (gloo on CPU)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def sum_over_ranks(value: int) -> int:
    """``value`` summed over the torch.distributed processes (itself when not distributed)."""
    if dist.is_available() and dist.is_initialized():
        t = torch.tensor([value], dtype=torch.int64)
        dist.all_reduce(t)
        return int(t)
    return int(value)


def gather_objects(obj, world_size: int) -> list:
    """Every rank's ``obj`` (picklable), in rank order (a collective: every rank calls it)."""
    if world_size == 1:
        return [obj]
    out = [None] * world_size
    dist.all_gather_object(out, obj)
    return out
