"""Tables: npy/npz, Parquet, Feather, HDF5 and headerless CSV give the CSV reader's Recording and figures."""

from __future__ import annotations

import json
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.feather as pf
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_array_equal

from pocli.auditing import audit_file
from pocli.cli import main
from pocli.errors import NetworkFileError, RecordingError, UsageError
from pocli.io import ReadOptions, read
from pocli.network import Network

NET = """
[[block]]
name = "damper"
[[block.port]]
force = "fa"
velocity = "v"
direction = "into"

[[block]]
name = "pump"
[[block.port]]
force = "fb"
velocity = "v"
direction = "into"
"""


def _run(n: int = 300, seed: int = 9) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3 + rng.uniform(0, 2e-4, n)
    v = np.sin(2 * np.pi * 3 * t) + 0.1 * rng.normal(size=n)
    return {"t": t, "v": v, "fa": 20.0 * v, "fb": -15.0 * v}


def _csv(path: Path, cols: dict[str, np.ndarray]) -> None:
    pd.DataFrame(cols).to_csv(path, index=False, float_format="%.17g")


def _npz(path: Path, cols: dict[str, np.ndarray]) -> None:
    np.savez(path, **cols)


def _npy(path: Path, cols: dict[str, np.ndarray]) -> None:  # a structured array: a table of its fields
    arr = np.zeros(len(next(iter(cols.values()))), dtype=[(k, v.dtype) for k, v in cols.items()])
    for k, v in cols.items():
        arr[k] = v
    np.save(path, arr)


def _parquet(path: Path, cols: dict[str, np.ndarray]) -> None:
    pq.write_table(pa.table(cols), path, row_group_size=97)


def _feather(path: Path, cols: dict[str, np.ndarray]) -> None:
    pf.write_feather(pa.table(cols), path, chunksize=101)


def _hdf5(path: Path, cols: dict[str, np.ndarray]) -> None:
    with h5py.File(path, "w") as h:
        for k, v in cols.items():
            h.create_dataset(k, data=v, chunks=True, compression="gzip")


WRITERS: dict[str, Callable[[Path, dict[str, np.ndarray]], None]] = {
    "npz": _npz,
    "npy": _npy,
    "parquet": _parquet,
    "feather": _feather,
    "h5": _hdf5,
}


def _figures(path: Path, network: Network | str = NET, **kw: Any) -> dict[str, Any]:
    net = network if isinstance(network, Network) else Network.from_dict(_toml(network))
    doc = json.loads(audit_file(path, net, **kw).to_json())
    return {k: doc[k] for k in ("blocks", "ports", "links", "samples")}


def _toml(text: str) -> dict[str, Any]:
    import tomllib

    return tomllib.loads(text)


@pytest.mark.parametrize("fmt", list(WRITERS))
def test_each_format_gives_the_csv_figures_bit_for_bit(tmp_path: Path, fmt: str) -> None:
    cols = _run()
    _csv(tmp_path / "run.csv", cols)
    WRITERS[fmt](tmp_path / f"run.{fmt}", cols)
    ref = _figures(tmp_path / "run.csv")
    got = _figures(tmp_path / f"run.{fmt}")
    assert got == ref
    verdicts = {b["name"]: b["verdict"] for b in got["blocks"]}
    assert verdicts == {"damper": "passive", "pump": "active"}
    rec = read(tmp_path / f"run.{fmt}")
    assert rec.metadata["format"] == {"h5": "hdf5"}.get(fmt, fmt)
    csv_rec = read(tmp_path / "run.csv")
    name = "/v" if fmt == "h5" else "v"
    assert_array_equal(rec[name].t_ns, csv_rec["v"].t_ns)
    assert_array_equal(rec[name].values, csv_rec["v"].values)
    assert rec.topics[name].msgtype == "float64" and rec.topics[name].count == 300
    assert rec.signal_sources[name].topic == name


def test_hdf5_signals_are_dataset_paths(tmp_path: Path) -> None:
    cols = _run()
    with h5py.File(tmp_path / "run.h5", "w") as h:
        for k, v in cols.items():
            h[f"/obs/{k}"] = v
    net = NET.replace('"fa"', '"/obs/fa"').replace('"fb"', '"/obs/fb"').replace('"v"', '"/obs/v"')
    _csv(tmp_path / "run.csv", cols)
    assert _figures(tmp_path / "run.h5", net) == _figures(tmp_path / "run.csv")
    assert read(tmp_path / "run.h5").metadata["time_column"] == "/obs/t"


@settings(max_examples=20, deadline=None, derandomize=True)
@given(
    n=st.integers(2, 60),
    seed=st.integers(0, 2**32 - 1),
    scale=st.floats(1e-3, 1e3),
    step_ms=st.sampled_from([0.1, 1.0, 2.5]),
)
def test_random_runs_are_identical_in_every_format(n: int, seed: int, scale: float, step_ms: float) -> None:
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.5, 1.5, n)) * step_ms * 1e-3
    v = rng.normal(size=n) * scale
    cols = {"t": t, "v": v, "fa": rng.uniform(0, 50, n) * v, "fb": -rng.uniform(0, 50, n) * v}
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        _csv(root / "run.csv", cols)
        ref = _figures(root / "run.csv")
        for fmt, write in WRITERS.items():
            write(root / f"run.{fmt}", cols)
            assert _figures(root / f"run.{fmt}") == ref, fmt


