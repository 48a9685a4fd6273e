"""Table benchmark: reading one run as CSV, npz, Parquet, Feather and HDF5, against the libraries' own reads.

Writes (in a temporary directory) a 1000 s, 1 kHz run (``--scale 1``: 1 M rows) of
a time column, three scalars and a 14-axis array (ALOHA-like), in each format with
the real writers, then times, interleaved and repeated (median of ``--repeat``):

- ``pocli.io.read`` of every column of the file (the whole Recording: clock
  cleaned, values float64, issues checked);
- the baseline, in the same run: the library reading the same file into numpy
  (``np.load`` of every array, ``pyarrow.parquet.read_table``, ``pyarrow.feather.read_table``,
  ``h5py`` reading every dataset), which does none of pocli's checks.

The CSV row is pocli's CSV reader against ``pyarrow.csv.read_csv`` of the same file.

Usage::

    python benchmarks/bench_tables.py --scale 0.1
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pocli.io import read  # noqa: E402


def _time(fn: Callable[[], Any], repeat: int) -> float:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=float, default=1.0, help="1 = 1 M rows")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    import h5py
    import pandas as pd
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.feather as pf
    import pyarrow.parquet as pq

    n = max(10, int(1_000_000 * args.scale))
    rng = np.random.default_rng(1)
    t_ns = np.arange(n, dtype=np.int64) * 1_000_000
    v = rng.normal(size=n)
    q = rng.normal(size=(n, 14))
    scalars = {"t_ns": t_ns, "v": v, "fa": 20 * v, "fb": -15 * v}
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        wide = {**scalars, **{f"q{k}": q[:, k] for k in range(14)}}
        pd.DataFrame(wide).to_csv(root / "run.csv", index=False, float_format="%.17g")
        np.savez(root / "run.npz", **scalars, q=q)
        pq.write_table(
            pa.table({**scalars, "q": pa.FixedSizeListArray.from_arrays(q.ravel(), 14)}), root / "run.parquet"
        )
        pf.write_feather(
            pa.table({**scalars, "q": pa.FixedSizeListArray.from_arrays(q.ravel(), 14)}), root / "run.feather"
        )
        with h5py.File(root / "run.h5", "w") as h:
            for k, a in {**scalars, "q": q}.items():
                h[k] = a

        def h5_all() -> None:
            with h5py.File(root / "run.h5", "r") as h:
                for k in h:
                    h[k][()]

        def npz_all() -> None:
            with np.load(root / "run.npz", allow_pickle=False) as z:
                for k in z.files:
                    z[k]

        base: dict[str, Callable[[], Any]] = {
            "csv": lambda: pacsv.read_csv(root / "run.csv"),
            "npz": npz_all,
            "parquet": lambda: pq.read_table(root / "run.parquet"),
            "feather": lambda: pf.read_table(root / "run.feather"),
            "h5": h5_all,
        }
        print(f"{n} rows; median of {args.repeat}; ratio = pocli / baseline (same run)")
        print(f"{'format':<8} {'MB':>7} {'pocli s':>9} {'baseline s':>11} {'ratio':>7}")
        for fmt, fn in base.items():
            path = root / f"run.{fmt}"
            read(path)  # warm the imports
            fn()
            ours = _time(lambda path=path: read(path), args.repeat)
            theirs = _time(fn, args.repeat)
            size = path.stat().st_size / 1e6
            print(f"{fmt:<8} {size:7.1f} {ours:9.3f} {theirs:11.3f} {ours / theirs:7.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
