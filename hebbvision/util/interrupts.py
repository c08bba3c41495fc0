"""Stops held back while something must not be cut: a checkpoint or summary being written, and a
program's imports (``hebbvision.programs.cli``). A stop is Ctrl-C (SIGINT) or what a scheduler sends:
SIGTERM (``timeout``, SLURM before its SIGKILL, Kubernetes) and SIGUSR1 (SLURM's ``--signal`` ahead of a
time limit); each is raised as a KeyboardInterrupt, SIGTERM and SIGUSR1 as its subclass ``Stopped``, so
every ``except KeyboardInterrupt`` that writes a checkpoint does so for them too. Standard library only,
so that the programs can put it in place before anything heavy is imported."""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Iterator

__all__ = [
    "STOP_SIGNALS",
    "Stopped",
    "deferred_interrupts",
    "interrupts_seen",
    "last_stop",
    "recording_interrupts",
    "stop_name",
    "stop_status",
]

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1)
"""The signals that stop a run the way Ctrl-C does."""

_seen = 0
"""Stops this process has received through the handlers here (raised, held back, or swallowed later)."""
_last = signal.SIGINT
"""The signal of the latest of them."""


class Stopped(KeyboardInterrupt):
    """A stop asked for by SIGTERM or SIGUSR1 (a scheduler), not by Ctrl-C."""

    def __init__(self, signum: int):
        super().__init__(stop_name(signum))
        self.signum = signum


def stop_name(signum: int) -> str:
    """ "Ctrl-C" for SIGINT, else the signal's name ("SIGTERM")."""
    return "Ctrl-C" if signum == signal.SIGINT else signal.Signals(signum).name


def _stop(signum: int) -> KeyboardInterrupt:
    return KeyboardInterrupt() if signum == signal.SIGINT else Stopped(signum)


def interrupts_seen() -> int:
    """How many stops reached the handlers of this module: one may have been swallowed since (trimesh
    catches BaseException around its lazy imports) and surface as another error, e.g. a renderer worker
    that the same Ctrl-C stopped."""
    return _seen


def last_stop() -> int:
    """The signal of the latest stop seen (SIGINT before any)."""
    return _last


def _note(signum: int) -> None:
    global _seen, _last
    _seen += 1
    _last = signum


def _record_and_raise(signum, frame) -> None:
    _note(signum)
    raise _stop(signum)


def _default(signum: int):
    """The handler a signal has when nobody has set one: Python's Ctrl-C, the kernel's default else."""
    return signal.default_int_handler if signum == signal.SIGINT else signal.SIG_DFL


@contextlib.contextmanager
def recording_interrupts() -> Iterator[None]:
    """Each stop signal raised at once (Python's own Ctrl-C; SIGTERM and SIGUSR1 as ``Stopped`` instead
    of the kernel's silent kill) and counted for ``interrupts_seen``; a signal that is ignored or handled
    by someone else is left alone, and everything is a no-op outside the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    mine = [s for s in STOP_SIGNALS if signal.getsignal(s) is _default(s)]
    for s in mine:
        signal.signal(s, _record_and_raise)
    try:
        yield
    finally:
        for s in mine:
            signal.signal(s, _default(s))


class _Guard:
    """The stop handler of ``deferred_interrupts``: holds each stop back (noting the first), or, before
    ``holding``, raises the first one and holds every later one."""

    def __init__(self, notice: str | None, holding: bool):
        self.notice, self.holding, self.received = notice, holding, 0
        self.signum: int | None = None  # the first stop held back

    def hold(self) -> None:
        """Hold every stop from now on (the block stopped, by whatever KeyboardInterrupt, and writes)."""
        self.holding = True

    def __call__(self, signum, frame) -> None:
        _note(signum)
        if not self.holding:
            self.holding = True  # from now on the block writes what must not be lost
            raise _stop(signum)
        if self.notice and not self.received:
            print(f"\n{self.notice}; {stop_name(signum)} is held back", file=sys.stderr, flush=True)
        self.received += 1
        self.signum = self.signum or signum


@contextlib.contextmanager
def deferred_interrupts(notice: str | None = None, first_stops: bool = False) -> Iterator[_Guard]:
    """Hold stops (Ctrl-C, SIGTERM, SIGUSR1) back until the block is done, then raise the first: a
    checkpoint or summary being written is finished, not left behind as a temporary file.
    ``first_stops``: the first stop raises at once (it stops the block's work, which then writes its
    results) and only later ones are held; the switch happens inside the signal handler, so none falls
    between the two. ``notice`` is printed (stderr) at the first stop held back. Yields the guard:
    ``guard.hold()`` after a KeyboardInterrupt raised otherwise. Nested in a block that already holds, a
    no-op; a no-op outside the main thread; a signal that is ignored (SIGINT under ``nohup`` or ``&``)
    stays ignored."""
    if threading.current_thread() is not threading.main_thread():
        yield _Guard(None, holding=True)
        return
    previous = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    enclosing = next((h for h in previous.values() if isinstance(h, _Guard)), None)
    mine = [s for s, h in previous.items() if h not in (signal.SIG_IGN, None)]  # None: set outside Python
    if (enclosing is not None and enclosing.holding) or not mine:
        yield _Guard(None, holding=True)  # not installed: the enclosing holder (or nothing) decides
        return
    guard = _Guard(notice, holding=not first_stops)
    for s in mine:
        signal.signal(s, guard)
    try:
        yield guard
    finally:
        for s in mine:
            signal.signal(s, previous[s])
    if guard.received:
        if enclosing is not None:
            enclosing.holding = True  # the enclosing block, stopped by this signal, now writes its results
        raise _stop(guard.signum)


def stop_status(stop: int | str) -> int:
    """The exit status of a program stopped by ``stop`` (a signal or its ``stop_name``): 130 for Ctrl-C,
    as a shell reports it; 143 for SIGTERM and SIGUSR1 alike, so that a scheduler's script tells "stopped,
    checkpoint written, resumable" from a failure by one number."""
    return 130 if stop in (signal.SIGINT, "Ctrl-C") else 143
