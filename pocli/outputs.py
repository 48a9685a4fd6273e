"""Writing outputs so that nothing is ever lost.

Every file pocli writes goes through :func:`atomic_write` or
:func:`atomic_path` (a directory, such as a ROS 2 bag, through
:func:`atomic_dir`): the bytes go to a temporary file in the target's
directory, are flushed and fsynced, and the temporary file is renamed over the
target. A full disk, a crash or a bad input part-way leaves the old file (or no
file) where the target stood, never a truncated one.

Before a command reads anything, :func:`refuse_overwriting` checks that no
output path is one of the command's inputs (:func:`run_inputs` lists a run's
files: the log, a ROS 2 bag's members, the sidecar networks), symlinks and
hard links included, and that no two outputs are the same file.

:func:`guarded_stdout` turns a failed write to standard output (a full disk,
a closed pipe) into :class:`StdoutError` / :class:`StdoutClosed`, which the
CLI maps to one line and exit 2, or a quiet exit.
"""

from __future__ import annotations

import contextlib
import errno
import io
import os
import stat
import sys
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import TextIO, cast

from pocli.errors import UsageError

__all__ = [
    "StdoutError",
    "atomic_dir",
    "atomic_path",
    "atomic_write",
    "guarded_stdout",
    "refuse_overwriting",
    "run_inputs",
    "silence_stream",
]

# (path, what it is to the command: "the run", "the --network file", ...)
Input = tuple[Path, str]


def _fsync_dir(directory: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _label(target: str | Path, what: str) -> str:
    return f"{what} {str(target)!r}" if what else repr(str(target))


def _cannot(target: str | Path, err: OSError, what: str = "") -> UsageError:
    reason = err.strerror or type(err).__name__
    return UsageError(f"{_label(target, what)} cannot be written: {reason}; the previous file (if any) is unchanged")


def _special(path: Path) -> bool:
    """Whether ``path`` exists and is neither a regular file nor a directory (/dev/null, a FIFO, a tty)."""
    try:
        mode = path.stat().st_mode
    except OSError:
        return False
    return not (stat.S_ISREG(mode) or stat.S_ISDIR(mode))


@contextlib.contextmanager
def atomic_path(target: str | Path, *, what: str = "") -> Iterator[Path]:
    """A temporary path beside ``target`` to write to; renamed over ``target`` on success.

    For writers that want a file name (the mcap writer, SQLite, matplotlib).
    On any exception the temporary file is removed and ``target`` is untouched.
    The permissions are those a new file would get (0o666 less the umask).
    A symlink is followed: the file it points at is replaced and the link
    stays. A device or FIFO (``/dev/null``, ``/dev/stdout``) is written in
    place, as there is nothing to rename over it. ``what`` (e.g. ``"--html"``)
    starts the error message.

    Raises
    ------
    UsageError
        If the directory cannot be written to, or the write or rename fails.
    """
    given = Path(target)
    dest = Path(os.path.realpath(given)) if given.is_symlink() else given
    if _special(dest):
        try:
            yield dest
        except OSError as err:
            raise _cannot(given, err, what) from err
        return
    if dest.is_dir():
        raise _cannot(given, OSError(errno.EISDIR, os.strerror(errno.EISDIR)), what)
    directory = dest.parent if str(dest.parent) else Path(".")
    try:
        import tempfile

        fd, name = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".part", dir=directory)
    except OSError as err:
        raise _cannot(given, err, what) from err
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
        raise _cannot(given, err, what) from err
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(directory)


def atomic_write(target: str | Path, data: str | bytes, *, what: str = "") -> Path:
    """Write ``data`` (text is UTF-8) to ``target`` atomically; returns the path."""
    payload = data.encode("utf-8") if isinstance(data, str) else data
    with atomic_path(target, what=what) as tmp, tmp.open("wb") as fh:
        fh.write(payload)
        fh.flush()
    return Path(target)


def _exists_error(target: str | Path, what: str) -> UsageError:
    return UsageError(
        f"{_label(target, what)} exists already; pocli does not replace a directory: remove it or pick another name"
    )


