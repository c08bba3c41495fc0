"""The console entry points: ``hebbvision-train``, ``-eval``, ``-fly``, ``-view``, ``-compare``,
``-table``, ``-fault-table`` and ``-contrast`` (also ``./train`` and ``./eval``).

Each runs its program's ``main`` and turns an error the user can fix (a bad config value, a checkpoint,
eye file or mesh that does not load, a run directory that cannot be used, an impossible evaluation) into
one line ``PROG: error: ...`` and exit status 2, a file-system error (a full disk: the file and the fix)
into one line and status 1, Ctrl-C into status 130 and SIGTERM or SIGUSR1 (a scheduler's stop) into 143,
without a traceback unless ``--debug`` is given or ``HEBBVISION_DEBUG=1``. Nothing heavy is imported
before the handlers are in place.
"""

from __future__ import annotations

import importlib
import os
import signal
import sys

from ..util.atomic import WriteError
from ..util.interrupts import (
    deferred_interrupts,
    interrupts_seen,
    last_stop,
    recording_interrupts,
    stop_name,
    stop_status,
)

__all__ = [
    "compare_main",
    "contrast_main",
    "eval_main",
    "fault_table_main",
    "fly_main",
    "table_main",
    "train_main",
    "view_main",
]


def user_errors() -> tuple[type[Exception], ...]:
    """Errors that mean bad input: reported in one line, exit status 2."""
    from ..config import ConfigError
    from ..evaluation import EvalSetupError
    from ..eye.registry import EyeError
    from ..runs.checkpoint import CheckpointError
    from ..runs.rundir import RunDirError
    from ..scenes import WorldLoadError
    from ..sim.simulator import NoFreePoseError
    from .table import TableError

    return (
        ConfigError,
        CheckpointError,
        EvalSetupError,
        EyeError,
        NoFreePoseError,
        RunDirError,
        WorldLoadError,
        TableError,
    )


def run_program(prog: str, module: str, argv: list[str] | None) -> int:
    """``hebbvision.programs.<module>.main(argv)`` with the error reporting of the module docstring. The
    program is imported here, inside the handlers: its imports take seconds, and a Ctrl-C meanwhile is
    an interruption like any other (exit 130, no traceback)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv or os.environ.get("HEBBVISION_DEBUG", "") not in ("", "0")
    argv = [a for a in argv if a != "--debug"]
    handled: tuple[type[Exception], ...] = ()
    seen = interrupts_seen()  # Ctrl-Cs before this run (a process may run several) are not this run's
    try:
        # a Ctrl-C during the imports is raised once they are done: trimesh imports its optional
        # dependencies (scipy, networkx, ...) under `except BaseException`, which swallowed the
        # KeyboardInterrupt, and the run went on as if never interrupted (or failed on a half-imported module)
        with recording_interrupts():
            with deferred_interrupts():
                handled = user_errors()
                program = importlib.import_module(f"{__package__}.{module}")
            return program.main(argv)
    except KeyboardInterrupt as err:
        if debug:
            raise
        signum = getattr(err, "signum", None)
        what = f"stopped by {stop_name(signum)}" if signum else "interrupted"
        print(f"\n{prog}: {what}", file=sys.stderr)
        return stop_status(signum or signal.SIGINT)
    except Exception as err:
        if interrupts_seen() > seen and not debug:
            # an error after a Ctrl-C is the Ctrl-C's: a library swallowed the KeyboardInterrupt (trimesh
            # catches BaseException around lazy imports) and a renderer worker the same Ctrl-C stopped was
            # found dead later (CI: exit 1 instead of 130 for a Ctrl-C during the set-up)
            # the error is still named: after a Ctrl-C the checkpoint may have failed to write (a full disk)
            stop = stop_name(last_stop())
            print(f"\n{prog}: interrupted ({type(err).__name__} after the {stop}: {err})", file=sys.stderr)
            return stop_status(last_stop())
        if debug or not isinstance(err, (*handled, OSError)):
            raise
        if isinstance(err, WriteError):  # names the file and the fix itself
            print(f"{prog}: error: {err}", file=sys.stderr)
            return 1
        if isinstance(err, OSError) and not isinstance(err, handled):
            # the file system, not the input: a full disk, a file that vanished, a permission
            where = f"{err.filename}: " if err.filename else ""
            print(f"{prog}: error: {where}{err.strerror or err} (--debug shows where)", file=sys.stderr)
            return 1
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2


def train_main(argv: list[str] | None = None) -> int:
    return run_program("hebbvision-train", "train", argv)


def eval_main(argv: list[str] | None = None) -> int:
    return run_program("hebbvision-eval", "evaluate", argv)


def fly_main(argv: list[str] | None = None) -> int:
    return run_program("hebbvision-fly", "fly", argv)


def view_main(argv: list[str] | None = None) -> int:
    return run_program("hebbvision-view", "view", argv)


def compare_main(argv: list[str] | None = None) -> int:
    return run_program("hebbvision-compare", "compare", argv)


def table_main(argv: list[str] | None = None) -> int:
    return run_program("hebbvision-table", "table", argv)


def contrast_main(argv: list[str] | None = None) -> int:
    return run_program("hebbvision-contrast", "contrast", argv)


def fault_table_main(argv: list[str] | None = None) -> int:
    return run_program("hebbvision-fault-table", "fault_table", argv)
