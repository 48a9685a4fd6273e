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

import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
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


def _wrench_mcap(path: Path, stamps: list[tuple[int, int]], chunk_size: int) -> Path:
    """One WrenchStamped topic ``/w`` written by mcap_ros2, message ``k`` with header stamp ``stamps[k]``."""
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    typ = "geometry_msgs/msg/WrenchStamped"
    text, _ = get_typestore(Stores.ROS2_HUMBLE).generate_msgdef(typ, ros_version=2)
    with path.open("wb") as fh:
        w = Writer(fh, chunk_size=chunk_size)
        schema = w.register_msgdef(typ, text)
        for k, (sec, nsec) in enumerate(stamps):
            t = T0 + k * 1_000_000
            f = {"x": float(k), "y": -1.0, "z": 0.5}
            msg = {
                "header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": "tool0"},
                "wrench": {"force": f, "torque": f},
            }
            w.write_message("/w", schema, msg, log_time=t, publish_time=t)
        w.finish()
    return path


T0 = 1_700_000_000_000_000_000


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    st.lists(st.tuples(st.integers(-(2**31), 2**31 - 1), st.integers(0, 2**32 - 1)), min_size=1, max_size=60)
    | st.integers(1, 60).map(lambda n: [((T0 + k * 10**6) // 10**9, (T0 + k * 10**6) % 10**9) for k in range(n)]),
    st.sampled_from([200, 4096]),
    st.booleans(),
)
def test_int64_stamps_equal_the_float64_round_trip(
    tmp_path: Path, stamps: list[tuple[int, int]], chunk_size: int, stream: bool
) -> None:
    # Asking for the stamp's fields as signals keeps the float64 columns (the path before int64 stamps):
    # the clock, its issues and the header - log offset must be the same either way.
    from pocli.io import ReadOptions
    from pocli.io.mcap import _recording, _Scanner

    path = _wrench_mcap(tmp_path / "w.mcap", stamps, chunk_size)
    got = {}
    for wanted in (("/w.wrench.force",), ("/w.wrench.force", "/w.header.stamp.sec", "/w.header.stamp.nanosec")):
        scanner = _Scanner(path, wanted)
        if not stream:
            scanner.no_stream = set(range(1 << 16))
        contents = scanner.run()
        assert bool(contents.streamed) is stream
        if stream:  # the int64 stamps only when no plan asks for the stamp's fields
            (st_,) = contents.streamed.values()
            assert st_.decoder.plan is not None and (st_.decoder.plan.stamp is not None) is (len(wanted) == 1)
        got[len(wanted)] = _recording(path, contents, ReadOptions(wanted=wanted))
    new, old = got[1], got[3]
    sig_new, sig_old = new["/w.wrench.force"], old["/w.wrench.force"]
    assert sig_new.t_ns.tobytes() == sig_old.t_ns.tobytes()
    assert sig_new.values.tobytes() == sig_old.values.tobytes()
    kept = [i for i in old.issues if ".header.stamp." not in i.signal]  # not the stamp signals' own clocks
    assert [(i.code, i.message, i.count, i.rows) for i in new.issues] == [
        (i.code, i.message, i.count, i.rows) for i in kept
    ]
    assert new.topics["/w"].header_log_offset_s == old.topics["/w"].header_log_offset_s
    assert new.signal_sources == {"/w.wrench.force": old.signal_sources["/w.wrench.force"]}
    # And the stamps themselves: sec * 1e9 + nanosec in int64, as written.
    want = np.array([s for s, _ in stamps], np.int64) * 1_000_000_000 + np.array([n for _, n in stamps], np.int64)
    if new.signal_sources["/w.wrench.force"].time_source == "header":
        assert set(sig_new.t_ns.tolist()) == set(want.tolist())


_CUSTOM = """std_msgs/Header header
float64 x
float64 y
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    st.lists(st.tuples(st.integers(-(2**31), 2**31 - 1), st.integers(0, 2**32 - 1)), min_size=3, max_size=40),
    st.booleans(),
)
def test_int64_stamps_of_a_custom_type_are_checked_against_rosbags(
    tmp_path: Path, stamps: list[tuple[int, int]], stream: bool
) -> None:
    # A type pocli does not know is decoded vectorised only if rosbags agrees on the first, middle and last
    # message, stamp included: with the stamp as int64 ns its fields are read from those messages' bytes.
    from mcap_ros2.writer import Writer

    from pocli.io import ReadOptions
    from pocli.io.cdr import FIXED_DECODER
    from pocli.io.mcap import _recording, _Scanner

    path = tmp_path / "c.mcap"
    with path.open("wb") as fh:
        w = Writer(fh, chunk_size=300)
        schema = w.register_msgdef("pocli_test/msg/Stamped", _CUSTOM)
        for k, (sec, nsec) in enumerate(stamps):
            t = T0 + k * 1_000_000
            header = {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": "a"}
            w.write_message("/c", schema, {"header": header, "x": k * 0.5, "y": -1.0}, log_time=t, publish_time=t)
        w.finish()
    got = {}
    for wanted in (("/c.x",), ("/c.x", "/c.header.stamp.sec", "/c.header.stamp.nanosec")):
        scanner = _Scanner(path, wanted)
        if not stream:
            scanner.no_stream = set(range(1 << 16))
        got[len(wanted)] = _recording(path, scanner.run(), ReadOptions(wanted=wanted))
    new, old = got[1], got[3]
    assert new.topics["/c"].decoder == old.topics["/c"].decoder == FIXED_DECODER  # rosbags agreed, both ways
    assert new["/c.x"].t_ns.tobytes() == old["/c.x"].t_ns.tobytes()
    assert new["/c.x"].values.tobytes() == old["/c.x"].values.tobytes()
    assert new.topics["/c"].header_log_offset_s == old.topics["/c"].header_log_offset_s


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.integers(-(2**63), 2**63 - 1) | st.sampled_from([-(2**63), 2**63 - 1, 0, -1]), min_size=1, max_size=30)
)
def test_max_abs_is_numpys(values: list[int]) -> None:
    # The header - log offset's largest magnitude, INT64_MIN (whose abs wraps) included.
    from pocli.io.pipeline import _max_abs

    x = np.array(values, dtype=np.int64)
    got, want = _max_abs(x, x.min(), x.max()), np.max(np.abs(x))
    assert got == want and float(got) == float(want)


@settings(max_examples=300, deadline=None)
@given(arrays(np.float64, st.integers(0, 30), elements=_FLOATS))
def test_residual_start_is_zeros_plus_e(e: np.ndarray) -> None:
    # The Tellegen residual starts as E + 0.0 instead of zeros then += E: the same bits (-0.0, NaN payloads).
    want = np.zeros_like(e)
    want += e
    assert np.add(e, 0.0).tobytes() == want.tobytes()


def _python(code: str, env: dict[str, str]) -> str:
    """The standard output of ``python -c code`` in a fresh process (which must succeed)."""
    import subprocess

    out = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr
    return out.stdout


_FAULTS = """
import resource, sys
import numpy as np
sys.path.insert(0, {root!r})
if {tune}:
    from pocli._memory import tune_malloc
    assert tune_malloc()
a = np.ones(2_500_000)  # 20 MB, below the raised mmap threshold
del a
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
b = np.ones(2_500_000)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_tuned_malloc_reuses_freed_memory_without_page_faults() -> None:
    # A freed 20 MB array's pages are reused by the next one instead of unmapped and faulted in again.
    import os

    root = str(Path(__file__).resolve().parents[1])
    # Not the user's settings, nor those a library set in this process (distributed sets MALLOC_TRIM_THRESHOLD_).
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    faults = {tune: int(_python(_FAULTS.format(root=root, tune=tune), env)) for tune in (False, True)}
    assert faults[True] < 100 < faults[False]


def test_tune_malloc_leaves_the_users_own_settings(monkeypatch: pytest.MonkeyPatch) -> None:
    from pocli import _memory

    _memory.tune_malloc.cache_clear()
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "0")
    try:
        assert _memory.tune_malloc() is False
    finally:
        _memory.tune_malloc.cache_clear()


_PAGES = """
import os, resource, sys
sys.path.insert(0, {root!r})
import numpy as np
from pocli._memory import small_pages
print(int(small_pages()))
if {measure}:
    keep = [np.ones(1)]
    for _ in range(3):  # grow into fresh memory: each 32 MB array faulted in
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        keep.append(np.ones(4_000_000))
        faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
    print(faults)
from numpy._core.multiarray import _set_madvise_hugepage
print(int(_set_madvise_hugepage(False)))  # numpy's advice as small_pages left it
"""


def _pages(env_set: str | None, measure: bool = False) -> list[int]:
    import os

    root = str(Path(__file__).resolve().parents[1])
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    if env_set is not None:
        env["NUMPY_MADVISE_HUGEPAGE"] = env_set
    return [int(x) for x in _python(_PAGES.format(root=root, measure=measure), env).split()]


def _thp() -> str:
    try:
        text = Path("/sys/kernel/mm/transparent_hugepage/enabled").read_text()
    except OSError:
        return ""
    return text.split("[", 1)[1].split("]", 1)[0] if "[" in text else ""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="transparent huge pages")
