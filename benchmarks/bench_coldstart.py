"""Cold start: wall time of a fresh ``pocli`` process against ``python -c "import numpy"``, in one run.

Times, each in a fresh interpreter, best of ``--rounds``:

- ``python -c "import numpy"`` (the baseline: pocli cannot start faster than its one hard import),
- ``python -m pocli --help``,
- ``python -m pocli audit sample_logs/excalibur-contact-nopc.csv`` and ``... .mcap``, the ROS 1 bag
  ``haptic-delay-pc.bag`` and the ROS 2 bag ``excalibur-delay-nopc-ros2``,
- ``pocli gate`` of the sample MCAP against a one-rule budget, and ``pocli replay`` of
  ``wall-sine-nopc.csv`` (block ``ve``, a series PC),

and prints each as seconds and as a ratio against the baseline of the same run (the goal of
issue 10: an audit of a sample <= 2x the baseline). With ``--base TREE`` (another checkout, e.g.
``git worktree add /tmp/base-cold main``) the same commands run from that tree too, alternating
with this one, so before and after come from one run::

    python benchmarks/bench_coldstart.py --base /tmp/base-cold --rounds 7

Bytecode is cached (``PYTHONPYCACHEPREFIX`` in a temporary folder, one warm-up run per command),
as for an installed package; ``--no-bytecode`` compiles every module on every start instead (as
``PYTHONDONTWRITEBYTECODE=1`` with no ``__pycache__`` does). The last column names the heavy
packages (pandas, matplotlib, numba, pyarrow, rosbags, mcap) each command imported.

``--crossover`` measures where numba pays for itself: for runs of N samples, each in a fresh
process, the PC replay (``pocli.controller.run``, series PC with a threshold and a force limit)
and the observer's figures (``pocli.observer.figures``) with the plain path (``engine="python"``,
the numpy/turning-point path) against the compiled one *including* ``import numba`` and loading
the kernels from numba's cache (run once beforehand, so the cache is warm). The sample counts
where the compiled path starts winning set ``pocli._jit.JIT_MIN_SAMPLES``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("pandas", "matplotlib", "numba", "pyarrow", "rosbags", "mcap", "scipy")
# Runs pocli's CLI as `python -m pocli` does, then prints which heavy packages it imported.
PROBE = """
import runpy, sys
sys.argv = ["pocli", *sys.argv[1:]]
try:
    runpy.run_module("pocli", run_name="__main__", alter_sys=True)
except SystemExit:
    pass
finally:
    print("HEAVY " + ",".join(m for m in {heavy!r} if m in sys.modules), file=sys.stderr)
"""


def _commands(tmp: Path) -> dict[str, list[str]]:
    logs = ROOT / "sample_logs"
    mcap = str(logs / "excalibur-contact-nopc.mcap")
    budget = tmp / "budget.toml"
    budget.write_text('[[block]]\nname = "ve"\ngenerated_max_J = 1e9\n', encoding="utf-8")
    return {
        "pocli --help": ["--help"],
        "audit sample CSV": ["audit", str(logs / "excalibur-contact-nopc.csv")],
        "audit sample MCAP": ["audit", mcap],
        "audit ROS 1 bag": ["audit", str(logs / "haptic-delay-pc.bag")],
        "audit ROS 2 bag": ["audit", str(logs / "excalibur-delay-nopc-ros2")],
        "gate sample MCAP": ["gate", mcap, "--budget", str(budget), "-q"],
        "replay sample CSV": ["replay", str(logs / "wall-sine-nopc.csv"), "--block", "ve", "--variant", "series"],
    }


def _env(tree: Path | None, pycache: Path | None) -> dict[str, str]:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    if tree is not None:
        env["PYTHONPATH"] = str(tree)
    if pycache is None:
        env["PYTHONDONTWRITEBYTECODE"] = "1"
        env.pop("PYTHONPYCACHEPREFIX", None)
    else:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = str(pycache)
    return env


def _time(argv: list[str], env: dict[str, str], cwd: Path) -> float:
    t = time.perf_counter()
    done = subprocess.run(argv, env=env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, check=False)
    dt = time.perf_counter() - t
    if done.returncode not in (0, 1):  # 1: an audit that finds an active block
        raise SystemExit(f"{' '.join(argv)} failed ({done.returncode}): {done.stderr.decode()[-400:]}")
    return dt


def _heavy(args: list[str], env: dict[str, str], cwd: Path) -> str:
    done = subprocess.run(
        [sys.executable, "-c", PROBE.format(heavy=HEAVY), *args],
        env=env,
        cwd=cwd,
        capture_output=True,
        text=True,
        check=False,
    )
    lines = [ln for ln in done.stderr.splitlines() if ln.startswith("HEAVY ")]
    return (lines[-1][6:] or "-") if lines else "?"


# One fresh-process timing of the plain or the compiled path over n samples (a noisy 1 kHz probe).
CROSS = """
import sys, time
import numpy as np
sys.path.insert(0, sys.argv[1])
what, path, n = sys.argv[2], sys.argv[3], int(sys.argv[4])
rng = np.random.default_rng(42)
t = np.arange(n) * 1e-3
v = 0.2 * np.sin(2 * np.pi * 1.3 * t) + 0.01 * rng.standard_normal(n)
f2 = -50.0 * v + 5.0 * rng.standard_normal(n)
dt = np.full(n, 1e-3)
e = np.cumsum(f2 * v * dt)
t0 = time.perf_counter()
if what == "pc":
    from pocli.controller import PCVariant, run
    run(PCVariant.from_spec("series:beta=35,f_max=20"), f2, v, dt, engine="python" if path == "plain" else "numba")
