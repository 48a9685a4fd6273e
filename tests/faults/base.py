"""Clean runs the fault generators start from, written by the real libraries.

One small two-block run in every container pocli reads: a damper (``fa = 20 v``,
passive) and a pump (``fb = -15 v``, active) on the velocity ``v``, 300 samples at
1 kHz. The two force topics have the same type and the same count, so an index
that swaps them flips both verdicts: that is what makes index lies visible.

Every function returns ``{relative path: bytes}`` (a ROS 2 bag is a directory, so
its paths have a ``/``), built once per process and cached.
"""

from __future__ import annotations

import functools
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

N = 300
RATE_HZ = 1000.0
T0_NS = 1_700_000_000_000_000_000
SEED = 9

TOPICS = ("/v", "/fa", "/fb")
MCAP_COMPRESSIONS = ("zstd", "lz4", "none")


@functools.cache
def arrays() -> dict[str, np.ndarray]:
    """Seeded time (int64 ns) and the three scalar signals."""
    rng = np.random.default_rng(SEED)
    t_ns = T0_NS + np.arange(N, dtype=np.int64) * int(1e9 / RATE_HZ)
    ts = (t_ns - T0_NS) / 1e9
    v = 0.1 * np.sin(2 * np.pi * 3.0 * ts) + rng.normal(0, 1e-3, N)
    fa = 20.0 * v + rng.normal(0, 1e-3, N)
    fb = -15.0 * v + rng.normal(0, 1e-3, N)
    return {"t_ns": t_ns, "v": v, "fa": fa, "fb": fb}


def network_toml(force_a: str, force_b: str, velocity: str, extra: str = "") -> str:
    """The two-block network: ``damper`` (passive) and ``pump`` (active), both direction into."""
    return (
        f'{extra}[[block]]\nname = "damper"\nkind = "other"\n[[block.port]]\n'
        f'force = "{force_a}"\nvelocity = "{velocity}"\ndirection = "into"\n\n'
        f'[[block]]\nname = "pump"\nkind = "other"\n[[block.port]]\n'
        f'force = "{force_b}"\nvelocity = "{velocity}"\ndirection = "into"\n'
    )


MSG_NETWORK = network_toml("/fa.wrench.force.x", "/fb.wrench.force.x", "/v.twist.linear.x")
CSV_NETWORK = network_toml("fa", "fb", "v")


