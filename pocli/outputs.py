"""Writing outputs so that nothing is ever lost.

Every file pocli writes goes through :func:`atomic_write` or
:func:`atomic_path`: the bytes go to a temporary file in the target's
directory, are flushed and fsynced, and the temporary file is renamed over the
target. A full disk, a crash or a bad input part-way leaves the old file (or no
file) where the target stood, never a truncated one.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from pocli.errors import UsageError

__all__ = ["atomic_path", "atomic_write"]


def _fsync_dir(directory: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _cannot(target: Path, err: OSError) -> UsageError:
    reason = err.strerror or type(err).__name__
    return UsageError(f"{str(target)!r} cannot be written: {reason}; the previous file (if any) is unchanged")


@contextlib.contextmanager
def atomic_path(target: str | Path) -> Iterator[Path]:
    """A temporary path beside ``target`` to write to; renamed over ``target`` on success.

    For writers that want a file name (the mcap writer, SQLite, matplotlib).
    On any exception the temporary file is removed and ``target`` is untouched.
    The permissions are those a new file would get (0o666 less the umask).

    Raises
    ------
    UsageError
        If the directory cannot be written to, or the write or rename fails.
    """
    dest = Path(target)
    directory = dest.parent if str(dest.parent) else Path(".")
    try:
        fd, name = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".part", dir=directory)
    except OSError as err:
        raise _cannot(dest, err) from err
    tmp = Path(name)
    try:
        os.close(fd)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        yield tmp
        with tmp.open("rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, dest)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise _cannot(dest, err) from err
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(directory)


def atomic_write(target: str | Path, data: str | bytes) -> Path:
    """Write ``data`` (text is UTF-8) to ``target`` atomically; returns the path."""
    payload = data.encode("utf-8") if isinstance(data, str) else data
    with atomic_path(target) as tmp, tmp.open("wb") as fh:
        fh.write(payload)
        fh.flush()
    return Path(target)
