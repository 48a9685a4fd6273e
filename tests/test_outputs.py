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