# ---- multi-axis columns: ALOHA HDF5, LeRobot Parquet -------------------------


def _aloha(path: Path, n: int = 250, seed: int = 3) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    qvel = rng.normal(size=(n, 14))
    effort = qvel * rng.uniform(-2, 5, 14)  # a damper per joint, some of them negative (active)
    with h5py.File(path, "w") as h:
        h["/observations/qpos"] = np.cumsum(qvel, axis=0) * 0.02
        h["/observations/qvel"] = qvel
        h["/observations/effort"] = effort
        h["/action"] = rng.normal(size=(n, 14))
        h.create_dataset("/observations/images/cam_high", shape=(n, 48, 64, 3), dtype=np.uint8)
        h.attrs["sim"] = False
    return {"qvel": qvel, "effort": effort}


ALOHA_NET = """
[recording]
rate_hz = 50

[[block]]
name = "arm"
kind = "device"
[[block.port]]
force = "/observations/effort"
velocity = "/observations/qvel"
direction = "into"

[[block]]
name = "j3"
[[block.port]]
force = "/observations/effort[3]"
velocity = "/observations/qvel[3]"
direction = "into"
"""


def test_aloha_episode_datasets_are_multi_axis_signals(tmp_path: Path) -> None:
    data = _aloha(tmp_path / "episode_0.hdf5")
    # the same numbers as a CSV with an exact integer clock of 50 Hz
    n = data["qvel"].shape[0]
    cols: dict[str, np.ndarray] = {"t_ns": np.arange(n, dtype=np.int64) * 20_000_000}
    for k in range(14):
        cols[f"e{k}"], cols[f"v{k}"] = data["effort"][:, k], data["qvel"][:, k]
    _csv(tmp_path / "aloha.csv", cols)
    csv_net = ALOHA_NET.replace("[recording]\nrate_hz = 50\n", "")
    csv_net = csv_net.replace('"/observations/effort"', json.dumps([f"e{k}" for k in range(14)]))
    csv_net = csv_net.replace('"/observations/qvel"', json.dumps([f"v{k}" for k in range(14)]))
    csv_net = csv_net.replace('"/observations/effort[3]"', '"e3"').replace('"/observations/qvel[3]"', '"v3"')
    got = _figures(tmp_path / "episode_0.hdf5", Network.from_dict(_toml(ALOHA_NET)))
    ref = _figures(tmp_path / "aloha.csv", Network.from_dict(_toml(csv_net)))
    assert [b["energy_final_J"] for b in got["blocks"]] == [b["energy_final_J"] for b in ref["blocks"]]
    assert [b["generated_max_J"] for b in got["blocks"]] == [b["generated_max_J"] for b in ref["blocks"]]
    arm = next(p for p in got["ports"] if p["name"].startswith("arm"))
    assert len(arm["axes"]) == 14
    rec = read(tmp_path / "episode_0.hdf5", ReadOptions(rate_hz=50))
    assert rec["/observations/qvel"].values.shape == (n, 14)
    assert rec.topics["/observations/images/cam_high"].msgtype == "uint8[48,64,3]"
    assert "/observations/images/cam_high" not in rec.signals  # listed, never read
    assert [i.code for i in rec.issues] == ["clock_assumed"]
    assert rec.issues[0].count == n
    assert_array_equal(np.diff(rec["/action"].t_ns), 20_000_000)


