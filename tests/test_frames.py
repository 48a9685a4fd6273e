"""The notebook API: Recording.from_frame / from_arrays, Network.from_dict and Network.read give the CLI's figures."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import pocli
from pocli.cli import main
from pocli.errors import NetworkFileError, RecordingError, UsageError

NET = """\
[recording]
time_unit = "ms"
units = { v = "mm/s" }

[[block]]
name = "wall"
kind = "virtual_environment"
  [[block.port]]
  name = "haptic"
  force = "f"
  velocity = "v"
  direction = "out"
"""


def _signals() -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any], np.ndarray[Any, Any]]:
    """t in ms with 0.5 ms steps (not integers: unread, the unit would be inferred as s), v in mm/s, f in N."""
    rng = np.random.default_rng(42)
    t_ms = np.arange(4000) * 0.5
    v_mm_s = 200.0 * np.sin(2 * np.pi * t_ms * 1e-3) + rng.normal(0, 1, t_ms.size)
    f_n = -30.0 * np.sin(2 * np.pi * t_ms * 1e-3 - 0.3)  # lags the motion: a wall that gives energy back
    return t_ms, v_mm_s, f_n


def _run(tmp_path: Path) -> tuple[Path, Path]:
    t, v, f = _signals()
    csv = tmp_path / "run.csv"
    lines = ["t,v,f"] + [f"{a!r},{b!r},{c!r}" for a, b, c in zip(t.tolist(), v.tolist(), f.tolist(), strict=True)]
    csv.write_text("\n".join(lines) + "\n", encoding="utf-8")
    net = tmp_path / "net.toml"
    net.write_text(NET, encoding="utf-8")
    return csv, net


def _figures(doc: dict[str, Any]) -> dict[str, Any]:
    """What must agree between two audits of the same numbers (the source and its format may differ)."""
    keys = ("blocks", "links", "ports", "duration_s", "samples", "tellegen_residual_J", "total_flow_J", "verdict")
    return {k: doc[k] for k in keys}


def _cli_doc(csv: Path, net: Path, capsys: pytest.CaptureFixture[str]) -> dict[str, Any]:
    assert main(["audit", str(csv), "--network", str(net), "--json", "-"]) == 0
    return dict(json.loads(capsys.readouterr().out))


def test_the_documented_call_gives_the_cli_figures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    csv, net_path = _run(tmp_path)
    cli = _cli_doc(csv, net_path, capsys)
    _, v, f = _signals()
    # The CLI's own figure is the analytic one: power into the wall -f v (v in m/s), dt = 0.5 ms.
    e = np.cumsum(-f * v * 1e-3) * 0.5e-3
    assert cli["blocks"][0]["energy_final_J"] == pytest.approx(float(e[-1]), rel=1e-9)
    assert cli["blocks"][0]["energy_min_J"] == pytest.approx(float(e.min()), rel=1e-9)
    net = pocli.Network.from_toml(net_path)
    doc = pocli.audit(net.read(csv), net).to_dict()
    assert _figures(doc) == _figures(cli)
    assert doc["time"] == cli["time"] == {"unit": "ms", "unit_source": "declared"}


def test_a_recording_read_without_the_network_options_is_refused(tmp_path: Path) -> None:
    csv, net_path = _run(tmp_path)
    net = pocli.Network.from_toml(net_path)
    # Read as-is, v would be m/s (1000x the energy) and t seconds: never a silently wrong number.
    with pytest.raises(
        UsageError, match=r"time_unit = 'ms' \(read as 's', inferred.*units v = 'mm/s' \(read as 'no unit'\)"
    ):
        pocli.audit(pocli.read(csv), net)
    with pytest.raises(UsageError, match=r"read it with net\.read\(path\)"):
        pocli.audit(pocli.Recording.from_arrays(_signals()[0], v=_signals()[1], f=_signals()[2], time_unit="ms"), net)


def test_a_dataframe_audits_bit_for_bit_as_the_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import pandas as pd

    csv, net_path = _run(tmp_path)
    cli = _cli_doc(csv, net_path, capsys)
    t, v, f = _signals()
    net = pocli.Network.from_toml(net_path)
    frame = pocli.Recording.from_frame(
        pd.DataFrame({"t": t, "v": v, "f": f}), time="t", time_unit="ms", units={"v": "mm/s"}
    )
    assert frame.metadata["format"] == "dataframe" and frame["v"].source_unit == "mm/s"
    by_frame = pocli.audit(frame, net).to_dict()
    assert _figures(by_frame) == _figures(cli)
    # A frame read back from the file by pandas holds the same numbers.
    again = pocli.Recording.from_frame(pd.read_csv(csv), time_unit="ms", units={"v": "mm/s"})
    assert _figures(pocli.audit(again, net).to_dict()) == _figures(cli)
    arrays = pocli.Recording.from_arrays(t, v=v, f=f, time_unit="ms", units={"v": "mm/s"})
    assert _figures(pocli.audit(arrays, net).to_dict()) == _figures(cli)
    as_dict = pocli.Network.from_dict(tomllib.loads(NET))
    assert _figures(pocli.audit(arrays, as_dict).to_dict()) == _figures(cli)


def test_from_frame_reads_like_the_csv_reader() -> None:
    import pandas as pd

    df = pd.DataFrame({"t_ms": [0, 1, 1, 3, 2], "x_mm": [1.0, 2.0, 9.0, np.nan, 3.0]})
    rec = pocli.Recording.from_frame(df)
    assert rec.metadata["time_unit"] == "ms" and rec.metadata["time_unit_source"] == "from the column name 't_ms'"
    x = rec["x_mm"]
    assert x.t_ns.tolist() == [0, 1_000_000, 2_000_000]  # sorted, the duplicate dropped, the NaN row dropped
    assert x.values.tolist() == [0.001, 0.002, 0.003]
    assert {i.code for i in rec.issues} == {"timestamps_unsorted", "timestamps_duplicate", "non_finite_values"}
    stamps = pd.DataFrame({"when": pd.to_datetime([0, 1_000_000, 2_000_000], unit="ns"), "v": [1.0, 2.0, 3.0]})
    rec = pocli.Recording.from_frame(stamps, time="when")
    assert rec["v"].t_ns.tolist() == [0, 1_000_000, 2_000_000] and rec.metadata["time_unit"] == "ns"


def test_from_frame_errors() -> None:
    import pandas as pd

    df = pd.DataFrame({"t": [0.0, 1.0], "v": ["a", "b"]})
    with pytest.raises(RecordingError, match=r"column 'v' holds (large_)?string values, not numbers"):
        pocli.Recording.from_frame(df)
    with pytest.raises(RecordingError, match=r"has no column 'time' for time; columns: t, v"):
        pocli.Recording.from_frame(df, time="time")
    with pytest.raises(RecordingError, match=r"units names 'w', which is not a column"):
        pocli.Recording.from_frame(df[["t"]].assign(v=[1.0, 2.0]), units={"w": "mm"})
    with pytest.raises(RecordingError, match="repeats column names"):
        pocli.Recording.from_frame(pd.DataFrame([[0.0, 1.0]], columns=["t", "t"]))
    with pytest.raises(UsageError, match="time unit 'min' is not one of s, ms, us, ns"):
        pocli.Recording.from_frame(df[["t"]].assign(v=[1.0, 2.0]), time_unit="min")


def test_from_arrays_stacks_a_2d_array_into_one_signal() -> None:
    t = np.arange(5) * 1e-3
    f = np.column_stack((np.arange(5.0), 10 + np.arange(5.0)))
    f[2, 1] = np.nan
    rec = pocli.Recording.from_arrays(t, f=f, v=np.ones(5), units={"f": "kN"})
    s = rec["f"]
    assert s.dim == 2 and s.axes == ("0", "1") and s.unit == "N"
    assert s.t_ns.tolist() == [0, 1_000_000, 3_000_000, 4_000_000]  # the sample with a NaN axis is dropped
    assert s.values[:, 1].tolist() == [10_000.0, 11_000.0, 13_000.0, 14_000.0]
    assert any(i.code == "non_finite_values" and i.signal == "f[1]" for i in rec.issues)
    with pytest.raises(RecordingError, match=r"signal 'v' has 4 samples but t has 5"):
        pocli.Recording.from_arrays(t, v=np.ones(4))
    with pytest.raises(RecordingError, match="give at least one signal"):
        pocli.Recording.from_arrays(t)
    with pytest.raises(RecordingError, match=r"units names 'x', which is not a signal"):
        pocli.Recording.from_arrays(t, v=np.ones(5), units={"x": "mm"})


def test_network_from_dict_validates_as_from_toml(tmp_path: Path) -> None:
    bad = tomllib.loads(NET.replace("virtual_environment", "virtual_env"))
    with pytest.raises(NetworkFileError, match=r"has kind 'virtual_env' \(did you mean 'virtual_environment'\?\)"):
        pocli.Network.from_dict(bad)
    path = tmp_path / "bad.toml"
    path.write_text(NET.replace("virtual_environment", "virtual_env"), encoding="utf-8")
    with pytest.raises(NetworkFileError, match=r"has kind 'virtual_env' \(did you mean 'virtual_environment'\?\)"):
        pocli.Network.from_toml(path)
    with pytest.raises(NetworkFileError, match=r"a network is a dict of TOML tables"):
        pocli.Network.from_dict([{"block": []}])  # type: ignore[arg-type]
    net = pocli.Network.from_dict(tomllib.loads(NET))
    assert net.recording_options == {"time_unit": "ms", "units": {"v": "mm/s"}}
    assert net.origin is not None and net.origin.how == "inline"


def test_from_arrays_keeps_pandas_out() -> None:
    code = (
        "import sys, numpy as np, pocli\n"
        "t = np.arange(100) * 1e-3\n"
        "net = pocli.Network.from_dict({'block': [{'name': 'd', 'port': [{'force': 'f', 'velocity': 'v', "
        "'direction': 'into'}]}]})\n"
        "r = pocli.audit(pocli.Recording.from_arrays(t, f=2 * np.ones(100), v=np.ones(100)), net)\n"
        "print(r.block('d').verdict, 'pandas' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.split() == ["passive", "False"]
