"""--emit-mcap: energies, findings and PC forces as JSON channels, read back with the mcap library."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from pocli.auditing import audit
from pocli.errors import UsageError
from pocli.network import Network
from pocli.recording import Recording, Signal
from pocli.report.emit_mcap import emit_mcap

T0_NS = 1_700_000_000_123_456_789  # an absolute clock, as a robot log has


def _result() -> Any:
    n = 2500
    t = T0_NS + np.arange(n, dtype=np.int64) * 1_000_000
    ts = (t - T0_NS) * 1e-9
    v = 0.3 * np.sin(2 * np.pi * ts)
    x = np.cumsum(v) * 1e-3 - 0.02
    sig = {
        "x": Signal("x", t, x, "m"),
        "v": Signal("v", t, v, "m/s"),
        "v_ve": Signal("v_ve", t, np.round(v, 2), "m/s"),  # the VE's own, quantized copy: an implicit link
        "f_ve": Signal("f_ve", t, np.where(x > 0, 710.0 * x - 30.0 * v, 0.0), "N"),
        "f_dev": Signal("f_dev", t, np.where(x > 0, 710.0 * x - 30.0 * v, 0.0), "N"),
    }
    net = Network.from_dict(
        {
            "block": [
                {
                    "name": "ve",
                    "kind": "virtual_environment",
                    "port": [{"force": "f_ve", "velocity": "v_ve", "position": "x", "direction": "into"}],
                },
                {"name": "dev", "kind": "device", "port": [{"force": "f_dev", "velocity": "v", "direction": "out"}]},
            ],
            "connection": [{"between": ["dev.p1", "ve.p1"]}],
        }
    )
    return audit(Recording("wall.mcap", sig, metadata={"format": "mcap"}), net)


@pytest.fixture(scope="module")
def result() -> Any:
    return _result()


def _read(path: Path) -> tuple[dict[str, Any], dict[str, list[tuple[int, dict[str, Any]]]]]:
    channels: dict[str, Any] = {}
    messages: dict[str, list[tuple[int, dict[str, Any]]]] = defaultdict(list)
    with path.open("rb") as fh:
        reader = make_reader(fh)
        assert reader.get_header().profile == ""
        for schema, channel, message in reader.iter_messages():
            assert schema is not None and schema.encoding == "jsonschema"
            assert channel.message_encoding == "json"
            channels[channel.topic] = (schema, channel)
            assert message.publish_time == message.log_time
            messages[channel.topic].append((message.log_time, json.loads(message.data)))
    return channels, messages


def test_channels_are_time_aligned_with_the_input(result: Any, tmp_path: Path) -> None:
    out = emit_mcap(result, tmp_path / "energy.mcap")
    channels, messages = _read(out)
    obs = result.observation
    link = obs.links[0].name
    assert set(channels) == {
        "/pocli/block/ve/energy",
        "/pocli/block/dev/energy",
        f"/pocli/link/{link}/energy",
        "/pocli/port/ve/p1/energy",
        "/pocli/port/dev/p1/energy",
        "/pocli/tellegen_residual",
        "/pocli/findings",
        "/pocli/summary",
    }
    t_ns = result.bound.t_ns
    assert int(t_ns[0]) == T0_NS
    for topic, key, expected in (
        ("/pocli/block/ve/energy", "energy_J", obs.block_energy["ve"]),
        (f"/pocli/link/{link}/energy", "energy_J", obs.link_energy[link]),
        ("/pocli/port/dev/p1/energy", "energy_J", obs.port_energy["dev.p1"]),
        ("/pocli/tellegen_residual", "residual_J", obs.residual),
    ):
        got = messages[topic]
        assert [t for t, _ in got] == t_ns.tolist()  # log_time = the run's own timestamps
        assert np.array_equal(np.array([m[key] for _, m in got]), expected)  # exact round trip
    ve = result.block("ve")
    assert ve.active_intervals
    flags = np.array([m["active"] for _, m in messages["/pocli/block/ve/energy"]])
    t_s = obs.clock.t_s
    inside = np.zeros_like(flags)
    for iv in ve.active_intervals:
        inside |= (t_s >= iv.start_s) & (t_s <= iv.end_s)
    assert np.array_equal(flags, inside)
    schema, channel = channels["/pocli/block/ve/energy"]
    body = json.loads(schema.data)
    assert body["required"] == ["energy_J", "active"] and channel.metadata["unit"] == "J"


def test_findings_and_summary(result: Any, tmp_path: Path) -> None:
    _, messages = _read(emit_mcap(result, tmp_path / "e.mcap"))
    found = messages["/pocli/findings"]
    assert len(found) == len(result.findings) > 0
    assert sorted(m["code"] for _, m in found) == sorted(f.code for f in result.findings)
    assert [t for t, _ in found] == sorted(t for t, _ in found)
    t_ns = result.bound.t_ns
    for when, msg in found:
        if msg["start_s"] is None:
            assert when == int(t_ns[0])
        else:  # at the first sample at or after start_s
            k = int(np.searchsorted(t_ns, T0_NS + round(msg["start_s"] * 1e9)))
            assert when == int(t_ns[min(k, t_ns.size - 1)])
    ((when, summary),) = messages["/pocli/summary"]
    assert when == int(t_ns[0])
    assert summary["verdict"] == result.verdict
    assert {b["name"] for b in summary["blocks"]} == {"ve", "dev"}


def test_every_and_pc_force_hook(result: Any, tmp_path: Path) -> None:
    n = result.samples
    fpc = np.linspace(0.0, 1.0, n)
    _, messages = _read(emit_mcap(result, tmp_path / "e.mcap", every=100, pc_forces={"series": fpc}))
    times = [t for t, _ in messages["/pocli/block/ve/energy"]]
    expected = result.bound.t_ns[list(range(0, n, 100)) + ([n - 1] if (n - 1) % 100 else [])]
    assert times == expected.tolist()
    pc = messages["/pocli/replay/series/pc_force"]
    assert [t for t, _ in pc] == times
    assert pc[-1][1]["force_N"] == [1.0]
    with pytest.raises(UsageError, match="every must be >= 1"):
        emit_mcap(result, tmp_path / "x.mcap", every=0)
    with pytest.raises(UsageError, match=r"PC force of variant 'bad' has 3 samples"):
        emit_mcap(result, tmp_path / "x.mcap", pc_forces={"bad": np.zeros(3)})
    with pytest.raises(UsageError, match=r"--emit-mcap '.*missing.*' cannot be written"):
        emit_mcap(result, tmp_path / "missing" / "x.mcap")
