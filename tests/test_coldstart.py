"""Cold start: a small audit imports neither pandas, matplotlib, numba, pyarrow nor rosbags (issue 10).

benchmarks/bench_coldstart.py times it; these tests pin which modules each small run imports.
"""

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
HEAVY = (
    "pandas",
    "matplotlib",
    "numba",
    "pyarrow",
    "rosbags",
    "mcap",
    "json",
    "tempfile",
    "difflib",
    "tqdm",
    "dask",
    "distributed",
    "fsspec",
    "pocli.teleop",  # several logs or a channel only
    "pocli.multilog",
    "numpy.ma",  # np.median and np.unique import it: pocli.recording.median and distinct_count do not
    "yaml",  # a ROS 2 bag's metadata.yaml in the plain style: pocli.io.bagmeta
    "fractions",  # a gate's fleet statistic only (with decimal)
    "decimal",
    "isal",  # CRCs of 1 MiB or more only (pocli._crc)
    "concurrent.futures",  # an MCAP of 8 MiB or more to decompress (pocli.io.mcap._THREADED_BYTES)
)

# Runs the CLI in this interpreter, then prints its exit code and which heavy packages (and the few standard
# modules a small run does without) it imported; json only after looking.
CHILD = """
import sys
from pocli.cli import main
code = main(sys.argv[1:])
heavy = sorted(m for m in %r if m in sys.modules)
import json
print(json.dumps({"code": code, "heavy": heavy}))
"""


def _cli(*args: str) -> dict[str, object]:
    done = subprocess.run([sys.executable, "-c", CHILD % (HEAVY,), *args], capture_output=True, text=True, check=True)
    return dict(json.loads(done.stdout.strip().splitlines()[-1]))


SAMPLES = [
    "excalibur-contact-nopc.csv",  # a plain CSV: read without pyarrow
    "excalibur-contact-nopc.mcap",  # standard ROS 2 types: decoded without rosbags
    "haptic-delay-pc.bag",  # ROS 1
    "excalibur-delay-nopc-ros2",  # a ROS 2 bag (SQLite3)
]


@pytest.mark.parametrize("name", SAMPLES)
def test_a_small_audit_imports_no_heavy_package(name: str) -> None:
    got = _cli("audit", str(LOGS / name), "-q")
    assert got["code"] in (0, 1)  # 1: the sample's friction compensator is active
    assert got["heavy"] == []


@pytest.mark.parametrize("name", SAMPLES)
def test_a_small_audit_with_json_imports_only_json(name: str, tmp_path: Path) -> None:
    out = tmp_path / "audit.json"
    got = _cli("audit", str(LOGS / name), "--json", str(out), "-q")
    assert got["code"] in (0, 1)
    assert got["heavy"] == ["json", "tempfile"]  # the document, written atomically
    doc = json.loads(out.read_text())
    assert doc["samples"] > 900 and doc["blocks"], "the audit computed nothing"


def test_a_gate_of_a_small_run_imports_no_heavy_package(tmp_path: Path) -> None:
    budget = tmp_path / "budget.toml"
    budget.write_text('[[block]]\nname = "ve"\ngenerated_max_J = 1e9\n', encoding="utf-8")
    got = _cli("gate", str(LOGS / "excalibur-contact-nopc.mcap"), "--budget", str(budget), "-q")
    assert got["code"] == 0
    assert got["heavy"] == []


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


@pytest.mark.parametrize("name", ["wall-sine-nopc.csv", "excalibur-contact-nopc.mcap"])
def test_a_short_replay_runs_the_pc_as_plain_python_without_numba(name: str) -> None:
    # 3 k samples: importing numba and loading the kernel (0.3 s) would cost more than the whole replay.
    got = _cli("replay", str(LOGS / name), "--block", "ve", "--variant", "series", "-q")
    assert got["code"] in (0, 1)
    assert got["heavy"] == []


def test_the_probe_sees_pyarrow_and_rosbags_when_a_run_needs_them(tmp_path: Path) -> None:
    # The checks above could pass by never seeing an import: a CSV off the plain grammar (a NaN cell) is read by
    # pyarrow, and a ROS 2 type outside the standard ones is checked against rosbags' deserialiser.
    text = (LOGS / "wall-sine-nopc.csv").read_text(encoding="utf-8").splitlines()
    text[5] = ",".join(["nan" if i == 1 else c for i, c in enumerate(text[5].split(","))])
    csv = tmp_path / "run.csv"
    csv.write_text("\n".join(text) + "\n", encoding="utf-8")
    got = _cli("audit", str(csv), "--port", "ve=f_ve_N,v_m_s", "-q")
    assert got["code"] in (0, 1) and "pyarrow" in got["heavy"]
    from mcap_ros2.writer import Writer

    mcap = tmp_path / "custom.mcap"
    with mcap.open("wb") as fh:
        w = Writer(fh)
        schema = w.register_msgdef("p/msg/Sample", "float64 f\nfloat64 v\n")
        for i in range(2000):
            v = np.sin(i * 1e-2)
            w.write_message("/s", schema, {"f": -3.0 * v, "v": v}, log_time=10**9 + i * 10**6)
        w.finish()
    got = _cli("audit", str(mcap), "--port", "x=/s.f,/s.v", "-q")
    assert got["code"] in (0, 1) and "rosbags" in got["heavy"]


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


def _float_arrays(min_size: int) -> st.SearchStrategy[np.ndarray]:
    """1-D float64 arrays with NaNs, infinities, signed zeros and repeated values."""
    special = st.sampled_from([0.0, -0.0, 1e-3, 2e-3])
    return arrays(np.float64, st.integers(min_size, 60), elements=st.floats(width=64) | special)


@settings(max_examples=300, deadline=None)
@given(_float_arrays(1))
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


@settings(max_examples=300, deadline=None)
@given(_float_arrays(0))
def test_distinct_count_is_numpys_unique_size(x: np.ndarray) -> None:
    # The findings' count of speed levels without numpy.ma: NaNs count as one value, 0.0 and -0.0 as one.
    from pocli.recording import distinct_count

    assert distinct_count(x) == np.unique(x).size
    assert distinct_count(np.abs(x)) == np.unique(np.abs(x)).size


def test_a_fleet_without_a_table_imports_no_pandas_tqdm_or_dask() -> None:
    # Two worker processes, no --table and no terminal: no table library, no progress bar, no Dask here.
    got = _cli("audit", str(LOGS / SAMPLES[0]), str(LOGS / SAMPLES[2]), "--jobs", "2", "-q")
    assert got["code"] == 0
    assert not set(got["heavy"]) & {"pandas", "tqdm", "dask", "distributed", "fsspec"}
