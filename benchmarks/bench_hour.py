"""The hour audit: ``pocli audit`` of a 1 kHz wrench/twist/pose MCAP against the read + decompress floor.

The file is bench_inspect.py's (``--seconds 3600``: 10.8 M messages, zstd chunks),
audited with one 3-axis port (``/wrench.wrench.force`` with ``/twist.twist.linear``).
In the same run, interleaved:

- the floor: read the file chunk by chunk and zstd-decompress every chunk with the
  zstandard library (one thread; the chunk offsets from the summary, read with the
  mcap library);
- ``pocli audit FILE --port ... -q`` through the CLI in a fresh process, with its
  peak RSS (``wait4``'s ``ru_maxrss``) and CPU time (user + system, all threads);
- with ``--base TREE``, the same call of another tree (before/after).

Wall-clock ratios on a shared 2-core machine understate a 2-thread reader (its
second thread competes with other jobs), so the CPU times are printed too: the
floor's (one thread) against the audit's.

Usage::

    python benchmarks/bench_hour.py --seconds 300               # quick
    python benchmarks/bench_hour.py --base /tmp/base-speed      # the hour, before and after
    python benchmarks/bench_hour.py --cache /work/bench-mcapspeed   # an existing hour_3600s.mcap there

The file is ``CACHE/hour_{SECONDS}s.mcap``; it is generated only when missing.
"""

from __future__ import annotations

import argparse
import os
import statistics
import struct
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_inspect import generate  # noqa: E402

PORT = "dev=/wrench.wrench.force,/twist.twist.linear"


def floor(path: Path) -> int:
    """Read every chunk of the file and zstd-decompress it; returns the decompressed bytes."""
    import zstandard
    from mcap.reader import make_reader

    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
        assert summary is not None
        dctx = zstandard.ZstdDecompressor()
        total = 0
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            fh.seek(ci.chunk_start_offset)
            rec = fh.read(ci.chunk_length)
            (n,) = struct.unpack_from("<I", rec, 9 + 28)
            pos = 9 + 32 + n + 8  # header, times, sizes and CRC, compression name, records length
            assert ci.compression == "zstd"
            total += len(dctx.decompress(rec[pos:], max_output_size=ci.uncompressed_size))
    return total


def audit(tree: Path, path: Path) -> tuple[float, float, float]:
    """Wall seconds, peak RSS (MB) and CPU seconds of ``pocli audit`` in a fresh process."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    began = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "pocli", "audit", str(path), "--port", PORT, "-q"],
        cwd=tree,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    _, status, usage = os.wait4(proc.pid, 0)
    seconds = time.perf_counter() - began
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode() if proc.stderr else ""
    if proc.returncode not in (0, 1):
        raise SystemExit(f"pocli audit in {tree} exited {proc.returncode}: {err.strip()}")
    return seconds, usage.ru_maxrss / 1024, usage.ru_utime + usage.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=int, default=3600, help="length of the 1 kHz file (default 3600)")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/pocli-bench"), help="where generated files are kept")
    ap.add_argument("--base", type=Path, help="another pocli tree to time the same audit with")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    path = generate(args.cache, args.seconds)
    trees = {"this tree": ROOT} | ({"base tree": args.base} if args.base is not None else {})
    floors: list[tuple[float, float]] = []
    runs: dict[str, list[tuple[float, float, float]]] = {name: [] for name in trees}
    for _ in range(args.rounds):  # interleaved, so load changes hit every case alike
        began, cpu = time.perf_counter(), time.process_time()
        size = floor(path)
        floors.append((time.perf_counter() - began, time.process_time() - cpu))
        for name, tree in trees.items():
            runs[name].append(audit(tree, path))
    f = statistics.median(t for t, _ in floors)
    f_cpu = statistics.median(c for _, c in floors)
    print(f"{path}: {path.stat().st_size / 1e6:.0f} MB, {size / 1e6:.0f} MB of records")
    print(f"  floor: read + zstd-decompress every chunk     {f:8.3f} s median of {len(floors)}, CPU {f_cpu:6.3f} s")
    for name, got in runs.items():
        s = statistics.median(t for t, _, _ in got)
        cpu = statistics.median(c for _, _, c in got)
        rss = max(m for _, m, _ in got)
        print(
            f"  {name}: pocli audit, CLI, fresh process {s:8.3f} s   {s / f:5.2f}x the floor   "
            f"CPU {cpu:6.3f} s ({cpu / f_cpu:4.2f}x the floor's)   peak RSS {rss:6.0f} MB"
        )


if __name__ == "__main__":
    main()