def test_aloha_through_the_cli_audit_and_inspect(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _aloha(tmp_path / "ep.hdf5")
    (tmp_path / "ep.pocli.toml").write_text(ALOHA_NET)
    out = tmp_path / "a.json"
    assert main(["audit", str(tmp_path / "ep.hdf5"), "--json", str(out), "-q"]) == 0
    doc = json.loads(out.read_text())
    assert doc["format"] == "hdf5" and {b["name"] for b in doc["blocks"]} == {"arm", "j3"}
    assert "clock_assumed" in {f["code"] for f in doc["findings"]}
    port = "--port=q=/observations/effort[1],/observations/qvel[1]"
    assert main(["audit", str(tmp_path / "ep.hdf5"), "-n", str(tmp_path / "none.toml"), "-q"]) == 2
    capsys.readouterr()
    (tmp_path / "ep.pocli.toml").unlink()
    assert main(["audit", str(tmp_path / "ep.hdf5"), port, "-q"]) == 2
    assert "rate_hz" in capsys.readouterr().err
    assert main(["audit", str(tmp_path / "ep.hdf5"), port, "--rate-hz", "50", "-q"]) == 0
    assert main(["inspect", str(tmp_path / "ep.hdf5"), "--rate-hz", "50", "--json", "-"]) == 0
    found = json.loads(capsys.readouterr().out)
    topics = {t["topic"]: t for t in found["topics"]}
    assert topics["/observations/qvel"]["type"] == "float64[14]"
    assert topics["/observations/qvel"]["signals"] == ["/observations/qvel"]
    assert topics["/observations/qvel"]["rate_hz"] == pytest.approx(50.0)
    assert topics["/observations/images/cam_high"]["signals"] == []
    assert main(["inspect", str(tmp_path / "ep.hdf5")]) == 2
    assert "rate_hz" in capsys.readouterr().err


def test_lerobot_parquet_list_columns_are_axes(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    n = 120
    state, action = rng.normal(size=(n, 6)), rng.normal(size=(n, 6))
    ts = (np.arange(n) / 30).astype(np.float32)
    table = pa.table(
        {
            "observation.state": pa.array(list(state), type=pa.list_(pa.float32())),
            "action": pa.array(list(action), type=pa.list_(pa.float32(), 6)),
            "timestamp": ts,
            "frame_index": np.arange(n),
            "task": pa.array(["pick"] * n),
        }
    )
    pq.write_table(table, tmp_path / "episode_000000.parquet", row_group_size=50)
    rec = read(tmp_path / "episode_000000.parquet")
    assert rec["observation.state"].values.shape == (n, 6)
    assert_array_equal(rec["observation.state"].values, state.astype(np.float32).astype(np.float64))
    assert_array_equal(rec["action"].values, action.astype(np.float32).astype(np.float64))
    assert rec.topics["task"].msgtype == "string" and "task" not in rec.signals
    assert rec.metadata["time_column"] == "timestamp"
    one = read(tmp_path / "episode_000000.parquet", ReadOptions(wanted=("observation.state[2]", "action[-1]")))
    assert_array_equal(one["observation.state[2]"].values, state[:, 2].astype(np.float32))
    assert_array_equal(one["action[-1]"].values, action[:, 5].astype(np.float32))
    # the same arrays in an .npz give the same figures
    np.savez(
        tmp_path / "same.npz",
        timestamp=ts,
        **{"observation.state": state.astype(np.float32), "action": action.astype(np.float32)},
    )
    net = (
        '[[block]]\nname = "arm"\n[[block.port]]\nforce = "action"\nvelocity = "observation.state"\n'
        'direction = "into"\n[[block]]\nname = "j0"\n[[block.port]]\nforce = "action[0]"\n'
        'velocity = "observation.state[0]"\ndirection = "into"\n'
    )
    assert _figures(tmp_path / "episode_000000.parquet", net) == _figures(tmp_path / "same.npz", net)


def test_arrow_timestamp_column_states_its_unit(tmp_path: Path) -> None:
    n = 50
    t = pa.array(1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 1_000_000, type=pa.timestamp("ns"))
    pq.write_table(pa.table({"stamp": t, "v": np.ones(n)}), tmp_path / "r.parquet")
    rec = read(tmp_path / "r.parquet")
    assert rec.metadata["time_unit"] == "ns" and "type" in rec.metadata["time_unit_source"]
    assert rec.t0_ns == 1_700_000_000_000_000_000  # exact: an integer clock is never rounded through float64
    assert_array_equal(np.diff(rec["v"].t_ns), 1_000_000)


# ---- headerless CSV, [recording] columns and rate_hz --------------------------


def test_headerless_csv_with_columns_and_rate(tmp_path: Path) -> None:
    cols = _run(200)
    del cols["t"]
    body = "".join(f"{a:.17g},{b:.17g},{c:.17g}\n" for a, b, c in zip(cols["v"], cols["fa"], cols["fb"], strict=True))
    (tmp_path / "raw.csv").write_text(body)
    net = '[recording]\ncolumns = ["v", "fa", "fb"]\nrate_hz = 1000\n' + NET
    got = _figures(tmp_path / "raw.csv", net)
    _csv(tmp_path / "ref.csv", {"t_ns": np.arange(200, dtype=np.int64) * 1_000_000, **cols})
    assert got == _figures(tmp_path / "ref.csv")
    rec = read(tmp_path / "raw.csv", ReadOptions(columns=("v", "fa", "fb"), rate_hz=1000))
    assert len(rec["v"]) == 200  # the first line is data
    assert rec.issues[0].code == "clock_assumed" and rec.metadata["time_unit_source"].startswith("assumed")
    with pytest.raises(RecordingError, match="first line has 4 fields, but \\[recording\\] columns names 3"):
        read(tmp_path / "ref.csv", ReadOptions(columns=("v", "fa", "fb")))
    bad = tmp_path / "bad.csv"
    bad.write_text("1,2\n3,x\n")
    with pytest.raises(RecordingError, match="line 2, column 2"):
        read(bad, ReadOptions(columns=("v", "f"), rate_hz=10))


def test_npy_array_needs_its_column_names(tmp_path: Path) -> None:
    cols = _run(100)
    np.save(tmp_path / "a.npy", np.column_stack([cols["t"], cols["v"], cols["fa"], cols["fb"]]))
    with pytest.raises(RecordingError, match="without column names"):
        read(tmp_path / "a.npy")
    with pytest.raises(RecordingError, match="names 3 columns"):
        read(tmp_path / "a.npy", ReadOptions(columns=("t", "v", "fa")))
    net = '[recording]\ncolumns = ["t", "v", "fa", "fb"]\n' + NET
    _csv(tmp_path / "run.csv", cols)
    assert _figures(tmp_path / "a.npy", net) == _figures(tmp_path / "run.csv")
    with pytest.raises(UsageError, match="drop columns"):
        np.savez(tmp_path / "z.npz", **cols)
        read(tmp_path / "z.npz", ReadOptions(columns=("a",)))


def test_rate_and_time_column_together_is_an_error(tmp_path: Path) -> None:
    cols = _run(20)
    _npz(tmp_path / "r.npz", cols)
    _csv(tmp_path / "r.csv", cols)
    for p in (tmp_path / "r.npz", tmp_path / "r.csv"):
        with pytest.raises(RecordingError, match="has a time column 't', and rate_hz = 100 was given"):
            read(p, ReadOptions(rate_hz=100))


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("rate_hz = 0", "rate_hz must be > 0"),
        ("rate_hz = true", "rate_hz must be a finite number"),
        ("rate_hz = nan", "rate_hz must be a finite number"),
        ("rate_hz = inf", "rate_hz must be a finite number"),
        ('rate_hz = "200"', "rate_hz must be a finite number"),
        ('columns = "t,x"', "columns must be a list of column names"),
        ("columns = []", "columns must be a list of column names"),
        ('columns = ["t", "t"]', "names 't' twice"),
        ('colums = ["t"]', "unknown key 'colums'.*columns"),
    ],
)
def test_recording_keys_are_checked(text: str, match: str) -> None:
    with pytest.raises(NetworkFileError, match=match):
        Network.from_dict(_toml(f"[recording]\n{text}\n" + NET))


