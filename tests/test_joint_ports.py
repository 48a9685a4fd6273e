"""A JointState log (written by the real MCAP and ROS 1 writers) audited end to end with --joint-ports."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pocli.cli import main
from pocli.io.writers import joint_state_series, write_mcap, write_rosbag1

DT = 1e-3


def _joint_log(tmp_path: Path, fmt: str) -> tuple[Path, float]:
    t = np.arange(0, 2.0, DT)
    t_ns = 1_700_000_000_000_000_000 + np.rint(t * 1e9).astype(np.int64)
    w = 2 * np.pi
    vel = np.column_stack((0.5 * np.cos(w * t), 0.8 * np.sin(w * t)))
    pos = np.cumsum(vel, axis=0) * DT
    # shoulder drives a viscous load (passive), elbow a load that pushes back: effort = -3 * velocity.
    effort = np.column_stack((2.0 * vel[:, 0], -3.0 * vel[:, 1]))
    series = [joint_state_series("/joint_states", t_ns, ["shoulder", "elbow"], pos, vel, effort)]
    path = tmp_path / f"arm.{fmt}"
    (write_mcap if fmt == "mcap" else write_rosbag1)(path, series)
    generated = 3.0 * float(np.sum(vel[:, 1] ** 2)) * DT
    return path, generated


@pytest.mark.parametrize("fmt", ["mcap", "bag"])
def test_joint_ports_make_one_block_per_joint(tmp_path: Path, fmt: str, capsys: pytest.CaptureFixture[str]) -> None:
    path, generated = _joint_log(tmp_path, fmt)
    assert main(["audit", str(path), "--joint-ports", "/joint_states", "--json", "-"]) == 0
    doc = json.loads(capsys.readouterr().out)
    blocks = {b["name"]: b for b in doc["blocks"]}
    assert set(blocks) == {"shoulder", "elbow"}
    assert blocks["shoulder"]["verdict"] == "passive"
    assert blocks["elbow"]["verdict"] == "active"
    assert blocks["elbow"]["generated_max_J"] == pytest.approx(generated, rel=1e-9)
    assert doc["format"] == ("mcap" if fmt == "mcap" else "rosbag1")


def test_joint_ports_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, _ = _joint_log(tmp_path, "mcap")
    assert main(["audit", str(path), "--joint-ports", "/joint_state"]) == 2
    err = capsys.readouterr().err
    assert "/joint_states" in err and "Traceback" not in err  # the near match is named
    assert main(["audit", str(path), "--joint-ports", "/joint_states:sideways"]) == 2
    assert "must be :into or :out" in capsys.readouterr().err
