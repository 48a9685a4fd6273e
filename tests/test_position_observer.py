"""The position-based PO (Ryu, Kim & Hannaford 2004) beside eq. (3), and ``[audit] observer = "both"``."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

import pocli
from pocli.errors import NetworkFileError
from pocli.network import Network
from pocli.observer import Clock, position_energy
from pocli.recording import Recording, Signal
from pocli.results import load_documents

K = 90e3  # N/m
T = 1e-3  # s
AMP = 2e-3  # m
FREQ = 10.0  # Hz


def _recording(t: np.ndarray, **cols: np.ndarray) -> Recording:
    t_ns = np.rint(t * 1e9).astype(np.int64)
    return Recording("test", {k: Signal(k, t_ns, np.asarray(v, dtype=np.float64)) for k, v in cols.items()})


def _net(text: str) -> Network:
    return Network.from_dict(tomllib.loads(text))


SPRING = """
[signals.v]
derive = "velocity"
from = "x"
[[block]]
name = "wall"
kind = "virtual_environment"
[[block.port]]
force = "f"
velocity = "v"
position = "x"
direction = "into"
{port_extra}
{audit}
"""


def _spring(port_extra: str = "", audit: str = "") -> tuple[Recording, Network, np.ndarray, np.ndarray]:
    """One closed period of x = A sin(2 pi f t) sampled at 1 kHz; the wall computes f(k) = K x(k) and holds it."""
    n = round(1.0 / (FREQ * T))
    t = np.arange(n + 1) * T
    x = AMP * np.sin(2 * np.pi * FREQ * t)
    x[-1] = x[0] = 0.0  # the closed path, exactly
    f = K * x
    return _recording(t, x=x, f=f), _net(SPRING.format(port_extra=port_extra, audit=audit)), x, f


def _held_force_work(f: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Independent reference: a force held at f[k-1] from t[k-1] to t[k] does f[k-1] (x[k] - x[k-1]) of work."""
    out = np.zeros(len(x))
    acc = 0.0
    for k in range(1, len(x)):
        acc += float(f[k - 1]) * (float(x[k]) - float(x[k - 1]))
        out[k] = acc
    return out


def test_sampled_spring_position_po_is_the_held_force_work_and_reads_active() -> None:
    rec, net, x, f = _spring('observer = "position"')
    result = pocli.audit(rec, net)
    e = result.observation.block_energy["wall"]
    assert_allclose(e, _held_force_work(f, x), rtol=0, atol=1e-15)
    # analytic: over a closed path, sum f(k-1) dx = -K/2 sum dx^2 = -K N A^2 sin^2(w T / 2) (N samples a period)
    n = len(x) - 1
    expected = -K * n * AMP**2 * np.sin(np.pi * FREQ * T) ** 2
    assert e[-1] == pytest.approx(expected, rel=1e-9)
    assert e[-1] == pytest.approx(-0.035518, abs=1e-6)
    fig = result.block("wall")
    assert fig.verdict == "active"
    assert result.ports[0].observer == "position"


def test_sampled_spring_eq3_po_reads_the_same_energy_passive() -> None:
    rec, net, x, _ = _spring()
    result = pocli.audit(rec, net)
    e = result.observation.block_energy["wall"]
    n = len(x) - 1
    # backward difference: sum K x(k) dx = +K/2 sum dx^2 on a closed path, the opposite sign exactly
    assert e[-1] == pytest.approx(K * n * AMP**2 * np.sin(np.pi * FREQ * T) ** 2, rel=1e-9)
    assert e[-1] == pytest.approx(0.035518, abs=1e-6)
    assert result.block("wall").verdict == "passive"
    assert result.ports[0].observer == "velocity"


def test_both_reports_the_two_pos_side_by_side_with_sampling_activity() -> None:
    rec, net, x, f = _spring(audit='[audit]\nobserver = "both"')
    result = pocli.audit(rec, net)
    fig = result.block("wall")
    assert fig.verdict == "passive"  # the port's own PO (eq. 3, the default) stays the verdict
    assert fig.observers["velocity"].verdict == "passive"
    assert fig.observers["position"].verdict == "active"
    assert fig.observers["position"].energy_final_J == pytest.approx(_held_force_work(f, x)[-1], abs=1e-15)
    codes = [(g.code, g.block) for g in result.findings]
    assert ("sampling_activity", "wall") in codes
    assert [c for c in codes if c[0] == "sampling_activity"] == [("sampling_activity", "wall")]  # not its port too
    found = next(g for g in result.findings if g.code == "sampling_activity")
    assert found.evidence["position_verdict"] == "active"
    doc = json.loads(result.to_json())
    block = doc["blocks"][0]
    assert block["position_observer"]["verdict"] == "active"
    assert block["velocity_observer"]["energy_final_J"] == pytest.approx(0.035518, abs=1e-6)
    assert doc["ports"][0]["observer"] == "velocity"
    assert doc["ports"][0]["position_observer"]["observer"] == "position"
    # the typed loader (the gate's reader) still reads the document
    (loaded,) = load_documents(doc, "audit result")
    assert loaded.source == "test"


