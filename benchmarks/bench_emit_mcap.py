"""``--emit-mcap`` cost (issue 10) as a ratio against the audit itself, measured in the same run.

The run is bench_observer.py's 1-hour 1 kHz 5-block CSV (``--hours`` scales it).
Times: ``pocli.audit_file`` of the CSV, then ``emit_mcap`` of that audit (all
samples), alternated ``--repeat`` times; the medians and their ratio. The goal is emit <= audit (ratio <= 1).
Also the CPU time of each (all threads: the audit's CSV parser and the
emitter's compression thread both use the second core), whose ratio moves less
than the wall-clock one when other jobs share the machine.
``--encoding cdr|json`` picks the per-sample encoding (default: the tree's default;
a tree before ``--emit-mcap-encoding`` wrote JSON), ``--level`` the zstd level,
``--compression zstd|lz4`` that of the chunks and ``--threads`` the compression
threads (default: one per CPU, at most 4; a tree before issue 10's part 4 has
no ``threads`` or ``compression`` parameter and compresses zstd on one thread).

The pocli tree measured is the one on ``sys.path``, so the same script measures
another checkout::

    python benchmarks/bench_emit_mcap.py                       # this tree, 1 h
    git worktree add /tmp/base-emit main
    PYTHONPATH=/tmp/base-emit python benchmarks/bench_emit_mcap.py --hours 0.05

(the writer before issue 10 costs about 14 us a message: run it on a shorter run;
the ratio is per sample, so it carries over.)
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(1, str(Path(__file__).parent))

from bench_observer import make_csv


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--encoding", choices=("cdr", "json"), help="per-sample encoding (default: the tree's)")
    ap.add_argument("--level", type=int, help="zstd level (default: the tree's)")
    ap.add_argument("--compression", choices=("zstd", "lz4"), help="of the chunks (default: the tree's, zstd)")
    ap.add_argument("--threads", type=int, help="compression threads (default: the tree's)")
    ap.add_argument("--json", action="store_true", help="print the figures as one JSON line")
    args = ap.parse_args()

    import pocli
    from pocli.report.emit_mcap import emit_mcap

    path = make_csv(args.hours)
    audits: list[float] = []
    emits: list[float] = []
    audit_cpu: list[float] = []
    emit_cpu: list[float] = []
    given = {"encoding": args.encoding, "level": args.level, "threads": args.threads, "compression": args.compression}
    options = {k: v for k, v in given.items() if v is not None}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "energy.mcap"
        result = None
        for _ in range(args.repeat):  # alternated, so that a busy machine slows both alike
            result = None  # one audit in memory at a time
            t, c = time.perf_counter(), time.process_time()
            result = pocli.audit_file(path)
            audits.append(time.perf_counter() - t)
            audit_cpu.append(time.process_time() - c)
            t, c = time.perf_counter(), time.process_time()
            emit_mcap(result, out, **options)
            emits.append(time.perf_counter() - t)
            emit_cpu.append(time.process_time() - c)
        audit_s, emit_s = statistics.median(audits), statistics.median(emits)
        assert result is not None
        size = out.stat().st_size
        from mcap.reader import make_reader

        with out.open("rb") as fh:
            summary = make_reader(fh).get_summary()
            assert summary is not None and summary.statistics is not None
            messages = summary.statistics.message_count
    figures = {
        "tree": str(Path(pocli.__file__).parents[1]),
        "samples": result.samples,
        "messages": messages,
        "audit_s": audit_s,
        "emit_s": emit_s,
        "ratio": emit_s / audit_s,
        "audit_cpu_s": statistics.median(audit_cpu),
        "emit_cpu_s": statistics.median(emit_cpu),
        "cpu_ratio": statistics.median(emit_cpu) / statistics.median(audit_cpu),
        "encoding": args.encoding or "default",
        "level": args.level,
        "threads": args.threads,
        "compression": args.compression,
        "us_per_message": emit_s / messages * 1e6,
        "file_MB": size / 1e6,
    }
    if args.json:
        print(json.dumps(figures))
        return
    print(
        f"{figures['tree']}: {result.samples} samples, {messages} messages: audit {audit_s:.2f} s, "
        f"emit {emit_s:.2f} s ({figures['us_per_message']:.2f} us a message, {size / 1e6:.0f} MB) "
        f"-> ratio {figures['ratio']:.2f}x (goal <= 1); CPU time {figures['emit_cpu_s']:.2f} s against "
        f"{figures['audit_cpu_s']:.2f} s, {figures['cpu_ratio']:.2f}x"
    )


if __name__ == "__main__":
    main()
