"""Atomic file writes, the one way hebbvision writes a file that matters (configs, summaries, tables,
checkpoints): a temporary file in the same directory, fsync, then ``os.replace``, so a crash or a kill
mid-write leaves either the old file or the new one, never half of one. Only the temporary names made
here (``.<name>.<random>.tmp``) ever appear beside a target, so the run directory's clean-up knows them.
A write that fails (a full disk, an I/O error, a read-only file system) is a ``WriteError`` naming the
file and the fix; the target is then untouched and no temporary file is left."""

from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = [
    "TEMP_SUFFIX",
    "WriteError",
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "disk_error",
]

TEMP_SUFFIX = ".tmp"
"""Temporary files are ``.<name>.<random>.tmp`` beside their target."""

_FIXES = {
    errno.ENOSPC: "free space on its file system, or pass an --out on another one",
    errno.EDQUOT: "free space within your disk quota, or pass an --out on another file system",
    errno.EROFS: "its file system is read-only: pass a writable --out",
    errno.EACCES: "it may not be written: pass a writable --out",
    errno.EPERM: "it may not be written: pass a writable --out",
}
_OTHER_FIX = "the disk or file system reported an error: check it, or pass an --out on another one"
_DISK_ERRORS = (errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.EROFS)
"""What a disk answers a write it cannot take."""


class WriteError(OSError):
    """A file that matters could not be written; ``str()`` is one line: the file, why, and what to do
    (``hint``, which a program may extend, e.g. with the command that resumes the run)."""

    def __init__(self, code: int | None, strerror: str, filename: str, hint: str):
        super().__init__(code, strerror, filename)
        self.hint = hint

    @classmethod
    def of(cls, err: OSError, path: str | os.PathLike) -> WriteError:
        """The WriteError of ``err`` raised while writing ``path``."""
        if isinstance(err, WriteError):
            return err
        return cls(err.errno, err.strerror or str(err), str(path), _FIXES.get(err.errno, _OTHER_FIX))

    def with_hint(self, hint: str) -> WriteError:
        """The same failure with another fix."""
        return WriteError(self.errno, self.strerror, self.filename, hint)

    def __str__(self) -> str:
        return f"{self.filename}: cannot be written ({self.strerror}): {self.hint}"


def disk_error(err: OSError, directory: str | os.PathLike) -> WriteError | None:
    """``err`` as a WriteError if it is a disk refusing a write (also from writers that raise plain
    OSErrors without a file name, such as TensorBoard's: then ``directory`` is named), else None."""
    if isinstance(err, WriteError):
        return err
    if err.errno not in _DISK_ERRORS:
        return None
    return WriteError.of(err, err.filename or directory)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; write it inside the block. On a clean exit it is synced and
    renamed onto ``path``; on any exception (Ctrl-C included) it is removed and ``path`` is untouched; an
    OSError of the write is raised as a ``WriteError`` naming ``path``."""
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TEMP_SUFFIX)
    except OSError as err:
        raise WriteError.of(err, path) from None
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as err:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(err, OSError):
            raise WriteError.of(err, path) from None
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically; returns the path."""
    return atomic_write_bytes(path, text.encode())
