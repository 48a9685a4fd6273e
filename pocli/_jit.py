"""Optional numba compilation of pocli's sequential loops.

A loop that numpy cannot vectorise (the PC recursion, the zig-zag of active
intervals) is written once as plain Python over arrays. :func:`compiled` returns
its numba version (``cache=True``: compiled once per install, then loaded) when
numba is installed, else the Python function itself, which stays the reference
the tests compare against. numba is imported only on the first call, and only
for runs of at least ``JIT_MIN_SAMPLES[kernel]`` samples (:func:`use_compiled`):
below that, importing numba and loading its cache costs more than the plain path.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

__all__ = ["JIT_MIN_SAMPLES", "WARM_UP_BYTES", "compiled", "inline_into", "njit_cached", "use_compiled", "warm_up"]

# Samples from which a compiled kernel pays for ``import numba`` and loading it from numba's cache
# (0.3-0.4 s in a fresh process), measured by benchmarks/bench_coldstart.py --crossover (docs/controller.md):
# the plain-Python PC takes about 3.5 us a sample, so the compiled one wins from about 0.1 M samples; the
# observer's numpy path takes about 0.15 us a sample, so its compiled pass wins only from about 4 M.
# The observer's zig-zag loop runs in Python over E's turning points (about 0.5 us each); a noisy E (a
# random walk turns every second sample or so) of an hour at 1 kHz has about 1.8 M of them, 4 axes and the
# port total ~4 s in Python against ~0.4 s compiled with numba's import: so a run with this many turning
# points (estimated from its start, pocli.observer._compiled_pays) uses the compiled loops too
# (benchmarks/bench_hour.py: the hour audit's observer 1.9 s -> 0.8 s of CPU).
JIT_MIN_SAMPLES: dict[str, int] = {"pc": 100_000, "observer": 4_000_000, "observer_turns": 500_000}

# An input file from this size on holds runs long enough for the observer's compiled loops (an hour at
# 1 kHz of three topics is 779 MB; 256 MB is about 20 minutes of it): :func:`warm_up` loads them while the
# file is read (benchmarks/bench_hour.py).
WARM_UP_BYTES = 256 << 20

_CACHE: dict[Callable[..., Any], Callable[..., Any]] = {}
_INLINE: dict[Callable[..., Any], tuple[Callable[..., Any], ...]] = {}
_LOCK = threading.Lock()


def inline_into(fn: Callable[..., Any], *helpers: Callable[..., Any]) -> None:
    """Declare that ``fn`` calls ``helpers`` (plain Python functions, by their global names).

    :func:`compiled` registers them with ``numba.extending.register_jitable(inline="always")``
    before compiling ``fn``, so the compiled loop has their bodies inlined (numba IR inlining);
    the plain-Python ``fn`` calls them as they are. No numba import here.
    """
    _INLINE[fn] = helpers


def njit_cached(fn: F, **options: Any) -> F:
    """``numba.njit(cache=True, nogil=True, **options)(fn)``, whose cache file is optional.

    numba writes its cache file after compiling and adding the code; on a full
    disk (or a file-size limit, a read-only install) that write raises and the
    call fails although the compiled code is ready. Here a failed cache write
    only means the next run compiles again.
    """
    import numba

    dispatcher = numba.njit(cache=True, nogil=True, **options)(fn)
    cache = getattr(dispatcher, "_cache", None)
    save = getattr(cache, "save_overload", None)
    if save is not None:

        def save_or_skip(sig: Any, data: Any) -> None:
            with contextlib.suppress(OSError):
                save(sig, data)

        cache.save_overload = save_or_skip  # type: ignore[union-attr]
    return dispatcher  # type: ignore[no-any-return]


def use_compiled(n: int, kernel: str) -> bool:
    """True if a run of ``n`` samples is long enough for ``kernel``'s compiled version (``JIT_MIN_SAMPLES``)."""
    return n >= JIT_MIN_SAMPLES[kernel]


def compiled(fn: F) -> F:
    """numba.njit(cache=True)(fn) if numba is installed (and POCLI_NO_JIT is unset), else ``fn``."""
    with _LOCK:  # one dispatcher per function, also when warm_up's thread asks at the same time
        if fn in _CACHE:
            return _CACHE[fn]  # type: ignore[return-value]
        out: Callable[..., Any] = fn
        if not os.environ.get("POCLI_NO_JIT"):
            try:
                import numba  # noqa: F401
            except ImportError:
                pass
            else:
                if _INLINE.get(fn):
                    from numba.extending import register_jitable

                    for helper in _INLINE[fn]:
                        register_jitable(inline="always")(helper)
                out = njit_cached(fn)
        _CACHE[fn] = out
        return out  # type: ignore[return-value]


def warm_up(calls: Callable[[], object]) -> threading.Thread | None:
    """Run ``calls`` (compile or load kernels: ``compiled(fn)(small arrays)``) on a daemon thread.

    numba's import and loading a kernel from its cache (0.3-0.5 s) are done
    while the main thread reads the input, which mostly waits for chunks
    to decompress. Nothing is returned from it: a kernel it loaded is found in
    ``compiled``'s table and numba's dispatcher, and a failure here only means
    the kernel is loaded (or found missing) again when it is first needed.
    ``None`` when ``POCLI_NO_JIT`` is set.
    """
    if os.environ.get("POCLI_NO_JIT"):
        return None

    def run() -> None:
        with contextlib.suppress(Exception):
            calls()

    thread = threading.Thread(target=run, name="pocli-jit-warm-up", daemon=True)
    thread.start()
    return thread
