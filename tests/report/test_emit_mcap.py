"""--emit-mcap: energies, findings and PC forces as MCAP channels (CDR or JSON), read back with the mcap library.

Every file is read with the mcap library's reader with CRCs checked, the CDR
messages decoded by mcap_ros2's decoder, and compared with the audit's arrays
and with what the mcap library's writer writes.
"""

from __future__ import annotations

import functools
import json
import tempfile
import zlib
from collections import defaultdict
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.decoder import DecoderFactory
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

from pocli.auditing import audit
from pocli.errors import UsageError
from pocli.network import Network
from pocli.recording import Recording, Signal
from pocli.report.emit_mcap import ENCODINGS, NUMBER_WIDTH, emit_mcap, json_numbers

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


class _JsonDecoders(DecoderFactory):
    """``json.loads`` for the JSON channels (the mcap library has no JSON decoder of its own)."""

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Any:
        return json.loads if message_encoding == "json" else None


# The ROS 2 field names (lower case) of the CDR channels, by their JSON names.
_ROS_NAMES = {"energy_J": "energy_j", "residual_J": "residual_j", "force_N": "force_n", "active": "active"}
_EVENT_TOPICS = ("/pocli/findings", "/pocli/summary")


def _read(path: Path, encoding: str = "cdr") -> tuple[dict[str, Any], dict[str, list[tuple[int, dict[str, Any]]]]]:
    """Schema/channel by topic and (log_time, fields by their JSON names) by topic, decoded, CRCs checked."""
    channels: dict[str, Any] = {}
    messages: dict[str, list[tuple[int, dict[str, Any]]]] = defaultdict(list)
    json_names = {ros: name for name, ros in _ROS_NAMES.items()}
    with path.open("rb") as fh:
        reader = make_reader(fh, validate_crcs=True, decoder_factories=[Ros2DecoderFactory(), _JsonDecoders()])
        assert reader.get_header().profile == ""
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            cdr = encoding == "cdr" and channel.topic not in _EVENT_TOPICS
            assert schema is not None and schema.encoding == ("ros2msg" if cdr else "jsonschema")
            assert channel.message_encoding == ("cdr" if cdr else "json")
            channels[channel.topic] = (schema, channel)
            assert message.publish_time == message.log_time
            if cdr:
                decoded = {json_names[k]: getattr(decoded, k) for k in decoded.__slots__}
            messages[channel.topic].append((message.log_time, decoded))
    return channels, messages


@pytest.mark.parametrize("encoding", ENCODINGS)
def test_channels_are_time_aligned_with_the_input(result: Any, tmp_path: Path, encoding: str) -> None:
    out = emit_mcap(result, tmp_path / "energy.mcap", encoding=encoding)
    channels, messages = _read(out, encoding)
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
        values = np.array([m[key] for _, m in got])
        assert values.dtype == np.float64 and np.array_equal(values, expected)  # exact round trip
        assert np.array_equal(np.signbit(values), np.signbit(expected))  # -0.0 too
    ve = result.block("ve")
    assert ve.active_intervals
    flags = np.array([m["active"] for _, m in messages["/pocli/block/ve/energy"]])
    t_s = obs.clock.t_s
    inside = np.zeros_like(flags)
    for iv in ve.active_intervals:
        inside |= (t_s >= iv.start_s) & (t_s <= iv.end_s)
    assert np.array_equal(flags, inside)
    schema, channel = channels["/pocli/block/ve/energy"]
    assert channel.metadata == {"pocli_source": "wall.mcap", "unit": "J"}
    if encoding == "json":
        assert schema.name == "pocli.BlockEnergy" and json.loads(schema.data)["required"] == ["energy_J", "active"]
    else:
        assert schema.name == "pocli_msgs/msg/BlockEnergy"
        fields = [line.split("#")[0].split() for line in schema.data.decode().splitlines()]
        assert [f for f in fields if f] == [["float64", "energy_j"], ["bool", "active"]]


@pytest.mark.parametrize("encoding", ENCODINGS)
def test_findings_and_summary(result: Any, tmp_path: Path, encoding: str) -> None:
    _, messages = _read(emit_mcap(result, tmp_path / "e.mcap", encoding=encoding), encoding)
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


