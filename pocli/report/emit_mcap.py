"""``pocli audit FILE --emit-mcap out.mcap``: the audit's energies as MCAP channels.

Other viewers (Foxglove, PlotJuggler) can then show pocli's observers beside
the user's own topics. Every message is JSON with a JSON Schema
(``jsonschema`` schema encoding, ``json`` message encoding), and its
``log_time`` is the run's own timestamp of that sample (the audited clock,
int64 ns as recorded), so the channels line up with the input.

Channels (docs/report.md):

- ``/pocli/block/<name>/energy``: ``{"energy_J", "active"}`` per sample: the
  block's PO E(n) (eq. 4) and whether n is inside one of its active intervals;
- ``/pocli/link/<name>/energy``: the same for an implicit link block;
- ``/pocli/port/<block>/<port>/energy``: ``{"energy_J"}``, the port's PO (eq. 3);
- ``/pocli/tellegen_residual``: ``{"residual_J"}`` (eqs. 10-12);
- ``/pocli/findings``: one message per finding (the JSON of docs/schema.md), at
  its ``start_s`` (whole-run findings at the first sample);
- ``/pocli/summary``: one message at the first sample with the verdict and the
  figures of every block and link;
- ``/pocli/replay/<variant>/pc_force``: ``{"force_N": [...]}`` per sample, when
  PC forces of a replay are given (the hook for ``pocli replay --emit-mcap``).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from pocli.errors import UsageError
from pocli.outputs import atomic_path

if TYPE_CHECKING:
    from pocli.auditing import AuditResult
    from pocli.observer import Figures

__all__ = ["PROFILE", "emit_mcap"]

PROFILE = ""  # no ROS profile: plain JSON channels
FloatArray = npt.NDArray[np.float64]
# Samples whose payloads are formatted at a time.
_BLOCK = 65_536

_ENERGY_SCHEMA = {
    "title": "pocli.BlockEnergy",
    "description": "Passivity observer E(n) of a block or link (Hannaford & Ryu 2002, eqs. 3-4)",
    "type": "object",
    "properties": {
        "energy_J": {"type": "number", "description": "E(n), J; > 0 means net energy into the block"},
        "active": {"type": "boolean", "description": "inside one of the block's active intervals"},
    },
    "required": ["energy_J", "active"],
}
_PORT_SCHEMA = {
    "title": "pocli.PortEnergy",
    "description": "Passivity observer E(n) of one port (eq. 3)",
    "type": "object",
    "properties": {"energy_J": {"type": "number"}},
    "required": ["energy_J"],
}
_RESIDUAL_SCHEMA = {
    "title": "pocli.TellegenResidual",
    "description": "sum of block and link energies minus the energy through the open ports (eqs. 10-12)",
    "type": "object",
    "properties": {"residual_J": {"type": "number"}},
    "required": ["residual_J"],
}
_FINDING_SCHEMA = {
    "title": "pocli.Finding",
    "description": "a finding of pocli audit (docs/schema.md)",
    "type": "object",
    "properties": {
        "code": {"type": "string"},
        "block": {"type": "string"},
        "severity": {"type": "string", "enum": ["high", "warning", "info"]},
        "message": {"type": "string"},
        "evidence": {"type": "object"},
        "start_s": {"type": ["number", "null"]},
        "end_s": {"type": ["number", "null"]},
    },
    "required": ["code", "block", "severity", "message"],
}
_SUMMARY_SCHEMA = {
    "title": "pocli.AuditSummary",
    "type": "object",
    "properties": {
        "source": {"type": "string"},
        "verdict": {"type": "string"},
        "blocks": {"type": "array"},
        "links": {"type": "array"},
        "tellegen_residual_rel": {"type": "number"},
    },
    "required": ["source", "verdict", "blocks"],
}
_PC_SCHEMA = {
    "title": "pocli.PCForce",
    "description": "force of a passivity controller variant replayed on the run (open loop)",
    "type": "object",
    "properties": {"force_N": {"type": "array", "items": {"type": "number"}}},
    "required": ["force_N"],
}


def _active_mask(fig: Figures, t_s: FloatArray) -> npt.NDArray[np.bool_]:
    mask = np.zeros(t_s.shape[0], dtype=bool)
    for iv in fig.active_intervals:
        a = int(np.searchsorted(t_s, iv.start_s, side="left"))
        b = int(np.searchsorted(t_s, iv.end_s, side="right"))
        mask[a:b] = True
    return mask


def emit_mcap(
    result: AuditResult,
    path: str | Path,
    *,
    every: int = 1,
    pc_forces: Mapping[str, npt.ArrayLike] | None = None,
    chunk_size: int = 4 * 1024 * 1024,
) -> Path:
    """Write the energies, findings and summary of an audit as JSON channels of an MCAP file.

    Parameters
    ----------
    result
        The audit.
    path
        The MCAP file to write (overwritten).
    every
        Write every ``every``-th sample of the energy channels (1: all; the
        first and last samples are always written). ``log_time`` stays the
        run's own timestamp of each sample written.
    pc_forces
        Optional ``{variant name: (n,) or (n, d) PC force}`` on the audited
        clock (from a replay), written as ``/pocli/replay/<variant>/pc_force``.
    chunk_size
        MCAP chunk size in bytes.

    Returns
    -------
    Path
        ``path``.
    """
    from mcap.writer import CompressionType, IndexType, Writer

    if every < 1:
        raise UsageError(f"--emit-mcap: every must be >= 1, not {every}")
    p = Path(path)
    obs = result.observation
    t_ns = result.bound.t_ns
    n = int(t_ns.shape[0])
    idx = np.arange(0, n, every)
    if idx.size and idx[-1] != n - 1:
        idx = np.append(idx, n - 1)
    t_s = obs.clock.t_s
    forces: dict[str, FloatArray] = {}
    for name, f in (pc_forces or {}).items():
        arr = np.asarray(f, dtype=np.float64)
        if arr.shape[0] != n:
            raise UsageError(f"--emit-mcap: the PC force of variant {name!r} has {arr.shape[0]} samples, the run {n}")
        forces[name] = arr.reshape(n, -1)
    # A temporary file renamed over ``path`` once the summary is written (pocli.outputs).
    with atomic_path(p, what="--emit-mcap") as tmp, tmp.open("wb") as fh:
        # Chunk indexes but no per-message indexes: a quarter of the file size, still seekable by chunk.
        writer = Writer(
            fh,
            chunk_size=chunk_size,
            compression=CompressionType.ZSTD,
            index_types=IndexType.ATTACHMENT | IndexType.CHUNK | IndexType.METADATA,
        )
        writer.start(profile=PROFILE, library="pocli")
        schema_ids: dict[str, int] = {}

        def schema(body: dict[str, Any]) -> int:
            name = str(body["title"])
            if name not in schema_ids:
                schema_ids[name] = writer.register_schema(name, "jsonschema", json.dumps(body).encode())
            return schema_ids[name]

        def channel(topic: str, body: dict[str, Any], unit: str) -> int:
            meta = {"pocli_source": result.source, "unit": unit}
            return writer.register_channel(topic, "json", schema(body), meta)

        # (channel id, payloads of the kept samples idx[a:b]) for the channels written at every kept sample;
        # payloads are made a block at a time so a long run does not hold them all in memory.
        streams: list[tuple[int, Callable[[npt.NDArray[np.intp]], list[bytes]]]] = []

        def energy_stream(
            e: FloatArray, active: npt.NDArray[np.bool_]
        ) -> Callable[[npt.NDArray[np.intp]], list[bytes]]:
            def make(k: npt.NDArray[np.intp]) -> list[bytes]:
                flags = ["true" if a else "false" for a in active[k].tolist()]
                return [
                    f'{{"energy_J":{x!r},"active":{a}}}'.encode() for x, a in zip(e[k].tolist(), flags, strict=True)
                ]

            return make

        def scalar_stream(e: FloatArray, key: str) -> Callable[[npt.NDArray[np.intp]], list[bytes]]:
            def make(k: npt.NDArray[np.intp]) -> list[bytes]:
                return [f'{{"{key}":{x!r}}}'.encode() for x in e[k].tolist()]

            return make

        def vector_stream(f: FloatArray) -> Callable[[npt.NDArray[np.intp]], list[bytes]]:
            def make(k: npt.NDArray[np.intp]) -> list[bytes]:
                return [('{"force_N":[' + ",".join(map(repr, row)) + "]}").encode() for row in f[k].tolist()]

            return make

        for fig in obs.blocks + obs.links:
            role = "link" if fig.kind == "link" else "block"
            e = obs.block_energy.get(fig.name) if role == "block" else obs.link_energy.get(fig.name)
            if e is None:
                continue
            cid = channel(f"/pocli/{role}/{fig.name}/energy", _ENERGY_SCHEMA, "J")
            streams.append((cid, energy_stream(e, _active_mask(fig, t_s))))
        for key, e in obs.port_energy.items():
            block, _, port = key.partition(".")
            cid = channel(f"/pocli/port/{block}/{port}/energy", _PORT_SCHEMA, "J")
            streams.append((cid, scalar_stream(e, "energy_J")))
        cid = channel("/pocli/tellegen_residual", _RESIDUAL_SCHEMA, "J")
        streams.append((cid, scalar_stream(obs.residual, "residual_J")))
        for name, f in forces.items():
            cid = channel(f"/pocli/replay/{name}/pc_force", _PC_SCHEMA, "N")
            streams.append((cid, vector_stream(f)))

        summary_id = channel("/pocli/summary", _SUMMARY_SCHEMA, "")
        findings_id = channel("/pocli/findings", _FINDING_SCHEMA, "")
        doc = result.to_dict()
        summary = {
            "source": doc["source"],
            "verdict": doc["verdict"],
            "blocks": doc["blocks"],
            "links": doc["links"],
            "tellegen_residual_rel": doc["tellegen_residual_rel"],
        }
        first = int(t_ns[0]) if n else 0
        t0 = int(result.bound.t0_ns)
        events: list[tuple[int, int, bytes]] = [(first, summary_id, json.dumps(summary, allow_nan=False).encode())]
        for f_doc, finding in zip(doc["findings"], result.findings, strict=True):
            if finding.start_s is not None and n:
                at = t0 + round(finding.start_s * 1e9)
                k = min(int(np.searchsorted(t_ns, at, side="left")), n - 1)
                when = int(t_ns[k])
            else:
                when = first
            events.append((when, findings_id, json.dumps(f_doc, allow_nan=False).encode()))
        events.sort(key=lambda ev: ev[0])
        j = 0
        seq = 0
        for start in range(0, idx.size, _BLOCK):
            rows = idx[start : start + _BLOCK]
            payloads = [(cid, make(rows)) for cid, make in streams]
            for i, when in enumerate(t_ns[rows].tolist()):
                while j < len(events) and events[j][0] <= when:
                    ev_t, ev_c, ev_d = events[j]
                    writer.add_message(ev_c, ev_t, ev_d, ev_t, seq & 0xFFFFFFFF)
                    seq += 1
                    j += 1
                for cid, payload in payloads:
                    writer.add_message(cid, when, payload[i], when, seq & 0xFFFFFFFF)
                    seq += 1
        for ev_t, ev_c, ev_d in events[j:]:
            writer.add_message(ev_c, ev_t, ev_d, ev_t, seq & 0xFFFFFFFF)
            seq += 1
        writer.finish()  # type: ignore[no-untyped-call]
    return p
