"""Network files, port specs, derived signals and the multi-rate binding."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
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


# ---- configured numbers, derived-signal graphs, shadowing -------------------------------------


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[audit]\ntol_abs_J = true\n", r"\[audit\] tol_abs_J must be a finite number, not True"),
        ("[audit]\ntol_rel = nan\n", r"\[audit\] tol_rel must be a finite number, not nan"),
        ("[audit]\ntol_residual_rel = -inf\n", r"\[audit\] tol_residual_rel must be a finite number, not -inf"),
        ("[audit]\ntol_abs = 1e-6\n", r"unknown key 'tol_abs' in \[audit\] \(did you mean 'tol_abs_J'"),
        ("[audit]\nclock = 3\n", r"\[audit\] clock must be a signal name such as clock = \"v\", not 3"),
        ('[signals.g]\nfrom = "f"\nscale = true\n', r"\[signals.g\] scale must be a finite number, not True"),
        ('[signals.g]\nfrom = "f"\nscale = "2"\n', r"\[signals.g\] scale must be a finite number, not '2'"),
        ('[signals.g]\nfrom = "f"\nscael = 2\n', r"\[signals.g\] has unknown key\(s\) 'scael'"),
        ('[signals.g]\nfrom = "f"\nunit = 5\n', r"\[signals.g\]: unit must be a unit name"),
        ('[signals.g]\nfrom = "f"\ncolumns = ["a", "b"]\n', r"columns = \[\.\.\.\] stacks signals as they are"),
        ("[recording]\ntime_unit = 1\n", r"\[recording\] time_unit must be a non-empty string"),
        ("[recording]\nunits = { x = 3 }\n", r"\[recording\] units must be a table of unit names"),
        ('[recording]\nunits = { x = "furlong" }\n', r"\[recording\] units, 'x': "),
        ("connection = 3\n", r"connection must be \[\[connection\]\] tables"),
    ],
)
def test_bad_settings_name_the_key(text: str, match: str) -> None:
    with pytest.raises(NetworkFileError, match=match):
        _net(text + one_port("a", "f", "v"))


def test_audit_numbers_are_kept_as_floats() -> None:
    net = _net(
        '[audit]\ntol_abs_J = 0\ntol_rel = 1\ntol_residual_rel = 2.5e-7\nclock = "v"\n' + one_port("a", "f", "v")
    )
    assert net.settings == {"tol_abs_J": 0.0, "tol_rel": 1.0, "tol_residual_rel": 2.5e-7}
    assert all(type(v) is float for v in net.settings.values())
    assert net.clock == "v"


@pytest.mark.parametrize(
    ("signals", "cycle"),
    [
        ({"a": "b", "b": "a"}, "a -> b -> a"),
        ({"a": "b", "b": "c", "c": "a"}, "a -> b -> c -> a"),
        ({"x": "f", "a": "b", "b": "c", "c": "b"}, "b -> c -> b"),
    ],
)
def test_a_cycle_of_derived_signals_is_named(signals: dict[str, str], cycle: str) -> None:
    text = "".join(f'[signals.{k}]\nfrom = "{v}"\n' for k, v in signals.items())
    with pytest.raises(NetworkFileError, match=rf"'net.toml': the derived signals form a cycle {cycle};"):
        _net(text + one_port("p", "a", "v"))


def test_a_cycle_through_stacked_columns_is_named() -> None:
    text = '[signals.f3]\ncolumns = ["fx", "fy", "g"]\n[signals.g]\nfrom = "f3"\n'
    with pytest.raises(NetworkFileError, match=r"cycle f3 -> g -> f3"):
        _net(text + one_port("p", "f3", "v"))


def test_a_derived_signal_of_itself_says_rename_it() -> None:
    with pytest.raises(NetworkFileError, match=r"\[signals.v\] is computed from itself; .* rename it"):
        _net('[signals.v]\nderive = "velocity"\nfrom = "v"\n' + one_port("p", "f", "v"))


def test_a_network_built_in_python_is_checked_for_cycles_too() -> None:
    from pocli.network import DerivedSignal

    base = _net(one_port("p", "a", "v"))
    with pytest.raises(NetworkFileError, match=r"cycle a -> b -> a"):
        Network(
            base.blocks, derived={"a": DerivedSignal("a", "scale", ("b",)), "b": DerivedSignal("b", "scale", ("a",))}
        )
    # a network edited after it was built: listing its signals must not recurse without end
    base.derived["a"] = DerivedSignal("a", "scale", ("a",))
    with pytest.raises(NetworkFileError, match=r"network 'net.toml': \[signals.a\] is computed from itself"):
        base.signal_names()
    t = np.arange(3) * 1_000_000
    with pytest.raises(NetworkFileError, match=r"\[signals.a\] is computed from itself"):
        base.bind(_rec(v=(t, np.ones(3))))


def test_a_chain_of_derived_signals_is_fine() -> None:
    t = np.arange(5) * 1_000_000
    rec = _rec(x=(t, np.arange(5.0)), f=(t, np.ones(5)))
    net = _net(
        '[signals.v]\nderive = "velocity"\nfrom = "x"\n[signals.w]\nfrom = "v"\nscale = -2.0\n'
        + one_port("p", "f", "w")
    )
    assert net.signal_names() == ["f", "x"]
    assert_array_equal(net.bind(rec).ports[0].velocity[:, 0], [0.0, -2000.0, -2000.0, -2000.0, -2000.0])


def test_a_derived_signal_named_like_a_column_is_refused_at_bind() -> None:
    t = np.arange(5) * 1_000_000
    rec = _rec(x=(t, np.arange(5.0)), v=(t, np.ones(5)), f=(t, np.ones(5)))
    net = _net('[signals.v]\nderive = "velocity"\nfrom = "x"\n' + one_port("p", "f", "v"))
    with pytest.raises(
        NetworkFileError,
        match=r"network 'net.toml': \[signals.v\] has the name of the signal 'v' of 'rec.csv' and would hide it; "
        r"rename the derived signal \(e.g. \[signals.v_derived\]\)",
    ):
        net.bind(rec)
    # without the column v, the same network binds
    del rec.signals["v"]
    assert net.bind(rec).ports[0].velocity.shape == (5, 1)


def test_a_derived_signal_named_like_a_message_path_is_refused() -> None:
    from pocli.recording import TopicInfo

    t = np.arange(5) * 1_000_000
    rec = _rec(**{"/twist.twist.linear.x": (t, np.ones(5)), "f": (t, np.ones(5))})
    rec.topics["/twist"] = TopicInfo("/twist", "geometry_msgs/msg/TwistStamped", "cdr")
    net = _net('[signals."/twist.twist.angular.z"]\nfrom = "f"\n' + one_port("p", "f", "/twist.twist.linear.x"))
    with pytest.raises(NetworkFileError, match=r"has the name of a message path of 'rec.csv'"):
        net.bind(rec)


def test_every_sidecar_beside_a_run_in_the_order_used(tmp_path: Path) -> None:
    from pocli.network import sidecars_for

    run = tmp_path / "run.csv"
    run.write_text("t,f\n")
    assert sidecars_for(run) == []
    (tmp_path / "run.pocli.toml").write_text("")
    (tmp_path / "run.csv.pocli.toml").write_text("")
    assert sidecars_for(run) == [tmp_path / "run.csv.pocli.toml", tmp_path / "run.pocli.toml"]
    bare = tmp_path / "run"  # a run without a suffix has one candidate, listed once
    bare.mkdir()
    (tmp_path / "run.pocli.toml").unlink()
    assert sidecars_for(bare) == []


def test_network_origin_of_resolved_networks(tmp_path: Path) -> None:
    from pocli.auditing import resolve_network

    run = tmp_path / "run.csv"
    run.write_text("t,f,v\n")
    (tmp_path / "run.pocli.toml").write_text(one_port("a", "f", "v"))
    (tmp_path / "run.csv.pocli.toml").write_text(one_port("b", "f", "v"))
    net = resolve_network(run, None, None)
    assert [b.name for b in net.blocks] == ["b"]
    assert net.origin is not None
    assert net.origin.to_dict() == {
        "path": str(tmp_path / "run.csv.pocli.toml"),
        "how": "sidecar",
        "ignored": [str(tmp_path / "run.pocli.toml")],
    }
    assert resolve_network(run, tmp_path / "run.pocli.toml", None).origin.how == "--network"  # type: ignore[union-attr]
    assert resolve_network(run, None, ["x=f,v"]).origin.to_dict() == {"path": None, "how": "--port", "ignored": []}  # type: ignore[union-attr]
    assert Network.from_toml(tmp_path / "run.pocli.toml").origin.how == "file"  # type: ignore[union-attr]
    assert _net(one_port("a", "f", "v")).origin.how == "inline"  # type: ignore[union-attr]


# ---- property: any dict of the TOML's shape is a Network or a NetworkFileError -----------------

_NAMES = st.sampled_from(["f", "v", "x", "a", "b", "g", "fx", "fy", "ve", "p1", "1x", "", "v.z"])
_SCALARS = st.one_of(
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=6),
    _NAMES,
    st.sampled_from(["into", "out", "velocity", "scale", "m", "mm", "N", "s", "ms", "device", "passivity_controller"]),
)
_ANY = st.recursive(
    _SCALARS,
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner, max_size=3),
    max_leaves=8,
)


_SIGS = st.sampled_from(["f", "v", "x", "fx", "fy", "g", "h"])  # g, h: derived (or missing) names


def _sig_names() -> st.SearchStrategy[object]:
    return st.one_of(_SIGS, st.lists(_SIGS, min_size=1, max_size=3))


@st.composite
def _valid_network(draw: st.DrawFn) -> dict[str, object]:
    """A network file's tables that are mostly right (the mutations below make them wrong)."""
    names = draw(st.lists(st.sampled_from(["a", "b", "ve", "pc"]), min_size=1, max_size=3, unique=True))
    blocks: list[object] = []
    for name in names:
        ports = [
            {
                "force": draw(_sig_names()),
                "velocity": draw(_sig_names()),
                "direction": draw(st.sampled_from(["into", "out"])),
            }
            for _ in range(draw(st.integers(1, 2)))
        ]
        for j, port in enumerate(ports):
            port["name"] = f"p{j + 1}"
        block: dict[str, object] = {"name": name, "kind": draw(st.sampled_from(["device", "other"])), "port": ports}
        others = [n for n in names if n != name]
        if others and draw(st.booleans()):
            block |= {"kind": "passivity_controller", "controls": others[:1], "beta": draw(st.floats(0, 100))}
        blocks.append(block)
    data: dict[str, object] = {"block": blocks}
    if draw(st.booleans()):
        signals: dict[str, object] = {}
        for name in draw(st.lists(st.sampled_from(["g", "h", "v"]), max_size=2, unique=True)):
            op = draw(st.sampled_from(["scale", "velocity", "columns"]))
            if op == "columns":
                signals[name] = {"columns": draw(st.lists(_SIGS, min_size=1, max_size=3))}
            else:
                signals[name] = {"derive": op, "from": draw(_SIGS), "scale": draw(st.floats(-10, 10).filter(bool))}
        data["signals"] = signals
    if draw(st.booleans()):
        data["audit"] = {"tol_abs_J": draw(st.floats(0, 1)), "tol_rel": draw(st.floats(0, 1)), "clock": draw(_SIGS)}
    if len(names) > 1 and draw(st.booleans()):
        data["connection"] = [{"between": [f"{names[0]}.p1", f"{names[1]}.p1"]}]
    if draw(st.booleans()):
        data["recording"] = {"time_unit": "s", "units": {"x": draw(st.sampled_from(["mm", "m", "N"]))}}
    return data


