"""Cold start: a small audit imports neither pandas, matplotlib nor numba (issue 10; benchmarks/bench_coldstart.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

LOGS = Path(__file__).resolve().parent.parent / "sample_logs"
HEAVY = ("pandas", "matplotlib", "numba", "pyarrow.compute")

# Runs the CLI in this interpreter, then prints its exit code and which heavy packages it imported.
CHILD = """
import json, sys
from pocli.cli import main
code = main(sys.argv[1:])
print(json.dumps({"code": code, "heavy": sorted(m for m in %r if m in sys.modules)}))
"""


def _cli(*args: str) -> dict[str, object]:
    done = subprocess.run([sys.executable, "-c", CHILD % (HEAVY,), *args], capture_output=True, text=True, check=True)
    return dict(json.loads(done.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize("name", ["excalibur-contact-nopc.csv", "excalibur-contact-nopc.mcap"])
def test_a_small_audit_imports_no_pandas_matplotlib_or_numba(name: str, tmp_path: Path) -> None:
    out = tmp_path / "audit.json"
    got = _cli("audit", str(LOGS / name), "--json", str(out), "-q")
    assert got["code"] in (0, 1)  # 1: the sample's friction compensator is active
    assert got["heavy"] == []
    doc = json.loads(out.read_text())
    assert doc["samples"] > 1000 and doc["blocks"], "the audit computed nothing"


def test_the_probe_sees_pandas_once_a_frame_is_asked_for() -> None:
    # The check above could pass by never seeing an import: the same probe, with to_frame(), must see pandas.
    code = (
        "import sys\n"
        "from pocli import audit_file\n"
        f"r = audit_file({str(LOGS / 'excalibur-contact-nopc.csv')!r})\n"
        "print('pandas' in sys.modules)\n"
        "r.to_frame()\n"
        "print('pandas' in sys.modules, 'matplotlib' in sys.modules, 'numba' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.split() == ["False", "True", "False", "False"]


def test_a_short_replay_runs_the_pc_as_plain_python_without_numba() -> None:
    # 3 k samples: importing numba and loading the kernel (0.3 s) would cost more than the whole replay.
    got = _cli("replay", str(LOGS / "wall-sine-nopc.csv"), "--block", "ve", "--variant", "series", "-q")
    assert got["code"] in (0, 1)
    assert got["heavy"] == []


def test_the_compiled_kernels_start_at_their_measured_run_lengths() -> None:
    from pocli._jit import JIT_MIN_SAMPLES, use_compiled

    for kernel, n in JIT_MIN_SAMPLES.items():
        assert not use_compiled(n - 1, kernel)
        assert use_compiled(n, kernel)
    assert JIT_MIN_SAMPLES["pc"] < JIT_MIN_SAMPLES["observer"]  # the PC's plain path is 20x slower a sample


def test_auto_engine_gives_the_reference_numbers_on_either_side_of_the_threshold() -> None:
    from numpy.testing import assert_array_equal

    from pocli import _jit
    from pocli.controller import PCVariant, run

    rng = np.random.default_rng(7)
    n = 2_000
    v = 0.2 * np.sin(np.arange(n) * 2e-3) + 0.01 * rng.standard_normal(n)
    f2, dt = -50.0 * v + rng.standard_normal(n), np.full(n, 1e-3)
    pc = PCVariant.from_spec("series:beta=35,f_max=20")
    ref = run(pc, f2, v, dt, engine="python")
    saved = dict(_jit.JIT_MIN_SAMPLES)
    try:
        for threshold in (n + 1, n):  # plain, then compiled if numba is installed
            _jit.JIT_MIN_SAMPLES["pc"] = threshold
            got = run(pc, f2, v, dt)
            assert_array_equal(got.energy_J, ref.energy_J)
            assert_array_equal(got.fpc, ref.fpc)
    finally:
        _jit.JIT_MIN_SAMPLES.update(saved)


@settings(max_examples=300, deadline=None)
@given(
    arrays(
        np.float64,
        st.integers(1, 60),
        elements=st.floats(allow_nan=True, allow_infinity=True, width=64) | st.sampled_from([0.0, -0.0, 1e-3, 1e-3]),
    )
)
def test_median_is_numpys_median_bit_for_bit(x: np.ndarray) -> None:
    # The audit's median (dt_0, the median step) without numpy.ma: the same float, NaN and sign of zero included.
    from pocli.recording import median

    with np.errstate(all="ignore"):  # two huge middle values overflow in the mean, in both
        want = np.median(x)
        got = median(x.copy())
    assert np.array_equal(got, want, equal_nan=True)
    assert np.signbit(got) == np.signbit(want) or np.isnan(want)
    ints = np.round(np.nan_to_num(x, posinf=1e15, neginf=-1e15) % 1e6).astype(np.int64)
    assert median(ints) == np.median(ints)
