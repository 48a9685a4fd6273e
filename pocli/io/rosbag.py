"""ROS 1 bags and ROS 2 bags, read through rosbags.

- ROS 1 ``.bag`` (format 2.0, uncompressed, bz2 or lz4 chunks):
  ``rosbags.rosbag1.Reader`` yields the raw messages of the wanted
  connections; message definitions come from the connection records.
- ROS 2 bag directories (``metadata.yaml`` with SQLite3 ``.db3`` or MCAP
  storage files), or a ``.db3`` file inside one: SQLite3 storage goes through
  ``rosbags.rosbag2.Reader``; MCAP storage files are read by
  :mod:`pocli.io.mcap` one by one and joined (faster, and robust to schemas
  rosbags cannot parse, such as service events).

Types come from the definitions stored in the bag; a bag without them falls
back to rosbags' standard typestore (ROS 1 Noetic, ROS 2 Humble) with a
``definition_missing`` issue. Decoding is :mod:`pocli.io.cdr`.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from pocli.errors import RecordingError
from pocli.io import ReadOptions
from pocli.io.cdr import RawMessages, TopicData, build_recording, error_text, select_topics
from pocli.io.mcap import _rows, _untyped
from pocli.io.msgpath import split_topic
from pocli.recording import DataIssue, Recording

__all__ = ["read_rosbag1", "read_rosbag2"]


def _types(msgtype: str, msgdef: str, ros1: bool, where: str) -> tuple[dict[str, Any], Any, list[DataIssue]]:
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    try:
        if not msgdef.strip():
            raise ValueError("no definition stored")
        if msgdef.lstrip().startswith(("module ", "=")) and "IDL" in msgdef[:200]:
            sep = "=" * 80 + "\n"
            typs: dict[str, Any] = {}
            for part in msgdef.split(sep)[1:]:
                typs.update(get_types_from_idl(part.split("\n", 1)[1]))
        else:
            typs = dict(get_types_from_msg(msgdef, msgtype))
        store.register(typs)
        if msgtype not in store.fielddefs:
            raise ValueError(f"the definition does not define {msgtype}")
        return dict(store.fielddefs), store, []
    except Exception as err:
        default = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        if msgtype in default.fielddefs:
            issue = DataIssue(
                "definition_missing",
                f"{where!r}: the definition of {msgtype} is missing or unreadable in the bag "
                f"({error_text(err)}); pocli used the standard {'ROS 1 Noetic' if ros1 else 'ROS 2 Humble'} one",
            )
            return dict(default.fielddefs), default, [issue]
        raise RecordingError(
            f"{where!r}: the message definition of {msgtype} is missing or unreadable ({error_text(err)}); "
            "re-record the bag with its message definitions"
        ) from err


def _wanted_topic(topic: str, wanted: tuple[str, ...] | None) -> bool:
    return wanted is None or any(split_topic(p, [topic]) is not None for p in wanted)


def _collect(reader: Any, conns: list[Any], where: str) -> dict[int, RawMessages]:
    out = {c.id: RawMessages() for c in conns}
    if not conns:
        return out
    for conn, timestamp, raw in reader.messages(connections=conns):
        got = out[conn.id]
        got.logs.append(timestamp)
        got.raws.append(raw)
    return out


class _Def(NamedTuple):
    data: str


class _Conn(NamedTuple):
    id: int
    topic: str
    msgtype: str
    msgdef: _Def
    msgcount: int
    ext: Any = None


class _UnsupportedError(Exception):
    """The fast ROS 1 parser does not handle this bag; rosbags will."""


def _fields(buf: Any, pos: int, end: int) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    while pos < end:
        (n,) = struct.unpack_from("<I", buf, pos)
        item = bytes(buf[pos + 4 : pos + 4 + n])
        key, _, value = item.partition(b"=")
        out[key.decode("latin-1")] = value
        pos += 4 + n
    return out


def _record(buf: Any, pos: int) -> tuple[dict[str, bytes], int, int, int]:
    """(header fields, data start, data length, next record) of the record at ``pos``."""
    (hl,) = struct.unpack_from("<I", buf, pos)
    header = _fields(buf, pos + 4, pos + 4 + hl)
    (dl,) = struct.unpack_from("<I", buf, pos + 4 + hl)
    start = pos + 8 + hl
    if start + dl > len(buf):
        raise _UnsupportedError("record runs past the end of the file")
    return header, start, dl, start + dl


def _ros1_fast(path: Path, wanted: tuple[str, ...] | None) -> tuple[list[_Conn], dict[int, RawMessages]]:
    """Read an indexed ROS 1 bag with numpy: index records locate every message.

    Raises ``_UnsupportedError`` for anything unusual (unindexed, unknown compression),
    so the caller falls back to rosbags.
    """
    import mmap

    with path.open("rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        size = len(mm)
        header, _, _, _ = _record(mm, 13)
        if header.get("op") != b"\x03":
            raise _UnsupportedError("no bag header")
        (index_pos,) = struct.unpack("<Q", header["index_pos"])
        if index_pos == 0 or index_pos >= size:
            raise _UnsupportedError("unindexed bag")
        conns: dict[int, _Conn] = {}
        counts: dict[int, int] = {}
        chunks: list[int] = []
        pos = index_pos
        while pos < size:
            h, start, length, pos = _record(mm, pos)
            op = h.get("op")
            if op == b"\x07":
                (cid,) = struct.unpack("<I", h["conn"])
                info = _fields(mm, start, start + length)
                conns[cid] = _Conn(
                    cid,
                    h["topic"].decode(),
                    _normalize(info["type"].decode()),
                    _Def(info.get("message_definition", b"").decode("utf-8", "replace")),
                    0,
                )
            elif op == b"\x06":
                (chunk_pos,) = struct.unpack("<Q", h["chunk_pos"])
                chunks.append(chunk_pos)
                for k in range(struct.unpack("<I", h["count"])[0]):
                    cid, n = struct.unpack_from("<II", mm, start + 8 * k)
                    counts[cid] = counts.get(cid, 0) + n
        conn_list = [c._replace(msgcount=counts.get(c.id, 0)) for c in conns.values()]
        want = {c.id for c in conn_list if _wanted_topic(c.topic, wanted)}
        out = {cid: RawMessages() for cid in want}
        for chunk_pos in sorted(chunks):
            h, start, length, nxt = _record(mm, chunk_pos)
            if h.get("op") != b"\x05":
                raise _UnsupportedError("chunk info points at no chunk")
            # The chunk's index records follow it, one per connection in the chunk.
            indexes: dict[int, npt.NDArray[np.uint32]] = {}
            pos = nxt
            while pos < index_pos:
                ih, istart, ilen, inext = _record(mm, pos)
                if ih.get("op") != b"\x04":
                    break
                (cid,) = struct.unpack("<I", ih["conn"])
                if cid in want:
                    indexes[cid] = np.frombuffer(mm[istart : istart + ilen], dtype="<u4").reshape(-1, 3)
                pos = inext
            if not indexes:
                continue
            compression = h.get("compression", b"none").decode()
            (usize,) = struct.unpack("<I", h["size"])
            data = _ros1_decompress(compression, mm[start : start + length], usize)
            buf = np.frombuffer(data, dtype=np.uint8)
            for cid, index in indexes.items():
                offs = index[:, 2].astype(np.int64)
                log_ns = index[:, 0].astype(np.int64) * 1_000_000_000 + index[:, 1].astype(np.int64)
                hl = _u32(buf, offs)
                dl = _u32(buf, offs + 4 + hl)
                begin = offs + 8 + hl
                if int((begin + dl).max()) > buf.shape[0]:
                    raise _UnsupportedError("index points past the chunk")
                if np.all(dl == dl[0]):
                    out[cid].pieces.append((log_ns, _rows(buf, begin, int(dl[0]))))
                else:
                    msgs: list[bytes | memoryview] = [
                        data[b : b + n] for b, n in zip(begin.tolist(), dl.tolist(), strict=True)
                    ]
                    out[cid].pieces.append((log_ns, msgs))
        return conn_list, out


def _ros1_walk(path: Path, wanted: tuple[str, ...] | None) -> tuple[list[_Conn], dict[int, RawMessages], DataIssue]:
    """Read a ROS 1 bag record by record, up to its last complete message.

    For bags whose index is missing or cut off (a recorder that crashed or was
    killed): connection records sit in the chunks, so the data section alone
    is enough. A partly written last chunk gives the messages it completes.
    """
    import bz2

    data = path.read_bytes()
    size = len(data)
    conns: dict[int, _Conn] = {}
    counts: dict[int, int] = {}
    out: dict[int, RawMessages] = {}
    messages = 0
    pos = 13

    def add_conn(h: dict[str, bytes], body: bytes) -> None:
        (cid,) = struct.unpack("<I", h["conn"])
        info = _fields(body, 0, len(body))
        if cid not in conns:
            conns[cid] = _Conn(
                cid,
                h["topic"].decode(),
                _normalize(info["type"].decode()),
                _Def(info.get("message_definition", b"").decode("utf-8", "replace")),
                0,
            )

    def add_message(h: dict[str, bytes], body: bytes) -> None:
        nonlocal messages
        (cid,) = struct.unpack("<I", h["conn"])
        sec, nsec = struct.unpack("<II", h["time"])
        messages += 1
        counts[cid] = counts.get(cid, 0) + 1
        conn = conns.get(cid)
        if conn is not None and _wanted_topic(conn.topic, wanted):
            got = out.setdefault(cid, RawMessages())
            got.logs.append(sec * 1_000_000_000 + nsec)
            got.raws.append(body)

    def walk(buf: bytes) -> None:
        at = 0
        while at + 4 <= len(buf):
            try:
                h, start, length, at = _record(buf, at)
            except (_UnsupportedError, struct.error):
                return
            op = h.get("op")
            if op == b"\x07":
                add_conn(h, buf[start : start + length])
            elif op == b"\x02":
                add_message(h, buf[start : start + length])

    complete = 13
    while pos + 4 <= size:
        try:
            h, start, length, nxt = _record(data, pos)
        except (_UnsupportedError, struct.error):
            # The last record is cut off: a chunk gives what it completes.
            try:
                (hl,) = struct.unpack_from("<I", data, pos)
                h = _fields(data, pos + 4, pos + 4 + hl)
                if h.get("op") == b"\x05":
                    body = data[pos + 8 + hl :]
                    kind = h.get("compression", b"none").decode()
                    if kind == "none":
                        walk(body)
                    elif kind == "bz2":
                        walk(bz2.BZ2Decompressor().decompress(body))
                    elif kind == "lz4":
                        walk(bytes(_untyped("lz4.frame").LZ4FrameDecompressor().decompress(body)))
            except (struct.error, OSError, ValueError, RuntimeError, KeyError):
                pass
            break
        op = h.get("op")
        if op == b"\x05":
            kind = h.get("compression", b"none").decode()
            try:
                walk(_ros1_decompress(kind, data[start : start + length], 0))
            except (_UnsupportedError, OSError, ValueError, RuntimeError):
                break
        elif op == b"\x07":
            add_conn(h, data[start : start + length])
        elif op == b"\x02":
            add_message(h, data[start : start + length])
        pos = complete = nxt
    conn_list = [c._replace(msgcount=counts.get(c.id, 0)) for c in conns.values()]
    lost = size - complete
    issue = DataIssue(
        "truncated",
        f"{str(path)!r} has no complete index (the recording was cut off or never closed); pocli "
        f"recovered {messages} complete messages, and the last {lost} of {size} bytes "
        f"({100.0 * lost / max(size, 1):.3g}%) are an incomplete record; `rosbag reindex` rebuilds the index",
        "",
        messages,
    )
    return conn_list, out, issue


def _u32(buf: npt.NDArray[np.uint8], offs: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    return _rows(buf, offs, 4).view("<u4")[:, 0].astype(np.int64)


def _ros1_decompress(compression: str, data: Any, size: int) -> bytes:
    if compression == "none":
        return bytes(data)
    if compression == "bz2":
        import bz2

        return bz2.decompress(data)
    if compression == "lz4":
        return bytes(_untyped("lz4.frame").decompress(bytes(data)))
    raise _UnsupportedError(f"compression {compression}")


def _normalize(msgtype: str) -> str:
    from rosbags.typesys.msg import normalize_msgtype

    return normalize_msgtype(msgtype)


def _empty_error(where: str, what: str) -> RecordingError:
    return RecordingError(f"{where!r} {what}; record some data or check that the recorder was running")


def _assemble(
    where: str,
    conns: list[Any],
    collected: dict[int, RawMessages],
    options: ReadOptions,
    ros1: bool,
    fmt: str,
    issues: list[DataIssue],
) -> Recording:
    metadata: dict[str, str] = {"format": fmt}
    by_topic: dict[str, list[Any]] = {}
    for c in conns:
        by_topic.setdefault(c.topic, []).append(c)
    datas: list[TopicData] = []
    for topic, cs in sorted(by_topic.items()):
        metadata[f"type:{topic}"] = cs[0].msgtype
        metadata[f"count:{topic}"] = str(sum(int(c.msgcount) for c in cs))
        metadata[f"encoding:{topic}"] = "ros1" if ros1 else "cdr"
        wanted_here = options.wanted is not None and any(split_topic(w, [topic]) for w in options.wanted)
        if not wanted_here and not any(c.id in collected for c in cs):
            continue
        try:
            fmt_ok = ros1 or getattr(cs[0].ext, "serialization_format", "cdr") == "cdr"
            if not fmt_ok:
                raise RecordingError(
                    f"{where!r}: topic {topic!r} is serialised as "
                    f"{cs[0].ext.serialization_format!r}, which pocli does not decode; "
                    "pocli reads cdr ROS 2 bags"
                )
            typesdict, store, type_issues = _types(cs[0].msgtype, cs[0].msgdef.data, ros1, where)
        except RecordingError as err:
            if options.wanted is not None:
                raise
            issues.append(DataIssue("topic_unreadable", str(err), topic))
            continue
        parts = [collected[c.id].topic_parts() for c in cs if c.id in collected] or [RawMessages().topic_parts()]
        if len(parts) == 1:
            log_ns, raws, matrix = parts[0]
        else:
            log_ns = np.concatenate([p[0] for p in parts])
            raws = []
            for _, rw, mats in parts:
                raws.extend(rw if rw is not None else [r.tobytes() for m in (mats or []) for r in m])
            order = np.argsort(log_ns, kind="stable")
            log_ns = log_ns[order]
            raws = [raws[i] for i in order.tolist()]
            matrix = None
        datas.append(
            TopicData(
                topic, cs[0].msgtype, "ros1" if ros1 else "cdr", typesdict, store, log_ns, raws, matrix, type_issues
            )
        )
    return build_recording(where, datas, options, issues, metadata)


def read_rosbag1(path: Path, options: ReadOptions) -> Recording:
    """Read a ROS 1 bag into a :class:`Recording` keyed by message path.

    Raises
    ------
    RecordingError
        If the bag is empty, not a bag, corrupt, holds no messages, or a wanted
        topic or field does not exist or cannot be decoded.
    """
    from rosbags.rosbag1 import Reader, ReaderError

    where = str(path)
    if path.is_file() and path.stat().st_size == 0:
        raise RecordingError(f"{where!r} is empty (0 bytes); re-record or re-export it")
    with path.open("rb") as fh:
        magic = fh.read(13)
    if magic != b"#ROSBAG V2.0\n":
        raise RecordingError(
            f"{where!r} cannot be read as a ROS 1 bag (it does not start with '#ROSBAG V2.0'); "
            "check the file or its suffix (ROS 1 bags of format 1.2 need `rosbag fix`)"
        )
    try:
        fast_conns, fast = _ros1_fast(path, options.wanted)
    except (_UnsupportedError, struct.error, KeyError, ValueError, OSError):
        fast_conns, fast = [], None
    if fast is not None:
        if sum(c.msgcount for c in fast_conns) == 0:
            raise _empty_error(where, "holds no messages")
        select_topics(options.wanted, sorted({c.topic for c in fast_conns}), where)
        rec = _assemble(where, list(fast_conns), fast, options, True, "rosbag1", [])
        rec.metadata["container_reader"] = "pocli (index records, numpy)"
        return rec
    try:
        with Reader(path) as reader:
            conns = list(reader.connections)
            topics = sorted({c.topic for c in conns})
            if reader.message_count == 0:
                raise _empty_error(where, "holds no messages")
            select_topics(options.wanted, topics, where)
            want = [c for c in conns if _wanted_topic(c.topic, options.wanted)]
            collected = _collect(reader, want, where)
    except ReaderError as err:
        recovered = _recover_ros1(path, options)
        if recovered is not None:
            return recovered
        raise RecordingError(
            f"{where!r} cannot be read as a ROS 1 bag ({error_text(err)}); check that it is a complete "
            "ROS 1 bag (rosbag reindex repairs an unindexed one)"
        ) from err
    except RecordingError:
        raise
    except Exception as err:
        recovered = _recover_ros1(path, options)
        if recovered is not None:
            return recovered
        raise RecordingError(
            f"{where!r} cannot be read as a ROS 1 bag ({error_text(err)}); the file is corrupt "
            "or cut off, try `rosbag reindex` on a copy"
        ) from err
    rec = _assemble(where, conns, collected, options, True, "rosbag1", [])
    rec.metadata["container_reader"] = "rosbags"
    return rec


def _recover_ros1(path: Path, options: ReadOptions) -> Recording | None:
    """A Recording from the complete messages of a damaged bag, or ``None``."""
    try:
        conns, out, issue = _ros1_walk(path, options.wanted)
    except (OSError, struct.error, KeyError, ValueError):
        return None
    if not any(c.msgcount for c in conns):
        return None
    where = str(path)
    select_topics(options.wanted, sorted({c.topic for c in conns}), where)
    rec = _assemble(where, conns, out, options, True, "rosbag1", [issue])
    rec.metadata["container_reader"] = "pocli (record walk of a damaged bag)"
    return rec


def _bag_dir(path: Path) -> Path:
    if path.is_dir():
        return path
    if (path.parent / "metadata.yaml").is_file():
        return path.parent
    raise RecordingError(
        f"{str(path)!r} has no metadata.yaml next to it, so pocli cannot read it as a ROS 2 bag; "
        "give the bag directory (with metadata.yaml), or run `ros2 bag reindex` on it"
    )


def read_rosbag2(path: Path, options: ReadOptions) -> Recording:
    """Read a ROS 2 bag (directory, or a ``.db3`` file in one) into a :class:`Recording`.

    Raises
    ------
    RecordingError
        If the bag is malformed, holds no messages, or a wanted topic or field
        does not exist or cannot be decoded.
    """
    bag = _bag_dir(path)
    where = str(bag)
    info = _bag_info(bag)
    if str(info.get("storage_identifier", "sqlite3")) == "mcap":
        return _read_mcap_bag(bag, options)
    fast = _sqlite_bag(bag, info, options.wanted)
    if fast is not None:
        conns_fast, collected_fast = fast
        if sum(c.msgcount for c in conns_fast) == 0:
            raise _empty_error(where, "holds no messages (its metadata.yaml counts 0)")
        select_topics(options.wanted, sorted(c.topic for c in conns_fast), where)
        rec = _assemble(where, list(conns_fast), collected_fast, options, False, "rosbag2", [])
        rec.metadata["container_reader"] = "pocli (sqlite3, one query per topic)"
        return rec
    from rosbags.rosbag2 import Reader, ReaderError

    try:
        with Reader(bag) as reader:
            conns = list(reader.connections)
            topics = sorted({c.topic for c in conns})
            if reader.message_count == 0:
                raise _empty_error(where, "holds no messages (its metadata.yaml counts 0)")
            select_topics(options.wanted, topics, where)
            want = [c for c in conns if _wanted_topic(c.topic, options.wanted)]
            collected = _collect(reader, want, where)
    except ReaderError as err:
        raise RecordingError(f"{where!r} cannot be read as a ROS 2 bag ({error_text(err)}); check the bag") from err
    except (OSError, EOFError) as err:
        raise RecordingError(f"{where!r} cannot be read ({err}); check the bag") from err
    except Exception as err:  # sqlite3.Error and friends from the storage plugin
        if isinstance(err, RecordingError):
            raise
        raise RecordingError(f"{where!r} cannot be read as a ROS 2 bag ({error_text(err)}); check the bag") from err
    rec = _assemble(where, conns, collected, options, False, "rosbag2", [])
    rec.metadata["container_reader"] = "rosbags"
    return rec


class _Ext(NamedTuple):
    serialization_format: str


def _bag_info(bag: Path) -> dict[str, Any]:
    yaml = _untyped("yaml")
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    try:
        info = yaml.load((bag / "metadata.yaml").read_text(), Loader=loader)["rosbag2_bagfile_information"]
    except (OSError, KeyError, TypeError, yaml.YAMLError) as err:
        raise RecordingError(f"{str(bag)!r}: metadata.yaml cannot be read ({err}); check the bag directory") from err
    if not isinstance(info, dict):
        raise RecordingError(f"{str(bag)!r}: metadata.yaml has no rosbag2_bagfile_information; check the bag")
    return info


def _integers(text: bytes, n: int) -> npt.NDArray[np.int64]:
    """``n`` comma-separated integers (an SQLite ``group_concat``) as an int64 array."""
    values = np.fromstring(text.decode("ascii"), dtype=np.int64, sep=",")
    if values.shape[0] != n:  # fromstring stops quietly at anything unexpected
        values = np.array(text.split(b","), dtype=np.int64)
    return values


def _file_query(db_path: Path, topic_ids: list[int]) -> dict[int, RawMessages]:
    """The wanted topics of one .db3 file, each concatenated by SQLite in one scan.

    ``group_concat`` over a topic's rows (a table scan, so in id = recording
    order) hands back its timestamps as one text and its messages as one byte
    string, so no Python object is made per message. A topic whose messages
    differ in size is fetched row by row.
    """
    import sqlite3

    db = sqlite3.connect(f"file:{db_path}?immutable=1", uri=True)
    db.text_factory = bytes
    # Map the file rather than copy its pages through SQLite's cache (about 20% faster).
    db.execute(f"PRAGMA mmap_size = {max(db_path.stat().st_size, 1)}")
    out: dict[int, RawMessages] = {tid: RawMessages() for tid in topic_ids}
    try:
        for tid in topic_ids:
            n, size, stamps, data = db.execute(
                "SELECT count(*), max(length(data)), group_concat(timestamp), "
                "group_concat(data, x'') FROM messages WHERE topic_id = ?",
                (tid,),
            ).fetchone()
            if not n:
                continue
            log_ns = _integers(stamps, n)
            # No length exceeds the largest, so the total is n * largest only if all are equal.
            if size and data is not None and len(data) == n * size and log_ns.shape[0] == n:
                out[tid].pieces.append((log_ns, np.frombuffer(data, dtype=np.uint8).reshape(n, size)))
                continue
            rows = db.execute("SELECT timestamp, data FROM messages WHERE topic_id = ? ORDER BY id", (tid,)).fetchall()
            out[tid].pieces.append((np.fromiter((r[0] for r in rows), np.int64, len(rows)), [r[1] for r in rows]))
        return out
    finally:
        db.close()


def _sqlite_bag(
    bag: Path, info: dict[str, Any], wanted: tuple[str, ...] | None
) -> tuple[list[_Conn], dict[int, RawMessages]] | None:
    """Connections and raw messages of a SQLite3 bag without rosbags (fast path).

    Returns ``None`` (use rosbags) for compressed bags, bags without stored
    definitions, or any schema it does not expect.
    """
    import sqlite3

    if str(info.get("compression_mode", "") or "").lower() not in ("", "none"):
        return None
    files = [bag / str(f) for f in info.get("relative_file_paths", []) or []]
    if not files or not all(f.suffix == ".db3" and f.is_file() for f in files):
        return None
    counts: dict[str, int] = {}
    for entry in info.get("topics_with_message_count", []) or []:
        counts[str(entry["topic_metadata"]["name"])] = int(entry.get("message_count", 0))
    conns: dict[str, _Conn] = {}
    out: dict[int, RawMessages] = {}
    try:
        for f in files:
            db = sqlite3.connect(f"file:{f}?immutable=1", uri=True)
            try:
                tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
                if "message_definitions" not in tables:
                    return None
                defs = {
                    str(t): (str(e), str(d))
                    for t, e, d in db.execute(
                        "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
                    )
                }
                topics = db.execute("SELECT id, name, type, serialization_format FROM topics").fetchall()
            finally:
                db.close()
            ids: dict[int, str] = {}
            for tid, name, msgtype, fmt in topics:
                if name not in conns:
                    enc, text = defs.get(msgtype, ("", ""))
                    if enc not in ("ros2msg", "ros2idl") or not text.strip():
                        return None
                    conns[name] = _Conn(
                        len(conns), name, _normalize(msgtype), _Def(text), counts.get(name, 0), _Ext(str(fmt))
                    )
                if _wanted_topic(name, wanted):
                    ids[int(tid)] = name
            if ids:
                for tid, raw in _file_query(f, list(ids)).items():
                    out.setdefault(conns[ids[tid]].id, RawMessages()).pieces.extend(raw.pieces)
    except (sqlite3.Error, KeyError, TypeError, ValueError):
        return None
    return list(conns.values()), out


def _read_mcap_bag(bag: Path, options: ReadOptions) -> Recording:
    """A ROS 2 bag with MCAP storage: read its files with pocli's MCAP reader and join them."""
    from pocli.io.mcap import read_mcap

    files = sorted(bag.glob("*.mcap"))
    if not files:
        raise RecordingError(f"{str(bag)!r} says MCAP storage but holds no .mcap file; check the bag")
    if len(files) == 1:
        rec = read_mcap(files[0], options)
        rec.metadata["format"] = "rosbag2 (mcap storage)"
        return rec
    parts = []
    errors = []
    for f in files:
        try:
            parts.append(read_mcap(f, options))
        except RecordingError as err:
            errors.append(str(err))
    if not parts:
        raise RecordingError(f"{str(bag)!r}: none of its MCAP files can be read ({errors[0]})")
    return _join(bag, parts, options)


