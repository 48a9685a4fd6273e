"""Byte helpers every container reader shares: gather messages out of a buffer with numpy.

A container (an MCAP chunk, a ROS 1 bag chunk) is one byte buffer; an index
gives the start of each message. :func:`rows` gathers equal-sized messages
into an ``(n, width)`` matrix in one step, :func:`values_at` reads one
little-endian field at many offsets, so no Python object is made per message.
"""

from __future__ import annotations

import importlib
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["rows", "u32_at", "untyped_module", "values_at"]


def rows(buf: npt.NDArray[np.uint8], starts: npt.NDArray[np.int64], width: int) -> npt.NDArray[np.uint8]:
    """``buf[s : s + width]`` for every start, as an ``(n, width)`` array (one gather).

    Raises
    ------
    ValueError
        If a row would lie outside ``buf``.
    """
    n = starts.shape[0]
    if width == 0 or n == 0:
        return np.empty((n, width), np.uint8)
    lo, hi = int(starts.min()), int(starts.max())
    if lo < 0 or hi + width > buf.shape[0]:
        raise ValueError("a message lies outside its chunk")
    first, last = int(starts[0]), int(starts[-1])
    if n > 1:
        step = (last - first) // (n - 1)
        # Interleaved topics written at fixed rates repeat with a constant stride:
        # then a strided view is a plain copy, no index array needed.
        if step > 0 and np.array_equal(starts, first + step * np.arange(n)):
            view = np.lib.stride_tricks.as_strided(buf[first:], shape=(n, width), strides=(step, 1), writeable=False)
            return np.array(view)
    return np.lib.stride_tricks.sliding_window_view(buf, width)[starts]


def values_at(buf: npt.NDArray[np.uint8], offs: npt.NDArray[np.int64], dtype: str) -> npt.NDArray[Any]:
    """The ``dtype`` value at each offset of ``buf`` (e.g. ``"<u8"``)."""
    return rows(buf, offs, np.dtype(dtype).itemsize).view(dtype)[:, 0]


def u32_at(buf: npt.NDArray[np.uint8], offs: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """The little-endian uint32 at each offset, as int64."""
    return values_at(buf, offs, "<u4").astype(np.int64)


def untyped_module(name: str) -> Any:
    """Import a module that ships no type information (lz4, yaml)."""
    return importlib.import_module(name)