def _header(t: int) -> dict[str, Any]:
    return {"stamp": {"sec": t // 1_000_000_000, "nanosec": t % 1_000_000_000}, "frame_id": "tool"}


def _messages(n: int = N) -> list[tuple[int, str, dict[str, Any]]]:
    a = arrays()
    out: list[tuple[int, str, dict[str, Any]]] = []
    zero = {"x": 0.0, "y": 0.0, "z": 0.0}
    for i in range(n):
        t = int(a["t_ns"][i])
        out.append(
            (
                t,
                "/v",
                {
                    "header": _header(t),
                    "twist": {"linear": {"x": float(a["v"][i]), "y": 0.0, "z": 0.0}, "angular": zero},
                },
            )
        )
        for topic, key in (("/fa", "fa"), ("/fb", "fb")):
            out.append(
                (
                    t,
                    topic,
                    {
                        "header": _header(t),
                        "wrench": {"force": {"x": float(a[key][i]), "y": 0.0, "z": 0.0}, "torque": zero},
                    },
                )
            )
    return out


TYPES = {
    "/v": "geometry_msgs/msg/TwistStamped",
    "/fa": "geometry_msgs/msg/WrenchStamped",
    "/fb": "geometry_msgs/msg/WrenchStamped",
}


def _read_tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@functools.cache
def mcap_bytes(compression: str = "zstd", chunk_size: int = 4096, crcs: bool = True, n: int = N) -> bytes:
    """A ROS 2 MCAP (CDR) written by mcap-ros2-support, many small chunks."""
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.mcap"
        with path.open("wb") as fh:
            writer = Writer(
                fh, chunk_size=chunk_size, compression=CompressionType[compression.upper()], enable_crcs=crcs
            )
            schemas = {}
            for typename in sorted(set(TYPES.values())):
                text, _ = store.generate_msgdef(typename, ros_version=2)
                schemas[typename] = writer.register_msgdef(typename, text)
            for t, topic, msg in _messages(n):
                writer.write_message(topic, schemas[TYPES[topic]], msg, log_time=t, publish_time=t)
            writer.finish()
        return path.read_bytes()


def _rosbags_msg(store: Any, typename: str, value: Any) -> Any:
    if not isinstance(value, dict):
        return value
    kwargs = {}
    for name, (node, detail) in store.fielddefs[typename][1]:
        if name == "seq" and name not in value:
            kwargs[name] = 0
            continue
        kwargs[name] = _rosbags_msg(store, detail, value[name]) if node == 2 else value[name]
    return store.types[typename](**kwargs)


@functools.cache
def bag_bytes(compression: str = "none", chunk_threshold: int = 8192, n: int = N) -> bytes:
    """A ROS 1 bag (format 2.0) written by rosbags, many small chunks."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.bag"
        writer = Writer(path)
        if compression != "none":
            writer.set_compression(Writer.CompressionFormat[compression.upper()])
        writer.chunk_threshold = chunk_threshold
        with writer:
            conns = {t: writer.add_connection(t, TYPES[t], typestore=store) for t in TOPICS}
            for t, topic, msg in _messages(n):
                msg = dict(msg)
                msg["header"] = {
                    "seq": 0,
                    "stamp": {"sec": t // 1_000_000_000, "nanosec": t % 1_000_000_000},
                    "frame_id": "tool",
                }
                obj = _rosbags_msg(store, TYPES[topic], msg)
                writer.write(conns[topic], t, store.serialize_ros1(obj, TYPES[topic]))
        return path.read_bytes()


@functools.cache
def _ros2_tree(name: str = "run.ros2") -> tuple[tuple[str, bytes], ...]:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / name
        with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
            conns = {t: writer.add_connection(t, TYPES[t], typestore=store) for t in TOPICS}
            for t, topic, msg in _messages():
                obj = _rosbags_msg(store, TYPES[topic], msg)
                writer.write(conns[topic], t, store.serialize_cdr(obj, TYPES[topic]))
        return tuple((f"{name}/{k}", v) for k, v in _read_tree(path).items())


def ros2_files(name: str = "run.ros2") -> dict[str, bytes]:
    """A ROS 2 bag directory (SQLite3 .db3 + metadata.yaml) written by rosbags."""
    return dict(_ros2_tree(name))


def small_mcap(compression: str) -> bytes:
    """A fuzzing seed: 4 samples per topic, chunks of about 3 messages."""
    return mcap_bytes(compression, chunk_size=256, n=4)


def small_bag(compression: str) -> bytes:
    """A fuzzing seed: 4 samples per topic, chunks of about 3 messages."""
    return bag_bytes(compression, chunk_threshold=256, n=4)


def csv_text(time_format: str = "%.3f") -> str:
    """The run as CSV (time in seconds, full float precision)."""
    a = arrays()
    ts = (a["t_ns"] - T0_NS) / 1e9
    lines = ["t,v,fa,fb"]
    lines += [f"{time_format % ts[i]},{a['v'][i]:.17g},{a['fa'][i]:.17g},{a['fb'][i]:.17g}" for i in range(N)]
    return "\n".join(lines) + "\n"


def clean(fmt: str, **kw: Any) -> dict[str, bytes]:
    """The clean run of ``fmt`` (mcap, bag, ros2, csv) with its sidecar network."""
    if fmt == "mcap":
        return {"run.mcap": mcap_bytes(**kw), "run.mcap.pocli.toml": MSG_NETWORK.encode()}
    if fmt == "bag":
        return {"run.bag": bag_bytes(**kw), "run.bag.pocli.toml": MSG_NETWORK.encode()}
    if fmt == "ros2":
        return {**ros2_files(), "run.ros2.pocli.toml": MSG_NETWORK.encode()}
    if fmt == "csv":
        return {"run.csv": csv_text(**kw).encode(), "run.pocli.toml": CSV_NETWORK.encode()}
    raise ValueError(fmt)


LOG = {"mcap": "run.mcap", "bag": "run.bag", "ros2": "run.ros2", "csv": "run.csv"}
