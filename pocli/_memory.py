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

:func:`small_pages` is the CLI's other setting for a large input: numpy's
advice to back its arrays of 4 MiB or more with transparent huge pages is
turned off. An audit touches most of its memory once (the hour: about
700 MB), and on a VM that hands freed memory back to its host (free page
reporting: Firecracker, this CI machine), a fresh 2 MiB huge page costs the
host's faults as well: the hour audit's system time went 0.97-1.87 s -> 0.46-0.60 s
with 4 KiB pages (4 alternated runs; 182 k faults instead of 43 k). A user's
own ``NUMPY_MADVISE_HUGEPAGE`` is left as set.
"""

from __future__ import annotations

import functools
import os
import sys

__all__ = ["MMAP_THRESHOLD_BYTES", "TRIM_THRESHOLD_BYTES", "small_pages", "tune_malloc"]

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


@functools.cache
def small_pages() -> bool:
    """Stop numpy advising huge pages for its large arrays in this process; ``True`` if it was on.

    ``False`` (and nothing changed) when the environment sets
    ``NUMPY_MADVISE_HUGEPAGE`` itself, or when this numpy has no such switch.
    """
    if "NUMPY_MADVISE_HUGEPAGE" in os.environ:
        return False
    try:
        from numpy._core.multiarray import _set_madvise_hugepage  # type: ignore[attr-defined]
    except ImportError:  # numpy 1.x
        try:
            from numpy.core.multiarray import _set_madvise_hugepage  # type: ignore[no-redef]
        except ImportError:
            return False
    return bool(_set_madvise_hugepage(False))
