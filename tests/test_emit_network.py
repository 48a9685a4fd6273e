"""`pocli inspect --emit-network`: every string from the log is escaped, never pasted, into the TOML."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pocli.cli import main
from pocli.inspect import CandidatePort, InspectResult
from pocli.io.writers import twist_series, wrench_series, write_mcap
from pocli.network import Network

T0 = 1_700_000_000_000_000_000
WRENCH = '/ve"\n[[block]]\nname = "x" # ]/wrench'  # a quote, a newline, ], a [[block]] header and a #
TWIST = '/dev]#"[x]/twist'


def _weird_log(tmp_path: Path) -> Path:
    n = 200
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000
    rng = np.random.default_rng(7)
    return write_mcap(
        tmp_path / "weird.mcap",
        [
            wrench_series(WRENCH, t, rng.normal(size=(n, 3)), frame_id="tool"),
            twist_series(TWIST, t, rng.normal(size=(n, 3)), frame_id="tool"),
        ],
    )


def test_topic_names_round_trip_through_the_emitted_network(tmp_path: Path) -> None:
    log = _weird_log(tmp_path)
    out = tmp_path / "net.toml"
    assert main(["inspect", str(log), "--emit-network", str(out)]) == 0
    text = out.read_text(encoding="utf-8")
    data = tomllib.loads(text)
    assert set(data) == {"block"}
    assert [set(b) for b in data["block"]] == [{"name", "kind", "port"}] * 2  # no injected table or key
    ports = [p for b in data["block"] for p in b["port"]]
    assert [(p["force"], p["velocity"]) for p in ports] == [
        (f"{WRENCH}.wrench.force", f"{TWIST}.twist.linear"),
        (f"{WRENCH}.wrench.torque", f"{TWIST}.twist.angular"),
    ]
    direction_lines = [line for line in text.splitlines() if line.startswith("direction")]
    assert direction_lines == ['direction = "into"   # CHECK'] * 2
    # the file is a network pocli loads and audits the same log with
    net = Network.from_toml(out)
    assert [p.force for p in net.ports] == [(f"{WRENCH}.wrench.force",), (f"{WRENCH}.wrench.torque",)]
    assert main(["audit", str(log), "--network", str(out), "-q"]) == 0


_TEXT = st.text(st.characters(exclude_categories=("Cs",)), min_size=1, max_size=30)


@settings(max_examples=300, deadline=None)
@given(
    source=_TEXT,
    pairs=st.lists(st.tuples(st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,8}", fullmatch=True), _TEXT, _TEXT), max_size=4),
)
def test_any_names_round_trip_and_add_no_tables(source: str, pairs: list[tuple[str, str, str]]) -> None:
    ports = [CandidatePort(name, force, velocity, 1, "test") for name, force, velocity in pairs]
    snippet = InspectResult(f"/logs/{source}.mcap", "mcap", 1.0, [], ports).network_snippet()
    data = tomllib.loads(snippet)
    assert set(data) == ({"block"} if ports else set())
    blocks = data.get("block", [])
    assert len(blocks) == len(ports)
    for block, port in zip(blocks, ports, strict=True):
        assert block == {
            "name": port.name,
            "kind": "device",
            "port": [{"name": port.name, "force": port.force, "velocity": port.velocity, "direction": "into"}],
        }
    assert snippet.count('direction = "into"   # CHECK') == len(ports)
