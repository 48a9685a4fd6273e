"""glibc malloc's thresholds for a long run: fewer fresh pages faulted in.

glibc gives a block of at least its mmap threshold its own mapping and
unmaps it when freed, and returns free memory at the top of the heap to the
system above its trim threshold; both thresholds start small (128 KiB) and
the mmap one grows only with the blocks freed. An hour audit allocates a
megabyte for every decompressed chunk (a thousand of them) and arrays of
tens of megabytes while it computes, so with the defaults most of that
memory is mapped, touched, unmapped and mapped again: about 230 000 page
faults, 0.2-0.5 s of system time on this machine's VM (benchmarks/bench_hour.py).
:func:`tune_malloc` raises the mmap threshold to glibc's largest (32 MiB:
arrays above it still get their own mapping, numpy's huge pages included)
and keeps up to 64 MiB of free heap for reuse, which the peak memory pays
for at most once.

Only on Linux with glibc, once per process, and never over the user's own
``MALLOC_MMAP_THRESHOLD_`` / ``MALLOC_TRIM_THRESHOLD_`` settings; ctypes is
imported only when it runs. A process-wide setting, so only the CLI makes
it (``pocli`` with an input file of ``pocli._jit.WARM_UP_BYTES`` or more,
:func:`pocli.cli.main`); the library (``audit_file`` in a notebook or a
service) leaves the host process's allocator as it is.
"""

from __future__ import annotations

import functools
import os
import sys

__all__ = ["MMAP_THRESHOLD_BYTES", "TRIM_THRESHOLD_BYTES", "tune_malloc"]

MMAP_THRESHOLD_BYTES = 32 << 20
TRIM_THRESHOLD_BYTES = 64 << 20
# mallopt parameters (glibc's malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3


@functools.cache
def tune_malloc() -> bool:
    """Raise glibc malloc's mmap and trim thresholds for this process; ``True`` if they are set.

    ``False`` (and nothing changed) off Linux, without glibc's ``mallopt``, or
    when the environment sets either threshold itself.
    """
    if not sys.platform.startswith("linux") or any(
        k in os.environ for k in ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_")
    ):
        return False
    import ctypes

    try:
        libc = ctypes.CDLL(None)
    except OSError:
        return False
    if not (hasattr(libc, "mallopt") and hasattr(libc, "gnu_get_libc_version")):  # musl ignores these
        return False
    mallopt = libc.mallopt
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(
        mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES)
    )
