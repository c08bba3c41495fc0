"""Ctrl-C (SIGINT) held back while something must not be cut: a checkpoint or summary being written, and
a program's imports (``hebbvision.programs.cli``). Standard library only, so that the programs can put it
in place before anything heavy is imported."""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Iterator

__all__ = ["deferred_interrupts", "interrupts_seen", "recording_interrupts"]

_seen = 0
"""Ctrl-Cs this process has received through the handlers here (raised, held back, or swallowed later)."""


def interrupts_seen() -> int:
    """How many Ctrl-Cs reached the handlers of this module: one may have been swallowed since (trimesh
    catches BaseException around its lazy imports) and surface as another error, e.g. a renderer worker
    that the same Ctrl-C stopped."""
    return _seen


def _record_and_raise(signum, frame) -> None:
    global _seen
    _seen += 1
    raise KeyboardInterrupt


@contextlib.contextmanager
def recording_interrupts() -> Iterator[None]:
    """Python's own Ctrl-C (KeyboardInterrupt at once) that also counts it for ``interrupts_seen``; a
    no-op where SIGINT is ignored or handled by someone else, and outside the main thread."""
    main = threading.current_thread() is threading.main_thread()
    if not main or signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield
        return
    signal.signal(signal.SIGINT, _record_and_raise)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)


class _Guard:
    """The SIGINT handler of ``deferred_interrupts``: holds each Ctrl-C back (noting the first), or, before
    ``holding``, raises the first one as KeyboardInterrupt and holds every later one."""

    def __init__(self, notice: str | None, holding: bool):
        self.notice, self.holding, self.received = notice, holding, 0

    def hold(self) -> None:
        """Hold every Ctrl-C from now on (the block stopped, by whatever KeyboardInterrupt, and writes)."""
        self.holding = True

    def __call__(self, signum, frame) -> None:
        global _seen
        _seen += 1
        if not self.holding:
            self.holding = True  # from now on the block writes what must not be lost
            raise KeyboardInterrupt
        if self.notice and not self.received:
            print(f"\n{self.notice}", file=sys.stderr, flush=True)
        self.received += 1


@contextlib.contextmanager
def deferred_interrupts(notice: str | None = None, first_stops: bool = False) -> Iterator[_Guard]:
    """Hold Ctrl-C (SIGINT) back until the block is done, then raise it: a checkpoint or summary being
    written is finished, not left behind as a temporary file. ``first_stops``: the first Ctrl-C raises
    KeyboardInterrupt at once (it stops the block's work, which then writes its results) and only later
    ones are held; the switch happens inside the signal handler, so no Ctrl-C falls between the two.
    ``notice`` is printed (stderr) at the first Ctrl-C held back. Yields the guard: ``guard.hold()`` after
    a KeyboardInterrupt raised otherwise. Nested in a block that already holds, a no-op; a no-op outside
    the main thread, and where SIGINT is ignored (``nohup``, ``&``)."""
    main = threading.current_thread() is threading.main_thread()
    current = signal.getsignal(signal.SIGINT) if main else None
    if not main or current is signal.SIG_IGN or (isinstance(current, _Guard) and current.holding):
        yield _Guard(None, holding=True)  # not installed: the enclosing holder (or nothing) decides
        return
    guard = _Guard(notice, holding=not first_stops)
    signal.signal(signal.SIGINT, guard)
    try:
        yield guard
    finally:
        signal.signal(signal.SIGINT, current)
    if guard.received:
        if isinstance(current, _Guard):
            current.holding = True  # the enclosing block, stopped by this Ctrl-C, now writes its results
        raise KeyboardInterrupt
