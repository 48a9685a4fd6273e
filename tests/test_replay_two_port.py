"""Two-port PC in replay (Fig. 4, Sec. II-C): one PO over both open ports, a PC of the variant at each."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import pocli
from pocli.cli import main
from pocli.controller import PCVariant, run_two_port
from pocli.errors import UsageError
from pocli.replay import replay, replay_two_port
from pocli.results import read_documents

from .conftest import WriteRun, one_port

DT = 1e-3

TWO_PORT = (
    '[[block]]\nname = "amp"\nkind = "other"\n'
    '[[block.port]]\nforce = "fa"\nvelocity = "va"\ndirection = "into"\n'
    '[[block.port]]\nforce = "fb"\nvelocity = "vb"\ndirection = "out"\n'
)


def _amp(seconds: float = 2.0) -> dict[str, np.ndarray]:
    """A negative resistance at port a (f_a = -20 v_a, into) and a damper at port b (logged out: f_b = -5 v_b)."""
    t = np.arange(0, seconds, DT)
    va = 0.1 * np.sin(2 * np.pi * 1.3 * t)
    vb = 0.1 * np.cos(2 * np.pi * 0.7 * t)
    return {"t": t, "fa": -20.0 * va, "va": va, "fb": -5.0 * vb, "vb": vb}


def _reference(fa: np.ndarray, va: np.ndarray, fb: np.ndarray, vb: np.ndarray, dt: float, series: bool) -> tuple:
    """Plain loop of the two-port eq. 16 (series) / eq. 20 (parallel): step 3 and 4 of Sec. II-B over both ports."""
    n = fa.size
    e = 0.0
    d_prev = 0.0
    gain = np.zeros(n)
    da = np.zeros(n)
    db = np.zeros(n)
    po = np.zeros(n)
    controlled = np.zeros(n)
    for k in range(n):
        e = e + (fa[k] * va[k] + fb[k] * vb[k]) * dt + d_prev
        po[k] = e
        wa, wb = (va[k] ** 2, vb[k] ** 2) if series else (fa[k] ** 2, fb[k] ** 2)
        if e < 0 and wa + wb > 0:
            gain[k] = -e / (dt * (wa + wb))
        da[k] = gain[k] * wa * dt
        db[k] = gain[k] * wb * dt
        d_prev = da[k] + db[k]
        controlled[k] = e + d_prev
    return gain, po, controlled, da, db


@pytest.mark.parametrize("causality", ["series", "parallel"])
def test_two_port_pcs_make_the_negative_resistance_passive_and_dissipate_what_it_generated(
    write_run: WriteRun, causality: str
) -> None:
    cols = _amp()
    result = pocli.audit_file(write_run(cols, TWO_PORT))
    rep = replay_two_port(result, ["amp"], [PCVariant.from_spec(causality)])
    assert rep.ports == ["amp.p1", "amp.p2"]
    # before: eq. 4 over both ports (port b logged "out": its power into the two-port is -f_b v_b)
    s = np.cumsum((cols["fa"] * cols["va"] - cols["fb"] * cols["vb"]) * DT)
    np.testing.assert_allclose(result.observation.block_energy["amp"], s, rtol=1e-9, atol=1e-12)
    assert rep.before.verdict == "active" and rep.before.energy_min_J == pytest.approx(s.min(), rel=1e-9)
    v = rep.variants[0]
    gain, po, controlled, da, db = _reference(
        cols["fa"], cols["va"], -cols["fb"], cols["vb"], DT, causality == "series"
    )
    np.testing.assert_allclose(v.trace.gain, gain, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(v.trace.energy_J, po, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(v.trace.controlled_energy_J, controlled, atol=1e-12)
    assert v.trace.controlled_energy_J.min() >= -1e-12  # the controlled two-port PO never below 0
    assert v.verdict_after == "passive" and rep.best is not None
    # the paper's claim: the PCs dissipate exactly the energy the PO saw generated, -min E_obsv
    assert v.pc_energy_dissipated_J == pytest.approx(-s.min(), rel=1e-9)
    pa, pb = v.pcs
    assert pa.pc_energy_dissipated_J == pytest.approx(da.sum(), rel=1e-9)
    assert pb.pc_energy_dissipated_J == pytest.approx(db.sum(), rel=1e-9)
    assert pa.pc_energy_dissipated_J + pb.pc_energy_dissipated_J == pytest.approx(-s.min(), rel=1e-9)
    assert pa.pc_energy_dissipated_J > 0 and pb.pc_energy_dissipated_J > 0  # both ports share the work
    if causality == "series":
        np.testing.assert_allclose(pa.output, gain * cols["va"], rtol=1e-9, atol=1e-15)
        # port b is logged "out": its PC force in the log's convention is -alpha v_b
        np.testing.assert_allclose(pb.output, -gain * cols["vb"], rtol=1e-9, atol=1e-15)
        assert pa.pc_force_peak_N == pytest.approx(np.abs(gain * cols["va"]).max(), rel=1e-9)
    else:
        np.testing.assert_allclose(pa.output, gain * cols["fa"], rtol=1e-9, atol=1e-15)
        assert pb.pc_velocity_peak == pytest.approx(np.abs(gain * cols["fb"]).max(), rel=1e-9)


def test_lossless_delay_line_releasing_energy_before_it_arrived_is_caught(write_run: WriteRun) -> None:
    # A delay line run backwards in time: port b delivers now the power port a takes in 50 samples later,
    # so the two-port's PO is minus the energy "in transit" and goes negative; the PCs bring it back to >= 0.
    t = np.arange(0, 1.0, DT)
    va = 0.2 * np.sin(2 * np.pi * 2.0 * t) ** 2
    fa = 3.0 * np.ones_like(t)
    pa = fa * va
    pb = -np.concatenate((pa[50:], np.zeros(50)))  # power into the two-port at port b
    vb = np.full_like(t, 0.1)
    fb = pb / vb
    cols = {"t": t, "fa": fa, "va": va, "fb": fb, "vb": vb}
    net = TWO_PORT.replace('direction = "out"', 'direction = "into"')
    rep = replay_two_port(pocli.audit_file(write_run(cols, net)), ["amp"], [PCVariant.from_spec("series")])
    s = np.cumsum((pa + pb) * DT)
    assert s.min() < -1e-3
    v = rep.variants[0]
    assert v.after.energy_min_J >= -1e-12
    assert v.pc_energy_dissipated_J == pytest.approx(-s.min(), rel=1e-9)


@settings(max_examples=60, deadline=None)
@given(
    st.integers(min_value=1, max_value=300),
    st.integers(min_value=0, max_value=2**31 - 1),
    st.sampled_from(["series", "parallel"]),
    st.booleans(),
)
def test_controlled_two_port_po_never_below_zero(n: int, seed: int, causality: str, gaps: bool) -> None:
    rng = np.random.default_rng(seed)
    fa, va, fb, vb = (rng.normal(scale=rng.uniform(0.01, 100.0), size=n) for _ in range(4))
    va[rng.random(n) < 0.2] = 0.0  # samples where one side has nothing to act on
    fb[rng.random(n) < 0.2] = 0.0
    dt = rng.uniform(1e-4, 1e-2, size=n)
    if gaps:
        dt[rng.random(n) < 0.1] = 0.0
    tr = run_two_port(PCVariant(causality=causality), (fa, fb), (va, vb), dt)
    scale = float(np.sum(np.abs(fa * va) + np.abs(fb * vb)) * dt.max()) + 1e-300
    assert tr.controlled_energy_J.min() >= -1e-12 * scale
    s = np.cumsum((fa * va + fb * vb) * dt)
    np.testing.assert_allclose(tr.controlled_energy_J, s + np.cumsum(tr.dissipated_J.sum(axis=1)), atol=1e-9 * scale)
    assert np.all(tr.dissipated_J >= 0.0)


def test_multi_axis_ports_use_the_dot_products() -> None:
    rng = np.random.default_rng(3)
    fa, va, fb, vb = (rng.normal(size=(200, 3)) for _ in range(4))
    dt = np.full(200, 1e-3)
    tr = run_two_port(PCVariant(), (fa, fb), (va, vb), dt)
    s = np.cumsum((np.sum(fa * va, axis=1) + np.sum(fb * vb, axis=1)) * dt)
    assert tr.controlled_energy_J.min() >= -1e-12
    assert tr.dissipated_J.sum() == pytest.approx(max(0.0, -s.min()), rel=1e-9)
    np.testing.assert_allclose(tr.pc_output(0), tr.gain[:, None] * va)


def test_port_counts_and_unsupported_options_are_clear_errors(write_run: WriteRun) -> None:
    cols = _amp()
    cols["fc"] = cols["fa"]
    three = TWO_PORT + '[[block.port]]\nforce = "fc"\nvelocity = "va"\ndirection = "into"\n'
    result = pocli.audit_file(write_run(cols, three))
    with pytest.raises(UsageError, match=r"two-port PC needs exactly two open ports .* found 3"):
        replay_two_port(result, ["amp"], [PCVariant.from_spec("series")])
    with pytest.raises(UsageError, match=r"one-port PC needs exactly one open port .* found 3"):
        replay(result, ["amp"], [PCVariant.from_spec("series")])
    two = pocli.audit_file(write_run(_amp(), TWO_PORT, name="two"))
    with pytest.raises(UsageError, match=r"one-port PC needs exactly one open port .* found 2"):
        replay(two, ["amp"], [PCVariant.from_spec("series")])
    with pytest.raises(UsageError, match="option f_max is not supported by the two-port PC"):
        replay_two_port(two, ["amp"], [PCVariant.from_spec("series:f_max=2")])
    with pytest.raises(UsageError, match="a two-port PC is series or parallel"):
        replay_two_port(two, ["amp"], [PCVariant.from_spec("hybrid:z_ref=10")])
    with pytest.raises(UsageError, match="no PC variant"):
        replay_two_port(two, ["amp"], [])


def test_cli_replays_a_two_port_and_its_json_is_read_back(write_run: WriteRun, tmp_path: Path, capsys) -> None:
    run = write_run(_amp(), TWO_PORT)
    out = tmp_path / "two.replay.json"
    code = main(["replay", str(run), "--block", "amp", "--variant", "series", "--variant", "parallel",
                 "--json", str(out)])  # fmt: skip
    assert code == 0
    text = capsys.readouterr().out
    assert "PC at amp.p1" in text and "PC at amp.p2" in text
    doc = json.loads(out.read_text())
    assert doc["two_port"] is True and doc["ports"] == ["amp.p1", "amp.p2"]
    assert doc["before"]["verdict"] == "active"
    for v in doc["variants"]:
        assert v["verdict_after"] == "passive"
        assert [pc["port"] for pc in v["pcs"]] == ["amp.p1", "amp.p2"]
        assert v["pc_energy_dissipated_J"] == pytest.approx(sum(pc["pc_energy_dissipated_J"] for pc in v["pcs"]))
        assert v["pc_energy_dissipated_J"] == pytest.approx(-doc["before"]["energy_min_J"], rel=1e-9)
    schema = (Path(__file__).parent.parent / "docs" / "schema.md").read_text()
    main(["replay", str(run), "--block", "amp", "--variant", "series", "--json", str(out), "--series", "-q"])
    full = json.loads(out.read_text())
    v0 = full["variants"][0]
    keys = set(full) | set(v0) | set(v0["series"]) | set(v0["pcs"][0])
    for key in keys:
        assert f"`{key}`" in schema, f"{key} is not in docs/schema.md"
    assert len(full["variants"][0]["series"]["pc_output"][1]) == full["samples"]
    (rd,) = read_documents(out)
    assert isinstance(rd, pocli.results.ReplayDoc) and [x.name for x in rd.variants] == ["series"]
    code = main(["replay", str(run), "--block", "amp", "--variant", "series", "--html", str(tmp_path / "r.html")])
    assert code == 2 and "two-port replay" in capsys.readouterr().err
    assert not (tmp_path / "r.html").exists()


def test_cli_zero_open_ports_is_an_error(write_run: WriteRun, capsys) -> None:
    cols = _amp()
    net = (
        one_port("ve", "fa", "va")
        + one_port("dev", "fa", "va", direction="out", kind="device")
        + '[[connection]]\nbetween = ["ve.p1", "dev.p1"]\n'
    )
    code = main(["replay", str(write_run(cols, net)), "--block", "ve,dev", "--variant", "series"])
    assert code == 2 and "found 0 open ports" in capsys.readouterr().err
