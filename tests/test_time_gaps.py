"""Time gaps: eq. (3) is not integrated across a step longer than ``[audit] max_gap_s`` (docs/method.md)."""

from __future__ import annotations

import json
import math
import shutil
import tomllib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

import pocli
from pocli.controller import PCVariant
from pocli.errors import NetworkFileError
from pocli.network import Network
from pocli.observer import Clock
from pocli.recording import Recording, Signal
from pocli.replay import replay

from .conftest import one_port

SAMPLES = Path(__file__).parent.parent / "sample_logs"
DT = 1e-3
GAP = 1000.0


def _recording(t_ns: np.ndarray, **cols: np.ndarray) -> Recording:
    return Recording("test", {k: Signal(k, t_ns, np.asarray(v, dtype=np.float64)) for k, v in cols.items()})


def _net(text: str) -> Network:
    return Network.from_dict(tomllib.loads(text))


def _gapped_clock(n: int, at: list[int], gap_s: float = GAP) -> np.ndarray:
    """int64 ns of a 1 kHz clock with a step of ``gap_s`` before each sample index in ``at``."""
    steps = np.full(n, 1_000_000, dtype=np.int64)
    steps[0] = 0
    for k in at:
        steps[k] = round(gap_s * 1e9)
    return np.cumsum(steps)


# ---- the clock --------------------------------------------------------------


def test_clock_gives_zero_dt_over_a_gap_and_records_it() -> None:
    t = np.arange(10) * DT
    t[6:] += 0.5
    clock = Clock.from_seconds(t)
    assert_array_equal(clock.gaps, [6])
    assert_allclose(clock.gap_steps_s, [0.501])
    assert clock.dt_s[6] == 0.0
    assert_allclose(np.delete(clock.dt_s, 6), DT, rtol=1e-9)
    assert clock.uniform_dt is None
    assert clock.max_gap_s == pytest.approx(10 * DT)
    assert clock.gap_time_s == pytest.approx(0.501)


def test_clock_without_gaps_keeps_its_uniform_step_and_limit_is_strict() -> None:
    t_ns = _gapped_clock(50, [20], gap_s=10 * DT)  # exactly 10x the median step: not a gap
    clock = Clock._split(t_ns * 1e-9, np.r_[1e-3, np.diff(t_ns) * 1e-9], None)
    assert clock.gaps.size == 0
    one = Clock.from_seconds([0.0])
    assert one.gaps.size == 0 and math.isinf(one.max_gap_s)
    explicit = Clock.from_seconds(np.arange(5) * DT, max_gap_s=0.5 * DT)
    assert_array_equal(explicit.gaps, [1, 2, 3, 4])
    assert_array_equal(explicit.dt_s, [DT, 0, 0, 0, 0])


# ---- analytic energies ------------------------------------------------------


def test_damper_energy_skips_the_gap_step_exactly() -> None:
    # f = b v is a damper: E(n) = b sum_{k<=n} v(k)^2 dt_k over the integrated steps only. The gap falls in the
    # middle of the motion (v large there), so integrating across it would add b v^2 * 1000 s.
    b, n, k = 35.0, 3000, 1700
    t_ns = _gapped_clock(n, [k])
    v = 0.2 * np.sin(2 * np.pi * np.arange(n) * DT)
    assert abs(v[k]) > 0.1
    rec = _recording(t_ns, f=b * v, v=v)
    result = pocli.audit(rec, _net(one_port("damper", "f", "v")))
    e = result.observation.block_energy["damper"]
    dt = np.full(n, DT)
    dt[k] = 0.0
    assert_allclose(e, b * np.cumsum(v**2 * dt), rtol=1e-12)
    assert e[-1] == pytest.approx(b * (np.sum(v**2) - v[k] ** 2) * DT, rel=1e-12)
    assert e[-1] < 3.0  # across the gap it would be b v(k)^2 * 1000 s, over 400 J
    codes = [f.code for f in result.findings]
    assert "time_gap_split" in codes
    d = result.to_dict()
    assert d["gaps_split"] == 1
    assert d["max_gap_s"] == pytest.approx(10 * DT)
    assert d["gap_time_s"] == pytest.approx(GAP)
    fig = next(f for f in result.findings if f.code == "time_gap_split")
    assert fig.evidence["count"] == 1
    assert fig.evidence["longest_s"] == pytest.approx(GAP)
    assert fig.evidence["times_s"] == [pytest.approx((k - 1) * DT)]
    assert fig.start_s == pytest.approx((k - 1) * DT) and fig.end_s == pytest.approx((k - 1) * DT + GAP)
    json.loads(result.to_json())  # finite: no NaN or inf from the split


