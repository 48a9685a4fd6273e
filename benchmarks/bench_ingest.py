"""Ingest benchmark: pocli's readers against per-message decoding, same run, same files.

Generates (once, cached) a 1000 s, 1 kHz log with WrenchStamped + TwistStamped +
7-joint JointState (1 M messages per topic at ``--scale 1``) as a ROS 2 MCAP, a
ROS 1 bag and a ROS 2 .db3 bag, then times reading the wrench force and twist
linear velocity into arrays:

- pocli (``pocli.io.read`` with two message paths);
- mcap-ros2-support's decoder (``iter_decoded_messages``), MCAP only;
- rosbags' per-message path (``deserialize_cdr`` / ``deserialize_ros1`` on every
  message), on all three files;
- merely iterating the records (python ``mcap`` ``iter_messages`` / rosbags
  ``messages``), as the floor any per-message reader pays.

Values are checked bit for bit between pocli and every baseline. Peak memory of
pocli reading the MCAP is measured in a fresh subprocess (``ru_maxrss``).

Bulk serialisation: one message is serialised by rosbags, its layout computed,
and the other messages are written into copies of its bytes with numpy; the
files are then written message by message with the real writers (python
``mcap``, rosbags). Usage::

    python benchmarks/bench_ingest.py               # full size (slow: baselines take minutes)
    python benchmarks/bench_ingest.py --scale 0.05  # quick
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pocli.io import ReadOptions, read  # noqa: E402
from pocli.io.cdr import compute_layout  # noqa: E402

T0 = 1_700_000_000_000_000_000
JOINTS = [f"arm_joint_{i}" for i in range(1, 8)]
WRENCH, TWIST, JOINT = "geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/TwistStamped", "sensor_msgs/msg/JointState"
PATHS = ("/wrench.wrench.force", "/twist.twist.linear")


def _data(n: int) -> dict[str, np.ndarray[Any, Any]]:
    rng = np.random.default_rng(42)
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000
    return {
        "t": t,
        "force": rng.normal(size=(n, 6)),
        "twist": rng.normal(size=(n, 6)),
        "q": rng.normal(size=(n, 21)),
    }


def _bulk(store: Any, typename: str, template: Any, encoding: str, d: dict[str, Any], key: str) -> np.ndarray[Any, Any]:
    """Serialise every message by filling copies of one serialised template."""
    raw = bytes(
        store.serialize_cdr(template, typename) if encoding == "cdr" else store.serialize_ros1(template, typename)
    )
    layout = compute_layout(raw, store.fielddefs, typename, encoding)
    n = d["t"].shape[0]
    mat = np.tile(np.frombuffer(raw, np.uint8), (n, 1))
    sec = (d["t"] // 1_000_000_000).astype("<i4")
    nsec = (d["t"] % 1_000_000_000).astype("<u4")

    def put(chain: tuple[Any, ...], values: np.ndarray[Any, Any], dtype: str) -> None:
        off = layout.fields[chain][0]
        b = np.ascontiguousarray(values.astype(dtype)).view(np.uint8).reshape(n, -1)
        mat[:, off : off + b.shape[1]] = b

    put(("header", "stamp", "sec"), sec, "<i4")
    put(("header", "stamp", "nanosec"), nsec, "<u4")
    if typename == JOINT:
        for k, name in enumerate(("position", "velocity", "effort")):
            put((name,), d["q"][:, 7 * k : 7 * k + 7], "<f8")
    else:
        outer, a, b = ("wrench", "force", "torque") if typename == WRENCH else ("twist", "linear", "angular")
        for j, axis in enumerate("xyz"):
            put((outer, a, axis), d[key][:, j], "<f8")
            put((outer, b, axis), d[key][:, 3 + j], "<f8")
    return mat


def _templates(store: Any) -> dict[str, Any]:
    T = store.types
    fields = [f for f, _ in store.fielddefs["std_msgs/msg/Header"][1]]
    stamp = T["builtin_interfaces/msg/Time"](0, 0)
    header = T["std_msgs/msg/Header"](*([0] if fields[0] == "seq" else []), stamp, "tool0")
    v = T["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0)
    return {
        WRENCH: T[WRENCH](header, T["geometry_msgs/msg/Wrench"](v, v)),
        TWIST: T[TWIST](header, T["geometry_msgs/msg/Twist"](v, v)),
        JOINT: T[JOINT](header, JOINTS, np.zeros(7), np.zeros(7), np.zeros(7)),
    }


def generate(cache: Path, n: int) -> dict[str, Path]:
    """Write (or reuse) the three files; returns their paths."""
    from rosbags.typesys import Stores, get_typestore

    cache.mkdir(parents=True, exist_ok=True)
    files = {"mcap": cache / f"ingest_{n}.mcap", "bag": cache / f"ingest_{n}.bag", "db3": cache / f"ingest_{n}_ros2"}
    if all(p.exists() for p in files.values()):
        return files
    d = _data(n)
    topics = [("/wrench", WRENCH, "force"), ("/twist", TWIST, "twist"), ("/joint_states", JOINT, "q")]
    for fmt, path in files.items():
        if path.exists():
            continue
        t = time.perf_counter()
        ros1 = fmt == "bag"
        store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        tmpl = _templates(store)
        mats = [_bulk(store, ty, tmpl[ty], "ros1" if ros1 else "cdr", d, key) for _, ty, key in topics]
        blobs = [m.tobytes() for m in mats]
        sizes = [m.shape[1] for m in mats]
        stamps = d["t"].tolist()
        tmp = path.with_name(path.name + ".tmp")
        if fmt == "mcap":
            from mcap.writer import Writer

            with tmp.open("wb") as fh:
                w = Writer(fh)
                w.start(profile="ros2", library="pocli bench")
                cids = []
                for topic, ty, _ in topics:
                    sid = w.register_schema(ty, "ros2msg", store.generate_msgdef(ty, ros_version=2)[0].encode())
                    cids.append(w.register_channel(topic, "cdr", sid))
                for i, ts in enumerate(stamps):
                    for k in range(3):
                        s = sizes[k]
                        w.add_message(
                            cids[k], log_time=ts, publish_time=ts, data=blobs[k][i * s : (i + 1) * s], sequence=i
                        )
                w.finish()
        elif fmt == "bag":
            from rosbags.rosbag1 import Writer as Ros1Writer

            with Ros1Writer(tmp) as w1:
                conns = [w1.add_connection(topic, ty, typestore=store) for topic, ty, _ in topics]
                for i, ts in enumerate(stamps):
                    for k in range(3):
                        s = sizes[k]
                        w1.write(conns[k], ts, blobs[k][i * s : (i + 1) * s])
        else:
            from rosbags.rosbag2 import Writer as Ros2Writer

            with Ros2Writer(tmp, version=9) as w2:
                conns = [w2.add_connection(topic, ty, typestore=store) for topic, ty, _ in topics]
                for i, ts in enumerate(stamps):
                    for k in range(3):
                        s = sizes[k]
                        w2.write(conns[k], ts, blobs[k][i * s : (i + 1) * s])
            (tmp / f"{tmp.name}.db3").rename(tmp / f"{path.name}.db3")
            meta = (tmp / "metadata.yaml").read_text().replace(f"{tmp.name}.db3", f"{path.name}.db3")
            (tmp / "metadata.yaml").write_text(meta)
        tmp.rename(path)
        print(f"wrote {path.name} in {time.perf_counter() - t:.1f} s", flush=True)
    return files


def _timed(fn: Callable[[], Any]) -> tuple[float, Any]:
    t = time.perf_counter()
    out = fn()
    return time.perf_counter() - t, out


def pocli_read(path: Path) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]]:
    rec = read(path, ReadOptions(wanted=PATHS))
    return rec[PATHS[0]].values, rec[PATHS[1]].values


def mcap_ros2_decoder(path: Path) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    f, v = [], []
    with path.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(topics=["/wrench", "/twist"]):
            if channel.topic == "/wrench":
                x = msg.wrench.force
                f.append((x.x, x.y, x.z))
            else:
                x = msg.twist.linear
                v.append((x.x, x.y, x.z))
    return np.array(f), np.array(v)


def mcap_rosbags_deserialize(path: Path) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]]:
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    de = store.deserialize_cdr
    f, v = [], []
    with path.open("rb") as fh:
        for _, channel, message in make_reader(fh).iter_messages(topics=["/wrench", "/twist"]):
            if channel.topic == "/wrench":
                x = de(message.data, WRENCH).wrench.force
                f.append((x.x, x.y, x.z))
            else:
                x = de(message.data, TWIST).twist.linear
                v.append((x.x, x.y, x.z))
    return np.array(f), np.array(v)


def mcap_decompress_only(path: Path) -> int:
    """The floor of any MCAP reader: read and decompress every chunk, nothing else."""
    import mmap
    import struct

    from pocli.io.mcap import _Scanner

    scanner = _Scanner(path, ())
    total = 0
    with path.open("rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        found = scanner.summary(mm, len(mm))
        assert found is not None
        for ci in found[0]:
            _, length = struct.unpack_from("<BQ", mm, ci.start)
            total += len(scanner.chunk_records(mm, ci.start + 9, length)[0])
    return total


def mcap_iterate(path: Path) -> int:
    from mcap.reader import make_reader

    n = 0
    with path.open("rb") as fh:
        for _ in make_reader(fh).iter_messages(topics=["/wrench", "/twist"]):
            n += 1
    return n


def rosbags_anyreader(path: Path, decode: bool = True) -> Any:
    from rosbags.highlevel import AnyReader

    f, v = [], []
    n = 0
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic in ("/wrench", "/twist")]
        de = reader.deserialize
        for conn, _, raw in reader.messages(connections=conns):
            if not decode:
                n += 1
                continue
            if conn.topic == "/wrench":
                x = de(raw, WRENCH).wrench.force
                f.append((x.x, x.y, x.z))
            else:
                x = de(raw, TWIST).twist.linear
                v.append((x.x, x.y, x.z))
    return (np.array(f), np.array(v)) if decode else n


def peak_memory(path: Path) -> tuple[float, float]:
    """Peak memory (MB) of a fresh process reading ``path`` above its size after imports.

    Uses ``VmHWM`` of /proc/self/status (``ru_maxrss`` survives ``exec`` on
    Linux, so a child of a big parent would report the parent's peak).
    """
    code = "\n".join(
        [
            f"import sys; sys.path.insert(0, {str(ROOT)!r})",
            "def vm(key):",
            "    for line in open('/proc/self/status'):",
            "        if line.startswith(key):",
            "            return int(line.split()[1]) / 1024",
            "from pocli.io import read, ReadOptions",
            "import pocli.io.mcap, pocli.io.cdr, rosbags.typesys, zstandard",
            "base = vm('VmHWM')",
            f"rec = read({str(path)!r}, ReadOptions(wanted={PATHS!r}))",
            "nbytes = sum(s.values.nbytes + s.t_ns.nbytes for s in rec.signals.values())",
            "print(base, vm('VmHWM'), nbytes / 2**20)",
        ]
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    base, peak, arrays = (float(x) for x in out)
    return peak - base, arrays


def _same(a: tuple[Any, Any], b: tuple[Any, Any]) -> bool:
    return all(x.tobytes() == y.tobytes() for x, y in zip(a, b, strict=True))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scale", type=float, default=1.0, help="fraction of 1 M messages per topic (default 1)")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/pocli-bench"), help="where generated files are kept")
    ap.add_argument("--skip-mcap-ros2", action="store_true", help="skip the slowest baseline")
    ap.add_argument("--only", choices=["mcap", "bag", "db3"], help="run one format only")
    ap.add_argument("--json", type=Path, help="also write the numbers here")
    args = ap.parse_args()
    n = max(10, int(1_000_000 * args.scale))
    files = generate(args.cache, n)
    msgs = 2 * n
    results: dict[str, Any] = {"messages_per_topic": n, "decoded_messages": msgs}
    print(f"{n} messages per topic; reading /wrench force + /twist linear ({msgs} messages)\n")

    def row(name: str, seconds: float, ref: float | None = None) -> None:
        ratio = f"{seconds / ref:8.1f}x pocli" if ref else ""
        print(f"  {name:<48} {seconds:9.3f} s {msgs / seconds / 1e3:9.0f} k msg/s  {ratio}", flush=True)
        results[name] = seconds

    for fmt, path in files.items():
        if args.only and fmt != args.only:
            continue
        print(f"{fmt}: {path.name}")
        t_pocli, ours = _timed(lambda p=path: pocli_read(p))
        row(f"{fmt}: pocli", t_pocli)
        if fmt == "mcap":
            t_floor, _ = _timed(lambda p=path: mcap_decompress_only(p))
            row("mcap: decompress every chunk only (one thread)", t_floor, t_pocli)
            t_iter, count = _timed(lambda p=path: mcap_iterate(p))
            assert count == msgs
            row("mcap: iterate records only (python mcap)", t_iter, t_pocli)
            t_rb, theirs = _timed(lambda p=path: mcap_rosbags_deserialize(p))
            assert _same(ours, theirs), "pocli differs from rosbags deserialize_cdr"
            row("mcap: python mcap + rosbags deserialize_cdr", t_rb, t_pocli)
            if not args.skip_mcap_ros2:
                t_m2, theirs = _timed(lambda p=path: mcap_ros2_decoder(p))
                assert _same(ours, theirs), "pocli differs from mcap-ros2-support"
                row("mcap: mcap-ros2-support decoder", t_m2, t_pocli)
            mem, arrays = peak_memory(path)
            results["mcap_peak_mb"], results["mcap_arrays_mb"] = mem, arrays
            print(
                f"  peak memory above imports: {mem:.0f} MB for {arrays:.0f} MB of arrays "
                f"(budget 3x + 200 = {3 * arrays + 200:.0f} MB)"
            )
        else:
            target = path
            t_iter, count = _timed(lambda p=target: rosbags_anyreader(p, decode=False))
            assert count == msgs
            row(f"{fmt}: iterate records only (rosbags)", t_iter, t_pocli)
            t_rb, theirs = _timed(lambda p=target: rosbags_anyreader(p))
            assert _same(ours, theirs), f"pocli differs from rosbags on {fmt}"
            row(f"{fmt}: rosbags AnyReader + deserialize", t_rb, t_pocli)
        print()
    print("values: bit-identical to every baseline")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
