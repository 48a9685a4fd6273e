"""Outputs through the CLI: never over an input, always atomic, failed runs kept, stdout errors clean.

Each refusal test snapshots every file under tmp_path, runs the command and
checks exit 2, the one-line message, and that no byte changed and no file
appeared (the refusal comes before anything is read or written).
"""

from __future__ import annotations

import errno
import json
import os
import resource
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pocli.cli import main
from pocli.errors import UsageError
from pocli.io.writers import twist_series, wrench_series, write_rosbag2
from pocli.outputs import refuse_overwriting, run_inputs

from .conftest import one_port

ROOT = Path(__file__).parent.parent
NET = one_port("ve", "f_ve", "v", kind="virtual_environment") + one_port("damp", "f_damp", "v")
BAG_NET = one_port("ve", "/f.wrench.force.x", "/v.twist.linear.x", kind="virtual_environment")


def _write_csv(path: Path, n: int = 400) -> Path:
    t = np.arange(n) * 1e-3
    v = 0.1 * np.cos(2 * np.pi * t)
    pd.DataFrame({"t": t, "v": v, "f_ve": -50.0 * v, "f_damp": 20.0 * v}).to_csv(
        path, index=False, float_format="%.17g"
    )
    return path


def _write_bag(path: Path) -> Path:
    n = 300
    t = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 1_000_000
    v = np.zeros((n, 3))
    v[:, 0] = 0.1 * np.sin(np.arange(n) * 0.05)
    series = [wrench_series("/f", t, -50.0 * v, frame_id="ee"), twist_series("/v", t, v, frame_id="ee")]
    return write_rosbag2(path, series)


@pytest.fixture(scope="module")
def template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """run.csv with its sidecar, a network, a variants file, a budget, an audit JSON and ROS 2 bags (built once)."""
    d = tmp_path_factory.mktemp("template")
    _write_csv(d / "run.csv")
    (d / "run.pocli.toml").write_text(NET)
    (d / "net.toml").write_text(NET)
    (d / "v.toml").write_text('[[variant]]\ncausality = "series"\n')
    (d / "b.toml").write_text('[[block]]\nname = "ve"\ngenerated_max_J = 10.0\n')
    (d / "prev.json").write_text('{"schema_version": 1, "source": "run.csv", "blocks": []}\n')
    (d / "s.pocli.toml").write_text((ROOT / "pocli/simulate/scenarios/wall-sine.toml").read_text())
    bag = _write_bag(d / "bag")
    # Make it a split bag: two storage files listed in metadata.yaml (the second a copy).
    db3 = next(bag.glob("*.db3"))
    db3.rename(bag / "bag_0.db3")
    shutil.copy(bag / "bag_0.db3", bag / "bag_1.db3")
    meta = (bag / "metadata.yaml").read_text()
    assert f"- {db3.name}" in meta
    (bag / "metadata.yaml").write_text(meta.replace(f"- {db3.name}", "- bag_0.db3\n  - bag_1.db3"))
    (d / "bag.pocli.toml").write_text(BAG_NET)
    _write_bag(d / "single")
    (d / "single.pocli.toml").write_text(BAG_NET)
    (d / "runs").mkdir()
    _write_csv(d / "runs" / "a.csv")
    (d / "runs" / "a.pocli.toml").write_text(NET)
    return d


@pytest.fixture
def ws(template: Path, tmp_path: Path) -> Path:
    """A fresh copy of the template, with a symlink to the run and a hard link to its sidecar."""
    d = tmp_path / "ws"
    shutil.copytree(template, d)
    (d / "link.json").symlink_to(d / "run.csv")
    os.link(d / "run.pocli.toml", d / "hard.toml")
    return d


def _snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _err(capsys: pytest.CaptureFixture[str]) -> str:
    return capsys.readouterr().err