@pytest.mark.parametrize("encoding", ENCODINGS)
def test_every_and_pc_force_hook(result: Any, tmp_path: Path, encoding: str) -> None:
    n = result.samples
    fpc = np.linspace(0.0, 1.0, n)
    out = emit_mcap(result, tmp_path / "e.mcap", every=100, pc_forces={"series": fpc}, encoding=encoding)
    _, messages = _read(out, encoding)
    times = [t for t, _ in messages["/pocli/block/ve/energy"]]
    kept = list(range(0, n, 100)) + ([n - 1] if (n - 1) % 100 else [])
    expected = result.bound.t_ns[kept]
    assert times == expected.tolist()
    pc = messages["/pocli/replay/series/pc_force"]
    assert [t for t, _ in pc] == times
    assert pc[-1][1]["force_N"] == [1.0]
    assert [m["force_N"] for _, m in pc] == [[x] for x in fpc[kept].tolist()]
    with pytest.raises(UsageError, match=r"--emit-mcap-encoding: 'xml' is not one of cdr, json"):
        emit_mcap(result, tmp_path / "x.mcap", encoding="xml")
    with pytest.raises(UsageError, match="every must be >= 1"):
        emit_mcap(result, tmp_path / "x.mcap", every=0)
    with pytest.raises(UsageError, match=r"PC force of variant 'bad' has 3 samples"):
        emit_mcap(result, tmp_path / "x.mcap", pc_forces={"bad": np.zeros(3)})
    with pytest.raises(UsageError, match=r"--emit-mcap '.*missing.*' cannot be written"):
        emit_mcap(result, tmp_path / "missing" / "x.mcap")
    with pytest.raises(UsageError, match="threads must be >= 1, not 0"):
        emit_mcap(result, tmp_path / "x.mcap", threads=0)
    with pytest.raises(UsageError, match=r"compression 'bz2' is not one of zstd, lz4"):
        emit_mcap(result, tmp_path / "x.mcap", compression="bz2")


def test_lz4_chunks_hold_the_same_messages(result: Any, tmp_path: Path) -> None:
    """``compression="lz4"``: lz4 frames in every chunk and its index, CRCs valid, the zstd file's messages."""
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    from pocli.io import read

    lz4 = emit_mcap(result, tmp_path / "lz4.mcap", chunk_size=5000, compression="lz4")
    zstd = emit_mcap(result, tmp_path / "zstd.mcap", chunk_size=5000)
    with lz4.open("rb") as fh:
        kinds = {r.compression for r in StreamReader(fh, emit_chunks=True).records if isinstance(r, Chunk)}
    with lz4.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    assert kinds == {ci.compression for ci in summary.chunk_indexes} == {"lz4"}
    got, got_meta, got_stats = _everything(lz4)
    want, want_meta, want_stats = _everything(zstd)
    assert got == want and got_meta == want_meta and got_stats == want_stats
    assert got_stats.chunk_count > 10
    a, b = read(lz4), read(zstd)  # pocli's own reader decompresses lz4 chunks too
    for name, sig in b.signals.items():
        assert np.array_equal(a.signals[name].values, sig.values, equal_nan=True), name


@pytest.mark.parametrize("encoding", ENCODINGS)
def test_the_file_is_the_same_whatever_the_threads(result: Any, tmp_path: Path, encoding: str) -> None:
    """Chunks compressed on 1, 2 or 5 threads, their buffers reused: the same bytes, CRCs valid, in order.

    With 1.5 kB chunks the run is a few hundred chunks, most of them of whole rows (built in the
    buffer of a chunk already written), some with a finding or the setup records in them.
    """
    forces = {"series": np.linspace(-1.0, 1.0, result.samples)}
    files = [
        emit_mcap(result, tmp_path / f"t{k}.mcap", pc_forces=forces, chunk_size=1500, encoding=encoding, threads=k)
        for k in (1, 2, 5)
    ]
    data = [f.read_bytes() for f in files]
    assert data[0] == data[1] == data[2]
    msgs, _, stats = _everything(files[0])
    assert stats.chunk_count > 200
    assert [m[3] for m in msgs] == list(range(len(msgs)))  # sequence numbers in file order: nothing reordered
    per_sample = [m for m in msgs if m[0] == "/pocli/replay/series/pc_force"]
    assert [m[1] for m in per_sample] == result.bound.t_ns.tolist()
    if encoding == "cdr":
        got = np.array([np.frombuffer(m[4], "<f8", offset=12)[0] for m in per_sample])
    else:
        got = np.array([m[4]["force_N"][0] for m in per_sample])
    assert np.array_equal(got, forces["series"])  # the values of every chunk, none from a reused buffer's past


