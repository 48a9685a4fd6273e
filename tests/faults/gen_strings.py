"""Hostile strings: topic names and CSV headers with quotes, newlines, ``]``, ``[[``, HTML/script, huge names.

- ``inspect --emit-network`` must write TOML that parses to exactly the candidate
  ports it found (a topic name must not inject a table);
- ``audit --html`` must escape every name (no raw ``<script>`` in the report);
- a network naming hostile signals (escaped by a TOML writer) audits like the
  clean run.
"""

from __future__ import annotations

import functools
import json
import tempfile
import tomllib
from pathlib import Path
from typing import Any

from . import base
from .cases import Case
from .common import FAST

KLASS = "strings"
SCRIPT = "<script>alert(1)</script>"

HOSTILE = {
    "quote-newline-table": '/a"b\n[[block]]\nname = "evil"\n#',
    "brackets": "/x]]\n[[y",
    "script": "/" + SCRIPT,
    "backslash-unicode": "/t\\u0022\u202e\u00fc=#",
    "huge": "/" + "w" * 100_000,
}


def toml_string(s: str) -> str:
    """A TOML basic string (JSON escapes are valid TOML escapes)."""
    return json.dumps(s, ensure_ascii=False)


@functools.cache
def hostile_mcap(tag: str) -> bytes:
    """The clean run with its topics renamed: ``/v`` -> NAME + "/v", ``/fa``, ``/fb`` alike."""
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    prefix = HOSTILE[tag]
    store = get_typestore(Stores.ROS2_HUMBLE)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.mcap"
        with path.open("wb") as fh:
            writer = Writer(fh, chunk_size=4096)
            schemas = {}
            for typename in sorted(set(base.TYPES.values())):
                text, _ = store.generate_msgdef(typename, ros_version=2)
                schemas[typename] = writer.register_msgdef(typename, text)
            for t, topic, msg in base._messages():
                writer.write_message(prefix + topic, schemas[base.TYPES[topic]], msg, log_time=t, publish_time=t)
            writer.finish()
        return path.read_bytes()


def check_emitted(workdir: Path, doc: Any) -> str | None:
    """The emitted network parses and holds exactly the candidate ports of the JSON."""
    net = workdir / "out" / "net.toml"
    if not net.is_file():
        return "no out/net.toml written"
    try:
        data = tomllib.loads(net.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as err:
        return f"the emitted network does not parse: {err}"
    if set(data) - {"block", "connection"}:
        return f"the emitted network has tables no candidate port made: {sorted(set(data) - {'block', 'connection'})}"
    wanted = sorted((p["force"], p["velocity"]) for p in doc.get("candidate_ports", []))
    got = sorted((p.get("force"), p.get("velocity")) for b in data.get("block", []) for p in b.get("port", []))
    if wanted != got:
        return f"the emitted ports {got[:3]} are not the candidate ports {wanted[:3]}"
    if any(b.get("name") == "evil" for b in data.get("block", [])):
        return "a topic name injected a block"
    return None


def check_html(workdir: Path, doc: Any) -> str | None:
    html = workdir / "out" / "report.html"
    if not html.is_file():
        return "no out/report.html written"
    if SCRIPT.encode() in html.read_bytes():
        return "the HTML report holds a raw <script> from a signal name"
    return None


def cases() -> list[Case]:
    out: list[Case] = []
    for k, tag in enumerate(HOSTILE):
        data = hostile_mcap(tag)
        p = HOSTILE[tag]
        net = base.network_toml("@fa", "@fb", "@v").replace('"@fa"', toml_string(p + "/fa.wrench.force.x"))
        net = net.replace('"@fb"', toml_string(p + "/fb.wrench.force.x")).replace(
            '"@v"', toml_string(p + "/v.twist.linear.x")
        )
        files: dict[str, Any] = {"run.mcap": data, "run.mcap.pocli.toml": net.encode()}
        out.append(
            Case(
                f"strings-emit-network-{tag}",
                KLASS,
                5000 + k,
                {"run.mcap": data},
                ("inspect", "run.mcap", "--json", "out/result.json", "--emit-network", "out/net.toml"),
                "any",
                check=check_emitted,
                tags=FAST if tag == "quote-newline-table" else frozenset(),
            )
        )
        out.append(
            Case(
                f"strings-audit-html-{tag}",
                KLASS,
                5000 + k,
                files,
                ("audit", "run.mcap", "--json", "out/result.json", "--html", "out/report.html", "-q"),
                "same",
                reference="audit-mcap",
                check=check_html,
                tags=FAST if tag == "script" else frozenset(),
                timeout_s=60,
            )
        )
    # CSV headers: hostile column names, quoted as CSV requires
    a = base.arrays()
    for k, name in enumerate((SCRIPT, 'f "a", b\n[[c]]', "x" * 100_000)):
        quoted = '"' + name.replace('"', '""') + '"'
        ts = (a["t_ns"] - base.T0_NS) / 1e9
        rows = [f"t,v,{quoted},fb"] + [
            f"{ts[i]:.3f},{a['v'][i]:.17g},{a['fa'][i]:.17g},{a['fb'][i]:.17g}" for i in range(base.N)
        ]
        net = base.network_toml("@fa", "fb", "v").replace('"@fa"', toml_string(name))
        files = {"run.csv": ("\n".join(rows) + "\n").encode(), "run.pocli.toml": net.encode()}
        out.append(
            Case(
                f"strings-csv-header-{k}",
                KLASS,
                5100 + k,
                files,
                ("audit", "run.csv", "--json", "out/result.json", "--html", "out/report.html", "-q"),
                "same",
                reference="audit-csv",
                check=check_html,
                timeout_s=60,
            )
        )
    return out