def _join(bag: Path, parts: list[Recording], options: ReadOptions) -> Recording:
    from pocli.recording import Signal, clean_clock

    names = sorted({n for p in parts for n in p.signals})
    if options.wanted is not None:
        missing = [w for w in options.wanted if w not in names]
        if missing:
            select_topics(
                missing, sorted({p.metadata.get(f"topic:{n}", "") for p in parts for n in p.signals}), str(bag)
            )
            raise RecordingError(f"{str(bag)!r} has no field for {missing[0]!r}; see `pocli inspect`")
        names = list(options.wanted)
    signals = {}
    issues: list[DataIssue] = []
    metadata: dict[str, str] = {"format": "rosbag2 (mcap storage, split)"}
    for p in parts:
        issues.extend(p.issues)
        for key, text in p.metadata.items():
            metadata.setdefault(key, text)
    t0 = min(int(p.t0_ns or 0) for p in parts)
    for name in names:
        pieces = [p.signals[name] for p in parts if name in p.signals]
        t = np.concatenate([s.t_ns for s in pieces])
        v = np.concatenate([s.values for s in pieces])
        rows, more = clean_clock(t, name, t0)
        issues.extend(more)
        s0 = pieces[0]
        signals[name] = Signal(name, t[rows], v[rows], s0.unit, s0.source_unit, s0.axes)
    return Recording(str(bag), signals, issues, metadata, t0)
