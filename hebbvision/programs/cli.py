"""The console entry points: ``hebbvision-train``, ``-eval``, ``-fly``, ``-view``, ``-compare``,
``-table`` and ``-contrast`` (also ``./train`` and ``./eval``).

Each runs its program's ``main`` and turns an error the user can fix (a bad config value, a checkpoint
or mesh that does not load, an impossible evaluation) into one line ``PROG: error: ...`` and exit status
2, Ctrl-C into status 130, without a traceback unless ``--debug`` is given or ``HEBBVISION_DEBUG=1``.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable

from ..checkpoint import CheckpointError
from ..config import ConfigError
from ..evaluation import EvalSetupError
from ..scenes import WorldLoadError
from . import compare, contrast, evaluate, fly, table, train, view

__all__ = [
    "compare_main", "contrast_main", "eval_main", "fly_main", "table_main", "train_main", "view_main",
]  # fmt: skip

USER_ERRORS = (ConfigError, CheckpointError, EvalSetupError, WorldLoadError, table.TableError)
"""Errors that mean bad input: reported in one line, exit status 2."""


def run_program(prog: str, main: Callable[[list[str]], int], argv: list[str] | None) -> int:
    """``main(argv)`` with the error reporting of the module docstring."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv or os.environ.get("HEBBVISION_DEBUG", "") not in ("", "0")
    argv = [a for a in argv if a != "--debug"]
    try:
        return main(argv)
    except USER_ERRORS as err:
        if debug:
            raise
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if debug:
            raise
        print(f"\n{prog}: interrupted", file=sys.stderr)
        return 130


def train_main(argv: list[str] | None = None) -> int:
    return run_program("hebbvision-train", train.main, argv)


def eval_main(argv: list[str] | None = None) -> int:
    return run_program("hebbvision-eval", evaluate.main, argv)


def fly_main(argv: list[str] | None = None) -> int:
    return run_program("hebbvision-fly", fly.main, argv)


def view_main(argv: list[str] | None = None) -> int:
    return run_program("hebbvision-view", view.main, argv)


def compare_main(argv: list[str] | None = None) -> int:
    return run_program("hebbvision-compare", compare.main, argv)


def table_main(argv: list[str] | None = None) -> int:
    return run_program("hebbvision-table", table.main, argv)


def contrast_main(argv: list[str] | None = None) -> int:
    return run_program("hebbvision-contrast", contrast.main, argv)
