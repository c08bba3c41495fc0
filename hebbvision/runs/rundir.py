"""Run directories: what every program writes and how, in one place.

- ``RunDir``: a run directory owned by one run (see its docstring: refused when it holds another run
  unless ``overwrite``, locked while the run writes, stale temporary files of a killed writer removed,
  config.yaml written only once the run has started, a directory made for a run that never started
  removed again);
- ``write_json`` / ``atomic_write_text``: summaries, tables and configs written atomically (the same
  ``hebbvision.util.atomic`` writes that checkpoints use);
- ``open_writer``: the TensorBoard writer of a run, with the resolved config as text (and the goal image);
- ``deferred_interrupts`` (from ``hebbvision.util.interrupts``): Ctrl-C held back while a file that matters is
  written;
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import json
import os
import re
import shutil
import socket
import sys
from collections.abc import Iterator
from pathlib import Path

import torch

from .. import __version__
from ..config import Config, config_yaml, save_config
from ..util.atomic import TEMP_SUFFIX, atomic_path, atomic_write_text
from ..util.interrupts import deferred_interrupts
from ..util.provenance import code_version
from .tensorboard import eye_image, quiet_writer_threads

__all__ = [
    "LOCK_FILE",
    "RUN_FILE",
    "RunDir",
    "RunDirError",
    "atomic_path",
    "atomic_write_text",
    "claimed",
    "deferred_interrupts",
    "open_writer",
    "write_json",
]


LOCK_FILE = ".hebbvision.lock"
"""Held (flock) by the run writing the directory; the kernel lets go when that process ends, even killed."""
RUN_FILE = "run.json"
"""Which program's run a directory holds (program, start time, command line), written when it starts."""
_SIGNATURES = {
    "checkpoint.safetensors": "hebbvision-train",
    "results.md": "hebbvision-eval",
    "compare.json": "hebbvision-compare",
    "luminance_cylindrical.png": "hebbvision-view",
}
"""Files that tell which program wrote a run directory that has no run.json (runs of earlier versions)."""
_RUN_FILES = (RUN_FILE, "config.yaml", "summary.json", "tb", "figures", *_SIGNATURES)
"""Any of these: the directory holds a run."""
_TEMPORARY = re.compile(r"\..+\.[a-z0-9_]{8}" + re.escape(TEMP_SUFFIX) + r"|\.tmp[A-Za-z0-9]{6}")
"""Temporary files a killed writer leaves: hebbvision.util.atomic's (``.<name>.<8 random>.tmp``) and those of
writers that rename into place themselves, as safetensors' ``save_file`` did for checkpoints before they
were serialized in memory (``.tmp<6 random>``, 165 MB for a paper-scale checkpoint)."""


class RunDirError(ValueError):
    """A run directory that cannot be used (it holds another run, another run is writing it, it is a
    file or cannot be written); the message says which and what to do."""