def test_spring_with_a_gap_stores_half_k_x_squared_on_each_side() -> None:
    # With v(k) = (x(k) - x(k-1))/dt_k the spring's E telescopes on each side of the gap to
    # 1/2 k (x_end^2 - x_start^2) + 1/2 k sum dx^2; the step across the gap (whatever x did there) adds nothing.
    kk, n, g = 710.0, 2000, 900
    t_ns = _gapped_clock(n, [g])
    rng = np.random.default_rng(3)
    x = 0.01 * np.sin(2 * np.pi * np.arange(n) * DT) + 0.001 * rng.standard_normal(n).cumsum() * DT
    x[g:] += 0.004  # the position jumps over the gap
    rec = _recording(t_ns, x=x, f=kk * x)
    net = _net('[signals.v]\nderive = "velocity"\nfrom = "x"\n' + one_port("spring", "f", "v"))
    result = pocli.audit(rec, net)
    e = result.observation.block_energy["spring"]
    dx = np.diff(x)

    def side(a: int, b: int) -> float:  # samples a..b-1, first sample's step included from a + 1
        return 0.5 * kk * (x[b - 1] ** 2 - x[a] ** 2) + 0.5 * kk * float(np.sum(dx[a : b - 1] ** 2))

    assert e[g] == pytest.approx(e[g - 1], abs=1e-15)  # nothing over the gap
    assert e[g - 1] - e[0] == pytest.approx(side(0, g), rel=1e-9)
    assert e[-1] - e[g] == pytest.approx(side(g, n), rel=1e-9)
    assert result.block("spring").verdict == "passive"


def test_tellegen_residual_stays_zero_across_a_gap() -> None:
    # Two blocks joined by a connection logged from different signals (a link) and an open port: the sums of
    # eqs. (10)-(12) use the one clock, so they cancel per sample with the gap step left out everywhere.
    n, k = 4000, 2222
    t_ns = _gapped_clock(n, [k])
    rng = np.random.default_rng(7)
    v = rng.standard_normal(n)
    f = rng.standard_normal(n)
    f2 = f + 0.1 * rng.standard_normal(n)
    net = _net(
        one_port("a", "f", "v", "out") + '[[block]]\nname = "b"\nkind = "other"\n'
        '[[block.port]]\nname = "in"\nforce = "f2"\nvelocity = "v"\ndirection = "into"\n'
        '[[block.port]]\nname = "open"\nforce = "f"\nvelocity = "v"\ndirection = "into"\n'
        '[[connection]]\nbetween = ["a.p1", "b.in"]\n'
    )
    result = pocli.audit(_recording(t_ns, f=f, f2=f2, v=v), net)
    obs = result.observation
    assert obs.links, "the connection is a link (its ends use different forces)"
    assert obs.residual_J < 1e-12 * obs.total_flow_J
    for e in (*obs.block_energy.values(), *obs.link_energy.values(), *obs.port_energy.values()):
        assert e[k] == e[k - 1]


# ---- the sample log with a gap inside contact -----------------------------------


