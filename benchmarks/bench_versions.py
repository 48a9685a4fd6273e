"""Reader speed of this checkout against another pocli tree, in the same run.

The container checks of docs/reliability.md (chunk CRCs, indexes checked against
the records, bounded decompression) must cost at most 10 % of the read. This
benchmark reads the same files with both trees, alternating fresh processes, and
prints the median times and peak memory and their ratio::

    git worktree add /tmp/base b07fc24          # pocli 0.1, before the checks
    python benchmarks/bench_ingest.py --scale 0.3 --only mcap --skip-mcap-ros2   # makes the files
    python benchmarks/bench_versions.py /tmp/base --cache /tmp/pocli-bench --rounds 5

Each read is ``pocli.io.read(FILE, ReadOptions(wanted=(force, velocity)))``, the
call ``pocli audit`` makes, in a fresh interpreter; the time excludes imports.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHILD = """
import json, resource, sys, time
sys.path.insert(0, sys.argv[1])
from pocli.io import ReadOptions, read
paths = ("/wrench.wrench.force", "/twist.twist.linear")
t = time.perf_counter()
rec = read(sys.argv[2], ReadOptions(wanted=paths))
dt = time.perf_counter() - t
n = sum(len(s) for s in rec.signals.values())
print(json.dumps({"s": dt, "rss_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "n": n}))
"""


def _one(tree: Path, path: Path) -> dict[str, float]:
    done = subprocess.run(
        [sys.executable, "-c", CHILD, str(tree), str(path)], capture_output=True, text=True, check=True
    )
    return dict(json.loads(done.stdout.strip().splitlines()[-1]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("base", type=Path, help="the other pocli tree (a git worktree)")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/pocli-bench"), help="bench_ingest's generated files")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    files = sorted(p for p in args.cache.iterdir() if p.suffix in (".mcap", ".bag") or p.name.endswith("_ros2"))
    if not files:
        print(f"no benchmark files in {args.cache}; run benchmarks/bench_ingest.py first", file=sys.stderr)
        return 2
    print(f"{'file':<32} {'base s':>8} {'this s':>8} {'ratio':>6} {'base MB':>8} {'this MB':>8}")
    for path in files:
        runs: dict[str, list[dict[str, float]]] = {"base": [], "this": []}
        for _ in range(args.rounds):
            runs["base"].append(_one(args.base, path))
            runs["this"].append(_one(ROOT, path))
        if runs["base"][0]["n"] != runs["this"][0]["n"]:
            print(f"{path.name}: the trees read different sample counts", file=sys.stderr)
            return 1
        b = statistics.median(r["s"] for r in runs["base"])
        t = statistics.median(r["s"] for r in runs["this"])
        bm = max(r["rss_MB"] for r in runs["base"])
        tm = max(r["rss_MB"] for r in runs["this"])
        print(f"{path.name:<32} {b:8.3f} {t:8.3f} {t / b:6.2f} {bm:8.0f} {tm:8.0f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
