"""CRC-32 of MCAP's records (zlib's polynomial), at memory speed for large files.

An hour's MCAP holds about 2 GB to check (every chunk's records and the data
section; issue 9's checks), and zlib's ``crc32`` takes 0.38 s of the hour
audit's CPU for it. python-isal (``isal``, Intel's ISA-L) computes the same
CRC-32 at about 12 GB/s (docs/reliability.md). A reader calls :func:`load`
with the size of the file it is about to check; for a file of
:data:`LOAD_BYTES` or more it loads ISA-L (where it is installed: a core
dependency where ISA-L ships wheels), and from then on :func:`crc32` uses it
for inputs of :data:`FAST_BYTES` or more. A small file's checks never import
it (a small audit's start). Both give the same value for every input
(tests/test_crc.py checks them against each other), so which one ran never
changes a verdict.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from _typeshed import ReadableBuffer

__all__ = ["FAST_BYTES", "LOAD_BYTES", "crc32", "load"]

LOAD_BYTES = 32 << 20
"""A file this large is checked with ISA-L's CRC (``load``); a smaller one with zlib's."""
FAST_BYTES = 1 << 20
"""Inputs this large use ISA-L's CRC once it is loaded; smaller ones zlib's (a call's own cost dominates)."""

_loaded: list[Callable[[ReadableBuffer, int], int]] = []  # ISA-L's crc32 (zlib's without it), once loaded


def load(file_bytes: int) -> None:
    """Load ISA-L's CRC for a file of ``file_bytes`` to check, if it is large and ISA-L is installed."""
    if _loaded or file_bytes < LOAD_BYTES:
        return
    try:
        from isal import isal_zlib
    except ImportError:  # no wheel for this platform: zlib's, the same values, slower
        _loaded.append(zlib.crc32)
    else:
        _loaded.append(isal_zlib.crc32)


def crc32(data: ReadableBuffer, value: int = 0) -> int:
    """``zlib.crc32(data, value)``, computed by ISA-L when ``data`` is large and :func:`load` loaded it."""
    if _loaded and (data.nbytes if isinstance(data, memoryview) else len(data)) >= FAST_BYTES:  # type: ignore[arg-type]
        return _loaded[0](data, value)
    return zlib.crc32(data, value)