# (argv with {d} for the workspace, the output option, the input named in the message)
MEMBER = "a file of the ROS 2 bag '{d}/bag'"
METADATA = "the metadata of the ROS 2 bag '{d}/bag'"
ONTO_INPUT = [
    # audit: the run, its sidecars, --network, links, a run of a directory, a bag's members
    ("audit {d}/run.csv --json {d}/run.csv", "--json", "the run"),
    ("audit {d}/run.csv --html {d}/run.csv", "--html", "the run"),
    ("audit {d}/run.csv --emit-mcap {d}/run.csv", "--emit-mcap", "the run"),
    ("audit {d}/run.csv --json {d}/run.pocli.toml", "--json", "the sidecar network"),
    ("audit {d}/run.csv --json {d}/run.csv.pocli.toml", "--json", "the sidecar network"),
    ("audit {d}/run.csv --json {d}/hard.toml", "--json", "the sidecar network"),
    ("audit {d}/run.csv --json {d}/link.json", "--json", "the run"),
    ("audit {d}/run.csv --network {d}/net.toml --html {d}/net.toml", "--html", "the --network file"),
    ("audit {d}/runs --json {d}/runs/a.csv", "--json", "the run"),
    ("audit {d}/runs {d}/run.csv --json {d}/runs/a.pocli.toml", "--json", "the sidecar network"),
    ("audit {d}/bag --json {d}/bag/bag_1.db3", "--json", MEMBER),
    ("audit {d}/bag --emit-mcap {d}/bag/metadata.yaml", "--emit-mcap", METADATA),
    ("audit {d}/bag/bag_0.db3 --html {d}/bag/bag_1.db3", "--html", MEMBER),
    ("audit {d}/bag --json {d}/bag.pocli.toml", "--json", "the sidecar network"),
    # replay
    ("replay {d}/run.csv --block ve --variant series --json {d}/run.csv", "--json", "the run"),
    ("replay {d}/run.csv --block ve --variant series --html {d}/run.pocli.toml", "--html", "the sidecar network"),
    ("replay {d}/run.csv --block ve --variant series --emit-mcap {d}/link.json", "--emit-mcap", "the run"),
    ("replay {d}/run.csv --block ve --variants {d}/v.toml --json {d}/v.toml", "--json", "the --variants file"),
    ("replay {d}/run.csv -b ve -n {d}/net.toml --variant series --json {d}/net.toml", "--json", "the --network file"),
    ("replay {d}/bag --block ve --variant series --json {d}/bag/bag_0.db3", "--json", MEMBER),
    # gate
    ("gate {d}/prev.json --budget {d}/b.toml --junit {d}/prev.json", "--junit", "the result JSON"),
    ("gate {d}/run.csv --budget {d}/b.toml --markdown {d}/b.toml", "--markdown", "the --budget file"),
    ("gate {d}/run.csv --budget {d}/b.toml --baseline {d}/prev.json --junit {d}/prev.json", "--junit", "baseline file"),
    ("gate {d}/run.csv --budget {d}/b.toml --markdown {d}/run.csv", "--markdown", "the run"),
    ("gate {d}/runs --budget {d}/b.toml --junit {d}/runs/a.pocli.toml", "--junit", "the sidecar network"),
    ("gate {d}/run.csv -n {d}/net.toml --budget {d}/b.toml --junit {d}/net.toml", "--junit", "the --network file"),
    # simulate: the scenario file, also through the sidecar --out writes beside the log
    ("simulate {d}/s.pocli.toml --duration 0.1 --out {d}/s.pocli.toml", "--out", "the scenario file"),
    ("simulate {d}/s.pocli.toml --duration 0.1 --out {d}/s.csv", "the sidecar of --out", "the scenario file"),
    ("simulate {d}/s.pocli.toml --duration 0.1 --plot {d}/s.pocli.toml", "--plot", "the scenario file"),
    ("simulate {d}/s.pocli.toml --duration 0.1 --json {d}/s.pocli.toml", "--json", "the scenario file"),
    # inspect
    ("inspect {d}/bag --json {d}/bag/bag_1.db3", "--json", MEMBER),
    ("inspect {d}/bag --emit-network {d}/bag/metadata.yaml", "--emit-network", METADATA),
    ("inspect {d}/run.csv --json {d}/link.json", "--json", "the run"),
]


@pytest.mark.parametrize(("argv", "option", "named"), ONTO_INPUT)
def test_an_output_onto_an_input_is_refused_before_anything_is_read(
    ws: Path, capsys: pytest.CaptureFixture[str], argv: str, option: str, named: str
) -> None:
    before = _snapshot(ws)
    assert main(argv.format(d=ws).split()) == 2
    err = _err(capsys)
    assert err.count("\n") == 1, err
    assert err.startswith(f"pocli: error: {option} ")
    assert f"{named.format(d=ws)}, an input of this command; pocli never writes over its inputs" in err
    if "link" in argv.rsplit(maxsplit=1)[-1]:
        assert f"resolves to {str(ws / 'run.csv')!r}, the run" in err
    assert _snapshot(ws) == before


