"""Throughput of the passivity-controller recursion (issue 10, goal >= 100 M samples/s).

Runs :func:`pocli.controller.run` for four PC variants over the same N samples
(default 10 M, 1 kHz, one axis) and prints samples per second per variant next
to a baseline measured in the same process on the same data: a bare
``np.cumsum`` over the N force samples (a one-pass, memory-bound numpy
kernel). Compare the ratios, not the absolute numbers, across machines; on a
shared machine take the best of several repeats (``--repeat``). Times are the
CPU time of this process (``--clock cpu``, user + system, so page faults
count), which other processes on a shared machine barely disturb; ``--clock
wall`` for elapsed time.

Then it times :meth:`pocli.controller.PCVariant.step` (one sample, float
inputs, as a simulator calls it once a tick) with ``timeit``, next to
``run()`` over one sample in the same process.

``--tree PATH`` measures the pocli in another checkout (e.g. ``git worktree
add /tmp/base main``) with this same script, for a before/after table.

The first call of the compiled kernel in a process either compiles it (about
seconds) or loads it from numba's cache (``cache=True``, next to
pocli/controller.py); both costs are printed apart from the throughput.

Usage::

    python benchmarks/bench_replay.py            # 10 M samples
    python benchmarks/bench_replay.py --n 1000000 --repeat 5
    python benchmarks/bench_replay.py --tree /tmp/base   # the same on another checkout
"""

from __future__ import annotations

import argparse
import sys
import time
import timeit
from pathlib import Path

import numpy as np

_tree = sys.argv[sys.argv.index("--tree") + 1] if "--tree" in sys.argv[:-1] else None
sys.path.insert(0, str(Path(_tree).resolve() if _tree else Path(__file__).resolve().parents[1]))

from pocli import controller  # noqa: E402
from pocli.controller import PCVariant, run  # noqa: E402

VARIANTS = (
    "series",
    "series:beta=35,f_max=20",
    "parallel:beta=35,v_max=0.05",
    "hybrid:beta=35,f_max=20,v_max=0.05",
)


def _signals(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A noisy 1 kHz probe on an active port (a negative damper, -50 N·s/m, plus force noise)."""
    rng = np.random.default_rng(42)
    t = np.arange(n) * 1e-3
    v = 0.2 * np.sin(2 * np.pi * 1.3 * t) + 0.01 * rng.standard_normal(n)
    f2 = -50.0 * v + 5.0 * rng.standard_normal(n)
    return f2, v, np.full(n, 1e-3)


_CLOCK = {"cpu": time.process_time, "wall": time.perf_counter}
_clock = [time.process_time]  # set from --clock


def _best(fn: object, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = _clock[0]()
        fn()  # type: ignore[operator]
        best = min(best, _clock[0]() - t0)
    return best


def _per_call_us(fn: object, number: int) -> float:
    """Best of 5 timeit runs of ``number`` calls, in microseconds per call."""
    return min(timeit.repeat(fn, number=number, repeat=5, timer=_clock[0])) / number * 1e6  # type: ignore[arg-type]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=10_000_000, help="samples per run (default 10 M)")
    parser.add_argument("--repeat", type=int, default=3, help="repeats per measurement; the best is kept")
    parser.add_argument("--clock", choices=sorted(_CLOCK), default="cpu", help="cpu: this process's CPU time")
    parser.add_argument("--tree", help="the pocli checkout to measure (default: this one)")
    args = parser.parse_args(argv)
    n, repeat = args.n, args.repeat
    _clock[0] = _CLOCK[args.clock]
    print(f"pocli from {Path(controller.__file__).resolve().parents[1]}, clock {args.clock}")

    small = _signals(16)
    t0 = time.perf_counter()
    compiled = controller.kernel_is_compiled()
    run(PCVariant(), *small)
    first_call = time.perf_counter() - t0
    print(f"numba kernel: {'yes' if compiled else 'NO (plain Python fallback; expect ~0.15 M samples/s)'}")
    if compiled:
        import numba

        dispatcher = controller._compiled_kernel()
        stats = getattr(dispatcher, "stats", None)
        hits = getattr(stats, "cache_hits", {}) if stats is not None else {}
        source = "loaded from cache" if sum(hits.values()) else "compiled and cached"
        print(f"first call in this process (import numba + {source}): {first_call:.2f} s")
        t0 = time.perf_counter()
        fresh = numba.njit(cache=False, nogil=True, error_model="numpy")(controller._pc_kernel)
        saved = controller._COMPILED[:]
        controller._COMPILED[:] = [fresh]
        try:
            run(PCVariant(), *small)
        finally:
            controller._COMPILED[:] = saved
        print(f"compile without cache: {time.perf_counter() - t0:.2f} s (numba {numba.__version__})")

    f2, v, dt = _signals(n)
    base = _best(lambda: np.cumsum(f2), repeat)
    base_rate = n / base
    print(f"\n{n:,} samples, best of {repeat}")
    print(f"{'baseline np.cumsum(f2)':<40} {base_rate / 1e6:8.1f} M samples/s   1.00x")
    for spec in VARIANTS:
        variant = PCVariant.from_spec(spec)
        elapsed = _best(lambda variant=variant: run(variant, f2, v, dt), repeat)
        trace = run(variant, f2, v, dt)
        rate = n / elapsed
        acting = float(np.mean(trace.mode > 0))
        saturated = float(np.mean(trace.saturated))
        print(
            f"{spec:<40} {rate / 1e6:8.1f} M samples/s   {rate / base_rate:4.2f}x"
            f"   (acts on {acting:5.1%}, saturated {saturated:5.1%})"
        )

    print("\nPCVariant.step, one axis, float inputs (timeit, best of 5)")
    print(f"{'':<40} {'step':>10} {'run(1 sample)':>15}")
    for spec in VARIANTS:
        variant = PCVariant.from_spec(spec)
        state = variant.initial_state()
        one = (np.array([-2.0]), np.array([0.05]), np.array([1e-3]))
        step_us = _per_call_us(lambda variant=variant, state=state: variant.step(state, -2.0, 0.05, 1e-3), 20_000)
        run_us = _per_call_us(lambda variant=variant, one=one: run(variant, *one), 2_000)
        print(f"{spec:<40} {step_us:7.2f} us {run_us:12.2f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