class RunDir:
    """A run directory owned by one run, from ``RunDir.claim`` to ``release`` (a context manager).

    ``claim`` refuses a directory that holds another run (its run.json, or the files of an earlier
    version's run) unless ``overwrite`` (the earlier run's files are then removed at ``start``, so a
    run that fails before it starts leaves them as they were) or ``continuing`` (``--resume`` from the
    directory's own checkpoint: the same run goes on). ``overwrite`` never replaces another program's
    run (an evaluation is written apart from its training run). The directory is locked while the run
    writes it, so a second run into it is refused; temporary files that a killed writer left are removed.
    ``start(cfg)`` writes run.json and config.yaml: call it once the set-up has succeeded. A directory
    that ``claim`` made and the run never started is removed again on ``release``. Without a path,
    ``claim`` makes a fresh numbered directory ``runs/<name>-N``. On torch.distributed ranks other than
    0 a RunDir only carries the path: those ranks write nothing.
    """

    def __init__(self, path: Path, program: str, outputs: tuple[str, ...] = ()):
        self.path, self.program, self.outputs = Path(path), program, tuple(outputs)
        self.started = False
        self._writing = False  # start has begun to write (it may have failed half-way: a full disk)
        self._fd: int | None = None
        self._made: list[Path] = []  # directories claim created, outermost first
        self._replace: list[str] = []  # the earlier run's outputs, removed at start (overwrite)
        self._continuing = False
        self._announce = False  # a numbered directory the user did not name: say which it is

    # ---- claim ---------------------------------------------------------------------------------
    @classmethod
    def claim(
        cls,
        out: str | os.PathLike | None,
        program: str,
        outputs: tuple[str, ...] = (),
        overwrite: bool = False,
        continuing: bool = False,
    ) -> RunDir:
        """The run directory ``out`` (None: a fresh ``runs/<program without hebbvision->-N``), created,
        locked and checked as the class docstring says; ``outputs``: the names this program writes there
        (what ``overwrite`` replaces). RunDirError if it cannot be used."""
        if int(os.environ.get("RANK", "0")) != 0:
            return cls(Path(out) if out is not None else Path("runs"), program, outputs)
        if out is None:
            run = cls(Path("runs"), program, outputs)
            run._made, run.path = _fresh_directory(Path("runs"), program.removeprefix("hebbvision-"))
            run._announce = True
        else:
            run = cls(Path(out), program, outputs)
            run._made = _make_directories(run.path)
        try:
            run._lock()
            run._check(overwrite, continuing)
            run._sign_lock()  # only now: a refused run leaves the holder of the last run in the lock file
            _remove_temporaries(run.path, program)
        except BaseException:
            run.release()
            raise
        return run

    def _lock(self) -> None:
        try:
            fd = os.open(self.path / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            message = f"cannot write in {self.path} ({err.strerror}): pass a writable --out"
            raise RunDirError(message) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = _read_lock(fd)
            os.close(fd)
            raise RunDirError(
                f"{self.path} is being written by another run ({holder}): wait for it to end, or pass "
                "another --out"
            ) from None
        self._fd = fd

    def _sign_lock(self) -> None:
        """Name this run in the lock file (what a run refused meanwhile reports as the holder)."""
        holder = f"{self.program}, pid {os.getpid()} on {socket.gethostname()}, since {_now()}\n"
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, holder.encode(), 0)

    def _check(self, overwrite: bool, continuing: bool) -> None:
        """Refuse a directory holding another run (see the class docstring)."""
        found = [name for name in _RUN_FILES if (self.path / name).exists()]
        if not found:
            return
        holder = _program_of(self.path, found)
        listing = ", ".join(n + "/" if (self.path / n).is_dir() else n for n in found)
        if holder is not None and holder != self.program:
            example = f" such as {self.path / 'eval'}" if self.program == "hebbvision-eval" else ""
            raise RunDirError(
                f"{self.path} holds a {holder} run ({listing}); a {self.program} run is written apart "
                f"from it: pass another --out (a new directory{example})"
            )
        if continuing:
            if overwrite:
                raise RunDirError(
                    f"--overwrite would delete the run in {self.path} that --resume continues: drop "
                    "--overwrite to continue it in place, or pass another --out for a new run"
                )
            self._continuing = True
            return
        if not overwrite:
            raise RunDirError(
                f"{self.path} holds an earlier {holder or 'hebbvision'} run ({listing}): pass a new --out "
                "(or none: a fresh numbered directory), or --overwrite to replace that run"
            )
        self._replace = [name for name in (*_RUN_FILES, *self.outputs) if (self.path / name).exists()]

    # ---- start and release ---------------------------------------------------------------------
    def start(self, cfg: Config) -> None:
        """The run has started: the earlier run's files are replaced (overwrite), run.json and
        config.yaml written. Rank 0 only; a no-op on other ranks and when already started."""
        if self._fd is None or self.started:
            return
        self._writing = True  # from here on the directory holds this run's files (``abandon``)
        for name in dict.fromkeys(self._replace):
            _remove(self.path / name)
        record = {
            "program": self.program,
            "started": _now(),
            "argv": sys.argv,
            "hebbvision": __version__,
            "code": code_version(),
        }
        previous = self.path / RUN_FILE
        if self._continuing and previous.is_file():
            with contextlib.suppress(ValueError, OSError):
                earlier = json.loads(previous.read_text())
                record = {**earlier, "resumed": [*earlier.get("resumed", []), record]}
        write_json(previous, record)
        save_config(cfg, self.path / "config.yaml")
        self.started = True
        if self._announce:
            print(f"{self.program}: writing {self.path}", file=sys.stderr)

    def abandon(self) -> None:
        """The run failed before it had anything to keep (a full disk before its first checkpoint): the
        files it wrote are removed, and on ``release`` the directories ``claim`` made, so the same command
        can simply run again. A no-op for a continued run (its earlier files are the run's)."""
        if self._fd is None or self._continuing or not self._writing:
            return
        for name in dict.fromkeys((RUN_FILE, "config.yaml", *self.outputs)):
            _remove(self.path / name)
        self.started = False

    def release(self) -> None:
        """Let go of the lock; a directory claim made for a run that never started is removed."""
        owned = self._fd is not None  # else another run took the lock: the directory is its now
        if owned:
            os.close(self._fd)
            self._fd = None
        if owned and not self.started and self._made:
            (self._made[-1] / LOCK_FILE).unlink(missing_ok=True)
            for directory in reversed(self._made):
                with contextlib.suppress(OSError):  # not empty: someone else put something there
                    directory.rmdir()
            self._made = []

    def __enter__(self) -> RunDir:
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def __truediv__(self, name: str) -> Path:
        return self.path / name

    def __fspath__(self) -> str:
        return str(self.path)


