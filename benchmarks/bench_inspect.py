"""Inspect benchmark: ``pocli inspect`` of a long MCAP against reading its summary with the mcap library.

Generates (once, cached) the issue's hour file: a 1 kHz ROS 2 MCAP with a
WrenchStamped, a TwistStamped and a PoseStamped topic (``--seconds 3600``: 10.8 M
messages, zstd chunks of 1 MiB written by the python ``mcap`` writer), then times,
in the same run and interleaved:

- the floor: ``mcap.reader.make_reader(f).get_summary()`` (summary section only:
  schemas, channels, statistics, chunk indexes);
- ``pocli.inspect.inspect`` in this process (after one warm-up call);
- ``pocli inspect FILE`` through the CLI in a fresh process (what a user waits for);
- with ``--base TREE`` (a checkout of another version, e.g. ``git worktree add
  /tmp/base-speed main``), the same CLI call of that tree, for a before/after.

Usage::

    python benchmarks/bench_inspect.py --seconds 300            # quick (0.9 M messages)
    python benchmarks/bench_inspect.py --base /tmp/base-speed   # the hour file, before and after
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pocli.io.cdr import compute_layout  # noqa: E402

T0 = 1_700_000_000_000_000_000
WRENCH, TWIST, POSE = (
    "geometry_msgs/msg/WrenchStamped",
    "geometry_msgs/msg/TwistStamped",
    "geometry_msgs/msg/PoseStamped",
)
TOPICS = (("/wrench", WRENCH), ("/twist", TWIST), ("/pose", POSE))


def _fill(store: Any, typename: str, template: Any, t: np.ndarray[Any, Any], rng: Any) -> np.ndarray[Any, Any]:
    """Every message of a topic as copies of one serialised template with the stamps and random floats put in."""
    raw = bytes(store.serialize_cdr(template, typename))
    layout = compute_layout(raw, store.fielddefs, typename, "cdr")
    n = t.shape[0]
    mat = np.tile(np.frombuffer(raw, np.uint8), (n, 1))

    def put(off: int, values: np.ndarray[Any, Any], dtype: str) -> None:
        b = np.ascontiguousarray(values.astype(dtype)).view(np.uint8).reshape(n, -1)
        mat[:, off : off + b.shape[1]] = b

    put(layout.fields[("header", "stamp", "sec")][0], t // 1_000_000_000, "<i4")
    put(layout.fields[("header", "stamp", "nanosec")][0], t % 1_000_000_000, "<u4")
    for chain, (off, *_rest) in layout.fields.items():
        if chain[0] != "header" and chain[-1] in ("x", "y", "z", "w"):
            put(off, rng.normal(size=n), "<f8")
    return mat


def generate(cache: Path, seconds: int) -> Path:
    """Write (or reuse) the hour-style file: three 1 kHz topics of ``seconds`` s."""
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    path = cache / f"hour_{seconds}s.mcap"
    if path.exists():
        return path
    cache.mkdir(parents=True, exist_ok=True)
    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    stamp = T["builtin_interfaces/msg/Time"](0, 0)
    header = T["std_msgs/msg/Header"](stamp, "tool0")
    v = T["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0)
    templates = {
        WRENCH: T[WRENCH](header, T["geometry_msgs/msg/Wrench"](v, v)),
        TWIST: T[TWIST](header, T["geometry_msgs/msg/Twist"](v, v)),
        POSE: T[POSE](
            header,
            T["geometry_msgs/msg/Pose"](
                T["geometry_msgs/msg/Point"](0.0, 0.0, 0.0), T["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.0, 1.0)
            ),
        ),
    }
    rng = np.random.default_rng(42)
    began = time.perf_counter()
    tmp = path.with_name(path.name + ".tmp")
    block = 100_000  # messages per topic serialised at once (bounded memory)
    n = seconds * 1000
    with tmp.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="pocli bench")
        cids = []
        for topic, ty in TOPICS:
            sid = w.register_schema(ty, "ros2msg", store.generate_msgdef(ty, ros_version=2)[0].encode())
            cids.append(w.register_channel(topic, "cdr", sid))
        for a in range(0, n, block):
            t = T0 + np.arange(a, min(a + block, n), dtype=np.int64) * 1_000_000
            mats = [_fill(store, ty, templates[ty], t, rng) for _, ty in TOPICS]
            blobs = [m.tobytes() for m in mats]
            sizes = [m.shape[1] for m in mats]
            for i, ts in enumerate(t.tolist()):
                for k in range(3):
                    s = sizes[k]
                    w.add_message(
                        cids[k], log_time=ts, publish_time=ts, data=blobs[k][i * s : (i + 1) * s], sequence=a + i
                    )
        w.finish()
    tmp.rename(path)
    print(f"wrote {path.name} ({path.stat().st_size / 1e6:.0f} MB) in {time.perf_counter() - began:.1f} s", flush=True)
    return path


def summary_only(path: Path) -> int:
    from mcap.reader import make_reader

    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    return len(summary.chunk_indexes)


def cli(tree: Path, path: Path) -> Callable[[], Any]:
    env = {**os.environ, "PYTHONPATH": str(tree)}

    def run() -> Any:
        return subprocess.run(
            [sys.executable, "-m", "pocli", "inspect", str(path), "--json", os.devnull],
            cwd=tree,
            env=env,
            check=True,
            capture_output=True,
        )

    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=int, default=3600, help="length of the 1 kHz file (default 3600)")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/pocli-bench"), help="where generated files are kept")
    ap.add_argument("--base", type=Path, help="another pocli tree to time the same CLI call with")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    from pocli.inspect import inspect

    path = generate(args.cache, args.seconds)
    chunks = summary_only(path)
    res = inspect(path)  # warm-up, and what it found
    print(f"{path}: {path.stat().st_size / 1e6:.0f} MB, {chunks} chunks, {sum(t.count for t in res.topics)} messages")
    cases: dict[str, Callable[[], Any]] = {
        "mcap library: get_summary() (floor)": lambda: summary_only(path),
        "pocli inspect(), in process": lambda: inspect(path),
        "pocli inspect, CLI, fresh process": cli(ROOT, path),
    }
    if args.base is not None:
        cases["base tree: pocli inspect, CLI, fresh process"] = cli(args.base, path)
    times: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(args.rounds):  # interleaved, so load changes hit every case alike
        for name, fn in cases.items():
            began = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - began)
    floor = statistics.median(times["mcap library: get_summary() (floor)"])
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"  {name:<48} {med:8.3f} s median of {len(ts)}   {med / floor:8.1f}x the floor")
    cli_s = statistics.median(times["pocli inspect, CLI, fresh process"])
    if args.base is not None:
        base_s = statistics.median(times["base tree: pocli inspect, CLI, fresh process"])
        print(f"  CLI: base {base_s:.3f} s -> this tree {cli_s:.3f} s ({base_s / cli_s:.1f}x faster)")


if __name__ == "__main__":
    main()