@contextlib.contextmanager
def atomic_dir(target: str | Path, *, what: str = "") -> Iterator[Path]:
    """A not-yet-existing directory path to write ``target`` to; moved to ``target`` on success.

    For writers that make a directory (a ROS 2 bag: ``metadata.yaml`` and its
    storage files). The path has ``target``'s own name, inside a temporary
    directory beside ``target``, so writers that name files after their
    directory (rosbags: ``run/run.db3``) name them as for ``target``.
    ``target`` must not exist: a directory is never replaced. Every file is
    fsynced before the rename; on any exception the temporary directory is
    removed.

    Raises
    ------
    UsageError
        If ``target`` exists, its parent is missing, or a write or the rename fails.
    """
    dest = Path(target)
    if os.path.lexists(dest):
        raise _exists_error(target, what)
    directory = dest.parent if str(dest.parent) else Path(".")
    try:
        import shutil
        import tempfile

        holder = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".part", dir=directory))
    except OSError as err:
        raise _cannot(target, err, what) from err
    tmp = holder / dest.name
    try:
        yield tmp
        for root, _, files in os.walk(tmp):
            for name in files:
                with open(os.path.join(root, name), "rb+") as fh:
                    os.fsync(fh.fileno())
            _fsync_dir(Path(root))
        if os.path.lexists(dest):
            raise _exists_error(target, what)
        os.rename(tmp, dest)
        holder.rmdir()
    except OSError as err:
        shutil.rmtree(holder, ignore_errors=True)
        raise _cannot(target, err, what) from err
    except BaseException:
        shutil.rmtree(holder, ignore_errors=True)
        raise
    _fsync_dir(directory)


# ---------------------------------------------------------------- output onto input

_BAG_STORAGE = ("*.db3", "*.mcap")
_METADATA_MAX_BYTES = 16 * 1024 * 1024


def _bag_members(bag: Path) -> list[Input]:
    """metadata.yaml, the files it lists and the storage files the bag directory holds."""
    where = str(bag)
    out: list[Input] = [(bag / "metadata.yaml", f"the metadata of the ROS 2 bag {where!r}")]
    role = f"a file of the ROS 2 bag {where!r}"
    names: list[str] = []
    with contextlib.suppress(Exception):  # a broken metadata.yaml is the reader's to report
        with (bag / "metadata.yaml").open("rb") as fh:
            text = fh.read(_METADATA_MAX_BYTES)
        from pocli.io.bagmeta import load_metadata  # as the ROS 2 reader parses it

        info = load_metadata(text)["rosbag2_bagfile_information"]
        names = [str(f) for f in info.get("relative_file_paths", []) or [] if isinstance(f, str)]
    out.extend((bag / name, role) for name in names)
    for pattern in _BAG_STORAGE:
        out.extend((member, role) for member in sorted(bag.glob(pattern)))
    return out


def run_inputs(run: str | Path, *, sidecars: bool = True) -> list[Input]:
    """Every file a command reads for the run ``run``, each with what it is.

    The run itself; for a ROS 2 bag (a directory with ``metadata.yaml``, or a
    ``.db3``/``.mcap`` file in one) its ``metadata.yaml``, every file listed in
    ``relative_file_paths`` and every ``*.db3``/``*.mcap`` in the directory;
    with ``sidecars``, both sidecar network names (``RUN.csv.pocli.toml`` and
    ``RUN.pocli.toml``, see :func:`pocli.network.sidecar_for`), present or not.
    """
    p = Path(run)
    out: list[Input] = [(p, "the run")]
    if p.is_dir() and (p / "metadata.yaml").is_file():
        out.extend(_bag_members(p))
    elif p.suffix.lower() in (".db3", ".mcap") and (p.parent / "metadata.yaml").is_file():
        out.extend(_bag_members(p.parent))
    if sidecars:
        from pocli.network import sidecar_for

        # The same two names as sidecar_for, which returns only the one it would use.
        base = p.name
        stem = base[: -len(p.suffix)] if p.suffix else base
        names = [p.with_name(base + ".pocli.toml"), p.with_name(stem + ".pocli.toml")]
        used = sidecar_for(p)
        if used is not None:
            names.append(used)
        out.extend((side, "the sidecar network") for side in names)
    return out