def _gapped_sample(
    tmp_path: Path, name: str, row: int, gap_s: float = GAP, network: Callable[[str], str] | None = None
) -> Path:
    """``sample_logs/NAME.csv`` with ``gap_s`` added to the time of data row ``row`` and after, as text."""
    src = SAMPLES / f"{name}.csv"
    lines = src.read_text().splitlines()
    out = [lines[0]]
    for i, line in enumerate(lines[1:]):
        t, _, rest = line.partition(",")
        out.append(f"{float(t) + gap_s:.6f},{rest}" if i >= row else line)
    dst = tmp_path / f"{name}.csv"
    dst.write_text("\n".join(out) + "\n")
    side = (SAMPLES / f"{name}.pocli.toml").read_text()
    (tmp_path / f"{name}.pocli.toml").write_text(network(side) if network is not None else side)
    return dst


def _contact_row(v_zero: bool | None = None) -> int:
    """A data row of excalibur-contact-nopc.csv inside contact (wall force on), optionally with v = 0 there."""
    import pandas as pd

    df = pd.read_csv(SAMPLES / "excalibur-contact-nopc.csv")
    inside = np.flatnonzero((np.abs(df["f_ve_N"].to_numpy()) > 10) & (np.abs(df["v_true_m_s"].to_numpy()) > 0.01))
    if v_zero is not None:
        zero = df["v_m_s"].to_numpy()[inside] == 0
        inside = inside[zero if v_zero else ~zero]
    return int(inside[inside.size // 2])


def test_gap_inside_contact_of_the_sample_log_adds_no_energy(tmp_path: Path) -> None:
    row = _contact_row()
    clean = pocli.audit_file(SAMPLES / "excalibur-contact-nopc.csv")
    gapped = pocli.audit_file(_gapped_sample(tmp_path, "excalibur-contact-nopc", row))
    assert gapped.to_dict()["gaps_split"] == 1
    for name, e in clean.observation.block_energy.items():
        step = e[row] - e[row - 1]  # the one step the split leaves out
        expected = e.copy()
        expected[row:] -= step
        assert_allclose(gapped.observation.block_energy[name], expected, rtol=1e-12, atol=1e-12, err_msg=name)
    assert abs(gapped.block("device").energy_final_J) < 5.0
    assert gapped.observation.residual_J < 1e-12


def test_max_gap_s_in_the_network_file_chooses_which_steps_are_split(tmp_path: Path) -> None:
    row = _contact_row()

    def with_limit(limit: str) -> Callable[[str], str]:
        return lambda side: side + f"\n[audit]\nmax_gap_s = {limit}\n"

    # A limit above the gap integrates across it: the 1000 s step adds hundreds of joules (what main did).
    across = pocli.audit_file(_gapped_sample(tmp_path, "excalibur-contact-nopc", row, network=with_limit("2000")))
    assert across.to_dict()["gaps_split"] == 0 and across.to_dict()["max_gap_s"] == 2000
    assert abs(across.block("device").energy_final_J) > 100.0
    assert "time_gap_split" not in [f.code for f in across.findings]
    # A limit below the 1 ms step splits every step: nothing is integrated.
    tight = pocli.audit_file(_gapped_sample(tmp_path, "excalibur-contact-nopc", row, network=with_limit("0.0005")))
    assert tight.to_dict()["gaps_split"] == tight.samples - 1
    assert max(abs(e[-1] - e[0]) for e in tight.observation.block_energy.values()) == 0.0
    fig = next(f for f in tight.findings if f.code == "time_gap_split")
    assert "[audit] max_gap_s" in fig.message and fig.evidence["max_gap_s"] == 0.0005


@pytest.mark.parametrize("value", ["true", "nan", "inf", "-inf", "0", "-1", '"1"', "[1]"])
def test_max_gap_s_must_be_a_finite_positive_number(value: str) -> None:
    with pytest.raises(NetworkFileError, match=r"\[audit\] max_gap_s must be"):
        _net(one_port("a", "f", "v") + f"[audit]\nmax_gap_s = {value}\n")


def test_max_gap_s_is_read_from_the_network_file() -> None:
    assert _net(one_port("a", "f", "v") + "[audit]\nmax_gap_s = 2\n").max_gap_s == 2.0
    assert _net(one_port("a", "f", "v")).max_gap_s is None


# ---- the replayed PC uses the same clock ----------------------------------------


def test_replay_on_the_gapped_log_is_the_replay_with_that_step_removed(tmp_path: Path) -> None:
    # dt = 0 over the gap means the PC neither integrates nor acts there. That is the clean log with the
    # replayed port's velocity zeroed at that one sample (p = 0 and |v|^2 dt = 0 alike): same figures.
    import pandas as pd

    row = _contact_row(v_zero=False)
    variants = [PCVariant.from_spec("series:beta=35"), PCVariant.from_spec("series:beta=35,f_max=2")]
    gapped = replay(pocli.audit_file(_gapped_sample(tmp_path, "excalibur-contact-nopc", row)), ["fc"], variants)
    df = pd.read_csv(SAMPLES / "excalibur-contact-nopc.csv")
    df.loc[row, "v_m_s"] = 0.0
    zeroed = tmp_path / "zeroed" / "excalibur-contact-nopc.csv"
    zeroed.parent.mkdir()
    df.to_csv(zeroed, index=False, float_format="%.17g")
    shutil.copy(SAMPLES / "excalibur-contact-nopc.pocli.toml", zeroed.parent)
    ref = replay(pocli.audit_file(zeroed), ["fc"], variants)
    clean = replay(pocli.audit_file(SAMPLES / "excalibur-contact-nopc.csv"), ["fc"], variants)
    assert all(c.pc_energy_dissipated_J > 0.1 for c in clean.variants)  # the PC works on this port
    for g, r, c in zip(gapped.variants, ref.variants, clean.variants, strict=True):
        for key in ("pc_force_peak_N", "pc_energy_dissipated_J", "pc_power_peak_W", "undissipated_J"):
            assert getattr(g, key) == pytest.approx(getattr(r, key), rel=1e-9, abs=1e-12), key
        assert g.saturation_time_s == pytest.approx(r.saturation_time_s, abs=1.5e-3)
        # ... and close to the clean log's: one sample's worth, not hundreds of joules.
        assert g.pc_energy_dissipated_J == pytest.approx(c.pc_energy_dissipated_J, rel=0.2)
        assert g.pc_force_peak_N < 2 * c.pc_force_peak_N
    doc = json.loads(gapped.to_json())
    assert doc["gaps_split"] == 1 and doc["max_gap_s"] == pytest.approx(10 * DT)


def test_replay_with_a_window_and_a_reset_runs_over_a_gap(tmp_path: Path) -> None:
    row = _contact_row()
    result = pocli.audit_file(_gapped_sample(tmp_path, "excalibur-contact-nopc", row))
    variants = [
        PCVariant.from_spec("series:beta=35,window_s=0.2"),
        PCVariant.from_spec("series:reset=free_motion,f_free=0.5,t_free=0.2"),
        PCVariant.from_spec("parallel:beta=35"),
    ]
    rep = replay(result, ["fc"], variants)
    clean = replay(pocli.audit_file(SAMPLES / "excalibur-contact-nopc.csv"), ["fc"], variants)
    for g, c in zip(rep.variants, clean.variants, strict=True):
        assert math.isfinite(g.pc_power_peak_W)
        assert g.pc_energy_dissipated_J <= 2 * c.pc_energy_dissipated_J + 1e-9
    json.loads(rep.to_json())


def test_deployed_pc_check_recomputes_its_reference_pc_over_a_gap(tmp_path: Path) -> None:
    # A deployed PC that pushes too weakly (its force scaled by 0.3) is a violation; the audit then recomputes
    # a reference series PC on the same clock (findings), which must take the gap's dt = 0.
    import pandas as pd

    df = pd.read_csv(SAMPLES / "excalibur-contact-pc.csv")
    df["f_pc_N"] *= 0.3
    row = int(np.flatnonzero(np.abs(df["f_pc_N"].to_numpy()) > 0)[0]) + 5
    runs = {}
    for name, shift in (("clean", 0.0), ("gapped", GAP)):
        d = tmp_path / name
        d.mkdir()
        g = df.copy()
        g.loc[row:, "t"] += shift
        g.to_csv(d / "run.csv", index=False, float_format="%.17g")
        side = (SAMPLES / "excalibur-contact-pc.pocli.toml").read_text()
        # One controlled block, so that the reference PC is recomputed at its port.
        (d / "run.pocli.toml").write_text(side.replace('controls = ["ve", "fc", "gc"]', 'controls = ["fc"]'))
        runs[name] = pocli.audit_file(d / "run.csv")
    clean, gapped = runs["clean"], runs["gapped"]
    assert gapped.to_dict()["gaps_split"] == 1
    for name, e in clean.observation.block_energy.items():
        lost = e[row] - e[row - 1]
        assert gapped.block(name).energy_final_J == pytest.approx(e[-1] - lost, rel=1e-9, abs=1e-12), name
    (c,) = [f for f in clean.findings if f.code == "deployed_pc_violation"]
    (g,) = [f for f in gapped.findings if f.code == "deployed_pc_violation"]
    ref_c, ref_g = c.evidence["reference_pc_force_peak_N"], g.evidence["reference_pc_force_peak_N"]
    assert ref_g == pytest.approx(ref_c, rel=0.2) and ref_g > 1.0
    assert g.evidence["force_ratio_to_reference"] == pytest.approx(c.evidence["force_ratio_to_reference"], rel=0.2)
    doc = json.loads(gapped.to_json())
    assert doc["gaps_split"] == 1 and doc["max_gap_s"] == pytest.approx(10 * DT)


@pytest.mark.parametrize(
    "spec",
    ["series:beta=35", "series:beta=35,f_max=2", "parallel:beta=35", "hybrid:z_ref=50", "series:window_s=0.05"],
)
def test_pc_kernel_takes_a_zero_step_as_no_step(spec: str) -> None:
    # The clock's dt = 0 over a gap reaches the PC kernels (unchanged): no energy, no threshold, no action
    # there, in the compiled and the plain-Python kernel alike.
    from pocli.controller import run

    rng = np.random.default_rng(11)
    n = 400
    f2, v = rng.standard_normal(n) * 5, rng.standard_normal(n) * 0.1
    dt = np.full(n, DT)
    dt[[50, 51, 300]] = 0.0
    variant = PCVariant.from_spec(spec)
    py = run(variant, f2, v, dt, engine="python", check=False)
    fast = run(variant, f2, v, dt, check=False)
    assert_allclose(fast.energy_J, py.energy_J, rtol=1e-12, atol=1e-15)
    assert_allclose(fast.fpc, py.fpc, rtol=1e-12, atol=1e-15)
    for k in (50, 51, 300):
        assert py.dissipated_J[k] == 0.0 and py.mode[k] == 0
        assert py.energy_J[k] == pytest.approx(py.controlled_energy_J[k - 1], abs=1e-15)


@pytest.mark.parametrize(("limit", "split"), [(None, [300, 700]), (0.1, [700]), (5.0, [])])
def test_max_gap_s_chooses_between_two_gaps(limit: float | None, split: list[int]) -> None:
    # A 50 ms and a 2 s step in a 1 kHz clock: the default (10 ms) splits both, 0.1 s only the 2 s one.
    n = 1000
    steps = np.full(n, 1_000_000, dtype=np.int64)
    steps[0], steps[300], steps[700] = 0, 50_000_000, 2_000_000_000
    t_ns = np.cumsum(steps)
    v = np.ones(n)
    audit = "" if limit is None else f"[audit]\nmax_gap_s = {limit}\n"
    result = pocli.audit(_recording(t_ns, f=2.0 * v, v=v), _net(one_port("d", "f", "v") + audit))
    assert_array_equal(result.observation.clock.gaps, split)
    # E = sum f v dt = 2 * (the integrated time): dt_0 (the median, 1 ms), the n - 3 steps of 1 ms, and
    # the gaps that were not split.
    unsplit = sum(gap for k, gap in ((300, 0.05), (700, 2.0)) if k not in split)
    assert result.block("d").energy_final_J == pytest.approx(2.0 * ((n - 2) * DT + unsplit), rel=1e-12)
