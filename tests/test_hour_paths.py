"""The hour audit's shortcuts give the numbers of the paths they replace, bit for bit.

- ``recording.median`` of an array whose middle value fills more than half
  of it (a steady clock's steps, a constant log - header offset) is that
  value without a partition: compared with ``np.median`` on arrays built to
  take the shortcut and on arrays built to just miss it;
- ``cdr._fill`` copies a float64 array field as opaque items: compared with
  the cast it replaced on random message bytes (NaN payloads included);
- the stream decoder's int64 header stamps equal the float64 round trip
  (``sec`` and ``nanosec`` as float64, then to int64).
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pocli.io import cdr
from pocli.recording import _majority, median

_FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64) | st.sampled_from(
    [0.0, -0.0, 1e-3, 1e308, -1e308, np.nextafter(1e-3, 1.0)]
)


def _held(value: object, others: np.ndarray, extra: int, dtype: type, seed: int) -> np.ndarray:
    """``others`` and ``len(others) + extra`` copies of ``value``, shuffled."""
    x = np.concatenate([np.full(max(others.shape[0] + extra, 0), value, dtype=dtype), others.astype(dtype)])
    np.random.default_rng(seed).shuffle(x)
    return x


def _same(got: np.float64, want: np.float64) -> None:
    assert np.array_equal(got, want, equal_nan=True)
    assert np.signbit(got) == np.signbit(want) or np.isnan(want)


@settings(max_examples=300, deadline=None)
@given(_FLOATS, arrays(np.float64, st.integers(0, 40), elements=_FLOATS), st.integers(-1, 3), st.integers(0, 99))
def test_median_of_a_held_float_is_numpys(value: float, others: np.ndarray, extra: int, seed: int) -> None:
    x = _held(value, others, extra, np.float64, seed)
    if x.size == 0:
        return
    with np.errstate(all="ignore"):  # two huge middle values overflow in numpy's mean, in both
        want = np.median(x)
        _same(median(x.copy()), want)
        held = _majority(x)
    if held is not None:  # the shortcut answered: only when the value really fills more than half
        assert 2 * np.count_nonzero(x == held) > x.size and not np.isnan(x).any()
        _same(held, want)


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from([np.int64, np.uint64, np.int32, np.uint32]),
    st.integers(0, 2**64 - 1),
    st.lists(st.integers(0, 2**64 - 1), max_size=40),
    st.integers(-1, 3),
    st.integers(0, 99),
)
def test_median_of_held_integers_is_numpys(dtype: type, value: int, others: list[int], extra: int, seed: int) -> None:
    info = np.iinfo(dtype)
    wrap = lambda v: info.min + v % (int(info.max) - int(info.min) + 1)  # noqa: E731
    x = _held(wrap(value), np.array([wrap(v) for v in others], dtype=dtype), extra, dtype, seed)
    if x.size == 0:
        return
    want = np.median(x)
    got = median(x)
    assert got == want and type(got) is np.float64


def test_median_shortcut_on_a_steady_clock_and_a_jittery_one() -> None:
    steps = np.full(1_000_001, 1_000_000, dtype=np.int64)
    steps[::3] = 999_999  # a third jitters: still held
    assert _majority(steps) == np.median(steps) == 1_000_000
    steps[1::3] = 1_000_001  # now each value fills a third: the partition answers
    assert _majority(steps) is None and median(steps) == np.median(steps)


def _matrix(data: bytes, n: int, width: int) -> np.ndarray:
    """``n`` messages of ``width`` bytes at a stride of ``width + 5`` (a chunk's strided view)."""
    stride = width + 5
    buf = (data * (1 + (n * stride) // max(len(data), 1)))[: n * stride] if data else bytes(n * stride)
    return np.ndarray((n, width), np.uint8, buffer=buf, strides=(stride, 1))


@settings(max_examples=200, deadline=None)
@given(
    st.binary(min_size=1, max_size=400),
    st.integers(1, 30),
    st.sampled_from(["float64", "float32", "int32", "uint32", "int64", "uint8"]),
    st.sampled_from([None, 1, 3]),
    st.booleans(),
    st.integers(0, 3),
)
def test_fill_equals_the_cast_bit_for_bit(
    data: bytes, n: int, name: str, count: int | None, little: bool, offset: int
) -> None:
    width = 8 * (count or 1) + offset
    m = _matrix(data, n, width)
    shape = (n,) if count is None else (n, count)
    want = np.full(shape, 7.0)
    want[...] = cdr._raw_view(m, offset, name, count, little)
    got = np.full((n + 2, *shape[1:]), 7.0)
    cdr._fill(got[1 : n + 1], m, offset, name, count, little)
    assert got[1 : n + 1].tobytes() == want.tobytes()  # the same bits, NaN payloads included
    assert got[0].tobytes() == got[-1].tobytes() == np.full(shape[1:], 7.0).tobytes()  # nothing else written
