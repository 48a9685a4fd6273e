"""Network files, port specs, derived signals and the multi-rate binding."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from pocli.errors import NetworkFileError, UsageError
from pocli.network import Network, parse_port_spec, sidecar_for
from pocli.recording import Recording, Signal

from .conftest import one_port


def _rec(**signals: tuple[np.ndarray, np.ndarray]) -> Recording:
    return Recording(
        "rec.csv",
        {k: Signal(k, np.asarray(t, dtype=np.int64), np.asarray(v, dtype=np.float64)) for k, (t, v) in signals.items()},
    )


def _net(text: str) -> Network:
    return Network.from_dict(tomllib.loads(text), source="net.toml")


def test_unknown_signal_names_the_signal_and_near_matches() -> None:
    t = np.arange(5)
    rec = _rec(f_ve=(t, t * 1.0), v=(t, t * 1.0))
    net = _net(one_port("ve", "f_v", "v"))
    with pytest.raises(NetworkFileError, match=r"the signal 'f_v' is not in 'rec.csv' \(did you mean 'f_ve'"):
        net.bind(rec)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", r"no \[\[block\]\] tables"),
        ('[[block]]\nname = "a"\n', "has no"),
        (
            '[[block]]\nname = "a"\n[[block.port]]\nforce = "f"\nvelocity = "v"\n',
            r"needs direction = \.\.\. \(\"into\"",
        ),
        (one_port("a", "f", "v", direction="in"), r"direction = 'in'; use \"into\""),
        (one_port("a", "f", "v", kind="virtual_env"), r"kind 'virtual_env' \(did you mean 'virtual_environment'"),
        (one_port("a", "f", "v") + one_port("a", "g", "v"), "used twice"),
        (one_port("a", "f", "v") + '[[connection]]\nbetween = ["a.p1", "b.p1"]\n', "'b.p1', which no block has"),
        (one_port("a", "f", "v") + "[audit]\ntol_rel = -1\n", r"\[audit\] tol_rel must be >= 0, not -1"),
        (one_port("a", "f", "v") + "[blocks]\n", r"unknown table \[blocks\] \(did you mean 'block'"),
        (one_port("a", "f", "v") + '[signals.v2]\nderive = "acc"\nfrom = "v"\n', "derive = 'acc' is not one of"),
    ],
)
def test_malformed_network_files_get_one_sentence(text: str, match: str) -> None:
    with pytest.raises(NetworkFileError, match=match):
        _net(text)


def test_from_toml_reports_the_file_and_the_toml_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[[block]\nname=1\n")
    with pytest.raises(NetworkFileError, match=r"bad.toml' is not valid TOML"):
        Network.from_toml(bad)
    with pytest.raises(NetworkFileError, match="does not exist"):
        Network.from_toml(tmp_path / "missing.toml")


def test_port_spec_forms() -> None:
    b = parse_port_spec("ve=f_ve,v")
    assert (b.name, b.ports[0].force, b.ports[0].velocity, b.ports[0].direction) == ("ve", ("f_ve",), ("v",), "into")
    b3 = parse_port_spec("dev:out=fx;fy;fz,vx;vy;vz")
    assert b3.ports[0].force == ("fx", "fy", "fz") and b3.ports[0].direction == "out"
    for bad, match in [
        ("ve", "use NAME=FORCE,VELOCITY"),
        ("ve=f", "use NAME=FORCE,VELOCITY"),
        ("ve=fx;fy,vx", "2 force axes but 1 velocity axes"),
        ("ve:sideways=f,v", "must be :into or :out"),
        ("1ve=f,v", "must be letters"),
    ]:
        with pytest.raises(UsageError, match=match):
            parse_port_spec(bad)


def test_zero_order_hold_is_causal_and_reported() -> None:
    # velocity at 1 kHz, force at 1/15 of that: each force sample holds until the next one, never earlier.
    t_fast = np.arange(0, 60) * 1_000_000
    t_slow = t_fast[::15]
    f_slow = np.arange(t_slow.size, dtype=float) + 1.0
    rec = _rec(v=(t_fast, np.ones(60)), f=(t_slow, f_slow))
    bound = _net(one_port("ve", "f", "v")).bind(rec)
    assert bound.clock == "v"
    got = bound.ports[0].force[:, 0]
    assert_array_equal(got, np.repeat(f_slow, 15))
    held = [i for i in bound.issues if i.code == "held_samples"]
    assert held and held[0].count == 60 - 4
    # Each force sample is used for 15 ticks, 0..14 ms after it was taken.
    assert "7 ms old on average, 14 ms at most" in held[0].message


def test_clock_starts_when_every_signal_has_a_value() -> None:
    t = np.arange(0, 20) * 1_000_000
    rec = _rec(v=(t, np.ones(20)), f=(t[5:], np.ones(15)))
    bound = _net(one_port("ve", "f", "v")).bind(rec)
    assert bound.t_ns[0] == t[5]
    assert any(i.code == "clock_trimmed" and i.count == 5 for i in bound.issues)


def test_derived_velocity_is_the_backward_difference() -> None:
    t = np.arange(0, 6) * 2_000_000  # 2 ms
    x = np.array([0.0, 1.0, 3.0, 6.0, 6.0, 2.0])
    rec = _rec(x=(t, x), f=(t, np.ones(6)))
    net = _net('[signals.v]\nderive = "velocity"\nfrom = "x"\n' + one_port("b", "f", "v"))
    v = net.bind(rec).ports[0].velocity[:, 0]
    assert_array_equal(v, [0.0, 500.0, 1000.0, 1500.0, 0.0, -2000.0])


def test_stacked_axes_and_dimension_mismatch() -> None:
    t = np.arange(4) * 1_000_000
    sig = {n: (t, np.arange(4.0)) for n in ("fx", "fy", "vx", "vy", "vz")}
    rec = _rec(**sig)
    ok = _net(
        one_port("b", "f", "v")
        .replace('force = "f"', 'force = ["fx", "fy"]')
        .replace('velocity = "v"', 'velocity = ["vx", "vy"]')
    )
    assert ok.bind(rec).ports[0].force.shape == (4, 2)
    bad = _net(
        one_port("b", "f", "v")
        .replace('force = "f"', 'force = ["fx", "fy"]')
        .replace('velocity = "v"', 'velocity = ["vx", "vy", "vz"]')
    )
    with pytest.raises(NetworkFileError, match=r"2-axis force .* 3-axis velocity"):
        bad.bind(rec)


def test_force_velocity_units_must_make_a_power() -> None:
    t = np.arange(4) * 1_000_000
    rec = Recording("r.csv", {"f": Signal("f", t, np.ones(4), unit="N"), "x": Signal("x", t, np.ones(4), unit="m")})
    with pytest.raises(NetworkFileError, match="pairs a force in N with a velocity in m;"):
        _net(one_port("b", "f", "x")).bind(rec)


def test_sidecar_names(tmp_path: Path) -> None:
    run = tmp_path / "run.csv"
    run.write_text("t,f\n")
    assert sidecar_for(run) is None
    (tmp_path / "run.pocli.toml").write_text("")
    assert sidecar_for(run) == tmp_path / "run.pocli.toml"
    (tmp_path / "run.csv.pocli.toml").write_text("")
    assert sidecar_for(run) == tmp_path / "run.csv.pocli.toml"  # the full name wins: run.mcap may differ
