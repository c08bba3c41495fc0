#!/usr/bin/env python
"""SIGKILL a checkpoint write at random instants; after each kill the checkpoint must load (the old one or
the new one) and the next run's clean-up must leave no temporary file behind, reporting the true size.

    python reproduce/checkpoint_kills.py [--kills 20] [--mb 64] [--seed 0] [--dir DIR]

A child process writes a checkpoint of about MB megabytes over the previous one with
``hebbvision.runs.checkpoint.save_checkpoint``; the parent kills it (SIGKILL) at a uniformly random instant of
the write (0 to 1.2 times the duration of an unkilled write, measured first), then loads the checkpoint,
lists what the kill left, and claims the directory as the next training run would (``RunDir.claim``, whose
clean-up removes killed writers' temporary files). Prints one line per kill and a verdict; exit status 1
if any kill left an unloadable checkpoint or a file behind.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hebbvision.runs.checkpoint import CheckpointError, load_checkpoint  # noqa: E402
from hebbvision.runs.rundir import LOCK_FILE, RunDir  # noqa: E402

CHECKPOINT = "checkpoint.safetensors"
WRITER = """
import sys, time
import torch
from hebbvision.runs.checkpoint import save_checkpoint

path, version, mb = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
tensors = {"A": torch.full((mb * 2**18,), float(version))}  # float32: mb MiB
print("writing", flush=True)
start = time.perf_counter()
save_checkpoint(path, tensors, {"kind": "hebbian", "version": version})
print(f"done {time.perf_counter() - start:.6f}", flush=True)
"""


def start_writer(path: Path, version: int, mb: int) -> subprocess.Popen:
    """A writer process that has just begun ``save_checkpoint`` (its "writing" line read)."""
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(path), str(version), str(mb)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout.readline().strip() == "writing"
    return proc


def write_seconds(path: Path, mb: int) -> float:
    """The duration of an unkilled write (the median of three)."""
    times = []
    for version in (0, 0, 0):
        proc = start_writer(path, version, mb)
        times.append(float(proc.stdout.readline().split()[1]))
        proc.wait()
    return sorted(times)[1]


def leftovers(directory: Path) -> dict[str, int]:
    """Every file besides the checkpoint and the lock file, with its size."""
    return {p.name: p.stat().st_size for p in directory.iterdir() if p.name not in (CHECKPOINT, LOCK_FILE)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kills", type=int, default=20)
    parser.add_argument("--mb", type=int, default=64, help="checkpoint size, MiB")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--dir", type=Path, default=None, help="where to write (default: a temporary dir)")
    args = parser.parse_args()
    rng = random.Random(args.seed)
    with contextlib.ExitStack() as stack:
        directory = args.dir or Path(stack.enter_context(tempfile.TemporaryDirectory()))
        directory.mkdir(parents=True, exist_ok=True)
        path = directory / CHECKPOINT
        duration = write_seconds(path, args.mb)
        print(f"{args.mb} MiB checkpoint in {directory}; an unkilled write takes {duration * 1e3:.0f} ms")
        print(" kill  at (ms)  checkpoint  left by the kill      clean-up said           after it")
        failures = 0
        current = 0  # the version the checkpoint on disk holds
        for kill in range(1, args.kills + 1):
            delay = rng.uniform(0.0, 1.2 * duration)
            proc = start_writer(path, kill, args.mb)
            time.sleep(delay)
            proc.kill()
            proc.wait()
            try:
                version = load_checkpoint(path)[1]["version"]
                loaded = "new" if version == kill else "old" if version == current else f"?{version}"
                current = version
            except CheckpointError as err:
                loaded = f"BROKEN ({err})"
            left = leftovers(directory)
            said = io.StringIO()
            with contextlib.redirect_stderr(said):
                RunDir.claim(directory, "hebbvision-train", continuing=True).release()
            after = leftovers(directory)
            reported = said.getvalue().strip().split(": ", 1)[-1].split(" that")[0] or "nothing to remove"
            reported = reported.replace(" temporary file(s)", "")
            true_mb = sum(left.values()) / 1e6
            wrong_size = bool(left) and f"({true_mb:.1f} MB)" not in reported
            failures += bool(after or loaded.startswith(("BROKEN", "?")) or wrong_size)
            shown = f"{len(left)} file(s), {true_mb:.1f} MB" if left else "nothing"
            row = f"{kill:5d}  {delay * 1e3:7.1f}  {loaded:10s}  {shown:20s}  {reported:22s}"
            print(f"{row}  {len(after)} file(s)")
        kept = load_checkpoint(path)[1]["version"]
        print(
            f"{args.kills} kills: {args.kills - failures} clean, {failures} failed; the checkpoint on disk "
            f"holds version {kept}"
        )
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
