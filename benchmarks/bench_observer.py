"""Observer benchmarks (issue 2), each a ratio against a baseline measured in the same run.

1. Energy of a 3-axis port over N samples (power + eq. 3) vs a bare np.cumsum over the
   same N precomputed products.
2. `pocli.audit_file` of a 1-hour 1 kHz 5-block CSV, end to end, vs
   `pandas.read_csv(engine="pyarrow")` of the same file.
3. Peak memory of that audit in a fresh process (peak of numpy/Python allocations by
   tracemalloc plus the peak of Arrow's memory pool; library code and numba's compiler
   are not counted) vs the size of the loaded arrays.

    python benchmarks/bench_observer.py            # full size: 10 M samples, 1 h at 1 kHz
    python benchmarks/bench_observer.py --scale 0.1
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

CACHE = Path(__file__).parent / ".cache"
# This checkout's pocli when no other is on the path (PYTHONPATH=TREE measures TREE, as bench_emit_mcap.py does).
sys.path.append(str(Path(__file__).resolve().parents[1]))


def best_of(fn: Callable[[], object], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_kernel(n: int, repeat: int) -> dict[str, float]:
    from pocli.observer import Clock, energy, port_power

    rng = np.random.default_rng(0)
    f = rng.standard_normal((n, 3))
    v = rng.standard_normal((n, 3))
    t = np.arange(n) * 1e-3
    t += rng.uniform(0, 1e-5, n)  # a jittery clock: the per-sample dt path
    clock = Clock.from_seconds(t)
    products = np.einsum("ij,ij->i", f, v)
    base = best_of(lambda: np.cumsum(products), repeat)
    ours = best_of(lambda: energy(port_power(f, v), clock, overwrite=True), repeat)
    uniform = Clock.from_seconds(np.arange(n) * 1e-3)
    uniform = Clock(uniform.t_s, np.full(n, 1e-3), 1e-3)  # what an int-ns 1 kHz clock gives
    ours_u = best_of(lambda: energy(port_power(f, v), uniform, overwrite=True), repeat)
    return {
        "n": n,
        "cumsum_s": base,
        "energy_s": ours,
        "ratio": ours / base,
        "energy_uniform_s": ours_u,
        "ratio_uniform": ours_u / base,
    }


NETWORK = """
[signals.v]
derive = "velocity"
from = "x"

[[block]]
name = "operator"
kind = "operator"
[[block.port]]
force = "f_op"
velocity = "v"
direction = "out"

[[block]]
name = "device"
kind = "device"
[[block.port]]
name = "op"
force = "f_op"
velocity = "v"
direction = "into"
[[block.port]]
name = "cmd"
force = "f_cmd"
velocity = "v"
direction = "into"

[[block]]
name = "fc"
kind = "friction_compensation"
[[block.port]]
force = "f_fc"
velocity = "v"
direction = "out"

[[block]]
name = "grav"
kind = "gravity_compensation"
[[block.port]]
force = "f_grav"
velocity = "v"
direction = "out"

[[block]]
name = "ve"
kind = "virtual_environment"
[[block.port]]
force = "f_ve"
velocity = "v_ve"
direction = "into"
position = "x"