def test_read_options_check_rate_and_columns() -> None:
    with pytest.raises(UsageError, match="rate_hz must be > 0"):
        ReadOptions(rate_hz=-1)
    with pytest.raises(UsageError, match="more than once"):
        ReadOptions(columns=("a", "a"))
    assert ReadOptions(columns=["a", "b"]).columns == ("a", "b")  # type: ignore[arg-type]


def test_cli_rate_hz_is_checked(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _npz(tmp_path / "r.npz", _run(20))
    with pytest.raises(SystemExit) as err:
        main(["audit", str(tmp_path / "r.npz"), "--port", "a=fa,v", "--rate-hz", "-3"])
    assert err.value.code == 2


# ---- several files of one run: the documented conversion -----------------------


def test_panda_text_files_through_the_documented_npz_conversion(tmp_path: Path) -> None:
    rng = np.random.default_rng(11)
    n = 400
    t = np.arange(n) * 1e-3
    dq = rng.normal(size=(n, 7))
    tau = dq * rng.uniform(0.5, 3, 7)
    q = np.cumsum(dq, axis=0) * 1e-3
    for name, arr in (("time", t), ("positions", q), ("velocities", dq), ("torques", tau)):
        np.savetxt(tmp_path / f"{name}.txt", arr, fmt="%.17g")  # whitespace text, one row per sample
    # docs/formats.md, "Several files of one run": the conversion it documents
    load = np.loadtxt
    p = tmp_path
    np.savez(
        p / "run.npz",
        t=load(p / "time.txt"),
        q=load(p / "positions.txt"),
        dq=load(p / "velocities.txt"),
        tau=load(p / "torques.txt"),
    )
    net = (
        '[[block]]\nname = "arm"\nkind = "device"\n[[block.port]]\nforce = "tau"\nvelocity = "dq"\ndirection = "into"\n'
    )
    got = _figures(tmp_path / "run.npz", net)
    cols: dict[str, np.ndarray] = {"t": t}
    for k in range(7):
        cols[f"tau{k}"], cols[f"dq{k}"] = tau[:, k], dq[:, k]
    _csv(tmp_path / "run.csv", cols)
    ref_net = net.replace('"tau"', json.dumps([f"tau{k}" for k in range(7)]))
    ref_net = ref_net.replace('"dq"', json.dumps([f"dq{k}" for k in range(7)]))
    ref = _figures(tmp_path / "run.csv", ref_net)
    assert got["blocks"][0]["energy_final_J"] == ref["blocks"][0]["energy_final_J"]
    assert got["blocks"][0]["verdict"] == "passive"
    expected = float(np.sum((tau * dq).sum(axis=1)[1:] * np.diff(t)))
    assert got["blocks"][0]["energy_final_J"] == pytest.approx(expected, rel=0.05)


# ---- reliability: what a hostile or broken table gives -------------------------


def test_npy_objects_are_never_unpickled(tmp_path: Path) -> None:
    np.save(tmp_path / "o.npy", np.array([{"a": 1}, None], dtype=object), allow_pickle=True)
    with pytest.raises(RecordingError, match="does not unpickle"):
        read(tmp_path / "o.npy", ReadOptions(columns=("x",)))
    np.savez(tmp_path / "o.npz", t=np.arange(3.0), v=np.array([1, "x", None], dtype=object))
    with pytest.raises(RecordingError, match="does not unpickle"):
        read(tmp_path / "o.npz")


def _npy_header(shape: tuple[int, ...], dtype: str = "<f8") -> bytes:
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False, "shape": shape})
    return buf.getvalue()