def test_small_pages_turns_numpys_huge_page_advice_off_once() -> None:
    # numpy advises huge pages by default: small_pages turns that off (True) and it stays off.
    assert _pages(None) == [1, 0]
    # The user's own NUMPY_MADVISE_HUGEPAGE is left as set, on or off.
    assert _pages("1") == [0, 1]
    assert _pages("0") == [0, 0]


@pytest.mark.skipif(_thp() != "madvise", reason="numpy's advice decides only when THP is 'madvise'")
def test_small_pages_backs_a_fresh_array_with_4k_pages() -> None:
    # A fresh 32 MB array: ~7800 faults of 4 KiB after small_pages(); with numpy's advice (the user's
    # NUMPY_MADVISE_HUGEPAGE=1, which small_pages leaves alone) a few hundred at most.
    turned, small, _ = _pages(None, measure=True)
    kept, huge, advice = _pages("1", measure=True)
    assert (turned, kept, advice) == (1, 0, 1)
    assert small > 7000
    assert huge < 2000


def test_only_the_cli_with_a_large_input_tunes_malloc(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Process-wide settings: the CLI makes them for a large input; the library never does.
    from pocli import _jit, _memory, auditing, cli

    calls: list[int] = []
    monkeypatch.setattr(_memory, "tune_malloc", lambda: calls.append(1) or True)
    monkeypatch.setattr(_memory, "small_pages", lambda: calls.append(1) or True)
    run = Path(__file__).parent.parent / "sample_logs" / "wall-sine-pc.csv"
    assert cli.main(["audit", str(run), "-q"]) in (0, 1)
    assert calls == []
    monkeypatch.setattr(_jit, "WARM_UP_BYTES", 1)
    monkeypatch.setattr(auditing, "WARM_UP_BYTES", 1)
    monkeypatch.setattr(auditing, "load_compiled", lambda: None)
    auditing.audit_file(run)
    assert calls == []
    assert cli.main(["audit", str(run), "-q"]) in (0, 1)
    assert calls == [1, 1]


@settings(max_examples=500, deadline=None)
@given(arrays(np.float64, st.integers(1, 30), elements=_FLOATS | st.sampled_from([5.0, -5.0, np.inf, -np.inf])))
def test_argmax_abs_is_numpys(x: np.ndarray) -> None:
    # Where the Tellegen residual is largest: the same row as np.argmax(np.abs(x)), NaN, +-0 and ties included.
    from pocli.observer import argmax_abs

    assert argmax_abs(x) == int(np.argmax(np.abs(x)))


@given(st.integers(-(2**63), 2**63 - 1), st.integers(1, 9))
def test_a_constant_offset_is_its_own_median(v: int, n: int) -> None:
    # The clock shortcuts take min == max as the median: np.median's float of it.
    x = np.full(n, v, dtype=np.int64)
    assert float(x.min()) == float(np.median(x))