else:
    from pocli import _jit
    from pocli.observer import Tolerances, active_intervals, scan
    jit = path == "compiled"
    if jit:
        _jit.JIT_MIN_SAMPLES["observer"] = 0
    scan(e, jit=jit)
    active_intervals(e, Tolerances().tol_J(1.0), jit=jit)
print(time.perf_counter() - t0)
"""
SIZES = {
    "pc": (1_000, 10_000, 30_000, 60_000, 100_000, 200_000, 1_000_000),
    "observer": (10_000, 100_000, 1_000_000, 2_000_000, 4_000_000, 8_000_000),
}


def _crossover(rounds: int, env: dict[str, str]) -> None:
    def once(what: str, path: str, n: int) -> float:
        argv = [sys.executable, "-c", CROSS, str(ROOT), what, path, str(n)]
        done = subprocess.run(argv, env=env, capture_output=True, text=True, check=True)
        return float(done.stdout.split()[-1])

    for what in ("pc", "observer"):
        once(what, "compiled", 1_000)  # compiles into numba's cache if it is cold
        print(f"\n{what}: seconds for N samples in a fresh process (compiled = import numba + cached load + run)")
        print(f"{'N':>10} {'plain s':>9} {'compiled s':>11} {'plain/compiled':>15}")
        for n in SIZES[what]:
            plain = min(once(what, "plain", n) for _ in range(rounds))
            comp = min(once(what, "compiled", n) for _ in range(rounds))
            print(f"{n:>10,} {plain:9.3f} {comp:11.3f} {plain / comp:15.2f}", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", type=Path, help="another pocli tree to time in the same run (before)")
    ap.add_argument("--rounds", type=int, default=7, help="fresh processes per command and tree (best is kept)")
    ap.add_argument("--no-bytecode", action="store_true", help="no cached bytecode: compile every module each start")
    ap.add_argument("--crossover", action="store_true", help="also time plain against compiled kernels by run length")
    args, _ = ap.parse_known_args()  # run_all.py passes --scale, which does not apply here
    trees = {"this": ROOT} if args.base is None else {"base": args.base.resolve(), "this": ROOT}
    with tempfile.TemporaryDirectory(prefix="pocli-coldstart-") as tmp:
        pycache = None if args.no_bytecode else Path(tmp)
        cwd = Path(tmp)
        base_env = _env(None, pycache)
        numpy_cmd = [sys.executable, "-c", "import numpy"]
        jobs: list[tuple[str, str, list[str], dict[str, str]]] = [("import numpy", "-", numpy_cmd, base_env)]
        for label, cli_args in _commands(Path(tmp)).items():
            for tree_name, tree in trees.items():
                jobs.append((label, tree_name, [sys.executable, "-m", "pocli", *cli_args], _env(tree, pycache)))
        for _, _, argv, env in jobs:  # warm-up: writes the bytecode cache, loads the OS file cache
            _time(argv, env, cwd)
        best = {(label, tree): float("inf") for label, tree, _, _ in jobs}
        for _ in range(args.rounds):
            for label, tree, argv, env in jobs:  # interleaved, so that load on the machine hits all alike
                best[label, tree] = min(best[label, tree], _time(argv, env, cwd))
        floor = best["import numpy", "-"]
        cache = "off" if pycache is None else "cached"
        print(f"python {sys.version.split()[0]}, best of {args.rounds}, bytecode {cache}")
        print(f"{'command':<20} {'tree':<5} {'s':>7} {'x numpy':>8}  heavy imports")
        for label, tree, argv, env in jobs:
            heavy = "-" if label == "import numpy" else _heavy(argv[3:], env, cwd)
            s = best[label, tree]
            print(f"{label:<20} {tree:<5} {s:7.3f} {s / floor:8.2f}  {heavy}", flush=True)
        if args.crossover:
            _crossover(max(2, args.rounds // 3), _env(None, pycache))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