def test_huge_declared_shapes_allocate_nothing(tmp_path: Path) -> None:
    (tmp_path / "big.npy").write_bytes(_npy_header((10**12, 3)) + b"\0" * 64)
    with pytest.raises(RecordingError, match=r"declares \(1000000000000, 3\)"):
        read(tmp_path / "big.npy", ReadOptions(columns=("t", "v", "f")))
    (tmp_path / "cut.npy").write_bytes(_npy_header((1000, 3)) + b"\0" * 64)
    with pytest.raises(RecordingError, match="holds only 64 bytes; the file is cut short"):
        read(tmp_path / "cut.npy", ReadOptions(columns=("t", "v", "f")))
    import zipfile

    with zipfile.ZipFile(tmp_path / "big.npz", "w") as z:
        z.writestr("t.npy", _npy_header((10**11,)) + b"\0" * 80)
    with pytest.raises(RecordingError, match=r"declares|cut short"):
        read(tmp_path / "big.npz")
    with h5py.File(tmp_path / "big.h5", "w") as h:
        h["t"] = np.arange(10.0)
        h.create_dataset("v", shape=(10**10, 14), dtype="f8", chunks=(1000, 14))  # declared, never written
    with pytest.raises(RecordingError, match="'/v' declares"):
        read(tmp_path / "big.h5", ReadOptions(wanted=("/v",)))


def test_broken_containers_are_one_line_errors(tmp_path: Path) -> None:
    cases = {
        "a.npy": b"not an array at all",
        "b.npz": b"PK\x03\x04 this is no zip",
        "c.parquet": b"PAR1garbagePAR1",
        "d.feather": b"ARROW1\0\0garbage",
        "e.h5": b"\x89HDF\r\n\x1a\n" + b"\0" * 40,
    }
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(RecordingError, match=r"not a readable|not a .npy|cannot be read"):
            read(tmp_path / name, ReadOptions(columns=("t",)) if name.endswith(".npy") else ReadOptions())
    import zipfile

    with zipfile.ZipFile(tmp_path / "m.npz", "w") as z:
        z.writestr("readme.txt", "hello")
    with pytest.raises(RecordingError, match=r"'readme.txt', which is not a .npy array"):
        read(tmp_path / "m.npz")


def test_ragged_columns_and_lists(tmp_path: Path) -> None:
    np.savez(tmp_path / "r.npz", t=np.arange(100) * 1e-3, v=np.ones(90), f=np.ones(100))
    with pytest.raises(RecordingError, match="column 'v' has 90 rows where the time column 't' has 100"):
        read(tmp_path / "r.npz")
    ok = read(tmp_path / "r.npz", ReadOptions(wanted=("f",)))
    assert len(ok["f"]) == 100
    lists = [[1.0, 2.0]] * 10 + [[1.0]] + [[1.0, 2.0]] * 5
    pq.write_table(
        pa.table({"t": np.arange(16) * 1e-3, "v": np.ones(16), "s": pa.array(lists)}), tmp_path / "r.parquet"
    )
    with pytest.raises(RecordingError, match=r"different lengths .*row 10 differs"):
        read(tmp_path / "r.parquet", ReadOptions(wanted=("s",)))
    assert "s" not in read(tmp_path / "r.parquet").signals  # listed without a signal
    with h5py.File(tmp_path / "r.h5", "w") as h:
        h["t"], h["v"], h["f"], h["calib/k"] = np.arange(10.0), np.ones(10), np.ones(9), np.ones(7)
    rec = read(tmp_path / "r.h5")  # an HDF5 file may hold other arrays: listed, no signal
    assert set(rec.signals) == {"/v"} and rec.topics["/calib/k"].count == 7
    with pytest.raises(RecordingError, match="column '/f' has 9 rows where the time column '/t' has 10"):
        read(tmp_path / "r.h5", ReadOptions(wanted=("/f", "/v")))
    with h5py.File(tmp_path / "q.h5", "w") as h:
        h["v"], h["f"], h["calib"] = np.ones(10), np.ones(10), np.ones(3)
    assert len(read(tmp_path / "q.h5", ReadOptions(rate_hz=10))["/v"]) == 10
    assert len(read(tmp_path / "q.h5", ReadOptions(rate_hz=10, wanted=("calib",)))["calib"]) == 3


