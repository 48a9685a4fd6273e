"""Writing sampled arrays as real robot logs: MCAP (ROS 2), ROS 1 bag, ROS 2 bag.

The simulator and the tests write their runs with the real libraries, so that
what pocli reads is what a robot would have recorded:

- MCAP with the ROS 2 profile and CDR messages through mcap-ros2-support's
  ``Writer``;
- ROS 1 ``.bag`` through ``rosbags.rosbag1.Writer`` (ROS 1 serialisation by
  rosbags' Noetic typestore);
- ROS 2 bags (SQLite3 ``.db3`` or MCAP storage, with ``metadata.yaml``) through
  ``rosbags.rosbag2.Writer``.

Every log is written atomically (pocli.outputs): a file to a temporary name
beside it, a bag directory to a temporary directory, renamed into place once
complete. An existing log is never replaced.

Message types: ``geometry_msgs/msg/WrenchStamped``, ``TwistStamped``,
``PoseStamped`` and ``sensor_msgs/msg/JointState``. Each topic is a
:class:`TopicSeries`; build one with :func:`wrench_series`,
:func:`twist_series`, :func:`pose_series` or :func:`joint_state_series`.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from pocli.errors import UsageError
from pocli.outputs import atomic_dir, atomic_path

__all__ = [
    "TopicSeries",
    "joint_state_series",
    "pose_series",
    "twist_series",
    "wrench_series",
    "write_log",
    "write_mcap",
    "write_rosbag1",
    "write_rosbag2",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
LogFormat = Literal["mcap", "bag", "ros2", "ros2-mcap"]

WRENCH = "geometry_msgs/msg/WrenchStamped"
TWIST = "geometry_msgs/msg/TwistStamped"
POSE = "geometry_msgs/msg/PoseStamped"
JOINT_STATE = "sensor_msgs/msg/JointState"


@dataclass(frozen=True)
class TopicSeries:
    """One topic's messages as arrays.

    Parameters
    ----------
    topic
        Topic name, e.g. ``"/haptic/wrench"``.
    msgtype
        One of the four supported message types.
    t_ns
        header.stamp of each message, int64 ns.
    arrays
        Field arrays by name: ``force``/``torque`` (n, 3) for a wrench,
        ``linear``/``angular`` (n, 3) for a twist, ``position`` (n, 3) and
        ``orientation`` (n, 4, x y z w) for a pose, ``position``/``velocity``/
        ``effort`` (n, joints) for a joint state (a missing one is written empty).
    frame_id
        header.frame_id of every message.
    names
        Joint names (joint states only).
    log_ns
        Log (receive) time of each message; default: ``t_ns``.
    """

    topic: str
    msgtype: str
    t_ns: IntArray
    arrays: dict[str, FloatArray]
    frame_id: str = ""
    names: tuple[str, ...] = ()
    log_ns: IntArray | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = self.t_ns.shape[0]
        for key, arr in self.arrays.items():
            if arr.shape[0] != n:
                raise UsageError(f"topic {self.topic!r}: {key} has {arr.shape[0]} rows but there are {n} times")
        if self.log_ns is not None and self.log_ns.shape[0] != n:
            raise UsageError(f"topic {self.topic!r}: log_ns has {self.log_ns.shape[0]} rows, not {n}")

    @property
    def log_times(self) -> IntArray:
        """Log time of each message."""
        return self.t_ns if self.log_ns is None else self.log_ns

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    def message(self, i: int) -> dict[str, Any]:
        """Message ``i`` as a nested dict of the ROS 2 field names."""
        t = int(self.t_ns[i])
        header = {"stamp": {"sec": t // 1_000_000_000, "nanosec": t % 1_000_000_000}, "frame_id": self.frame_id}
        a = self.arrays

        def vec(key: str) -> dict[str, float]:
            v = a.get(key)
            if v is None:
                return {"x": 0.0, "y": 0.0, "z": 0.0}
            return {"x": float(v[i, 0]), "y": float(v[i, 1]), "z": float(v[i, 2])}

        if self.msgtype == WRENCH:
            return {"header": header, "wrench": {"force": vec("force"), "torque": vec("torque")}}
        if self.msgtype == TWIST:
            return {"header": header, "twist": {"linear": vec("linear"), "angular": vec("angular")}}
        if self.msgtype == POSE:
            q = a.get("orientation")
            quat = (
                {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
                if q is None
                else {"x": float(q[i, 0]), "y": float(q[i, 1]), "z": float(q[i, 2]), "w": float(q[i, 3])}
            )
            return {"header": header, "pose": {"position": vec("position"), "orientation": quat}}
        if self.msgtype == JOINT_STATE:
            empty = np.empty(0, dtype=np.float64)
            return {
                "header": header,
                "name": list(self.names),
                "position": a["position"][i].copy() if "position" in a else empty,
                "velocity": a["velocity"][i].copy() if "velocity" in a else empty,
                "effort": a["effort"][i].copy() if "effort" in a else empty,
            }
        raise UsageError(
            f"topic {self.topic!r}: pocli writes WrenchStamped, TwistStamped, PoseStamped and "
            f"JointState, not {self.msgtype}"
        )


def _as_times(t_ns: npt.ArrayLike) -> IntArray:
    return np.asarray(t_ns, dtype=np.int64)


def _vec3(arr: npt.ArrayLike | None, n: int, what: str) -> FloatArray | None:
    if arr is None:
        return None
    out = np.asarray(arr, dtype=np.float64)
    if out.shape != (n, 3):
        raise UsageError(f"{what} must have shape ({n}, 3), got {out.shape}")
    return out


def wrench_series(
    topic: str,
    t_ns: npt.ArrayLike,
    force: npt.ArrayLike,
    torque: npt.ArrayLike | None = None,
    frame_id: str = "",
    log_ns: npt.ArrayLike | None = None,
) -> TopicSeries:
    """A ``geometry_msgs/msg/WrenchStamped`` topic (force in N, torque in N*m)."""
    t = _as_times(t_ns)
    arrays = {"force": _vec3(force, len(t), "force")}
    if torque is not None:
        arrays["torque"] = _vec3(torque, len(t), "torque")
    return TopicSeries(
        topic,
        WRENCH,
        t,
        {k: v for k, v in arrays.items() if v is not None},
        frame_id,
        log_ns=None if log_ns is None else _as_times(log_ns),
    )


def twist_series(
    topic: str,
    t_ns: npt.ArrayLike,
    linear: npt.ArrayLike,
    angular: npt.ArrayLike | None = None,
    frame_id: str = "",
    log_ns: npt.ArrayLike | None = None,
) -> TopicSeries:
    """A ``geometry_msgs/msg/TwistStamped`` topic (m/s, rad/s)."""
    t = _as_times(t_ns)
    arrays = {"linear": _vec3(linear, len(t), "linear"), "angular": _vec3(angular, len(t), "angular")}
    return TopicSeries(
        topic,
        TWIST,
        t,
        {k: v for k, v in arrays.items() if v is not None},
        frame_id,
        log_ns=None if log_ns is None else _as_times(log_ns),
    )


def pose_series(
    topic: str,
    t_ns: npt.ArrayLike,
    position: npt.ArrayLike,
    orientation: npt.ArrayLike | None = None,
    frame_id: str = "",
    log_ns: npt.ArrayLike | None = None,
) -> TopicSeries:
    """A ``geometry_msgs/msg/PoseStamped`` topic (m; quaternion x, y, z, w)."""
    t = _as_times(t_ns)
    arrays: dict[str, FloatArray] = {}
    pos = _vec3(position, len(t), "position")
    assert pos is not None
    arrays["position"] = pos
    if orientation is not None:
        q = np.asarray(orientation, dtype=np.float64)
        if q.shape != (len(t), 4):
            raise UsageError(f"orientation must have shape ({len(t)}, 4), got {q.shape}")
        arrays["orientation"] = q
    return TopicSeries(topic, POSE, t, arrays, frame_id, log_ns=None if log_ns is None else _as_times(log_ns))


def joint_state_series(
    topic: str,
    t_ns: npt.ArrayLike,
    names: Sequence[str],
    position: npt.ArrayLike | None = None,
    velocity: npt.ArrayLike | None = None,
    effort: npt.ArrayLike | None = None,
    frame_id: str = "",
    log_ns: npt.ArrayLike | None = None,
) -> TopicSeries:
    """A ``sensor_msgs/msg/JointState`` topic; each given array is (n, len(names))."""
    t = _as_times(t_ns)
    arrays: dict[str, FloatArray] = {}
    for key, arr in (("position", position), ("velocity", velocity), ("effort", effort)):
        if arr is None:
            continue
        a = np.asarray(arr, dtype=np.float64)
        if a.ndim == 1:
            a = a[:, None]
        if a.shape != (len(t), len(names)):
            raise UsageError(f"{key} must have shape ({len(t)}, {len(names)}), got {a.shape}")
        arrays[key] = a
    return TopicSeries(
        topic, JOINT_STATE, t, arrays, frame_id, tuple(names), None if log_ns is None else _as_times(log_ns)
    )


def _in_log_order(series: Sequence[TopicSeries]) -> Iterator[tuple[int, int, int]]:
    """(log time, series index, message index) over all series, by log time."""

    def one(k: int, s: TopicSeries) -> Iterator[tuple[int, int, int]]:
        for i, t in enumerate(s.log_times.tolist()):
            yield int(t), k, i

    yield from heapq.merge(*(one(k, s) for k, s in enumerate(series)))


def _check(path: Path, series: Sequence[TopicSeries]) -> None:
    topics = [s.topic for s in series]
    if len(set(topics)) != len(topics):
        raise UsageError(f"{str(path)!r}: each topic may appear once, got {topics}")
    if path.exists():
        raise UsageError(f"{str(path)!r} exists already; pocli does not overwrite logs")


def write_mcap(path: str | Path, series: Sequence[TopicSeries], chunk_size: int = 1024 * 1024) -> Path:
    """Write ``series`` as an MCAP file (ROS 2 profile, CDR) with mcap-ros2-support.

    >>> write_mcap(tmp / "run.mcap", [wrench_series("/wrench", t, f)])  # doctest: +SKIP
    """
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    p = Path(path)
    _check(p, series)
    store = get_typestore(Stores.ROS2_HUMBLE)
    with atomic_path(p) as tmp, tmp.open("wb") as fh:
        writer = Writer(fh, chunk_size=chunk_size)
        schemas = {}
        for s in series:
            if s.msgtype not in schemas:
                text, _ = store.generate_msgdef(s.msgtype, ros_version=2)
                schemas[s.msgtype] = writer.register_msgdef(s.msgtype, text)
        for log_t, k, i in _in_log_order(series):
            s = series[k]
            msg = {key: v.tolist() if isinstance(v, np.ndarray) else v for key, v in s.message(i).items()}
            writer.write_message(s.topic, schemas[s.msgtype], msg, log_time=log_t, publish_time=log_t)
        writer.finish()  # type: ignore[no-untyped-call]
    return p


def _rosbags_message(store: Any, typename: str, value: Any) -> Any:
    """A rosbags message object from a nested dict of field values."""
    if not isinstance(value, dict):
        return value
    fields = store.fielddefs[typename][1]
    kwargs = {}
    for name, (node, detail) in fields:
        if name not in value:
            if name == "seq":
                kwargs[name] = 0
                continue
            raise UsageError(f"message {typename} lacks field {name!r}")
        kwargs[name] = _rosbags_message(store, detail, value[name]) if node == 2 else value[name]
    return store.types[typename](**kwargs)


def write_rosbag1(path: str | Path, series: Sequence[TopicSeries], compression: str | None = None) -> Path:
    """Write ``series`` as a ROS 1 bag (format 2.0) with rosbags.

    ``compression`` is ``None``, ``"bz2"`` or ``"lz4"``.
    """
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    p = Path(path)
    _check(p, series)
    store = get_typestore(Stores.ROS1_NOETIC)
    with atomic_path(p) as tmp:
        tmp.unlink()  # rosbags' Writer creates its file and refuses an existing one
        writer = Writer(tmp)
        if compression:
            writer.set_compression(Writer.CompressionFormat[compression.upper()])
        with writer:
            conns = [writer.add_connection(s.topic, s.msgtype, typestore=store) for s in series]
            for log_t, k, i in _in_log_order(series):
                s = series[k]
                msg = _rosbags_message(store, s.msgtype, s.message(i))
                writer.write(conns[k], log_t, store.serialize_ros1(msg, s.msgtype))
    return p


def write_rosbag2(
    path: str | Path, series: Sequence[TopicSeries], storage: Literal["sqlite3", "mcap"] = "sqlite3"
) -> Path:
    """Write ``series`` as a ROS 2 bag directory (``.db3`` or MCAP storage) with rosbags.

    The bag is written to a temporary directory beside ``path`` and renamed to
    ``path`` when complete; its storage file is named after ``path``
    (``run/run_0.db3``), as ``ros2 bag record`` names it.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    p = Path(path)
    _check(p, series)
    store = get_typestore(Stores.ROS2_HUMBLE)
    plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
    with atomic_dir(p) as tmp, Writer(tmp, version=9, storage_plugin=plugin) as writer:
        conns = [writer.add_connection(s.topic, s.msgtype, typestore=store) for s in series]
        for log_t, k, i in _in_log_order(series):
            s = series[k]
            msg = _rosbags_message(store, s.msgtype, s.message(i))
            writer.write(conns[k], log_t, store.serialize_cdr(msg, s.msgtype))
    return p


def write_log(path: str | Path, series: Sequence[TopicSeries], fmt: LogFormat) -> Path:
    """Write ``series`` in ``fmt``: ``mcap``, ``bag`` (ROS 1), ``ros2`` (.db3) or ``ros2-mcap``."""
    if fmt == "mcap":
        return write_mcap(path, series)
    if fmt == "bag":
        return write_rosbag1(path, series)
    if fmt == "ros2":
        return write_rosbag2(path, series, "sqlite3")
    if fmt == "ros2-mcap":
        return write_rosbag2(path, series, "mcap")
    raise UsageError(f"log format {fmt!r} is not known; use mcap, bag, ros2 or ros2-mcap")