def test_the_file_is_the_same_with_isa_l_crcs(result: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The CRCs of a large file's chunks are ISA-L's (pocli._crc): here forced on this small one, the same bytes."""
    from pocli import _crc

    plain = emit_mcap(result, tmp_path / "zlib.mcap", chunk_size=1500)
    monkeypatch.setattr(_crc, "_loaded", [])
    monkeypatch.setattr(_crc, "LOAD_BYTES", 0)
    monkeypatch.setattr(_crc, "FAST_BYTES", 0)
    fast = emit_mcap(result, tmp_path / "isal.mcap", chunk_size=1500)
    assert _crc._loaded and _crc._loaded[0] is not zlib.crc32
    assert fast.read_bytes() == plain.read_bytes()
    _everything(fast)  # read back with every CRC validated


def _reference_emit(
    result: Any, path: Path, every: int = 1, pc_forces: dict[str, Any] | None = None, encoding: str = "json"
) -> Path:
    """The writer before issue 10: one ``add_message`` of the mcap library per message.

    JSON payloads by ``repr``, CDR payloads by mcap_ros2's encoder from the
    message definitions.
    """
    from mcap.writer import CompressionType, IndexType, Writer
    from mcap_ros2._dynamic import serialize_dynamic

    from pocli.report import emit_mcap as em

    obs = result.observation
    t_ns = result.bound.t_ns
    n = int(t_ns.shape[0])
    idx = np.arange(0, n, every)
    if idx[-1] != n - 1:
        idx = np.append(idx, n - 1)
    with path.open("wb") as fh:
        w = Writer(fh, chunk_size=64 * 1024, compression=CompressionType.ZSTD, index_types=IndexType.CHUNK)
        w.start(profile="", library="pocli")
        sids: dict[str, int] = {}
        encoders: dict[str, Any] = {}

        def channel(topic: str, body: dict[str, Any], unit: str, per_sample: bool = True) -> int:
            name, kind, data, message_encoding = body["title"], "jsonschema", json.dumps(body).encode(), "json"
            if per_sample and encoding == "cdr":
                name, text = em._CDR_SCHEMAS[name]
                kind, data, message_encoding = "ros2msg", text.encode(), "cdr"
                encoders[topic] = serialize_dynamic(name, text)[name]
            if name not in sids:
                sids[name] = w.register_schema(name, kind, data)
            return w.register_channel(
                topic, message_encoding, sids[name], {"pocli_source": result.source, "unit": unit}
            )

        def payloads(topic: str, key: str, values: Any, active: Any = None) -> list[bytes]:
            if encoding == "cdr":
                ros = {k: _ROS_NAMES[k] for k in (key, "active")}
                if active is None:
                    return [encoders[topic]({ros[key]: x}) for x in values]
                return [encoders[topic]({ros[key]: x, "active": a}) for x, a in zip(values, active, strict=True)]

            def number(x: Any) -> str:
                return "[" + ",".join(map(repr, x)) + "]" if isinstance(x, list) else repr(x)

            if active is None:
                return [f'{{"{key}":{number(x)}}}'.encode() for x in values]
            return [
                f'{{"{key}":{number(x)},"active":{"true" if a else "false"}}}'.encode()
                for x, a in zip(values, active, strict=True)
            ]

        streams = []
        for fig in obs.blocks + obs.links:
            role = "link" if fig.kind == "link" else "block"
            e = (obs.block_energy if role == "block" else obs.link_energy)[fig.name]
            act = em._active_mask(fig, obs.clock.t_s)
            topic = f"/pocli/{role}/{fig.name}/energy"
            cid = channel(topic, em._ENERGY_SCHEMA, "J")
            streams.append((cid, payloads(topic, "energy_J", e.tolist(), act.tolist())))
        for key, e in obs.port_energy.items():
            block, _, port = key.partition(".")
            topic = f"/pocli/port/{block}/{port}/energy"
            cid = channel(topic, em._PORT_SCHEMA, "J")
            streams.append((cid, payloads(topic, "energy_J", e.tolist())))
        cid = channel("/pocli/tellegen_residual", em._RESIDUAL_SCHEMA, "J")
        streams.append((cid, payloads("/pocli/tellegen_residual", "residual_J", obs.residual.tolist())))
        for name, f in (pc_forces or {}).items():
            topic = f"/pocli/replay/{name}/pc_force"
            cid = channel(topic, em._PC_SCHEMA, "N")
            streams.append((cid, payloads(topic, "force_N", np.asarray(f, dtype=float).reshape(n, -1).tolist())))
        summary_id = channel("/pocli/summary", em._SUMMARY_SCHEMA, "", per_sample=False)
        findings_id = channel("/pocli/findings", em._FINDING_SCHEMA, "", per_sample=False)
        doc = result.to_dict()
        keys = ("source", "verdict", "blocks", "links", "tellegen_residual_rel")
        events = [(int(t_ns[0]), summary_id, json.dumps({k: doc[k] for k in keys}).encode())]
        for f_doc, finding in zip(doc["findings"], result.findings, strict=True):
            when = int(t_ns[0])
            if finding.start_s is not None:
                at = int(result.bound.t0_ns) + round(finding.start_s * 1e9)
                when = int(t_ns[min(int(np.searchsorted(t_ns, at)), n - 1)])
            events.append((when, findings_id, json.dumps(f_doc).encode()))
        events.sort(key=lambda ev: ev[0])
        j = seq = 0
        for i in idx.tolist():
            when = int(t_ns[i])
            while j < len(events) and events[j][0] <= when:
                w.add_message(events[j][1], events[j][0], events[j][2], events[j][0], seq)
                seq, j = seq + 1, j + 1
            for cid, data in streams:
                w.add_message(cid, when, bytes(data[i]), when, seq)
                seq += 1
        for ev_t, ev_c, ev_d in events[j:]:
            w.add_message(ev_c, ev_t, ev_d, ev_t, seq)
            seq += 1
        w.finish()  # type: ignore[no-untyped-call]
    return path


def _everything(path: Path) -> tuple[list[Any], list[Any], Any]:
    """Every message (topic, times, sequence, payload), the schema/channel metadata and the statistics.

    JSON payloads and schemas are compared decoded (the number formats differ), CDR ones byte for byte.
    """

    def decoded(encoding: str, data: bytes) -> Any:
        return json.loads(data) if encoding in ("json", "jsonschema") else data

    with path.open("rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        msgs = [
            (c.topic, m.log_time, m.publish_time, m.sequence, decoded(c.message_encoding, m.data))
            for _, c, m in reader.iter_messages(log_time_order=False)
        ]
        summary = reader.get_summary()
        assert summary is not None
        meta = [
            (c.id, c.topic, c.message_encoding, c.metadata, s.name, s.encoding, decoded(s.encoding, s.data))
            for c in summary.channels.values()
            for s in [summary.schemas[c.schema_id]]
        ]
        return msgs, meta, summary.statistics


@pytest.mark.parametrize(
    ("encoding", "every", "chunk_size"),
    [(e, every, size) for e in ENCODINGS for every, size in [(1, 4 * 1024 * 1024), (1, 2000), (7, 5000)]],
)
def test_same_messages_as_the_mcap_library_writer(
    result: Any, tmp_path: Path, encoding: str, every: int, chunk_size: int
) -> None:
    from pocli.io import read

    forces = {"series": np.linspace(-1.0, 1.0, result.samples * 3).reshape(-1, 3) ** 3}
    ours = emit_mcap(
        result, tmp_path / "ours.mcap", every=every, pc_forces=forces, chunk_size=chunk_size, encoding=encoding
    )
    ref = _reference_emit(result, tmp_path / "ref.mcap", every=every, pc_forces=forces, encoding=encoding)
    got, got_meta, got_stats = _everything(ours)
    want, want_meta, want_stats = _everything(ref)
    assert len(got) == len(want) >= 7 * (result.samples // every)  # 7 channels a sample
    assert got == want  # message for message: order, channel, log/publish time, sequence, exact values
    assert got_meta == want_meta
    # Counts, first/last times and per-channel counts; chunk_count depends on the chunk size.
    assert replace(got_stats, chunk_count=0) == replace(want_stats, chunk_count=0)
    if chunk_size < 10_000:
        assert got_stats.chunk_count > 10
    # The same file through pocli's own MCAP reader: the same signals, timestamps and values.
    a, b = read(ours), read(ref)
    assert set(a.signals) == set(b.signals)
    for name, sig in b.signals.items():
        assert np.array_equal(a.signals[name].t_ns, sig.t_ns), name
        assert np.array_equal(a.signals[name].values, sig.values, equal_nan=True), name


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=1, max_size=50))
def test_json_numbers_round_trip_exactly(values: list[float]) -> None:
    out = json_numbers(np.array(values))
    assert out.shape == (len(values), NUMBER_WIDTH)
    for row, x in zip(out, values, strict=True):
        got = json.loads(row.tobytes())
        if np.isfinite(x):
            assert got == x and np.signbit(got) == np.signbit(x), (row.tobytes(), x)
        else:
            assert got is None  # JSON has no NaN or infinity


def test_json_numbers_edges() -> None:
    # Powers of ten and their neighbours (log10 one off, rounding carrying to 10^17), the range ends.
    xs = [10.0**k for k in range(-300, 301, 7)] + [1e17, 1e16, 9.999999999999999e16, 0.1, 0.3, 1 / 3, 5e-324]
    xs += [np.nextafter(x, 0.0) for x in xs] + [np.nextafter(x, np.inf) for x in xs] + [0.0, -0.0, -1.5]
    out = json_numbers(np.array(xs))
    got = [json.loads(row.tobytes()) for row in out]
    assert got == xs
    assert out[xs.index(-1.5)].tobytes() == b"-1.5000000000000000e+000"
    assert out[xs.index(0.1)].tobytes() == b" 1.0000000000000001e-001"  # 17 digits, the same float64


def _one_port_run(d: Path) -> Path:
    """A small CSV run with its sidecar: a virtual environment on one port."""
    n = 600
    t = np.arange(n) * 1e-3
    v = 0.2 * np.sin(2 * np.pi * 2 * t)
    x = np.cumsum(v) * 1e-3
    f = np.where(x > 0.005, 800.0 * (x - 0.005), 0.0)
    run = d / "run.csv"
    lines = ["t,v,f_ve"] + [f"{a!r},{b!r},{c!r}" for a, b, c in zip(t.tolist(), v.tolist(), f.tolist(), strict=True)]
    run.write_text("\n".join(lines) + "\n")
    (d / "run.pocli.toml").write_text(
        '[[block]]\nname = "ve"\nkind = "virtual_environment"\n'
        '[[block.port]]\nforce = "f_ve"\nvelocity = "v"\ndirection = "into"\n'
    )
    return run


@pytest.mark.parametrize("encoding", [None, *ENCODINGS])
def test_cli_emit_mcap_encoding(tmp_path: Path, encoding: str | None) -> None:
    from pocli.cli import EMIT_MCAP_ENCODINGS, main

    assert EMIT_MCAP_ENCODINGS == ENCODINGS  # the parser's copy (it imports no numpy)
    run = _one_port_run(tmp_path)
    out = tmp_path / "energy.mcap"
    options = [] if encoding is None else ["--emit-mcap-encoding", encoding]
    assert main(["audit", str(run), "--emit-mcap", str(out), "-q", *options]) == 0
    expected = encoding or "cdr"  # the default
    channels, messages = _read(out, expected)
    assert channels["/pocli/block/ve/energy"][1].message_encoding == expected
    assert len(messages["/pocli/block/ve/energy"]) == 600
    replayed = tmp_path / "replay.mcap"
    args = ["replay", str(run), "--block", "ve", "--variant", "series", "--emit-mcap", str(replayed), "-q", *options]
    assert main(args) == 0
    channels, messages = _read(replayed, expected)
    assert channels["/pocli/replay/series/pc_force"][1].message_encoding == expected
    assert len(messages["/pocli/replay/series/pc_force"]) == 600


def test_cli_rejects_an_unknown_encoding(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from pocli.cli import main

    run = _one_port_run(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(["audit", str(run), "--emit-mcap", str(tmp_path / "o.mcap"), "--emit-mcap-encoding", "xml"])
    assert exc.value.code == 2
    assert "--emit-mcap-encoding: invalid choice: 'xml'" in capsys.readouterr().err
    assert not (tmp_path / "o.mcap").exists()


@settings(max_examples=15, deadline=None)
@given(
    st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=1, max_size=40),
    st.integers(min_value=1, max_value=3),
)
def test_cdr_values_are_the_float64_bits(values: list[float], axes: int) -> None:
    # Any float64 (subnormals, -0.0, NaN payloads, the range ends) through a CDR channel and mcap_ros2's decoder.
    result = _result_once()
    n = result.samples
    forces = np.resize(np.array(values), n * axes).reshape(n, axes)
    with tempfile.TemporaryDirectory() as d:
        out = emit_mcap(result, Path(d) / "f.mcap", pc_forces={"v": forces})
        with out.open("rb") as fh:
            reader = make_reader(fh, validate_crcs=True, decoder_factories=[Ros2DecoderFactory()])
            got = np.array(
                [m.force_n for _, _, _, m in reader.iter_decoded_messages(topics=["/pocli/replay/v/pc_force"])]
            )
    assert got.shape == (n, axes)
    assert np.array_equal(got.view(np.int64), forces.view(np.int64))  # bit for bit


@functools.cache
def _result_once() -> Any:
    return _result()
