"""The hour audit's cheaper computation paths give the same numbers as the full-array paths they replaced.

``clean_clock`` no longer converts the whole clock to seconds nor copies it when
it is clean, and ``stored_energy`` scales only the sampled rows of the block's
state; each is compared here, bit for bit, with a copy of the code before the
change (the reference) on clean, unsorted, duplicated, gapped and non-finite
inputs, and on real audits of the sample logs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import pocli
from pocli import findings
from pocli.recording import GAP_FACTOR, MAX_LOCATIONS, DataIssue, clean_clock

SAMPLE_LOGS = Path(__file__).parent.parent / "sample_logs"


def _clean_clock_reference(t_ns: npt.NDArray[np.int64], name: str, t0_ns: int) -> tuple[np.ndarray, list[DataIssue]]:
    """``clean_clock`` before the change: the whole clock in seconds, and the sorted clock copied."""

    def loc(idx: np.ndarray, t_s: np.ndarray) -> tuple[tuple[int, ...], tuple[float, ...]]:
        first = idx[:MAX_LOCATIONS]
        return tuple(int(i) for i in first), tuple(float(t_s[i]) for i in first)

    issues: list[DataIssue] = []
    n = t_ns.shape[0]
    rows = np.arange(n)
    if n < 2:
        return rows, issues
    t_s = np.asarray((t_ns - t0_ns) * 1e-9, dtype=np.float64)
    back = np.flatnonzero(np.diff(t_ns) < 0) + 1
    if back.size:
        r, ts = loc(back, t_s)
        issues.append(DataIssue("timestamps_unsorted", "", name, int(back.size), r, ts))
        rows = np.argsort(t_ns, kind="stable")
    ts_sorted = t_ns[rows]
    dup = np.flatnonzero(np.diff(ts_sorted) == 0) + 1
    if dup.size:
        r, ts = loc(rows[dup], t_s)
        issues.append(DataIssue("timestamps_duplicate", "", name, int(dup.size), r, ts))
        keep = np.ones(rows.shape[0], dtype=bool)
        keep[dup] = False
        rows = rows[keep]
        ts_sorted = ts_sorted[keep]
    if ts_sorted.shape[0] >= 2:
        steps = np.diff(ts_sorted)
        median = float(np.median(steps))
        gaps = np.flatnonzero(steps > GAP_FACTOR * median) + 1
        if gaps.size:
            r, ts = loc(rows[gaps], t_s)
            issues.append(
                DataIssue(
                    "time_gap", f"{float(steps.max()) * 1e-9:.6g} {median * 1e-9:.6g}", name, int(gaps.size), r, ts
                )
            )
    return rows, issues


def _same_clock(t_ns: npt.NDArray[np.int64], t0: int) -> None:
    rows, issues = clean_clock(t_ns, "x", t0)
    ref_rows, ref_issues = _clean_clock_reference(t_ns, "x", t0)
    np.testing.assert_array_equal(rows, ref_rows)
    assert rows.dtype == ref_rows.dtype
    assert [(i.code, i.count, i.rows, i.times_s) for i in issues] == [
        (i.code, i.count, i.rows, i.times_s) for i in ref_issues
    ]
    for got, ref in zip(issues, ref_issues, strict=True):  # the times are the same floats, not just close
        assert [float(x).hex() for x in got.times_s] == [float(x).hex() for x in ref.times_s]
        if got.code == "time_gap":
            longest, median = ref.message.split()
            assert f"the longest {longest} s" in got.message and f"({median} s)" in got.message


@pytest.mark.parametrize(
    "case",
    ["clean", "unsorted", "duplicate", "gap", "all", "two", "one", "constant"],
)
def test_clean_clock_equals_the_full_array_reference(case: str) -> None:
    rng = np.random.default_rng(7)
    t = np.cumsum(rng.integers(900_000, 1_100_000, 50_000)).astype(np.int64) + 1_700_000_000_000_000_000
    if case in ("unsorted", "all"):
        t[[10, 500, 4000]] = t[[11, 501, 4001]] + 3
    if case in ("duplicate", "all"):
        t[[20, 21, 3000]] = t[[19, 20, 2999]]
    if case in ("gap", "all"):
        t[30_000:] += 50_000_000
    if case == "two":
        t = t[:2]
    if case == "one":
        t = t[:1]
    if case == "constant":
        t = np.full(10, t[0])
    _, issues = clean_clock(t, "x", int(t[0]) - 12_345)
    expect = {
        "clean": set(),
        "unsorted": {"timestamps_unsorted"},
        "duplicate": {"timestamps_duplicate"},
        "gap": {"time_gap"},
        "all": {"timestamps_unsorted", "timestamps_duplicate", "time_gap"},
        "two": set(),
        "one": set(),
        "constant": {"timestamps_duplicate"},
    }[case]
    assert {i.code for i in issues} == expect
    _same_clock(t, int(t[0]) - 12_345)


@settings(max_examples=300, deadline=None)
@given(
    steps=st.lists(st.integers(-3_000, 40_000), min_size=0, max_size=60),
    start=st.integers(-(2**40), 2**62),
    t0_off=st.integers(-(2**30), 2**30),
)
def test_clean_clock_equals_the_reference_on_any_clock(steps: list[int], start: int, t0_off: int) -> None:
    t = start + np.cumsum(np.asarray(steps, dtype=np.int64))
    _same_clock(t, start + t0_off)


def _state_reference(bound, obs, fig):  # type: ignore[no-untyped-def]
    """``findings._state`` before the change: the whole state stacked and scaled, then sampled by the caller."""
    cols = []
    dt = obs.clock.dt_s
    for key in fig.ports:
        bp = bound.port(key)
        x = bp.position if bp.position is not None else np.cumsum(bp.velocity * dt[:, None], axis=0)
        cols.extend((x, bp.velocity))
    z = np.column_stack(cols)
    if not np.isfinite(z).all():
        return None
    span = np.ptp(z, axis=0)
    keep = span > 0
    if not np.any(keep):
        return None
    return np.asarray((z[:, keep] - z[:, keep].min(axis=0)) / span[keep], dtype=np.float64)


def _compare_state(res: pocli.AuditResult) -> int:
    compared = 0
    for fig in res.observation.blocks:
        n = res.observation.clock.t_s.shape[0]
        idx = np.arange(0, n, max(1, -(-n // findings.RETURN_SAMPLES)))
        got = findings._state(res.bound, res.observation, fig, idx)
        ref = _state_reference(res.bound, res.observation, fig)
        if ref is None:
            assert got is None
            continue
        assert got is not None
        np.testing.assert_array_equal(got, ref[idx])
        assert got.dtype == np.float64
        compared += 1
    return compared


@pytest.mark.parametrize("log", sorted(p.name for p in SAMPLE_LOGS.glob("*.csv")))
def test_stored_energy_state_equals_the_full_array_reference(log: str) -> None:
    assert _compare_state(pocli.audit_file(SAMPLE_LOGS / log)) >= 1


@pytest.mark.parametrize("bad", ["none", "nan", "inf", "flat"])
def test_stored_energy_state_with_positions_and_bad_values(tmp_path: Path, bad: str) -> None:
    rng = np.random.default_rng(3)
    n = 7000
    t = np.arange(n) / 1000.0
    q = np.sin(2.0 * t) + 0.01 * rng.standard_normal(n)
    qd = np.gradient(q, t)
    tau = -0.5 * qd + 0.2 * rng.standard_normal(n)
    if bad == "nan":
        tau[100] = np.nan  # force, not in the state: still compared
        q[4000] = np.nan
    if bad == "inf":
        qd[5] = np.inf
    if bad == "flat":
        q[:] = 0.25
    path = tmp_path / "run.csv"
    lines = ["t,tau,qd,q"] + [",".join(repr(float(x)) for x in row) for row in zip(t, tau, qd, q, strict=True)]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    (tmp_path / "run.pocli.toml").write_text(
        '[recording]\ntime_unit = "s"\n\n[[block]]\nname = "arm"\nkind = "device"\n'
        'port = [{ name = "j", force = "tau", velocity = "qd", position = "q", direction = "into" }]\n',
        encoding="utf-8",
    )
    res = pocli.audit_file(path)
    got = _compare_state(res)  # equal (or both None) whatever the reader and binder made of the bad values
    if bad == "none":
        assert got == 1


@pytest.mark.parametrize("piece", [1, 2, 7, 1000, 1 << 16])
def test_integrated_velocity_in_pieces_equals_one_cumsum(monkeypatch: pytest.MonkeyPatch, piece: int) -> None:
    rng = np.random.default_rng(piece)
    n = 10_007
    v = rng.standard_normal((n, 3)) * 10.0 ** rng.integers(-6, 6, (n, 1))
    dt = rng.uniform(0.5e-3, 1.5e-3, n)
    idx = np.arange(0, n, 37)
    monkeypatch.setattr(findings, "_PIECE", piece)
    hi, lo, rows = findings._integrated(v, dt, idx)
    whole = np.cumsum(v * dt[:, None], axis=0)
    # bit for bit, not within a tolerance
    assert rows.tobytes() == whole[idx].tobytes()
    assert hi.tobytes() == whole.max(axis=0).tobytes() and lo.tobytes() == whole.min(axis=0).tobytes()


def _returns_reference(
    z: np.ndarray, e: np.ndarray, t: np.ndarray, g0: int, g1: int, tol_J: float
) -> tuple[int, float, tuple[float, float], bool] | None:
    """The stored_energy returns scan before the change: one distance row per sample."""
    returns = 0
    worst = np.inf
    worst_at = (0.0, 0.0)
    covered = False
    for i in range(z.shape[0] - 2):
        r = np.max(np.abs(z[i + 1 :] - z[i]), axis=1)
        away = np.maximum.accumulate(r) >= findings.RETURN_AWAY
        back = np.flatnonzero(away & (r <= findings.RETURN_EPS))
        if back.size == 0:
            continue
        j = back + i + 1
        first = j[np.concatenate(([True], np.diff(back) > 1))]
        net = e[first] - e[i]
        returns += int(first.size)
        k = int(np.argmin(net))
        if net[k] < worst:
            worst = float(net[k])
            worst_at = (float(t[i]), float(t[first[k]]))
        if worst < -tol_J:
            return None
        if i <= max(g0, 0) and int(first[-1]) >= g1:
            covered = True
    return returns, worst, worst_at, covered


@settings(max_examples=300, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.integers(1, 200),
    st.integers(1, 4),
    st.integers(2, 12),
    st.sampled_from([np.inf, 1e9, 1.0, 0.3, 0.0]),
    st.booleans(),
    st.sampled_from([1, 2, 7, 64]),
)
def test_returns_scan_in_blocks_equals_the_row_by_row_scan(
    seed: int, m: int, d: int, levels: int, tol_J: float, nan: bool, rows: int
) -> None:
    # A state on a coarse grid returns often (ties in the distances, runs of returns, equal nets); the energies
    # are rounded so that several returns share the smallest net, and a NaN energy drops its rows' minimum.
    rng = np.random.default_rng(seed)
    z = np.round(np.abs(np.cumsum(rng.standard_normal((m, d)) * 0.3, axis=0)) % 1.0 * levels) / levels
    e = np.round(rng.standard_normal(m), 1)
    if nan:
        e[rng.integers(0, m, 1 + m // 20)] = np.nan
    t = np.cumsum(rng.uniform(0.5e-3, 1.5e-3, m))
    g0, g1 = int(rng.integers(-1, m)), int(rng.integers(0, m + 1))
    findings._RETURN_ROWS, saved = rows, findings._RETURN_ROWS
    try:
        got = findings._returns(z, e, t, g0, g1, tol_J)
    finally:
        findings._RETURN_ROWS = saved
    assert got == _returns_reference(z, e, t, g0, g1, tol_J)


def test_returns_scan_on_the_sample_bag_state_equals_the_row_by_row_scan() -> None:
    # The ROS 1 sample's 'interface' block scans all 1000 rows of a 6-coordinate state (no early exit).
    res = pocli.audit_file(SAMPLE_LOGS / "haptic-delay-pc.bag")
    scanned = 0
    for fig in res.observation.blocks:
        n = res.observation.clock.t_s.shape[0]
        idx = np.arange(0, n, max(1, -(-n // findings.RETURN_SAMPLES)))
        z = findings._state(res.bound, res.observation, fig, idx)
        if z is None or fig.name not in res.observation.block_energy:
            continue
        e, t = res.observation.block_energy[fig.name][idx], res.observation.clock.t_s[idx]
        for tol_J in (np.inf, fig.tol_J):
            want = _returns_reference(z, e, t, 0, z.shape[0] // 2, tol_J)
            assert findings._returns(z, e, t, 0, z.shape[0] // 2, tol_J) == want
        scanned += want is not None and want[0] > 0
    assert scanned >= 1