def test_both_without_a_disagreement_gives_no_finding() -> None:
    t = np.arange(0, 1.0, T)
    x = 0.01 * np.sin(2 * np.pi * t)
    b = 30.0
    v = np.zeros_like(x)
    v[1:] = np.diff(x) / T
    f = b * v  # a damper: both POs passive
    net = _net(SPRING.format(port_extra="", audit='[audit]\nobserver = "both"'))
    result = pocli.audit(_recording(t, x=x, f=f), net)
    assert {g.code for g in result.findings}.isdisjoint({"sampling_activity"})
    assert result.block("wall").observers["position"].verdict == "passive"


def test_a_block_of_mixed_observers_sums_its_ports_and_tellegen_stays_exact() -> None:
    # Two ports of one block, one position-based, one eq. 3; eq. (4) sums them, the residual is zero.
    rng = np.random.default_rng(3)
    t = np.arange(0, 0.5, T)
    x = np.cumsum(rng.standard_normal(t.size)) * 1e-4
    f1 = rng.standard_normal(t.size)
    f2 = rng.standard_normal(t.size)
    v = np.zeros_like(x)
    v[1:] = np.diff(x) / T
    text = """
[signals.v]
derive = "velocity"
from = "x"
[[block]]
name = "two"
[[block.port]]
name = "a"
force = "f1"
velocity = "v"
position = "x"
observer = "position"
direction = "into"
[[block.port]]
name = "b"
force = "f2"
velocity = "v"
direction = "out"
"""
    result = pocli.audit(_recording(t, x=x, f1=f1, f2=f2), _net(text))
    e = result.observation.block_energy["two"]
    expected = _held_force_work(f1, x) - np.cumsum(f2 * v * T)
    assert_allclose(e, expected, rtol=1e-12, atol=1e-12)
    assert result.observation.residual_J <= 1e-14 * result.observation.total_flow_J  # round-off only
    assert [p.observer for p in result.ports] == ["position", "velocity"]


def test_position_observer_needs_a_position() -> None:
    text = SPRING.replace('position = "x"\n', "").format(port_extra='observer = "position"', audit="")
    with pytest.raises(NetworkFileError, match=r'observer = "position" needs the port\'s position'):
        _net(text)


def test_unknown_observers_are_refused() -> None:
    with pytest.raises(NetworkFileError, match=r'observer = \'force\'; use "velocity"'):
        _net(SPRING.format(port_extra='observer = "force"', audit=""))
    with pytest.raises(NetworkFileError, match=r'\[audit\] observer = \'position\'; use "both"'):
        _net(SPRING.format(port_extra="", audit='[audit]\nobserver = "position"'))


def test_position_po_skips_a_split_gap_as_eq3_does() -> None:
    t = np.concatenate([np.arange(10) * T, 1.0 + np.arange(10) * T])
    x = np.linspace(0.0, 0.01, t.size)
    f = np.full(t.size, 2.0)
    clock = Clock.from_seconds(t)
    assert list(clock.gaps) == [10]
    e = position_energy(f, x, clock)
    dx = np.diff(x)
    dx[9] = 0.0  # the step across the gap
    assert e[-1] == pytest.approx(2.0 * dx.sum(), rel=1e-12)


def test_multi_axis_position_po_sums_the_axes() -> None:
    rng = np.random.default_rng(5)
    n = 200
    f = rng.standard_normal((n, 3))
    x = np.cumsum(rng.standard_normal((n, 3)), axis=0) * 1e-3
    clock = Clock.from_seconds(np.arange(n) * T)
    ea = position_energy(f, x, clock, -1.0)
    ref = -np.concatenate(([0.0], np.cumsum(np.sum(f[:-1] * np.diff(x, axis=0), axis=1))))
    assert_allclose(ea.sum(axis=1), ref, rtol=1e-12, atol=1e-15)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-1e3, 1e3), min_size=2, max_size=200),
    st.integers(0, 2**31 - 1),
    st.sampled_from(["into", "out"]),
)
def test_position_po_equals_the_held_force_work_on_random_data(forces: list[float], seed: int, direction: str) -> None:
    f = np.asarray(forces)
    rng = np.random.default_rng(seed)
    x = np.cumsum(rng.standard_normal(f.size)) * 1e-2
    t = np.cumsum(rng.uniform(0.5e-3, 1.5e-3, f.size))  # jittered steps, no gap
    text = SPRING.replace('direction = "into"', f'direction = "{direction}"').format(
        port_extra='observer = "position"', audit=""
    )
    e = pocli.audit(_recording(t - t[0], x=x, f=f), _net(text)).observation.block_energy["wall"]
    ref = _held_force_work(f, x) * (1.0 if direction == "into" else -1.0)
    scale = float(np.sum(np.abs(f[:-1] * np.diff(x)))) + 1e-300
    assert np.max(np.abs(e - ref)) <= 1e-12 * scale