[[connection]]
between = ["operator.p1", "device.op"]
"""


def make_csv(hours: float) -> Path:
    CACHE.mkdir(exist_ok=True)
    n = int(hours * 3600 * 1000)
    path = CACHE / f"run_{n}.csv"
    if path.exists():
        return path
    import pandas as pd

    rng = np.random.default_rng(42)
    t = np.arange(n) * 1e-3
    x = 0.05 * np.sin(2 * np.pi * 0.7 * t) + 1e-4 * rng.standard_normal(n)
    v = np.gradient(x, t)
    v_ve = np.repeat(v[::15], 15)[:n]
    f_ve = np.where(x > 0.03, 9e4 * (x - 0.03), 0.0)
    f_fc = 1.5 * np.sign(v)
    f_grav = np.full(n, 4.9)
    f_op = -2.0 * v + rng.standard_normal(n)
    f_cmd = f_fc + f_grav - f_ve
    df = pd.DataFrame(
        {"t": t, "x": x, "v_ve": v_ve, "f_ve": f_ve, "f_fc": f_fc, "f_grav": f_grav, "f_op": f_op, "f_cmd": f_cmd}
    )
    tmp = path.with_suffix(".tmp")
    df.to_csv(tmp, index=False, float_format="%.9g")
    tmp.rename(path)
    path.with_suffix(".pocli.toml").write_text(NETWORK)
    return path


_CHILD = """
import json, sys, time, tracemalloc
import numpy, pandas, pyarrow, pyarrow.csv, pocli, pocli.auditing, pocli.io.csv, pocli.observer
pocli.observer.active_intervals(numpy.sin(numpy.arange(300_000.0)), 0.1)  # load the compiled loop first
tracemalloc.start()
t0 = time.perf_counter()
r = pocli.audit_file(sys.argv[1])
dt = time.perf_counter() - t0
_, py_peak = tracemalloc.get_traced_memory()
arrow_peak = pyarrow.default_memory_pool().max_memory()
arrays = sum(s.values.nbytes + s.t_ns.nbytes for s in r.recording.signals.values())
print(json.dumps({"audit_s": dt, "numpy_peak": py_peak, "arrow_peak": arrow_peak, "arrays_bytes": arrays}))
"""


def bench_audit(hours: float, repeat: int) -> dict[str, float]:
    import pandas as pd

    import pocli

    path = make_csv(hours)
    base = best_of(lambda: pd.read_csv(path, engine="pyarrow"), repeat)
    ours = best_of(lambda: pocli.audit_file(path), repeat)
    # The child imports the pocli this process imported (PYTHONPATH's, else this checkout's).
    tree = str(Path(pocli.__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, (tree, os.environ.get("PYTHONPATH"))))}
    child = subprocess.run(
        [sys.executable, "-c", _CHILD, str(path)], capture_output=True, text=True, check=True, env=env
    )
    mem = json.loads(child.stdout)
    growth = mem["numpy_peak"] + mem["arrow_peak"]
    return {
        "rows": int(hours * 3600 * 1000),
        "file_MB": path.stat().st_size / 1e6,
        "read_csv_pyarrow_s": base,
        "audit_s": ours,
        "ratio": ours / base,
        "arrays_MB": mem["arrays_bytes"] / 1e6,
        "peak_growth_MB": growth / 1e6,
        "memory_ratio": growth / mem["arrays_bytes"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scale", type=float, default=1.0, help="shrink both problems (default 1 = full size)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    k = bench_kernel(int(10_000_000 * args.scale), args.repeat)
    print(
        f"energy, 3-axis port, {k['n']:,} samples: {k['energy_s'] * 1e3:.1f} ms (jittery clock), "
        f"{k['energy_uniform_s'] * 1e3:.1f} ms (uniform); bare np.cumsum {k['cumsum_s'] * 1e3:.1f} ms "
        f"-> ratio {k['ratio']:.2f}x / {k['ratio_uniform']:.2f}x (goal <= 3x)"
    )
    a = bench_audit(1.0 * args.scale, args.repeat)
    print(
        f"audit, 5-block CSV, {a['rows']:,} rows ({a['file_MB']:.0f} MB): {a['audit_s']:.2f} s; "
        f"pandas.read_csv(engine='pyarrow') {a['read_csv_pyarrow_s']:.2f} s -> ratio {a['ratio']:.2f}x (goal <= 2x)"
    )
    print(
        f"peak memory {a['peak_growth_MB']:.0f} MB for {a['arrays_MB']:.0f} MB of loaded arrays "
        f"-> {a['memory_ratio']:.2f}x (goal < 4x)"
    )


if __name__ == "__main__":
    main()
