"""Two threads for a long run's independent work after the read, when the second core is otherwise idle.

numpy's array loops and pocli's compiled loops (numba, ``nogil``) release the
GIL, so two independent pieces of an hour audit's work (the figures of two
axes, the cleaning of two clocks) run side by side. Each piece computes what
it computes alone: which thread runs it changes no number. A run shorter than
``THREAD_MIN_SAMPLES`` starts no thread (a small audit stays on one).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TypeVar

__all__ = ["THREAD_MIN_SAMPLES", "pair", "threaded"]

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

    Below ``THREAD_MIN_SAMPLES`` samples both run here, ``first`` first. An
    exception of ``first`` is raised here once both are done (``second``'s
    own propagates at once, after ``first`` has finished).
    """
    if not threaded(n):
        return first(), second()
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
