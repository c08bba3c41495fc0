"""Which code produced a result: the package version and, in a git checkout, the commit.

    code_version()  # "0.1.0+g646828e1f2a3", "0.1.0+g646828e1f2a3.dirty", or "0.1.0" outside git

Why: an evaluation resumes from work items flown earlier (``evaluation.items``), and its key guards the
config, not the code; each item records the code version that flew it, and the summary counts the items
by version, so a table made from items of several versions says so. run.json records it too.
Stdlib only (the programs import it before anything heavy).
"""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path

from .. import __version__

__all__ = ["code_version"]


def _git(*args: str) -> str | None:
    """stdout of ``git args`` in the package's directory, or None (no git, not a checkout, too slow)."""
    try:
        done = subprocess.run(
            ["git", *args], cwd=Path(__file__).resolve().parent, capture_output=True, text=True, timeout=10
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


@functools.cache
def code_version() -> str:
    """The package version, ``+g<commit>`` when it runs from a git checkout, ``.dirty`` when tracked
    files differ from that commit (once per process: the code does not change under a running program)."""
    # only a checkout that tracks this very file: an installed copy may sit inside some other repository
    tracked = _git("ls-files", "--error-unmatch", Path(__file__).name)
    commit = _git("rev-parse", "--short=12", "HEAD") if tracked else None
    if not commit:
        return __version__
    dirty = _git("status", "--porcelain", "--untracked-files=no")
    return f"{__version__}+g{commit}{'.dirty' if dirty else ''}"