CLASHING = [
    ("audit {d}/run.csv --json {d}/o.json --html {d}/o.json", "--json", "--html"),
    ("audit {d}/run.csv --html {d}/o.html --emit-mcap {d}/./o.html", "--html", "--emit-mcap"),
    ("replay {d}/run.csv --block ve --variant series --json {d}/o --emit-mcap {d}/o", "--json", "--emit-mcap"),
    ("gate {d}/run.csv --budget {d}/b.toml --junit {d}/o --markdown {d}/o", "--junit", "--markdown"),
    ("simulate wall-sine --duration 0.1 --out {d}/x.csv --json {d}/x.pocli.toml", "the sidecar of --out", "--json"),
    ("simulate wall-sine --duration 0.1 --plot {d}/p --json {d}/p", "--plot", "--json"),
    ("inspect {d}/run.csv --json {d}/o --emit-network {d}/o", "--emit-network", "--json"),
]


def test_an_output_inside_an_output_directory_is_refused(ws: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["simulate", "wall-sine", "--format", "ros2", "--out", str(ws / "b"), "--json", str(ws / "b" / "b.db3")]
    assert main(argv) == 2
    assert f"--json {str(ws / 'b' / 'b.db3')!r} lies inside the output --out {str(ws / 'b')!r}" in _err(capsys)
    assert not (ws / "b").exists()


@pytest.mark.parametrize(("argv", "first", "second"), CLASHING)
def test_two_outputs_onto_one_file_are_refused(
    ws: Path, capsys: pytest.CaptureFixture[str], argv: str, first: str, second: str
) -> None:
    before = _snapshot(ws)
    assert main(argv.format(d=ws).split()) == 2
    err = _err(capsys)
    assert err.startswith(f"pocli: error: {first} ") and f" and {second} " in err
    assert "are the same file; give each output its own path" in err
    assert _snapshot(ws) == before


def test_output_next_to_the_inputs_is_still_written(ws: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # The rule refuses only the inputs' own files: a new file beside them (or inside the bag) is fine.
    assert main(["audit", str(ws / "run.csv"), "--json", str(ws / "run.audit.json"), "-q"]) == 0
    assert json.loads((ws / "run.audit.json").read_text())["source"].endswith("run.csv")
    assert main(["audit", str(ws / "single"), "--json", str(ws / "single" / "audit.json"), "-q"]) == 0
    assert json.loads((ws / "single" / "audit.json").read_text())["samples"] == 300


def test_inspect_may_write_the_sidecar_it_does_not_read(ws: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (ws / "single.pocli.toml").unlink()
    assert main(["inspect", str(ws / "single"), "--emit-network", str(ws / "single.pocli.toml")]) == 0
    assert "[[block]]" in (ws / "single.pocli.toml").read_text()


# ---------------------------------------------------------------- the library rule


def test_run_inputs_of_a_split_bag_and_a_csv(ws: Path) -> None:
    bag = {p.name: what for p, what in run_inputs(ws / "bag")}
    assert set(bag) == {"bag", "metadata.yaml", "bag_0.db3", "bag_1.db3", "bag.pocli.toml"}
    assert bag["bag_1.db3"] == MEMBER.format(d=ws)
    # A member listed in metadata.yaml but missing is an input too (writing it would complete the bag).
    (ws / "bag" / "bag_1.db3").unlink()
    assert (ws / "bag" / "bag_1.db3") in {p for p, _ in run_inputs(ws / "bag")}
    csv = [p.name for p, _ in run_inputs(ws / "run.csv")]
    assert csv[:3] == ["run.csv", "run.csv.pocli.toml", "run.pocli.toml"]
    assert [p.name for p, _ in run_inputs(ws / "run.csv", sidecars=False)] == ["run.csv"]


def test_a_broken_metadata_yaml_still_protects_the_storage_files(tmp_path: Path) -> None:
    bag = tmp_path / "b"
    bag.mkdir()
    (bag / "metadata.yaml").write_bytes(b"\xff: [unclosed")
    (bag / "b_0.mcap").write_bytes(b"x")
    assert {p.name for p, _ in run_inputs(bag, sidecars=False)} == {"b", "metadata.yaml", "b_0.mcap"}


def test_refuse_overwriting_plain_paths_and_skips(tmp_path: Path) -> None:
    src = tmp_path / "in.csv"
    src.write_text("t\n")
    refuse_overwriting({"--json": "-", "--html": None, "--plot": ""}, [src])
    refuse_overwriting({"--json": tmp_path / "other.json"}, [src])
    with pytest.raises(UsageError, match=r"^--json '.*in\.csv' is an input of this command; pocli never writes over"):
        refuse_overwriting({"--json": tmp_path / "sub" / ".." / "in.csv"}, [src])
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "l").symlink_to("../in.csv")
    with pytest.raises(UsageError, match=r"--json '.*sub/l' resolves to '.*in\.csv', the run, an input of this"):
        refuse_overwriting({"--json": tmp_path / "sub" / "l"}, run_inputs(src))


# ---------------------------------------------------------------- atomic writes through the CLI


def _fsync_fails(monkeypatch: pytest.MonkeyPatch) -> None:
    """The disk fails after every byte was handed over (at fsync), as a full or failing disk does."""

    def fail(fd: int) -> None:
        raise OSError(errno.EIO, os.strerror(errno.EIO))

    monkeypatch.setattr("pocli.outputs.os.fsync", fail)


@pytest.mark.parametrize(
    ("option", "name"), [("--json", "out.json"), ("--html", "out.html"), ("--emit-mcap", "out.mcap")]
)
def test_a_failing_write_keeps_the_previous_output(
    ws: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, option: str, name: str
) -> None:
    out = ws / name
    out.write_bytes(b"the previous, good output")
    _fsync_fails(monkeypatch)
    assert main(["audit", str(ws / "run.csv"), option, str(out), "-q"]) == 2
    assert _err(capsys) == (
        f"pocli: error: {option} {str(out)!r} cannot be written: Input/output error; "
        "the previous file (if any) is unchanged\n"
    )
    assert out.read_bytes() == b"the previous, good output"
    assert not [p for p in ws.iterdir() if p.name.endswith(".part")]


def test_an_mcap_writer_crash_half_way_keeps_the_previous_file(
    ws: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from pocli.report import emit_mcap

    out = ws / "out.mcap"
    out.write_bytes(b"previous mcap")
    real = emit_mcap._Chunks._write_oldest
    temps: list[str] = []

    def crash_at_the_first_chunk(self: emit_mcap._Chunks) -> None:
        if self.pending:  # the header is written, the first chunk is compressed and on its way to the file
            temps.extend(p.name for p in ws.glob(".out.mcap.*.part"))
            raise RuntimeError("crash half way")
        real(self)

    monkeypatch.setattr(emit_mcap._Chunks, "_write_oldest", crash_at_the_first_chunk)
    assert main(["audit", str(ws / "run.csv"), "--emit-mcap", str(out), "-q"]) == 70
    assert "crash half way" in _err(capsys)
    assert len(temps) == 1  # the new bytes went to a temporary file beside the target
    assert out.read_bytes() == b"previous mcap"
    assert not [p for p in ws.iterdir() if p.name.endswith(".part")]


def test_simulate_csv_and_sidecar_are_replaced_together_or_not_at_all(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from pocli.simulate import SimResult

    out = tmp_path / "sim.csv"
    out.write_text("old log")
    (tmp_path / "sim.pocli.toml").write_text("old network")

    def half(self: SimResult) -> str:
        raise RuntimeError("network text failed")

    monkeypatch.setattr(SimResult, "network_toml", half)
    assert main(["simulate", "wall-sine", "--duration", "0.1", "--out", str(out)]) == 70
    assert out.read_text() == "old log" and (tmp_path / "sim.pocli.toml").read_text() == "old network"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sim.csv", "sim.pocli.toml"]
    monkeypatch.undo()
    assert main(["simulate", "wall-sine", "--duration", "0.1", "--out", str(out)]) == 0
    assert out.read_text().startswith("t,") and "[[block]]" in (tmp_path / "sim.pocli.toml").read_text()


@pytest.mark.parametrize("fmt", ["mcap", "bag", "ros2"])
def test_a_log_writer_crash_half_way_leaves_no_log_and_no_sidecar(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, fmt: str
) -> None:
    from pocli.io import writers

    calls = {"n": 0}
    if fmt == "mcap":
        from mcap_ros2.writer import Writer

        real = Writer.write_message

        def write_message(self: Writer, *args: object, **kwargs: object) -> None:
            calls["n"] += 1
            if calls["n"] > 100:
                raise RuntimeError("writer died half way")
            real(self, *args, **kwargs)  # type: ignore[arg-type]

        monkeypatch.setattr(Writer, "write_message", write_message)
    else:
        real_msg = writers._rosbags_message

        def message(store: object, typename: str, value: object) -> object:
            calls["n"] += 1
            if calls["n"] > 100:
                raise RuntimeError("writer died half way")
            return real_msg(store, typename, value)

        monkeypatch.setattr(writers, "_rosbags_message", message)
    out = tmp_path / ("run" if fmt == "ros2" else f"run.{fmt}")
    assert main(["simulate", "wall-sine", "--duration", "0.2", "--format", fmt, "--out", str(out)]) == 70
    assert "writer died half way" in _err(capsys)
    assert calls["n"] > 100
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    assert main(["simulate", "wall-sine", "--duration", "0.2", "--format", fmt, "--out", str(out)]) == 0
    assert main(["audit", str(out), "-q"]) == 0
    if fmt == "ros2":
        assert sorted(p.name for p in out.iterdir()) == ["metadata.yaml", "run.db3"]


def test_simulate_refuses_an_existing_bag_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "keep.txt").write_text("mine")
    assert main(["simulate", "wall-sine", "--duration", "0.1", "--format", "ros2", "--out", str(tmp_path / "run")]) == 2
    assert "exists; pocli does not overwrite a log, remove it or pick another name" in _err(capsys)
    assert [p.name for p in (tmp_path / "run").iterdir()] == ["keep.txt"]


def test_a_plot_failing_half_way_keeps_the_previous_png(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from matplotlib.figure import Figure

    out = tmp_path / "p.png"
    out.write_bytes(b"previous png")
    real = Figure.savefig

    def half(self: Figure, fname: str, **kwargs: object) -> None:
        real(self, fname, **kwargs)
        with open(fname, "r+b") as fh:
            fh.truncate(100)
        raise RuntimeError("renderer died")

    monkeypatch.setattr(Figure, "savefig", half)
    assert main(["simulate", "wall-sine", "--duration", "0.1", "--plot", str(out)]) == 70
    assert out.read_bytes() == b"previous png"
    monkeypatch.undo()
    assert main(["simulate", "wall-sine", "--duration", "0.1", "--plot", str(out)]) == 0
    assert out.read_bytes().startswith(b"\x89PNG")
    svg = tmp_path / "p.svg"
    assert main(["simulate", "wall-sine", "--duration", "0.1", "--plot", str(svg)]) == 0
    assert b"<svg" in svg.read_bytes()[:500]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.png", "p.svg"]


def test_a_plot_in_an_unknown_format_is_a_usage_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "wall-sine", "--duration", "0.1", "--plot", str(tmp_path / "p.xyz")]) == 2
    assert "matplotlib cannot write 'xyz' files" in _err(capsys)


def test_emit_network_failing_leaves_no_file(
    ws: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    _fsync_fails(monkeypatch)
    assert main(["inspect", str(ws / "single"), "--emit-network", str(ws / "new.toml")]) == 2
    assert "--emit-network" in _err(capsys)
    assert not (ws / "new.toml").exists()


def test_writing_through_a_symlink_replaces_its_target_and_keeps_the_link(
    ws: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (ws / "reports").mkdir()
    (ws / "reports" / "latest.json").write_text("old")
    (ws / "latest.json").symlink_to(ws / "reports" / "latest.json")
    assert main(["audit", str(ws / "run.csv"), "--json", str(ws / "latest.json"), "-q"]) == 0
    assert (ws / "latest.json").is_symlink()
    assert json.loads((ws / "reports" / "latest.json").read_text())["samples"] == 400


def test_json_to_a_device_is_written_in_place(ws: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["audit", str(ws / "run.csv"), "--json", os.devnull, "-q"]) == 0
    assert Path(os.devnull).is_char_device()


# ---------------------------------------------------------------- subprocesses: full disk, stdout


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    env["POCLI_NO_JIT"] = "1"  # no numba cache files written under the file-size limit
    env.pop("POCLI_DEBUG", None)
    return env


def _fsize_limit(limit: int) -> Callable[[], None]:
    def set_limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return set_limit


def test_a_full_disk_is_exit_2_and_keeps_the_previous_json(ws: Path) -> None:
    out = ws / "out.json"
    assert main(["audit", str(ws / "run.csv"), "--json", str(out), "-q"]) == 0
    good = out.read_bytes()
    assert len(good) > 4096
    out.write_bytes(good[:-1] + b"  \n")  # a previous output, distinguishable from a new one
    previous = out.read_bytes()
    done = subprocess.run(
        [sys.executable, "-m", "pocli", "audit", str(ws / "run.csv"), "--json", str(out), "-q"],
        capture_output=True,
        text=True,
        env=_env(),
        preexec_fn=_fsize_limit(4096),
        check=False,
        timeout=300,
    )
    assert done.returncode == 2, done.stderr
    assert done.stderr == (
        f"pocli: error: --json {str(out)!r} cannot be written: File too large; "
        "the previous file (if any) is unchanged\n"
    )
    assert out.read_bytes() == previous
    assert not [p for p in ws.iterdir() if p.name.endswith(".part")]


def _run(argv: list[str], **kwargs: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(  # type: ignore[call-overload, no-any-return]
        [sys.executable, "-m", "pocli", *argv], text=True, env=_env(), check=False, timeout=300, **kwargs
    )


@pytest.mark.parametrize(
    "argv",
    [["audit", "{d}/run.csv", "--json", "-"], ["audit", "{d}/run.csv"], ["--help"], ["inspect", "{d}/single"]],
    ids=["json-stdout", "summary", "help", "inspect"],
)
def test_stdout_on_a_full_disk_is_exit_2_and_one_line(ws: Path, argv: list[str]) -> None:
    with open("/dev/full", "w") as full:
        done = _run([a.format(d=ws) for a in argv], stdout=full, stderr=subprocess.PIPE)
    assert done.returncode == 2
    assert done.stderr == "pocli: error: cannot write to standard output: No space left on device\n"


def test_stdout_closed_before_the_first_write_ends_quietly_and_the_files_are_written(ws: Path) -> None:
    r, w = os.pipe()
    os.close(r)
    try:
        done = _run(["audit", str(ws / "run.csv"), "--json", str(ws / "o.json")], stdout=w, stderr=subprocess.PIPE)
    finally:
        os.close(w)
    assert done.returncode == 0
    assert done.stderr == ""
    assert json.loads((ws / "o.json").read_text())["samples"] == 400


def test_a_reader_that_stops_early_ends_quietly(ws: Path) -> None:
    # The replay's series JSON is far larger than a pipe's buffer, so pocli really meets the closed pipe.
    _write_csv(ws / "big.csv", n=5000)
    (ws / "big.pocli.toml").write_text(NET)
    argv = f"replay {ws}/big.csv --block ve --variant series --series --json -"
    script = f"set -o pipefail; {sys.executable} -m pocli {argv} | head -c 10 > {ws}/head.txt"
    done = subprocess.run(["bash", "-c", script], capture_output=True, text=True, env=_env(), check=False, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
    head = (ws / "head.txt").read_text()
    assert len(head) == 10 and head.startswith("{")
    full = subprocess.run(
        [sys.executable, "-m", "pocli", *argv.split()], capture_output=True, env=_env(), check=True, timeout=300
    )
    assert len(full.stdout) > 256 * 1024


def test_an_error_with_stderr_on_a_full_disk_still_exits_2(ws: Path) -> None:
    with open("/dev/full", "w") as full:
        done = _run(["audit", str(ws / "missing.csv")], stdout=subprocess.PIPE, stderr=full)
    assert done.returncode == 2
    # stdout and stderr both files on a disk that fills up at 64 bytes: the output error is still exit 2.
    log = ws / "err.log"
    with log.open("w") as err:
        done = _run(
            ["simulate", "wall-sine", "--duration", "0.1", "--json", str(ws / "sim.json")],
            stdout=subprocess.DEVNULL,
            stderr=err,
            preexec_fn=_fsize_limit(64),
        )
    assert done.returncode == 2
    assert log.stat().st_size == 64  # the message, cut off where the disk was full
    assert log.read_text().startswith("pocli: error: --json ")
    assert not (ws / "sim.json").exists()


def test_a_failed_numba_cache_write_does_not_fail_the_call(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("numba")
    from numba.core import caching

    from pocli._jit import njit_cached

    def full_disk(self: object, key: object, data: object) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(caching.IndexDataCacheFile, "save", full_disk)
    fn = njit_cached(_triangle)
    assert fn(np.arange(5.0)) == 10.0


def _triangle(a: np.ndarray) -> float:
    total = 0.0
    for x in a:
        total += x
    return total


def test_emit_network_onto_an_existing_file_is_refused_before_the_log_is_read(
    ws: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # run.txt is not a log pocli can read: the refusal must come first.
    (ws / "run.txt").write_text("not a log")
    assert main(["inspect", str(ws / "run.txt"), "--emit-network", str(ws / "net.toml")]) == 2
    assert f"--emit-network {str(ws / 'net.toml')!r} exists; pocli does not overwrite it" in _err(capsys)
    assert (ws / "net.toml").read_text() == NET