def _identity(path: Path) -> tuple[int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return (st.st_dev, st.st_ino) if stat.S_ISREG(st.st_mode) else None


def _inside(inner: str, outer: str) -> bool:
    return inner == outer or inner.startswith(outer.rstrip(os.sep) + os.sep)


def refuse_overwriting(
    outputs: Mapping[str, str | Path | None], inputs: Iterable[Path | str | tuple[str | Path, str]]
) -> None:
    """Refuse outputs that would write over an input of the command, or over each other.

    Call it first thing in a command, before anything is read. An output is
    the input when both resolve to the same path (symlinks followed) or are
    the same file (hard links). Two outputs clash when they resolve to the
    same path or one lies inside the other (a ROS 2 bag directory).

    Parameters
    ----------
    outputs
        Output option (``"--json"``) -> the path given; ``None``, ``""`` and
        ``"-"`` (standard output) are skipped.
    inputs
        Paths the command reads, or ``(path, what)`` pairs (see :func:`run_inputs`).

    Raises
    ------
    UsageError
        Naming the output option, its path and the input it would destroy.
    """
    by_path: dict[str, tuple[str, str]] = {}
    by_inode: dict[tuple[int, int], tuple[str, str]] = {}
    for item in inputs:
        path, role = (Path(item[0]), item[1]) if isinstance(item, tuple) else (Path(item), "")
        entry = (str(path), role)
        by_path.setdefault(os.path.realpath(path), entry)
        ident = _identity(path)
        if ident is not None:
            by_inode.setdefault(ident, entry)
    seen: list[tuple[str, str, str]] = []  # (option, path, resolved)
    for option, value in outputs.items():
        if value is None or str(value) in ("", "-"):
            continue
        out = Path(value)
        resolved = os.path.realpath(out)
        hit = by_path.get(resolved)
        ident = _identity(out)
        if hit is None and ident is not None:
            hit = by_inode.get(ident)
        if hit is not None:
            name, role = hit
            what = f"{role}, an input of this command" if role else "an input of this command"
            verb = "is" if os.path.abspath(out) == os.path.abspath(name) else f"resolves to {name!r},"
            raise UsageError(
                f"{option} {str(out)!r} {verb} {what}; pocli never writes over its inputs: choose another output path"
            )
        for other, other_path, other_resolved in seen:
            if resolved == other_resolved or (ident is not None and ident == _identity(Path(other_path))):
                raise UsageError(
                    f"{other} {other_path!r} and {option} {str(out)!r} are the same file; give each output its own path"
                )
            for (a, a_path, a_res), (b, b_path, b_res) in (
                ((option, str(out), resolved), (other, other_path, other_resolved)),
                ((other, other_path, other_resolved), (option, str(out), resolved)),
            ):
                if _inside(a_res, b_res):
                    raise UsageError(
                        f"{a} {a_path!r} lies inside the output {b} {b_path!r}; give each output its own path"
                    )
        seen.append((option, str(out), resolved))


# ---------------------------------------------------------------- standard output


class StdoutError(UsageError):
    """Standard output cannot be written (a full disk, an I/O error)."""


def silence_stream(stream: TextIO) -> bool:
    """Point ``stream``'s file descriptor at /dev/null (so later flushes, at exit too, succeed).

    Returns whether it could (a stream without a descriptor, as under pytest, cannot).
    """
    try:
        fd = stream.fileno()
        devnull = os.open(os.devnull, os.O_WRONLY)
    except (OSError, ValueError):
        return False
    try:
        os.dup2(devnull, fd)
    except OSError:
        return False
    finally:
        os.close(devnull)
    return True


class _GuardedStdout(io.TextIOBase):
    """sys.stdout while a command runs: a closed pipe is silenced, any other OSError is a StdoutError."""

    def __init__(self, inner: TextIO) -> None:
        super().__init__()
        self.inner = inner
        self.closed_pipe = False

    def _failed(self, err: OSError) -> None:
        if isinstance(err, BrokenPipeError) or err.errno == errno.EPIPE:
            # The reader went away (`| head`): what it did not want is dropped, the command goes on.
            self.closed_pipe = True
            silence_stream(self.inner)
            return
        silence_stream(self.inner)
        reason = err.strerror or type(err).__name__
        raise StdoutError(f"cannot write to standard output: {reason}") from err

    def write(self, s: str) -> int:
        if self.closed_pipe:
            return len(s)
        try:
            return self.inner.write(s)
        except OSError as err:
            self._failed(err)
            return len(s)

    def flush(self) -> None:
        if self.closed_pipe:
            return
        try:
            self.inner.flush()
        except OSError as err:
            self._failed(err)

    def isatty(self) -> bool:
        return not self.closed_pipe and self.inner.isatty()

    def fileno(self) -> int:
        return self.inner.fileno()

    def writable(self) -> bool:
        return True

    @property
    def encoding(self) -> str:  # type: ignore[override]
        return self.inner.encoding


@contextlib.contextmanager
def guarded_stdout() -> Iterator[None]:
    """Run a command with standard output guarded, flushing it at the end.

    A closed pipe (EPIPE) ends output quietly: the descriptor is pointed at
    /dev/null, as the Python documentation recommends, so no "Exception
    ignored" message appears at exit, and the command finishes (its files are
    written, its exit status stands). Any other write error (``/dev/full``)
    raises :class:`StdoutError`.
    """
    inner = sys.stdout
    guard = _GuardedStdout(inner)
    wrapped = cast(TextIO, guard)
    sys.stdout = wrapped
    try:
        yield
    except SystemExit:
        guard.flush()  # argparse's --help exits: `pocli --help > /dev/full` is an error too
        raise
    except BaseException:
        with contextlib.suppress(StdoutError):  # the error under way is the one to report
            guard.flush()
        raise
    else:
        guard.flush()
    finally:
        if sys.stdout is wrapped:
            sys.stdout = inner