def test_non_finite_and_unsorted_rows_are_reported(tmp_path: Path) -> None:
    cols = _run(50)
    cols["v"][[3, 7]] = np.nan
    cols["fa"][5] = np.inf
    cols["t"][[20, 21]] = cols["t"][[21, 20]]
    q = np.ones((50, 3))
    q[9, 1] = np.nan
    np.savez(tmp_path / "r.npz", q=q, **cols)
    rec = read(tmp_path / "r.npz")
    codes = [i.code for i in rec.issues]
    assert "timestamps_unsorted" in codes and codes.count("non_finite_values") == 3
    assert len(rec["v"]) == 48 and len(rec["fa"]) == 49 and len(rec["q"]) == 49
    assert np.isfinite(rec["q"].values).all()
    assert bool(np.all(np.diff(rec["v"].t_ns) > 0))
    _csv(tmp_path / "r.csv", cols)
    csv_rec = read(tmp_path / "r.csv")
    for name in ("v", "fa", "fb"):
        assert_array_equal(rec[name].values, csv_rec[name].values)
        assert_array_equal(rec[name].t_ns, csv_rec[name].t_ns)
    issue = next(i for i in rec.issues if i.code == "non_finite_values" and i.signal == "q")
    assert issue.rows == (9,) and "rows (an axis or more)" in issue.message


def test_hdf5_links_out_of_the_file_are_not_followed(tmp_path: Path) -> None:
    with h5py.File(tmp_path / "other.h5", "w") as h:
        h["v"] = np.ones(10)
    with h5py.File(tmp_path / "r.h5", "w") as h:
        h["t"], h["f"] = np.arange(10) * 1e-3, np.ones(10)
        h["ext"] = h5py.ExternalLink(str(tmp_path / "other.h5"), "/v")
        h["soft"] = h5py.SoftLink("/f")
        layout = h5py.VirtualLayout(shape=(10,), dtype="f8")
        layout[:] = h5py.VirtualSource(str(tmp_path / "other.h5"), "v", shape=(10,))
        h.create_virtual_dataset("virt", layout)
        h.create_dataset("raw", shape=(10,), dtype="f8", external=[(str(tmp_path / "raw.bin"), 0, 80)])
    rec = read(tmp_path / "r.h5")
    assert set(rec.signals) == {"/f"}
    for name, match in (
        ("/ext", "external link"),
        ("/soft", "soft link"),
        ("/virt", "virtual dataset"),
        ("/raw", "external files"),
    ):
        assert name in rec.topics
        assert rec.topics["/ext"].msgtype == "external link" and rec.topics["/soft"].msgtype == "soft link"
        with pytest.raises(RecordingError, match=match):
            read(tmp_path / "r.h5", ReadOptions(wanted=(name,)))


def test_columns_that_give_no_signal_say_why(tmp_path: Path) -> None:
    with h5py.File(tmp_path / "r.h5", "w") as h:
        h["t"], h["img"], h["s"] = np.arange(4.0), np.zeros((4, 2, 2)), np.array([b"a", b"b", b"c", b"d"])
        h["c"] = np.ones(4, dtype=complex)
    with pytest.raises(RecordingError, match=r"'/img' gives no signal: .*3 dimensions"):
        read(tmp_path / "r.h5", ReadOptions(wanted=("/img",)))
    with pytest.raises(RecordingError, match=r"'/s' gives no signal: .*not numbers"):
        read(tmp_path / "r.h5", ReadOptions(wanted=("/s",)))
    with pytest.raises(RecordingError, match=r"no column '/x'.*did you mean"):
        read(tmp_path / "r.h5", ReadOptions(wanted=("/x",)))
    with pytest.raises(RecordingError, match="no numeric column of one or two dimensions"):
        h5 = tmp_path / "only.h5"
        with h5py.File(h5, "w") as h:
            h["img"] = np.zeros((4, 2, 2))
        read(h5)
    np.savez(tmp_path / "i.npz", t=np.arange(3.0), v=np.ones(3))
    with pytest.raises(RecordingError, match="has one value per row, so it has no element"):
        read(tmp_path / "i.npz", ReadOptions(wanted=("v[0]",)))
    np.savez(tmp_path / "q.npz", t=np.arange(3.0), q=np.ones((3, 2)))
    with pytest.raises(RecordingError, match="outside the 2 axes"):
        read(tmp_path / "q.npz", ReadOptions(wanted=("q[2]",)))


