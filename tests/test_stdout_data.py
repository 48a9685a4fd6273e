"""When stdout carries data ('-' outputs), it carries nothing else: messages go to stderr."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from pocli.cli import main

ROOT = Path(__file__).parent.parent
SAMPLES = ROOT / "sample_logs"


def test_simulate_json_to_stdout_with_out_and_plot_is_pure_json(tmp_path: Path) -> None:
    # A subprocess: the real stdout and stderr streams, not pytest's capture.
    out, png = tmp_path / "wall.csv", tmp_path / "wall.png"
    proc = subprocess.run(
        [sys.executable, "-m", "pocli", "simulate", "wall-sine", "--duration", "0.5", "--out", str(out),
         "--plot", str(png), "--json", "-"],
        capture_output=True, text=True, cwd=ROOT, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert isinstance(doc, dict) and doc
    assert f"wrote {out}" in proc.stderr and f"wrote {png}" in proc.stderr
    assert out.is_file() and png.is_file()


def test_simulate_without_json_to_stdout_keeps_its_messages_on_stdout(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "wall.csv"
    assert main(["simulate", "wall-sine", "--duration", "0.5", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert f"wrote {out}" in captured.out and captured.err == ""


def test_gate_markdown_to_stdout_is_the_markdown_alone(capsys: pytest.CaptureFixture[str]) -> None:
    run, budget = SAMPLES / "excalibur-contact-pc.csv", SAMPLES / "budget.toml"
    assert main(["gate", str(run), "--budget", str(budget), "--markdown", "-"]) == 0
    captured = capsys.readouterr()
    assert captured.out.startswith("## ") and "pocli gate passed" in captured.out
    assert not any(line.startswith("pocli gate") for line in captured.out.splitlines())
    assert captured.err.startswith("pocli gate PASSED")  # the summary line, on stderr


def test_gate_junit_to_stdout_is_xml(capsys: pytest.CaptureFixture[str]) -> None:
    import xml.etree.ElementTree as ET

    run, budget = SAMPLES / "excalibur-contact-pc.csv", SAMPLES / "budget.toml"
    assert main(["gate", str(run), "--budget", str(budget), "--junit", "-"]) == 0
    assert ET.fromstring(capsys.readouterr().out).tag in ("testsuites", "testsuite")


def test_inspect_emit_network_to_stdout_is_toml(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["inspect", str(SAMPLES / "haptic-delay-pc.bag"), "--emit-network", "-"]) == 0
    captured = capsys.readouterr()
    assert tomllib.loads(captured.out)  # the network snippet alone
    assert captured.err  # the listing went to stderr


@pytest.mark.parametrize(
    "argv",
    [
        ["gate", "{run}", "--budget", "{budget}", "--junit", "-", "--markdown", "-"],
        ["inspect", "{bag}", "--emit-network", "-", "--json", "-"],
    ],
)
def test_two_outputs_on_stdout_are_a_usage_error(
    argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    shutil.copy(SAMPLES / "budget.toml", tmp_path / "budget.toml")
    names = {"run": str(SAMPLES / "excalibur-contact-pc.csv"), "budget": str(tmp_path / "budget.toml"),
             "bag": str(SAMPLES / "haptic-delay-pc.bag")}  # fmt: skip
    assert main([a.format(**names) for a in argv]) == 2
    captured = capsys.readouterr()
    assert "cannot both write to stdout" in captured.err and captured.out == ""


@pytest.mark.parametrize(
    "argv",
    [
        ["audit", "{d}/excalibur-contact-nopc.csv", "--json", "-"],
        ["replay", "{d}/wall-sine-nopc.csv", "--block", "ve", "--variant", "series", "--json", "-"],
        ["inspect", "{d}/excalibur-contact-nopc.mcap", "--json", "-"],
    ],
)
def test_json_to_stdout_parses(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main([a.format(d=SAMPLES) for a in argv]) == 0
    json.loads(capsys.readouterr().out)
