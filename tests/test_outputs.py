"""Atomic outputs: a failed write leaves the old file whole, and no temporary file behind."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from pocli.errors import UsageError
from pocli.outputs import atomic_path, atomic_write


def test_atomic_write_replaces_the_file_and_leaves_nothing_else(tmp_path: Path) -> None:
    target = tmp_path / "out.json"
    target.write_text("old")
    atomic_write(target, "new ✓")
    assert target.read_text(encoding="utf-8") == "new ✓"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]


def test_an_exception_while_writing_keeps_the_old_file(tmp_path: Path) -> None:
    target = tmp_path / "report.html"
    target.write_text("good report")
    with pytest.raises(RuntimeError, match="writer failed"), atomic_path(target) as tmp:
        tmp.write_text("half a rep")
        raise RuntimeError("writer failed")
    assert target.read_text() == "good report"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.html"]


def test_a_directory_that_cannot_be_written_is_a_usage_error(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match=r"cannot be written: No such file or directory"):
        atomic_write(tmp_path / "missing" / "out.json", "x")


def test_a_full_disk_keeps_the_old_file(tmp_path: Path) -> None:
    """RLIMIT_FSIZE makes a write fail with EFBIG part-way, as a full disk would."""
    target = tmp_path / "out.json"
    target.write_text("the previous, complete output")
    code = textwrap.dedent(
        f"""
        import resource
        from pocli.outputs import atomic_write
        from pocli.errors import UsageError
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))
        try:
            atomic_write({str(target)!r}, "x" * 100_000)
        except UsageError as err:
            print(err)
        """
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "cannot be written: File too large; the previous file (if any) is unchanged" in done.stdout
    assert target.read_text() == "the previous, complete output"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]


def test_a_new_file_gets_the_usual_permissions(tmp_path: Path) -> None:
    import os

    umask = os.umask(0o022)
    try:
        path = atomic_write(tmp_path / "new.txt", b"x")
    finally:
        os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o644


def test_atomic_dir_moves_a_complete_directory_into_place(tmp_path: Path) -> None:
    from pocli.outputs import atomic_dir

    target = tmp_path / "bag"
    with atomic_dir(target) as tmp:
        assert tmp.name == "bag" and not tmp.exists()  # writers name their files after the directory
        tmp.mkdir()
        (tmp / "bag.db3").write_bytes(b"db")
        assert not target.exists()
    assert (target / "bag.db3").read_bytes() == b"db"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag"]


def test_atomic_dir_failing_half_way_leaves_nothing(tmp_path: Path) -> None:
    from pocli.outputs import atomic_dir

    with pytest.raises(RuntimeError, match="half"), atomic_dir(tmp_path / "bag") as tmp:
        tmp.mkdir()
        (tmp / "metadata.yaml").write_text("half")
        raise RuntimeError("half")
    assert list(tmp_path.iterdir()) == []


def test_atomic_dir_never_replaces_a_directory(tmp_path: Path) -> None:
    from pocli.outputs import atomic_dir

    (tmp_path / "bag").mkdir()
    (tmp_path / "bag" / "mine").write_text("keep")
    exists = r"--out '.*bag' exists already; pocli does not replace a directory"
    with pytest.raises(UsageError, match=exists), atomic_dir(tmp_path / "bag", what="--out"):
        pass
    # Appearing while the bag is written is refused too, and the new bag is removed.
    with pytest.raises(UsageError, match="exists already"), atomic_dir(tmp_path / "late") as tmp:
        tmp.mkdir()
        (tmp_path / "late").mkdir()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag", "late"]
    assert (tmp_path / "bag" / "mine").read_text() == "keep"


def test_atomic_write_follows_a_symlink_and_writes_devices_in_place(tmp_path: Path) -> None:
    import os

    (tmp_path / "real.json").write_text("old")
    (tmp_path / "link.json").symlink_to("real.json")
    atomic_write(tmp_path / "link.json", "new")
    assert (tmp_path / "link.json").is_symlink() and (tmp_path / "real.json").read_text() == "new"
    assert atomic_write(os.devnull, "discarded") == Path(os.devnull)
    assert Path(os.devnull).is_char_device()
    with pytest.raises(UsageError, match=r"--json '/dev/full' cannot be written: No space left on device"):
        atomic_write("/dev/full", "x" * 10_000, what="--json")
    with pytest.raises(UsageError, match="cannot be written: Is a directory"):
        atomic_write(tmp_path, "x")


class _Failing:
    """A stream whose writes fail with ``err``."""

    def __init__(self, err: OSError) -> None:
        self.err = err
        self.encoding = "utf-8"

    def write(self, s: str) -> int:
        raise self.err

    def flush(self) -> None:
        raise self.err

    def fileno(self) -> int:
        import io

        raise io.UnsupportedOperation("no descriptor")

    def isatty(self) -> bool:
        return False


def test_guarded_stdout_full_disk_and_closed_pipe(monkeypatch: pytest.MonkeyPatch) -> None:
    import errno
    import os

    from pocli.outputs import StdoutError, guarded_stdout

    full = _Failing(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)))
    monkeypatch.setattr(sys, "stdout", full)
    full_disk = r"^cannot write to standard output: No space left on device$"
    with pytest.raises(StdoutError, match=full_disk), guarded_stdout():
        print("x")
    assert sys.stdout is full
    closed = _Failing(BrokenPipeError(errno.EPIPE, os.strerror(errno.EPIPE)))
    monkeypatch.setattr(sys, "stdout", closed)
    done = []
    with guarded_stdout():
        print("lost")
        print("lost too")  # after the pipe closed, output is dropped and the command goes on
        done.append(True)
    assert done == [True] and sys.stdout is closed
