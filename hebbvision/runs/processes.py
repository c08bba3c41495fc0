"""The processes of one run: torch.distributed ranks (torchrun) and what they share, and the peak memory
of this process."""

from __future__ import annotations

import atexit
import os
import resource
import sys

import torch
import torch.distributed as dist

__all__ = ["distributed", "gather_objects", "peak_rss_mb", "sum_over_ranks"]


def peak_rss_mb() -> float:
    """Peak resident memory of this process (the renderer's worker processes not included), MB."""
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # kilobytes on Linux, bytes on macOS
    return round(kb / (1024.0 if sys.platform != "darwin" else 1024.0**2), 1)


def distributed() -> tuple[int, int]:
    """(rank, world size); initializes torch.distributed when launched by torchrun (gloo on CPU)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
        # Torn down while the interpreter is still whole: a process group left to the interpreter's
        # finalization can abort the process as it exits ("terminate called without an active
        # exception", gloo's worker threads; seen once in CI after a rank had finished its work).
        atexit.register(_destroy_process_group)
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def _destroy_process_group() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()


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