def _slots(node: object) -> list[tuple[object, object]]:
    """Every (container, key) of a parsed TOML document, for the mutations."""
    out: list[tuple[object, object]] = []
    if isinstance(node, dict):
        for k, v in node.items():
            out += [(node, k), *_slots(v)]
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += [(node, i), *_slots(v)]
    return out


@st.composite
def _network_tables(draw: st.DrawFn) -> dict[str, object]:
    data = draw(_valid_network())
    for _ in range(draw(st.integers(0, 2))):
        slots = _slots(data)
        if not slots:  # a first mutation deleted the last key
            break
        container, key = draw(st.sampled_from(slots))
        action = draw(st.sampled_from(["replace", "replace", "delete", "add"]))
        if action == "replace":
            container[key] = draw(_ANY)  # type: ignore[index]
        elif action == "delete":
            del container[key]  # type: ignore[attr-defined]
        elif isinstance(container, dict):
            container[draw(st.text(max_size=4))] = draw(_ANY)
        else:
            container.append(draw(_ANY))  # type: ignore[attr-defined]
    return data


_NETWORK = _network_tables()


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=_NETWORK)
def test_any_dict_of_the_toml_shape_is_a_network_or_a_network_file_error(data: dict[str, object]) -> None:
    try:
        net = Network.from_dict(data, source="prop.toml")
    except NetworkFileError as err:
        assert str(err).startswith("network file 'prop.toml': ")
        return
    # what was accepted is usable: finite settings, resolvable signal names, a bind that ends
    assert all(type(v) is float and np.isfinite(v) and v >= 0 for v in net.settings.values())
    names = net.signal_names()
    assert all(isinstance(n, str) for n in names)
    t = np.arange(6, dtype=np.int64) * 1_000_000
    rec = Recording("rec.csv", {n: Signal(n, t, np.linspace(0.0, 1.0, 6)) for n in ("f", "v", "x", "fx", "fy")})
    try:
        bound = net.bind(rec)
    except NetworkFileError:
        return
    assert bound.t_ns.size >= 2 and all(np.isfinite(bp.force).all() for bp in bound.ports)


@settings(max_examples=200, deadline=None)
@given(
    edges=st.dictionaries(
        st.sampled_from("abcde"), st.lists(st.sampled_from("abcdef"), min_size=1, max_size=3), max_size=5
    )
)
def test_derived_graphs_are_acyclic_or_refused(edges: dict[str, list[str]]) -> None:
    text = "".join(f"[signals.{k}]\ncolumns = {json.dumps(v)}\n" for k, v in edges.items())
    try:
        net = _net(text + one_port("p", "f", "v"))
    except NetworkFileError as err:
        assert "cycle" in str(err) or "computed from itself" in str(err)
        cyclic = True
    else:
        cyclic = False
        assert net.signal_names() == ["f", "v"]
    # an independent check: a topological order exists exactly when no error was raised
    remaining = dict(edges)
    while True:
        ready = [k for k, srcs in remaining.items() if not any(s in remaining for s in srcs)]
        if not ready:
            break
        for k in ready:
            del remaining[k]
    assert cyclic == bool(remaining)