def test_a_connection_of_shared_signals_needs_one_observer() -> None:
    text = """
[[block]]
name = "ve"
[[block.port]]
name = "p"
force = "f"
velocity = "v"
position = "x"
observer = "position"
direction = "out"
[[block]]
name = "io"
[[block.port]]
name = "p"
force = "f"
velocity = "v"
position = "x"
direction = "into"
[[connection]]
between = ["ve.p", "io.p"]
"""
    with pytest.raises(NetworkFileError, match=r"use the same signals: they are one physical port.*same observer"):
        _net(text)
    # with the same observer at both ends the two cancel: no link, Tellegen exact
    net = _net(text.replace('direction = "into"', 'observer = "position"\ndirection = "into"'))
    t = np.arange(0, 0.3, T)
    x = np.sin(2 * np.pi * 3 * t) * 1e-3
    v = np.concatenate(([0.0], np.diff(x) / T))
    result = pocli.audit(_recording(t, f=K * x, v=v, x=x), net)
    assert result.links == []
    assert result.observation.residual_J <= 1e-15 * result.observation.total_flow_J
    assert "connection_sign" not in {g.code for g in result.findings}


def test_cli_audit_and_gate_read_both_observers_and_a_window(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    """The Excalibur sample with observer = "both" and a window: table, JSON fields documented, gate reads it."""
    import shutil
    from pathlib import Path

    from pocli.cli import main

    logs = Path(__file__).parent.parent / "sample_logs"
    run_csv = tmp_path / "run.csv"
    shutil.copy(logs / "excalibur-contact-nopc.csv", run_csv)
    net = (logs / "excalibur-contact-nopc.pocli.toml").read_text()
    net = net.replace('time_unit = "s"', 'time_unit = "s"\n\n[audit]\nobserver = "both"\nwindow_s = 0.5', 1)
    net_path = tmp_path / "run.pocli.toml"
    net_path.write_text(net)
    out = tmp_path / "a.json"
    assert main(["audit", str(run_csv), "--json", str(out)]) in (0, 1)
    assert "ve" in capsys.readouterr().out
    doc = json.loads(out.read_text())
    ve = next(b for b in doc["blocks"] if b["name"] == "ve")
    assert ve["position_observer"]["energy_final_J"] != ve["velocity_observer"]["energy_final_J"]
    assert ve["window_s"] == 0.5
    schema = (Path(__file__).parent.parent / "docs" / "schema.md").read_text()
    keys: set[str] = set()
    for group in ("blocks", "ports", "links"):
        for fig in doc[group]:
            keys |= set(fig)
            for which in ("velocity_observer", "position_observer"):
                keys |= set(fig.get(which, {}))
    for finding in doc["findings"]:
        keys |= set(finding["evidence"])
        assert f"`{finding['code']}`" in schema, finding["code"]
    for key in keys:
        assert f"`{key}`" in schema, f"{key} is not in docs/schema.md"
    budget = tmp_path / "budget.toml"
    budget.write_text('[[block]]\nname = "fc"\ngenerated_max_J = 1.0\n')
    assert main(["gate", str(out), "--budget", str(budget), "-q"]) == 1  # fc generates ~2.7 J, as without both


def test_terminal_summary_shows_both_pos_and_the_window() -> None:
    from pocli.report.terminal import audit_summary

    rec, net, _, _ = _spring(audit='[audit]\nobserver = "both"\nwindow_s = 0.025')
    text = audit_summary(pocli.audit(rec, net))
    assert "wall: eq. 3 PO passive (final 0.0355" in text
    assert "position-based PO active (final -0.0355" in text
    assert "wall: windowed PO (last 0.025 s) active" in text


def test_replay_at_a_position_observed_port_runs_and_reports_the_eq3_po() -> None:
    from pocli.controller import PCVariant
    from pocli.replay import replay

    rec, net, _, _ = _spring('observer = "position"')
    result = pocli.audit(rec, net)
    assert result.block("wall").energy_final_J == pytest.approx(-0.035518, abs=1e-6)
    out = replay(result, ["wall"], [PCVariant(beta=0.0)])
    # the PC acts on eq. 3 (+0.0355 J, passive): its "before" is that PO, not the port's position-based one
    assert out.before.energy_final_J == pytest.approx(0.035518, abs=1e-6)
    assert out.before.verdict == "passive"


def test_position_observer_refuses_a_position_that_is_not_a_length_or_angle() -> None:
    t = np.arange(0, 0.05, T)
    t_ns = np.rint(t * 1e9).astype(np.int64)
    sig = {
        "x": Signal("x", t_ns, np.zeros_like(t), "m/s"),
        "f": Signal("f", t_ns, np.zeros_like(t), "N"),
        "v": Signal("v", t_ns, np.zeros_like(t), "m/s"),
    }
    text = SPRING.replace('[signals.v]\nderive = "velocity"\nfrom = "x"\n', "")
    net = _net(text.format(port_extra='observer = "position"', audit=""))
    with pytest.raises(NetworkFileError, match=r"position 'x' in m/s and a force in N; force\*displacement is a work"):
        pocli.audit(Recording("test", sig), net)
    sig["x"] = Signal("x", t_ns, np.zeros_like(t), "rad")
    with pytest.raises(NetworkFileError, match=r"position 'x' in rad and a force in N;"):
        pocli.audit(Recording("test", sig), net)
