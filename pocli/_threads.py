"""Two threads for a long run's independent work after the read, when the second core is otherwise idle.

numpy's array loops and pocli's compiled loops (numba, ``nogil``) release the
GIL, so two independent pieces of an hour audit's work (the figures of two
axes, the cleaning of two clocks) run side by side. Each piece computes what
it computes alone: which thread runs it changes no number. A run shorter than
``THREAD_MIN_SAMPLES`` starts no thread (a small audit stays on one).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from typing import TypeVar

__all__ = ["THREAD_MIN_SAMPLES", "halves", "pair", "threaded"]

A = TypeVar("A")
B = TypeVar("B")

# Samples from which the work after the read is split over two threads: each piece then takes
# milliseconds (an hour at 1 kHz, 3.6 M samples: tens of ms a piece), far more than starting a thread.
THREAD_MIN_SAMPLES = 1 << 20


def threaded(n: int) -> bool:
    """Whether a run of ``n`` samples splits its work over two threads (``THREAD_MIN_SAMPLES``)."""
    return n >= THREAD_MIN_SAMPLES


def pair(n: int, first: Callable[[], A], second: Callable[[], B]) -> tuple[A, B]:
    """``(first(), second())``: ``first`` on a second thread while this one runs ``second``, for a long run.

    Below ``THREAD_MIN_SAMPLES`` samples both run here, ``second`` first, so
    that the error raised is the same either way: ``second``'s propagates (at
    once here; after ``first`` has finished when threaded), and an exception of
    ``first`` is raised only when ``second`` succeeds.
    """
    if not threaded(n):
        got = second()  # this thread's piece first, as when threaded: its error is the one raised
        return first(), got
    out: list[A] = []
    error: list[BaseException] = []

    def run() -> None:
        try:
            out.append(first())
        except BaseException as err:  # re-raised on the calling thread
            error.append(err)

    worker = threading.Thread(target=run, name="pocli-pair", daemon=True)
    worker.start()
    try:
        got = second()
    finally:
        worker.join()
    if error:
        raise error[0]
    return out[0], got


def halves(n: int, items: Sequence[A], fn: Callable[[A], B]) -> list[B]:
    """``[fn(x) for x in items]``, the second half on a second thread for a long run (:func:`pair`).

    The calling thread takes the first half, so the error raised is the one a
    loop over ``items`` in order would raise first (within that half). One
    item, or a short run, stays on this thread.
    """
    if len(items) < 2:
        return [fn(x) for x in items]
    half = (len(items) + 1) // 2
    later, first = pair(n, lambda: [fn(x) for x in items[half:]], lambda: [fn(x) for x in items[:half]])
    return first + later
