"""``pocli audit FILE --emit-mcap out.mcap``: the audit's energies as MCAP channels.

Other viewers (Foxglove, PlotJuggler) can then show pocli's observers beside
the user's own topics. The per-sample channels are ROS 2 messages
(``ros2msg`` schemas, ``cdr`` message encoding; the default) or JSON with a
JSON Schema (``encoding="json"``, ``--emit-mcap-encoding json``); the findings
and the summary are JSON in both. A message's ``log_time`` is the run's own
timestamp of that sample (the audited clock, int64 ns as recorded), so the
channels line up with the input.

Channels (docs/report.md):

- ``/pocli/block/<name>/energy``: ``{"energy_J", "active"}`` (CDR
  ``float64 energy_j, bool active``) per sample: the block's PO E(n) (eq. 4)
  and whether n is inside one of its active intervals;
- ``/pocli/block/<name>/dissipated`` and ``/storage``: ``{"energy_J"}`` (CDR
  ``float64 energy_j``), D(n) and S(n) - S(0) of a block with a storage
  (docs/robots.md; ``active`` above then marks D's intervals);
- ``/pocli/link/<name>/energy``: the same for an implicit link block;
- ``/pocli/port/<block>/<port>/energy``: ``{"energy_J"}``, the port's PO (eq. 3);
- ``/pocli/tellegen_residual``: ``{"residual_J"}`` (eqs. 10-12);
- ``/pocli/findings``: one message per finding (the JSON of docs/schema.md), at
  its ``start_s`` (whole-run findings at the first sample);
- ``/pocli/summary``: one message at the first sample with the verdict and the
  figures of every block and link;
- ``/pocli/replay/<variant>/pc_force``: ``{"force_N": [...]}`` per sample, when
  PC forces of a replay are given (the hook for ``pocli replay --emit-mcap``).

The per-sample messages have fixed-width payloads (a CDR message is its
encapsulation header and the float64/bool fields; a JSON number takes the 24
bytes of :func:`json_numbers`), so their Message records are built in bulk
with numpy, a chunk at a time, and the records of the file (Header, Schema,
Channel, Chunk, DataEnd, the summary's Schema/Channel/Statistics/ChunkIndex
groups, SummaryOffset, Footer; https://mcap.dev/spec) are written here, with
no per-message Python objects. Most chunks are built in the buffer of a chunk
already written (its constant bytes stay), and compressed and CRC'd on worker
threads, one per CPU (zstd and zlib release the GIL; the CRC of a large
file is ISA-L's, :mod:`pocli._crc`). The messages are those
the mcap library's writer writes (tests/report/test_emit_mcap.py compares them
one by one, CDR payloads with mcap_ros2's encoder).
"""

from __future__ import annotations

import json
import os
import struct
import threading
import zlib
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from fractions import Fraction
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from pocli._crc import crc32
from pocli._crc import load as load_crc
from pocli.errors import UsageError
from pocli.outputs import atomic_path

if TYPE_CHECKING:
    from pocli.auditing import AuditResult
    from pocli.observer import Figures

__all__ = ["COMPRESSIONS", "ENCODINGS", "NUMBER_WIDTH", "PROFILE", "emit_mcap", "json_numbers"]

