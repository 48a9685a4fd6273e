"""The audit's work after the read, shortened: the numbers of the paths it replaces, bit for bit.

- a multi-axis port's figures are computed one axis at a time in one buffer
  (:func:`pocli.observer.axis_energy`), and ``Observation.axis_energy`` forms
  the ``(n, d)`` array only when read: both equal the column-major product,
  sign and running sum the observer took before;
- the Tellegen residual written into that buffer equals ``E + 0.0 - E``;
- the sample rate reads the median step the observer's ``dt_0`` measured
  (:meth:`pocli.network.BoundNetwork.median_step_ns`): the median of the
  float64 steps is that of the int64 steps;
- a clock in order keeps every row without an index array (``clock_rows``);
- on two threads (a long run: the signals' cleaning, the axes' figures) the
  recording and the audit are those of one thread.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import pocli
from pocli import _threads
from pocli.errors import RecordingError
from pocli.io import ReadOptions
from pocli.io.pipeline import Channel, RawMessages, build_recording
from pocli.network import Network
from pocli.observer import Clock, energy, figures
from pocli.recording import Recording, Signal, clean_clock, clock_rows, median


def _run(n: int, seed: int, sign: str, clock: str, dim: int = 3) -> pocli.AuditResult:
    rng = np.random.default_rng(seed)
    steps = np.full(n, 1_000_000, dtype=np.int64)
    if clock == "jitter":
        steps += rng.integers(-900, 900, n)
    elif clock == "gap":
        steps[n // 2] = 50_000_000  # split by the observer (10x the median step)
    t_ns = 1_700_000_000_000_000_000 + np.cumsum(steps)
    f = rng.standard_normal((n, dim)) * 3.0
    v = rng.standard_normal((n, dim)) * 0.1 + 0.02 * f
    rec = Recording("t", {"f": Signal("f", t_ns, f), "v": Signal("v", t_ns.copy(), v)})
    net = Network.from_port_specs([f"dev{':out' if sign == 'out' else ''}=f,v"])
    return pocli.audit(rec, net)


def _reference_axes(res: pocli.AuditResult) -> np.ndarray:
    """The per-axis PO as the observer formed it before: one (n, d) column-major product, sign, sum."""
    bp = res.bound.ports[0]
    pa = np.multiply(bp.force, bp.velocity, order="F")
    if bp.port.sign != 1.0:
        pa *= bp.port.sign
    return energy(pa, res.observation.clock, overwrite=True)


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(3, 400),
    seed=st.integers(0, 2**32 - 1),
    sign=st.sampled_from(["into", "out"]),
    clock=st.sampled_from(["uniform", "jitter", "gap"]),
    dim=st.integers(2, 4),
)
def test_axis_figures_and_lazy_axis_energy_equal_the_column_major_reference(
    n: int, seed: int, sign: str, clock: str, dim: int
) -> None:
    res = _run(n, seed, sign, clock, dim)
    obs = res.observation
    ref = _reference_axes(res)
    port = obs.ports[0]
    assert len(port.axes) == dim
    t_s = obs.clock.t_s
    for i, fig in enumerate(port.axes):
        want = figures(fig.name, "axis", np.ascontiguousarray(ref[:, i]), None, t_s, res.tolerances)
        assert fig == want
    key = res.bound.ports[0].port.key
    assert list(obs.axis_energy) == [key] and len(obs.axis_energy) == 1
    got = obs.axis_energy[key]
    np.testing.assert_array_equal(got, ref)
    assert got.flags.f_contiguous and got.shape == (n, dim)
    assert obs.axis_energy[key] is got  # formed once, then kept
    e = obs.port_energy[key]
    np.testing.assert_array_equal(obs.residual, np.add(e, 0.0) - e)
    assert not np.signbit(obs.residual).any()


def test_axis_energy_of_an_unknown_port_is_a_key_error() -> None:
    obs = _run(50, 1, "into", "uniform").observation
    with pytest.raises(KeyError, match="nope"):
        obs.axis_energy["nope"]
    assert "nope" not in obs.axis_energy and list(obs.axis_energy) == list(obs.port_energy)


def test_asking_whether_a_port_has_axis_energy_forms_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    # `in` answers from the keys; a failure while forming leaves the port to be formed again.
    from pocli import observer

    res = _run(50, 1, "into", "uniform")
    obs = res.observation
    key = res.bound.ports[0].port.key
    formed: list[int] = []
    real = observer.energy
    monkeypatch.setattr(observer, "energy", lambda *a, **k: formed.append(1) or real(*a, **k))
    assert key in obs.axis_energy and formed == []

    def boom(*a: object, **k: object) -> None:
        raise MemoryError

    monkeypatch.setattr(observer, "energy", boom)
    with pytest.raises(MemoryError):
        obs.axis_energy[key]
    monkeypatch.setattr(observer, "energy", real)
    assert key in obs.axis_energy
    np.testing.assert_array_equal(obs.axis_energy[key], _reference_axes(res))


def test_clock_of_the_run_is_the_one_the_axes_used() -> None:
    res = _run(1000, 3, "out", "gap")
    clock = Clock.from_bound(res.bound)
    np.testing.assert_array_equal(clock.dt_s, res.observation.clock.dt_s)
    assert res.observation.clock.gaps.size == 1


_BOUND = _run(10, 0, "into", "uniform").bound


@settings(max_examples=300, deadline=None)
@given(
    steps=st.lists(st.integers(-(2**62), 2**62) | st.integers(-3, 3) | st.just(1_000_000), min_size=0, max_size=40),
    start=st.integers(-(2**62), 2**62),
    first=st.booleans(),
)
def test_median_step_is_the_int_steps_median_whether_or_not_dt_s_ran(steps: list[int], start: int, first: bool) -> None:
    bound = replace(_BOUND, t_ns=(start + np.cumsum(np.asarray(steps, dtype=np.int64))).astype(np.int64))
    t = bound.t_ns
    want = float(median(np.diff(t))) if t.size > 1 else 0.0
    if first and t.size > 1:
        assert bound.dt_s()[0] == want * 1e-9  # dt_0 is the median step
    assert bound.median_step_ns() == want
    assert replace(bound).median_step_ns() == want  # a copy measures its own clock


def test_sample_rate_is_the_inverse_median_step() -> None:
    res = _run(5000, 9, "into", "jitter")
    step = float(median(np.diff(res.bound.t_ns))) * 1e-9
    assert res.sample_rate_hz == 1.0 / step


@settings(max_examples=300, deadline=None)
@given(
    steps=st.lists(st.integers(-3_000, 40_000), min_size=0, max_size=60),
    start=st.integers(-(2**40), 2**62),
    t0_off=st.integers(-(2**30), 2**30),
)
def test_clock_rows_are_clean_clocks_rows_with_none_for_every_row_in_order(
    steps: list[int], start: int, t0_off: int
) -> None:
    t = start + np.cumsum(np.asarray(steps, dtype=np.int64))
    rows, issues, step = clock_rows(t, "x", start + t0_off)
    want_rows, want_issues = clean_clock(t, "x", start + t0_off)
    assert issues == want_issues
    kept = t[want_rows]
    if kept.size > 1:
        assert step == float(median(np.diff(kept)))  # the median step of the cleaned clock
        sig = Signal("x", kept, np.zeros(kept.size))
        assert sig.knows_step(step).median_step_ns() == Signal("x", kept, np.zeros(kept.size)).median_step_ns()
    elif t.size < 2:
        assert step is None
    if rows is None:
        np.testing.assert_array_equal(want_rows, np.arange(t.size))
        assert not {i.code for i in issues} & {"timestamps_unsorted", "timestamps_duplicate"}
    else:
        np.testing.assert_array_equal(rows, want_rows)
        assert rows.dtype == want_rows.dtype


class _Counting(threading.Thread):
    started: ClassVar[list[str]] = []

    def start(self) -> None:
        _Counting.started.append(self.name)
        super().start()


def _messy_topics() -> tuple[list[Channel], dict[int, RawMessages]]:
    """Three wrench topics: one clean, one with rows out of order, repeated and a gap, one with a NaN."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    wrench = "geometry_msgs/msg/WrenchStamped"
    text, _ = store.generate_msgdef(wrench, ros_version=2)
    T = store.types
    vec = T["geometry_msgs/msg/Vector3"]
    chans, raws = [], {}
    for cid, topic in enumerate(["/a", "/b", "/c"], start=1):
        ticks = list(range(60))
        if topic == "/b":
            ticks[10], ticks[11] = ticks[11], ticks[10]
            ticks[20] = ticks[19]
            ticks[40:] = [t + 30 for t in ticks[40:]]
        raw = RawMessages()
        for k, tick in enumerate(ticks):
            t = 1_700_000_000_000_000_000 + tick * 1_000_000 + (7 if topic == "/c" else 0)
            fx = float("nan") if topic == "/c" and k == 5 else 0.5 * k
            header = T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](t // 10**9, t % 10**9), "tool")
            msg = T[wrench](header, T["geometry_msgs/msg/Wrench"](vec(fx, -fx, 1.0), vec(0.0, 0.0, float(k))))
            raw.logs.append(t + 1000)
            raw.raws.append(bytes(store.serialize_cdr(msg, wrench)))
        chans.append(Channel(cid, topic, wrench, "cdr", text, "ros2msg", len(ticks)))
        raws[cid] = raw
    return chans, raws


@pytest.mark.parametrize("wanted", [None, ("/a.wrench.force", "/b.wrench.torque.z", "/c.wrench.force")])
def test_signals_cleaned_on_two_threads_equal_one_thread(monkeypatch: pytest.MonkeyPatch, wanted: object) -> None:
    chans, raws = _messy_topics()
    one = build_recording("x.mcap", chans, raws, ReadOptions(wanted=wanted))  # type: ignore[arg-type]
    monkeypatch.setattr(_threads, "THREAD_MIN_SAMPLES", 2)
    monkeypatch.setattr(threading, "Thread", _Counting)
    _Counting.started.clear()
    two = build_recording("x.mcap", chans, raws, ReadOptions(wanted=wanted))  # type: ignore[arg-type]
    assert _Counting.started == ["pocli-pair"]
    assert list(two.signals) == list(one.signals) and len(one.signals) >= 3
    for name, sig in one.signals.items():
        got = two.signals[name]
        np.testing.assert_array_equal(got.t_ns, sig.t_ns)
        np.testing.assert_array_equal(got.values, sig.values)
        assert (got.unit, got.axes) == (sig.unit, sig.axes)
    assert two.issues == one.issues
    assert {i.code for i in one.issues} >= {"timestamps_unsorted", "timestamps_duplicate", "time_gap"}
    assert "non_finite_values" in {i.code for i in one.issues}
    assert two.signal_sources == one.signal_sources


def test_an_error_on_the_second_thread_is_raised_on_the_first() -> None:
    def boom() -> int:
        raise RecordingError("the worker's error")

    with pytest.raises(RecordingError, match="the worker's error"):
        _threads.pair(_threads.THREAD_MIN_SAMPLES, boom, lambda: 1)
    assert _threads.pair(0, lambda: 1, lambda: 2) == (1, 2)
    assert not _threads.threaded(_threads.THREAD_MIN_SAMPLES - 1)


@pytest.mark.parametrize("n", [0, _threads.THREAD_MIN_SAMPLES])
@pytest.mark.parametrize("count", [0, 1, 2, 5])
def test_halves_gives_the_loops_results_and_its_first_error(n: int, count: int) -> None:
    items = list(range(count))
    assert _threads.halves(n, items, lambda x: 10 * x) == [10 * x for x in items]

    def fail_from_one(x: int) -> int:
        if x >= 1:
            raise RecordingError(f"item {x} failed")
        return x

    if count >= 2:  # items 1.. fail: item 1 (the first half's when count is 5, the only failing item when 2) is raised
        with pytest.raises(RecordingError, match="item 1 failed"):
            _threads.halves(n, items, fail_from_one)


@pytest.mark.parametrize("n", [0, _threads.THREAD_MIN_SAMPLES])
def test_two_errors_raise_the_calling_threads_on_one_thread_and_two(n: int) -> None:
    # The callers give the calling thread the earlier piece: its error is the one a user sees, threaded or not.
    ran: list[str] = []

    def piece(name: str) -> Callable[[], int]:
        def fail() -> int:
            ran.append(name)
            raise RecordingError(f"{name} failed")

        return fail

    with pytest.raises(RecordingError, match="earlier failed"):
        _threads.pair(n, piece("later"), piece("earlier"))
    if not _threads.threaded(n):
        assert ran == ["earlier"]
    with pytest.raises(RecordingError, match="later failed"):
        _threads.pair(n, piece("later"), lambda: 2)


@pytest.mark.parametrize(
    ("log", "ports"),
    [
        ("excalibur-contact-nopc.mcap", None),
        ("haptic-delay-pc.bag", None),
        ("quickstart/haptic-device.mcap", ["dev=/haptic/wrench.wrench.force,/haptic/twist.twist.linear"]),
        ("excalibur-delay-nopc-ros2", None),
    ],
)
def test_an_audit_on_two_threads_is_the_audit_on_one(
    monkeypatch: pytest.MonkeyPatch, log: str, ports: list[str] | None
) -> None:
    path = Path(__file__).parent.parent / "sample_logs" / log
    one = json.dumps(pocli.audit_file(path, ports=ports).to_dict())
    monkeypatch.setattr(_threads, "THREAD_MIN_SAMPLES", 2)
    monkeypatch.setattr(threading, "Thread", _Counting)
    _Counting.started.clear()
    assert json.dumps(pocli.audit_file(path, ports=ports).to_dict()) == one
    assert "pocli-pair" in _Counting.started


@pytest.mark.parametrize("log", ["haptic-delay-pc.bag", "excalibur-contact-nopc.csv", "wall-sine-nopc.csv"])
def test_stored_energy_state_on_two_threads_is_the_state_on_one(monkeypatch: pytest.MonkeyPatch, log: str) -> None:
    from pocli import findings

    res = pocli.audit_file(Path(__file__).parent.parent / "sample_logs" / log)
    n = res.observation.clock.t_s.shape[0]
    idx = np.arange(0, n, 7)
    one = [findings._state(res.bound, res.observation, fig, idx) for fig in res.observation.blocks]
    monkeypatch.setattr(_threads, "THREAD_MIN_SAMPLES", 2)
    monkeypatch.setattr(threading, "Thread", _Counting)
    _Counting.started.clear()
    two = [findings._state(res.bound, res.observation, fig, idx) for fig in res.observation.blocks]
    assert _Counting.started and any(z is not None for z in one)
    for a, b in zip(one, two, strict=True):
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("clock", ["uniform", "jitter", "gap"])
def test_the_bound_clock_takes_the_readers_median_step_only_for_the_whole_clock(clock: str) -> None:
    res = _run(3000, 5, "into", clock)
    t = res.bound.t_ns
    want = float(median(np.diff(t)))
    assert res.bound.median_step_ns() == want and res.observation.clock.dt_s[0] == want * 1e-9
    rec = res.recording
    f = rec.signals["f"].knows_step(12345.0)  # a step told to the signal is what bind takes for the whole clock
    rec2 = Recording("t", {"f": f, "v": rec.signals["v"]})
    net = res.network
    bound = net.bind(rec2)
    assert bound.clock == "f" and bound.median_step_ns() == 12345.0
    short = Recording("t", {"f": Signal("f", t[100:], f.values[100:]).knows_step(999.0), "v": rec.signals["v"]})
    trimmed = net.bind(short)  # the clock is the longest signal, v: not told, so measured
    assert trimmed.median_step_ns() == float(median(np.diff(trimmed.t_ns)))


def test_a_short_run_starts_no_thread(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(threading, "Thread", _Counting)
    _Counting.started.clear()
    path = Path(__file__).parent.parent / "sample_logs" / "quickstart" / "haptic-device.mcap"
    res = pocli.audit_file(path, ports=["dev=/haptic/wrench.wrench.force,/haptic/twist.twist.linear"])
    assert res.samples < _threads.THREAD_MIN_SAMPLES and len(res.ports[0].axes) == 3
    assert "pocli-pair" not in _Counting.started


@settings(max_examples=200, deadline=None)
@given(
    t=st.lists(st.integers(-(2**62), 2**62), min_size=0, max_size=50),
    t0=st.integers(-(2**62), 2**62),
)
def test_seconds_scaled_in_place_are_the_scaled_difference(t: list[int], t0: int) -> None:
    t_ns = np.asarray(t, dtype=np.int64)
    bound = replace(_BOUND, t_ns=t_ns, t0_ns=t0)
    got = bound.t_s
    with np.errstate(over="ignore"):
        want = np.asarray((t_ns - t0) * 1e-9, dtype=np.float64)
    assert got.dtype == np.float64 and got.shape == t_ns.shape
    np.testing.assert_array_equal(got.view(np.int64), want.view(np.int64))  # the same bits
    np.testing.assert_array_equal(bound.t_ns, np.asarray(t, dtype=np.int64))  # the clock is left as it was


@pytest.mark.parametrize("n", [8191, 8192, 100_003])
def test_seconds_scaled_in_place_over_numpys_buffer_size(n: int) -> None:
    rng = np.random.default_rng(n)
    t_ns = rng.integers(-(2**62), 2**62, n, dtype=np.int64)
    bound = replace(_BOUND, t_ns=t_ns, t0_ns=int(t_ns[0]) - 17)
    want = np.asarray((t_ns - bound.t0_ns) * 1e-9, dtype=np.float64)
    np.testing.assert_array_equal(bound.t_s.view(np.int64), want.view(np.int64))