def test_missing_h5py_names_the_extra(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with h5py.File(tmp_path / "r.h5", "w") as h:
        h["t"], h["v"] = np.arange(4.0), np.ones(4)
    monkeypatch.setitem(sys.modules, "h5py", None)
    with pytest.raises(RecordingError, match=r"needs h5py.*pocli\[hdf5\]"):
        read(tmp_path / "r.h5")


def test_units_apply_to_a_column_and_to_one_axis(tmp_path: Path) -> None:
    np.savez(tmp_path / "u.npz", t=np.arange(3.0), q=np.ones((3, 2)) * 1000.0)
    rec = read(tmp_path / "u.npz", ReadOptions(wanted=("q", "q[1]"), units={"q": "mm", "q[1]": "cm"}))
    assert_array_equal(rec["q"].values, np.ones((3, 2)))
    assert_array_equal(rec["q[1]"].values, np.full(3, 10.0))
    assert rec["q"].unit == "m" and rec["q"].source_unit == "mm"


def test_decompression_bombs_are_refused_before_they_expand(tmp_path: Path) -> None:
    import zipfile

    n = 1 << 24  # 128 MiB of float64 zeros, about 130 KB deflated
    with zipfile.ZipFile(tmp_path / "bomb.npz", "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("t.npy", _npy_header((4,)) + np.arange(4.0).tobytes())
        with z.open("v.npy", "w", force_zip64=True) as f:
            f.write(_npy_header((n,)))
            block = bytes(1 << 20)
            for _ in range(n * 8 // len(block)):
                f.write(block)
    assert (tmp_path / "bomb.npz").stat().st_size < 1 << 20
    with pytest.raises(
        RecordingError, match=r"'v' would expand to 128.0 MiB from \d+ stored bytes, a ratio over 100:1"
    ):
        read(tmp_path / "bomb.npz")
    with h5py.File(tmp_path / "bomb.h5", "w") as h:
        h["t"] = np.arange(4.0)
        h.create_dataset("v", shape=(5_000_000, 14), dtype="f8", chunks=(10_000, 14))  # 534 MiB, nothing stored
    with pytest.raises(RecordingError, match=r"'/v' would expand to 534\.1 MiB from 0 stored bytes"):
        read(tmp_path / "bomb.h5", ReadOptions(wanted=("/v",)))


def test_hdf5_clock_is_the_shallowest_time_dataset(tmp_path: Path) -> None:
    with h5py.File(tmp_path / "r.h5", "w") as h:
        h["a/t"], h["t"], h["v"] = np.arange(5.0) * 7, np.arange(5.0) * 1e-3, np.ones(5)
    rec = read(tmp_path / "r.h5")
    assert rec.metadata["time_column"] == "/t"
    assert_array_equal(rec["/v"].t_ns, np.arange(5) * 1_000_000)


def test_inspect_pairs_effort_and_velocity_columns(tmp_path: Path) -> None:
    from pocli.inspect import inspect

    _aloha(tmp_path / "ep.hdf5")
    found = inspect(tmp_path / "ep.hdf5", rate_hz=50)
    assert [(p.name, p.force, p.velocity, p.dim) for p in found.ports] == [
        ("observations", "/observations/effort", "/observations/qvel", 14)
    ]
    assert found.format == "hdf5" and "clock_assumed" in {i.code for i in found.issues}
    assert "/observations/qpos" in found.to_text() and "float64[14]" in found.to_text()
    np.savez(tmp_path / "p.npz", t=np.arange(5) * 1e-3, tau=np.ones((5, 7)), dq=np.ones((5, 7)), q=np.ones((5, 7)))
    assert [(p.name, p.force, p.velocity) for p in inspect(tmp_path / "p.npz").ports] == [("joints", "tau", "dq")]
    snippet = inspect(tmp_path / "p.npz").network_snippet()
    net = Network.from_dict(_toml(snippet))
    assert net.signal_names() == ["tau", "dq"]


@pytest.mark.parametrize("fmt", ["npz", "parquet", "h5"])
def test_the_python_api_gives_the_cli_figures(tmp_path: Path, fmt: str) -> None:
    import pocli

    cols = _run(150)
    WRITERS[fmt](tmp_path / f"run.{fmt}", cols)
    (tmp_path / "run.pocli.toml").write_text(NET)
    net = pocli.Network.from_toml(tmp_path / "run.pocli.toml")
    wanted = tuple(net.signal_names())
    api = json.loads(pocli.audit(pocli.read(tmp_path / f"run.{fmt}", pocli.ReadOptions(wanted=wanted)), net).to_json())
    out = tmp_path / "cli.json"
    assert main(["audit", str(tmp_path / f"run.{fmt}"), "--json", str(out), "-q"]) == 0
    cli = json.loads(out.read_text())
    assert api["blocks"] == cli["blocks"] and api["ports"] == cli["ports"]
    assert {b["name"]: b["verdict"] for b in cli["blocks"]} == {"damper": "passive", "pump": "active"}


def test_time_column_and_rate_together_and_empty_axes(tmp_path: Path) -> None:
    cols = _run(10)
    _csv(tmp_path / "r.csv", cols)
    _npz(tmp_path / "r.npz", cols)
    for p in (tmp_path / "r.csv", tmp_path / "r.npz"):
        with pytest.raises(RecordingError, match="time_column 't' and rate_hz = 5 were both given"):
            read(p, ReadOptions(time_column="t", rate_hz=5))
    np.savez(tmp_path / "e.npz", t=np.arange(3.0), v=np.ones(3), q=np.ones((3, 0)))
    assert set(read(tmp_path / "e.npz").signals) == {"v"}
    with pytest.raises(RecordingError, match=r"'q' gives no signal: it holds float64\[0\] values with no axes"):
        read(tmp_path / "e.npz", ReadOptions(wanted=("q",)))


@settings(max_examples=20, deadline=None, derandomize=True)
@given(n=st.integers(6, 50), seed=st.integers(0, 2**32 - 1), holes=st.integers(0, 3), swaps=st.integers(0, 2))
def test_damaged_runs_read_the_same_in_every_format(n: int, seed: int, holes: int, swaps: int) -> None:
    """NaN cells and rows out of order: every table format gives the CSV reader's signals and issues."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.5, 1.5, n)) * 1e-3
    v = rng.normal(size=n)
    cols = {"t": t, "v": v, "fa": 20 * v, "fb": -15 * v}
    for _ in range(holes):
        cols[str(rng.choice(["v", "fa", "fb"]))][int(rng.integers(n))] = np.nan
    for _ in range(swaps):
        i = int(rng.integers(n - 1))
        t[[i, i + 1]] = t[[i + 1, i]]
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        _csv(root / "run.csv", cols)
        ref = read(root / "run.csv")
        for fmt, write in WRITERS.items():
            write(root / f"run.{fmt}", cols)
            rec = read(root / f"run.{fmt}")
            for name in ("v", "fa", "fb"):
                got = rec["/" + name if fmt == "h5" else name]
                assert_array_equal(got.t_ns, ref[name].t_ns)
                assert_array_equal(got.values, ref[name].values)
            codes = sorted((i.code, i.count, i.rows) for i in rec.issues)
            assert codes == sorted((i.code, i.count, i.rows) for i in ref.issues), fmt


def test_parquet_nulls_are_nan_rows_and_no_pandas_is_imported(tmp_path: Path) -> None:
    rows = [[1.0, 2.0], None, [5.0, 6.0], [7.0, None]]
    for typ in (pa.list_(pa.float64()), pa.list_(pa.float64(), 2), pa.large_list(pa.float32())):
        table = pa.table({"t": [0.0, 0.001, 0.002, 0.003], "s": pa.array(rows, type=typ), "v": [1, None, 3, 4]})
        pq.write_table(table, tmp_path / "n.parquet")
        pf.write_feather(table.slice(1), tmp_path / "n.feather")  # a slice: buffers with an offset
        rec = read(tmp_path / "n.parquet")
        assert_array_equal(rec["s"].values, [[1.0, 2.0], [5.0, 6.0]])
        assert_array_equal(rec["s"].t_ns, [0, 2_000_000])
        assert_array_equal(rec["v"].values, [1.0, 3.0, 4.0])
        sliced = read(tmp_path / "n.feather")
        assert_array_equal(sliced["s"].values, [[5.0, 6.0]]) and len(sliced["v"]) == 2
        nf = [i for i in rec.issues if i.code == "non_finite_values"]
        assert sorted((i.signal, i.rows) for i in nf) == [("s", (1, 3)), ("v", (1,))]
    code = (
        "import sys; from pocli.io import read; "
        f"read({str(tmp_path / 'n.parquet')!r}); read({str(tmp_path / 'n.feather')!r}); "
        "print([m for m in ('pandas', 'pyarrow.compute') if m in sys.modules])"
    )
    import subprocess

    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


@pytest.mark.parametrize(
    "header",
    [b"{'descr': '<f8', 'fortran_order': False, 'shape': (3,", b"{'descr': '<f8' 'fortran_order'}", b"[1, 2]"],
)
def test_a_damaged_npy_header_is_a_clean_error(tmp_path: Path, header: bytes) -> None:
    # found by flipping bits in headers: numpy parses the header as a Python literal (tokenize, ast errors)
    import struct

    text = header + b" " * (118 - len(header)) + b"\n"
    (tmp_path / "h.npy").write_bytes(b"\x93NUMPY\x01\x00" + struct.pack("<H", len(text)) + text + bytes(24))
    with pytest.raises(RecordingError, match=r"not a readable \.npy array"):
        read(tmp_path / "h.npy", ReadOptions(columns=("t",)))


def test_the_api_reads_a_rate_clocked_run_as_the_cli(tmp_path: Path) -> None:
    """``net.read`` applies ``[recording] columns`` and ``rate_hz``; a recording read at another rate is refused."""
    import pocli
    from pocli.network import Network

    cols = _run(200)
    del cols["t"]
    body = "".join(f"{a:.17g},{b:.17g},{c:.17g}\n" for a, b, c in zip(cols["v"], cols["fa"], cols["fb"], strict=True))
    (tmp_path / "raw.csv").write_text(body)
    net_path = tmp_path / "raw.pocli.toml"
    net_path.write_text('[recording]\ncolumns = ["v", "fa", "fb"]\nrate_hz = 1000\n' + NET)
    net = Network.from_toml(net_path)
    api = pocli.audit(net.read(tmp_path / "raw.csv"), net).to_dict()
    cli = pocli.audit_file(tmp_path / "raw.csv").to_dict()
    assert api["blocks"] == cli["blocks"]
    other = read(tmp_path / "raw.csv", ReadOptions(columns=("v", "fa", "fb"), rate_hz=500))
    with pytest.raises(UsageError, match=r"rate_hz = 1000 \(read with assumed \(rate_hz = 500\)\)"):
        pocli.audit(other, net)
