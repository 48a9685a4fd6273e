"""CRC-32 of MCAP's records (zlib's polynomial), at memory speed for large inputs.

An hour's MCAP holds about 2 GB to check (every chunk's records and the data
section; issue 9's checks), and zlib's ``crc32`` runs at about 2 GB/s on this
project's machines: a third of the hour audit's CPU time. python-isal (``isal``,
Intel's ISA-L) computes the same CRC-32 at 10-13 GB/s
(benchmarks/bench_hour.py, docs/reliability.md). :func:`crc32` uses it for
inputs of :data:`FAST_BYTES` or more when it is installed (a core dependency
where ISA-L ships wheels), and zlib's otherwise: the two give the same value
for every input (tests/test_crc.py checks them against each other), so which
one ran never changes a verdict.
"""

from __future__ import annotations

import functools
import zlib
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from _typeshed import ReadableBuffer

__all__ = ["FAST_BYTES", "crc32"]

FAST_BYTES = 1 << 20
"""Inputs this large use ISA-L's CRC when it is installed; smaller ones zlib's (no import at a small audit's start)."""


@functools.cache
def _fast() -> Callable[[ReadableBuffer, int], int]:
    try:
        from isal import isal_zlib
    except ImportError:  # no wheel for this platform: zlib's, the same values, slower
        return zlib.crc32
    return isal_zlib.crc32


def crc32(data: ReadableBuffer, value: int = 0) -> int:
    """``zlib.crc32(data, value)``, computed by ISA-L when ``data`` is large and it is installed."""
    size = data.nbytes if isinstance(data, memoryview) else len(data)  # type: ignore[arg-type]
    if size >= FAST_BYTES:
        return _fast()(data, value)
    return zlib.crc32(data, value)