@contextlib.contextmanager
def claimed(out, program: str, outputs: tuple[str, ...] = (), **options) -> Iterator[RunDir]:
    """``out`` itself if it is a RunDir (its owner releases it), else ``RunDir.claim(out, program,
    outputs, **options)``, released at the end of the block."""
    if isinstance(out, RunDir):
        yield out
        return
    with RunDir.claim(out, program, outputs, **options) as run:
        yield run


def _remove(target: Path) -> None:
    """Delete a run's file or directory (a link: the link, not what it points to)."""
    if target.is_dir() and not target.is_symlink():
        shutil.rmtree(target)
    else:
        target.unlink(missing_ok=True)


def _now() -> str:
    return datetime.datetime.now().isoformat(timespec="seconds")


def _make_directories(path: Path) -> list[Path]:
    """Create ``path`` and missing parents; returns those created, outermost first."""
    existing = next(p for p in (path, *path.parents) if p.exists() or p == p.parent)
    if not existing.is_dir():
        where = "" if existing == path else f" inside {existing}, which"
        raise RunDirError(f"--out {path}{where} is a file, not a directory: pass a directory path")
    missing = [p for p in (path, *path.parents) if not p.exists()][::-1]
    for directory in missing:
        try:
            directory.mkdir()
        except FileExistsError:  # made meanwhile by another run
            continue
        except OSError as err:
            raise RunDirError(f"cannot create {directory} ({err.strerror}): pass a writable --out") from None
    return missing


def _fresh_directory(parent: Path, stem: str) -> tuple[list[Path], Path]:
    """(directories created, the new ``parent/stem-N``) with N one above the highest taken."""
    made = _make_directories(parent)
    pattern = re.compile(re.escape(stem) + r"-(\d+)")
    taken = [int(m.group(1)) for p in parent.iterdir() if (m := pattern.fullmatch(p.name))]
    n = max(taken, default=0) + 1
    while True:
        path = parent / f"{stem}-{n}"
        try:
            path.mkdir()
        except FileExistsError:  # another run took it meanwhile
            n += 1
            continue
        except OSError as err:
            raise RunDirError(f"cannot create {path} ({err.strerror}): pass a writable --out") from None
        return [*made, path], path


def _read_lock(fd: int) -> str:
    with contextlib.suppress(OSError, UnicodeDecodeError):
        return os.pread(fd, 500, 0).decode().strip() or "unknown"
    return "unknown"


def _program_of(path: Path, found: list[str]) -> str | None:
    """The program whose run ``path`` holds: its run.json, else its signature files, else None."""
    with contextlib.suppress(ValueError, OSError, AttributeError):
        return str(json.loads((path / RUN_FILE).read_text())["program"])
    return next((_SIGNATURES[name] for name in found if name in _SIGNATURES), None)


def _remove_temporaries(path: Path, program: str) -> None:
    """Delete the atomic writes' temporary files that a killed writer left in ``path`` (the caller holds
    the lock, so no live writer owns them) and say so."""
    stale = [p for p in path.iterdir() if _TEMPORARY.fullmatch(p.name) and p.is_file()]
    if not stale:
        return
    size = sum(p.stat().st_size for p in stale)
    for p in stale:
        p.unlink(missing_ok=True)
    print(
        f"{program}: removed {len(stale)} temporary file(s) ({size / 1e6:.1f} MB) that a killed run left "
        f"in {path}",
        file=sys.stderr,
    )


def write_json(path: str | os.PathLike, data: dict) -> Path:
    """``data`` as indented JSON (summary.json, compare.json), atomically."""
    return atomic_write_text(path, json.dumps(data, indent=2) + "\n")


def open_writer(directory: str | os.PathLike, cfg: Config, eye=None, goal_y: torch.Tensor | None = None):
    """A TensorBoard ``SummaryWriter`` on ``directory`` with the config as text (tag ``config``) and, if
    given, the goal image on the eye map (tag ``eye/goal_view``)."""
    # tensorboard is imported here, not at the top: it costs ~1 s and only programs that log need it
    from torch.utils.tensorboard import SummaryWriter

    quiet_writer_threads()
    writer = SummaryWriter(str(directory))
    writer.add_text("config", "```yaml\n" + config_yaml(cfg) + "\n```")
    if eye is not None and goal_y is not None:
        writer.add_image("eye/goal_view", eye_image(eye, goal_y, title="goal image"), 0, dataformats="HWC")
    return writer