PROFILE = ""  # no ROS profile: the findings and summary are JSON channels whatever the encoding
ENCODINGS = ("cdr", "json")  # of the per-sample channels; the first is the default
COMPRESSIONS = ("zstd", "lz4")  # of the chunks; the first is the default
FloatArray = npt.NDArray[np.float64]
U8Array = npt.NDArray[np.uint8]
_MAGIC = b"\x89MCAP0\r\n"
# MCAP opcodes (https://mcap.dev/spec).
_HEADER, _FOOTER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_CHUNK_INDEX, _STATISTICS, _SUMMARY_OFFSET, _DATA_END = 0x08, 0x0B, 0x0E, 0x0F
# A Message record's fixed part: opcode, record length, channel id, sequence, log_time, publish_time.
_MSG_HEADER = np.dtype([("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("log", "<u8"), ("pub", "<u8")])
# Every number is written in this many bytes: sign or space, 17 significant digits, e, exponent sign, 3 digits.
NUMBER_WIDTH = 24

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


# The ROS 2 message definitions of the per-sample channels with ``encoding="cdr"`` (ROS field names are lower
# case: energy_j is the JSON schema's energy_J), by the title of their JSON schema.
_CDR_SCHEMAS = {
    "pocli.BlockEnergy": (
        "pocli_msgs/msg/BlockEnergy",
        "# Passivity observer E(n) of a block or link (Hannaford & Ryu 2002, eqs. 3-4)\n"
        "float64 energy_j  # E(n), J; > 0 means net energy into the block\n"
        "bool active  # inside one of the block's active intervals\n",
    ),
    "pocli.PortEnergy": (
        "pocli_msgs/msg/PortEnergy",
        "# Passivity observer E(n) of one port (eq. 3)\nfloat64 energy_j  # J\n",
    ),
    "pocli.TellegenResidual": (
        "pocli_msgs/msg/TellegenResidual",
        "# Sum of block and link energies minus the energy through the open ports (eqs. 10-12)\n"
        "float64 residual_j  # J\n",
    ),
    "pocli.PCForce": (
        "pocli_msgs/msg/PCForce",
        "# Force of a passivity controller variant replayed on the run (open loop)\n"
        "float64[] force_n  # N, one per axis\n",
    ),
}


def _active_mask(fig: Figures, t_s: FloatArray) -> npt.NDArray[np.bool_]:
    mask = np.zeros(t_s.shape[0], dtype=bool)
    for iv in fig.active_intervals:
        a = int(np.searchsorted(t_s, iv.start_s, side="left"))
        b = int(np.searchsorted(t_s, iv.end_s, side="right"))
        mask[a:b] = True
    return mask


# Powers of ten as double-doubles (hi + lo, |lo| <= ulp(hi) / 2) and Dekker's split of hi, for 10^k, |k| <= _KMAX.
_KMAX = 300
_SPLIT = 134217729.0  # 2^27 + 1


@cache
def _pow10() -> FloatArray:
    """Rows k + _KMAX: (hi, lo, hi's high half, hi's low half) of 10^k."""
    table = np.empty((2 * _KMAX + 1, 4))
    for i, k in enumerate(range(-_KMAX, _KMAX + 1)):
        exact = Fraction(10) ** k
        table[i, 0] = float(exact)
        table[i, 1] = float(exact - Fraction(table[i, 0]))
    c = _SPLIT * table[:, 0]
    table[:, 2] = c - (c - table[:, 0])
    table[:, 3] = table[:, 0] - table[:, 2]
    return table


def _mantissa(ax: FloatArray, e10: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """round(ax * 10^(16 - e10)) to within half a unit plus ~1e-16 (a double-double product)."""
    p = _pow10()[16 - e10 + _KMAX]
    p_hi, p_lo, p_h, p_l = p[:, 0], p[:, 1], p[:, 2], p[:, 3]
    hi = ax * p_hi
    c = _SPLIT * ax
    a_h = c - (c - ax)
    a_l = ax - a_h
    lo = ((a_h * p_h - hi) + a_h * p_l + a_l * p_h) + a_l * p_l + ax * p_lo  # Dekker: hi + lo = ax * p exactly
    r = np.rint(hi)
    return r.astype(np.int64) + np.rint((hi - r) + lo).astype(np.int64)


def json_numbers(x: npt.ArrayLike, out: U8Array | None = None) -> U8Array:
    """Each float64 as a JSON number of exactly :data:`NUMBER_WIDTH` bytes, ``(n, 24)`` uint8.

    17 significant digits rounded to within half a unit of the last digit read
    back as the same float64 (17 digits are always enough, and half a unit at
    the 17th digit is less than half an ulp), so ``json.loads`` gives back the
    exact value. The form is ``" 1.2345678901234567e-005"`` (a leading space or
    ``-``; JSON allows the space and leading zeros in an exponent). A value
    outside 1e-280..1e280 in magnitude is written as Python's ``repr`` padded
    with spaces, zero as ``0.0000000000000000e+000``, and NaN or an infinity as
    ``null`` (JSON has no such numbers). ``out``, if given, is an ``(n, 24)``
    uint8 array (or view) written in place.
    """
    v = np.ascontiguousarray(x, dtype=np.float64).reshape(-1)
    n = v.shape[0]
    target = out
    ax = np.abs(v)
    ok = (ax >= 1e-280) & (ax <= 1e280)
    safe = np.where(ok, ax, 1.0)
    e10 = np.floor(np.log10(safe)).astype(np.int64)
    r = _mantissa(safe, e10)
    for _ in range(4):  # log10 may be one off near a power of ten, and rounding may carry to 10^17
        low = r < 10**16
        high = r >= 10**17
        bad = np.flatnonzero(low | high)
        if bad.size == 0:
            break
        e10[bad] += high[bad].astype(np.int64) - low[bad].astype(np.int64)
        r[bad] = _mantissa(safe[bad], e10[bad])
    r[~ok] = 0
    e10[~ok] = 0
    # Built in a 26-byte row with a pad byte first, so that the 16 digits after the point are 8 aligned
    # uint16 pairs (bytes 4..19), looked up in a table of "00".."99".
    buf = np.empty((n, NUMBER_WIDTH + 2), dtype=np.uint8)
    lead, rest = np.divmod(r, 10**16)
    mid, tail = np.divmod(rest, 10**8)
    pairs = buf.view("<u2")
    for col, part in ((2, mid.astype(np.int32)), (6, tail.astype(np.int32))):
        pairs[:, col] = _PAIRS[part // 1_000_000]
        pairs[:, col + 1] = _PAIRS[part // 10_000 % 100]
        pairs[:, col + 2] = _PAIRS[part // 100 % 100]
        pairs[:, col + 3] = _PAIRS[part % 100]
    buf[:, 1] = np.where(np.signbit(v), ord("-"), ord(" "))
    buf[:, 2] = lead.astype(np.uint8) + ord("0")
    buf[:, 3] = ord(".")
    buf[:, 20] = ord("e")
    buf[:, 21] = np.where(e10 < 0, ord("-"), ord("+"))
    ae = np.abs(e10).astype(np.int32)
    buf[:, 22] = ae // 100 + ord("0")
    buf[:, 23] = ae // 10 % 10 + ord("0")
    buf[:, 24] = ae % 10 + ord("0")
    out = buf[:, 1 : NUMBER_WIDTH + 1]
    for i in np.flatnonzero(~ok & (v != 0)).tolist():
        f = float(v[i])
        text = repr(f) if np.isfinite(f) else "null"
        out[i] = np.frombuffer(text.ljust(NUMBER_WIDTH).encode(), dtype=np.uint8)
    if target is None:
        return np.ascontiguousarray(out)
    target[...] = out
    return target


_PAIRS = np.frombuffer("".join(f"{i:02d}" for i in range(100)).encode(), dtype="<u2")  # "00".."99" as uint16


_Sel = slice | npt.NDArray[np.intp]  # the kept samples of a chunk: a slice (every sample) or their indices
_Fill = Callable[[_Sel, U8Array], None]


class _Stream:
    """One channel written at every kept sample, with a fixed-width payload.

    ``template`` is the payload with its constant bytes in place; ``columns``
    are ``(offset, dtype, values)`` written as binary numbers straight into the
    row (CDR), ``fills`` are ``(offset, width, fill)`` that write text into
    their byte columns (JSON).
    """

    def __init__(
        self,
        cid: int,
        template: bytes,
        columns: Sequence[tuple[int, str, npt.NDArray[Any]]] = (),
        fills: Sequence[tuple[int, int, _Fill]] = (),
    ) -> None:
        self.cid = cid
        self.template = template
        self.columns = list(columns)
        self.fills = list(fills)
        self.width = len(template)


def _numbers(e: FloatArray) -> _Fill:
    def fill(k: _Sel, out: U8Array) -> None:
        json_numbers(e[k], out)

    return fill


_FLAGS = np.frombuffer(b"falsetrue ", dtype=np.uint8).reshape(2, 5)


def _json_stream(cid: int, key: str, e: FloatArray, active: npt.NDArray[np.bool_] | None) -> _Stream:
    """``{"key": number}`` for an (n,) ``e``, ``{"key": [numbers]}`` for (n, d), with ``"active"`` when given."""
    template = f'{{"{key}":'.encode() + (b"[" if e.ndim == 2 else b"")
    fills: list[tuple[int, int, _Fill]] = []
    for j, col in enumerate([e] if e.ndim == 1 else [e[:, j] for j in range(e.shape[1])]):
        template += b"," if j else b""
        fills.append((len(template), NUMBER_WIDTH, _numbers(col)))
        template += b" " * NUMBER_WIDTH
    template += b"]" if e.ndim == 2 else b""
    if active is not None:
        template += b',"active":'

        def flags(k: _Sel, out: U8Array) -> None:
            out[:] = _FLAGS[active[k].astype(np.intp)]

        fills.append((len(template), 5, flags))
        template += b" " * 5
    return _Stream(cid, template + b"}", fills=fills)


# CDR as ROS 2 writes it (OMG CDR, little endian): a 4-byte encapsulation header (0x0001 = CDR_LE), then the
# fields, each aligned to its size counted from after the header.
_CDR_LE = b"\x00\x01\x00\x00"


def _cdr_stream(cid: int, e: FloatArray, active: npt.NDArray[np.bool_] | None) -> _Stream:
    """``float64 x`` (and ``bool active``) for an (n,) ``e``; ``float64[] x`` (a length, 4 pad bytes) for (n, d)."""
    if e.ndim == 1:
        columns: list[tuple[int, str, npt.NDArray[Any]]] = [(4, "<f8", e)]
        template = _CDR_LE + bytes(8)
    else:
        d = e.shape[1]
        columns = [(12 + 8 * j, "<f8", e[:, j]) for j in range(d)]
        template = _CDR_LE + struct.pack("<I", d) + bytes(4 + 8 * d)
    if active is not None:
        columns.append((len(template), "u1", active.view(np.uint8)))
        template += b"\x00"
    return _Stream(cid, template, columns=columns)


def _string(text: str) -> bytes:
    b = text.encode()
    return struct.pack("<I", len(b)) + b


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def _message(channel: int, seq: int, t: int, data: bytes) -> bytes:
    return _record(_MESSAGE, struct.pack("<HIQQ", channel, seq & 0xFFFFFFFF, t, t) + data)


class _Chunks:
    """Writes Chunk records (zstd or lz4, with the CRC of the uncompressed records) and keeps their index entries.

    Each chunk's CRC and compression run on one of ``workers`` threads (zlib,
    zstd and lz4 release the GIL; ISA-L's CRC, for a large file, is fast
    enough not to need to), so they use the other cores while the caller
    builds the next chunks; at most ``workers`` chunks wait, and records reach
    the file in order.
    """

    def __init__(self, fh: Any, compression: str, level: int, workers: int) -> None:
        self.fh = fh
        self.compression = compression
        self.level = level
        self.index: list[bytes] = []
        self.workers = workers
        self.pool = ThreadPoolExecutor(max_workers=self.workers)
        # A ZstdCompressor is not thread safe: one per worker thread.
        self.local = threading.local()
        self.pending: deque[tuple[Future[tuple[bytes, int]], U8Array, int, int]] = deque()
        self.spare: list[U8Array] = []  # buffers of written chunks, free to build another chunk in

    def _pack(self, records: U8Array) -> tuple[bytes, int]:
        view = memoryview(records)  # type: ignore[arg-type]  # numpy has the buffer protocol, its stubs do not say so
        if self.compression == "lz4":
            import lz4.frame

            return lz4.frame.compress(view), crc32(view)  # the frame format, as MCAP's lz4 chunks are
        zstd = getattr(self.local, "zstd", None)
        if zstd is None:
            import zstandard

            zstd = self.local.zstd = zstandard.ZstdCompressor(level=self.level)
        return zstd.compress(view), crc32(view)

    def write(self, records: U8Array, start: int, end: int) -> None:
        """Queue the chunk of ``records`` (read by a worker, so not to be changed until it is in :attr:`spare`)."""
        while len(self.pending) >= self.workers:
            self._write_oldest()
        self.pending.append((self.pool.submit(self._pack, records), records, start, end))

    def _write_oldest(self) -> None:
        future, records, start, end = self.pending.popleft()
        packed, crc = future.result()
        size = records.nbytes
        self.spare.append(records)
        offset = self.fh.tell()
        body = struct.pack("<QQQI", start, end, size, crc) + _string(self.compression)
        # The record length covers the body, the byte-array length and the compressed records.
        head = struct.pack("<BQ", _CHUNK, len(body) + 8 + len(packed)) + body + struct.pack("<Q", len(packed))
        self.fh.write(head)
        self.fh.write(packed)
        self.index.append(
            _record(
                _CHUNK_INDEX,
                struct.pack("<QQQQ", start, end, offset, len(head) + len(packed))
                + struct.pack("<I", 0)  # no message indexes
                + struct.pack("<Q", 0)
                + _string(self.compression)
                + struct.pack("<QQ", len(packed), size),
            )
        )

    def close(self) -> None:
        try:
            while self.pending:
                self._write_oldest()
        finally:
            self.pool.shutdown(wait=True, cancel_futures=True)


def _cpus() -> int:
    """The CPUs this process may run on (its affinity mask where the OS has one)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return os.cpu_count() or 1


def emit_mcap(
    result: AuditResult,
    path: str | Path,
    *,
    every: int = 1,
    pc_forces: Mapping[str, npt.ArrayLike] | None = None,
    encoding: str = "cdr",
    chunk_size: int = 4 * 1024 * 1024,
    level: int = -1,
    threads: int | None = None,
    compression: str = "zstd",
) -> Path:
    """Write the energies, findings and summary of an audit as channels of an MCAP file.

    The Message records are built in bulk with numpy (every per-sample
    payload has a fixed width) and written in zstd (or lz4) chunks with chunk indexes
    and statistics, as the mcap library's writer does without message indexes.
    The chunks are compressed, and their CRCs computed, on ``threads`` threads
    while this one builds the next.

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
    encoding
        Of the per-sample channels: ``"cdr"`` (ROS 2 messages, ``ros2msg``
        schemas; the default, the cheaper to write) or ``"json"`` (JSON Schema,
        every number in the 24 bytes of :func:`json_numbers`). The findings and
        the summary are JSON in both.
    chunk_size
        MCAP chunk size in bytes (uncompressed, approximately).
    level
        zstd compression level. The default -1 (zstd's fastest strategy
        without entropy-coded literals) compresses about a tenth faster than
        level 1 for a file about 5 % larger (docs/report.md).
    compression
        Of the chunks: ``"zstd"`` (the default) or ``"lz4"`` (about 15 % less
        CPU in all, a file about 1.5 times larger; ``level`` is then unused).
    threads
        Threads that compress the chunks and compute their CRCs while this one
        builds the next (default: the CPUs this process may use, at most 4).
        The file is the same whatever the number.

    Returns
    -------
    Path
        ``path``.
    """
    if every < 1:
        raise UsageError(f"--emit-mcap: every must be >= 1, not {every}")
    if threads is not None and threads < 1:
        raise UsageError(f"--emit-mcap: threads must be >= 1, not {threads}")
    if compression not in COMPRESSIONS:
        raise UsageError(f"--emit-mcap: compression {compression!r} is not one of {', '.join(COMPRESSIONS)}")
    if encoding not in ENCODINGS:
        raise UsageError(f"--emit-mcap-encoding: {encoding!r} is not one of {', '.join(ENCODINGS)}")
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

    schemas: dict[str, int] = {}
    setup: list[bytes] = []  # Schema and Channel records, at the start of the first chunk and in the summary
    schema_records: list[bytes] = []
    channel_records: list[bytes] = []

    def schema(body: dict[str, Any], cdr: bool) -> int:
        name, kind = str(body["title"]), "jsonschema"
        data = b""
        if cdr:
            name, text = _CDR_SCHEMAS[name]
            kind, data = "ros2msg", text.encode()
        if name not in schemas:
            schemas[name] = len(schemas) + 1
            data = data or json.dumps(body).encode()
            rec = _record(
                _SCHEMA,
                struct.pack("<H", schemas[name]) + _string(name) + _string(kind) + struct.pack("<I", len(data)) + data,
            )
            schema_records.append(rec)
            setup.append(rec)
        return schemas[name]

    def channel(topic: str, body: dict[str, Any], unit: str, per_sample: bool = True) -> int:
        cdr = per_sample and encoding == "cdr"
        sid = schema(body, cdr)
        cid = len(channel_records) + 1
        meta = b"".join(_string(k) + _string(v) for k, v in (("pocli_source", result.source), ("unit", unit)))
        rec = _record(
            _CHANNEL,
            struct.pack("<HH", cid, sid)
            + _string(topic)
            + _string("cdr" if cdr else "json")
            + struct.pack("<I", len(meta))
            + meta,
        )
        channel_records.append(rec)
        setup.append(rec)
        return cid

    def stream(cid: int, key: str, e: FloatArray, active: npt.NDArray[np.bool_] | None) -> _Stream:
        if encoding == "cdr":
            return _cdr_stream(cid, e, active)
        return _json_stream(cid, key, e, active)

    # The channels written at every kept sample, in the order of the mcap library's writer before.
    streams: list[_Stream] = []
    for fig in obs.blocks + obs.links:
        role = "link" if fig.kind == "link" else "block"
        e = obs.block_energy.get(fig.name) if role == "block" else obs.link_energy.get(fig.name)
        if e is None:
            continue
        cid = channel(f"/pocli/{role}/{fig.name}/energy", _ENERGY_SCHEMA, "J")
        streams.append(stream(cid, "energy_J", e, _active_mask(fig, t_s)))
        if role == "block" and fig.name in obs.block_dissipated:  # a block with a storage (docs/robots.md)
            cid = channel(f"/pocli/block/{fig.name}/dissipated", _PORT_SCHEMA, "J")
            streams.append(stream(cid, "energy_J", obs.block_dissipated[fig.name], None))
            cid = channel(f"/pocli/block/{fig.name}/storage", _PORT_SCHEMA, "J")
            streams.append(stream(cid, "energy_J", obs.block_storage[fig.name], None))
    for key, e in obs.port_energy.items():
        block, _, port = key.partition(".")
        cid = channel(f"/pocli/port/{block}/{port}/energy", _PORT_SCHEMA, "J")
        streams.append(stream(cid, "energy_J", e, None))
    cid = channel("/pocli/tellegen_residual", _RESIDUAL_SCHEMA, "J")
    streams.append(stream(cid, "residual_J", obs.residual, None))
    for name, f in forces.items():
        cid = channel(f"/pocli/replay/{name}/pc_force", _PC_SCHEMA, "N")
        streams.append(stream(cid, "force_N", f, None))

    summary_id = channel("/pocli/summary", _SUMMARY_SCHEMA, "", per_sample=False)
    findings_id = channel("/pocli/findings", _FINDING_SCHEMA, "", per_sample=False)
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

    # Message order: at each kept sample, the events at or before it, then one message per stream; the
    # sequence numbers count every message. Event j goes before kept row before[j].
    kept_t = t_ns[idx].astype(np.int64)
    n_rows, n_streams = int(idx.size), len(streams)
    before = np.searchsorted(kept_t, np.array([ev[0] for ev in events], dtype=np.int64), side="left")
    counts = {st.cid: n_rows for st in streams}
    for _, ev_c, _ in events:
        counts[ev_c] = counts.get(ev_c, 0) + 1

    # One row: the Message records of every stream at one kept sample. The template holds the constant
    # bytes (opcode, record length, channel id, the JSON around the numbers); the row dtype names the rest.
    template = b""
    fields: dict[str, tuple[np.dtype[Any], int]] = {}
    payload_at: list[int] = []
    for c, st in enumerate(streams):
        at = len(template)
        fields[f"seq{c}"] = (np.dtype("<u4"), at + 11)
        fields[f"log{c}"] = (np.dtype("<u8"), at + 15)
        fields[f"pub{c}"] = (np.dtype("<u8"), at + 23)
        for i, (off, dt, _) in enumerate(st.columns):
            fields[f"col{c}_{i}"] = (np.dtype(dt), at + _MSG_HEADER.itemsize + off)
        template += struct.pack("<BQHIQQ", _MESSAGE, 22 + st.width, st.cid, 0, 0, 0) + st.template
        payload_at.append(at + _MSG_HEADER.itemsize)
    row_bytes = len(template)
    row_dtype = np.dtype(
        {
            "names": list(fields),
            "formats": [f[0] for f in fields.values()],
            "offsets": [f[1] for f in fields.values()],
            "itemsize": max(row_bytes, 1),
        }
    )
    row_template = np.frombuffer(template, dtype=np.uint8)
    rows_per_chunk = max(1, chunk_size // max(row_bytes, 1))

    def rows_records(a: int, b: int, mat: U8Array, fresh: bool = True) -> None:
        """Write the Message records of kept rows a..b into ``mat`` (m, row_bytes): one record per stream and row.

        ``fresh=False``: ``mat`` holds rows written before (its constant bytes are those of the template).
        """
        k: _Sel = slice(a, b) if every == 1 else idx[a:b]
        m = b - a
        g = np.arange(a, b, dtype=np.int64)
        seq = (g * n_streams + np.searchsorted(before, g, side="right")).astype(np.uint32)  # wraps at 2^32
        log = kept_t[a:b].astype(np.uint64)
        if fresh:
            mat[:] = row_template
        rows = mat.view(row_dtype).reshape(m)
        for c, st in enumerate(streams):
            np.add(seq, np.uint32(c), out=rows[f"seq{c}"])
            rows[f"log{c}"] = log
            rows[f"pub{c}"] = log
            for i, (_, _, values) in enumerate(st.columns):
                rows[f"col{c}_{i}"] = values[k]
            for off, w, fill in st.fills:
                fill(k, mat[:, payload_at[c] + off : payload_at[c] + off + w])

    # A temporary file renamed over ``path`` once the summary is written (pocli.outputs).
    with atomic_path(p, what="--emit-mcap") as tmp, tmp.open("wb") as fh:
        fh.write(_MAGIC)
        fh.write(_record(_HEADER, _string(PROFILE) + _string("pocli")))
        load_crc(n_rows * row_bytes)  # ISA-L's CRC for a large file (pocli._crc)
        chunks = _Chunks(fh, compression, level, threads or min(4, _cpus()))
        try:
            j = 0
            starts = list(range(0, n_rows, rows_per_chunk)) or [0]
            for ci, a in enumerate(starts):
                b = min(a + rows_per_chunk, n_rows)
                last = ci == len(starts) - 1
                # The chunk's records: bytes as they are, (a, b) the Message records of kept rows a..b.
                pieces: list[bytes | tuple[int, int]] = [b"".join(setup)] if ci == 0 else []
                times: list[int] = []  # log_time of the chunk's first and last messages (they are in time order)
                cut = a
                while j < len(events) and (before[j] < b or last):
                    r = int(before[j])
                    if r > cut:
                        pieces.append((cut, r))
                        times += [int(kept_t[cut]), int(kept_t[r - 1])]
                        cut = r
                    ev_t, ev_c, ev_d = events[j]
                    pieces.append(_message(ev_c, r * n_streams + j, ev_t, ev_d))
                    times.append(ev_t)
                    j += 1
                if b > cut:
                    pieces.append((cut, b))
                    times += [int(kept_t[cut]), int(kept_t[b - 1])]
                sizes = [len(x) if isinstance(x, bytes) else (x[1] - x[0]) * row_bytes for x in pieces]
                if pieces == [(a, a + rows_per_chunk)]:
                    # A chunk of whole rows only (most of them): built in the buffer of a chunk already
                    # written, whose constant bytes are those of the row template already.
                    chunks.spare = [x for x in chunks.spare if x.nbytes == sizes[0]]
                    buf = chunks.spare.pop() if chunks.spare else np.tile(row_template, rows_per_chunk)
                    rows_records(a, a + rows_per_chunk, buf.reshape(-1, row_bytes), fresh=False)
                    chunks.write(buf, times[0], times[-1])
                    continue
                buf = np.empty(sum(sizes), dtype=np.uint8)
                at = 0
                for x, size in zip(pieces, sizes, strict=True):
                    if isinstance(x, bytes):
                        buf[at : at + size] = np.frombuffer(x, dtype=np.uint8)
                    else:
                        rows_records(x[0], x[1], buf[at : at + size].reshape(-1, row_bytes))
                    at += size
                chunks.write(buf, times[0], times[-1])
        finally:
            chunks.close()
        fh.write(_record(_DATA_END, struct.pack("<I", 0)))

        summary_start = fh.tell()
        groups: list[tuple[int, bytes]] = [
            (_SCHEMA, b"".join(schema_records)),
            (_CHANNEL, b"".join(channel_records)),
        ]
        all_t = [int(kept_t[0]), int(kept_t[-1])] if n_rows else []
        all_t += [ev[0] for ev in events]
        stats = struct.pack(
            "<QHIIIIQQ",
            sum(counts.values()),
            len(schemas),
            len(channel_records),
            0,
            0,
            len(chunks.index),
            min(all_t),
            max(all_t),
        )
        per_channel = b"".join(struct.pack("<HQ", c, counts[c]) for c in sorted(counts))
        stats += struct.pack("<I", len(per_channel)) + per_channel
        groups.append((_STATISTICS, _record(_STATISTICS, stats)))
        groups.append((_CHUNK_INDEX, b"".join(chunks.index)))
        section = b""
        offsets = b""
        for op, data in groups:
            offsets += _record(_SUMMARY_OFFSET, struct.pack("<BQQ", op, summary_start + len(section), len(data)))
            section += data
        summary_offset_start = summary_start + len(section)
        section += offsets
        footer_head = struct.pack("<BQQQ", _FOOTER, 20, summary_start, summary_offset_start)
        crc = zlib.crc32(footer_head, zlib.crc32(section))
        fh.write(section)
        fh.write(footer_head + struct.pack("<I", crc))
        fh.write(_MAGIC)
    return p
