"""--joint-ports: a JointState log (written by the real MCAP and ROS 1 writers) audited as one arm block."""

from __future__ import annotations

import json
from dataclasses import dataclass
from html import escape
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pocli.auditing import audit_file
from pocli.cli import main
from pocli.errors import RecordingError, UsageError
from pocli.io.writers import TopicSeries, joint_state_series, write_mcap, write_rosbag1
from pocli.results import AuditDoc, ResultFileError, load_documents

DT = 1e-3
K = 10.0  # N*m per rad/s: the coupling through the links (joint 1 gets k v1 v2, joint 2 gives it back)
B = 0.1  # N*m*s/rad: viscous friction in both joints, the only thing the arm dissipates


@dataclass(frozen=True)
class _Renamed(TopicSeries):
    """A JointState topic whose messages after the first carry other joint names (a recorder that renames)."""

    later: tuple[str, ...] = ()

    def message(self, i: int) -> dict[str, Any]:
        msg = super().message(i)
        if i > 0:
            msg["name"] = list(self.later)
        return msg


def _arm(t: np.ndarray[Any, Any]) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]]:
    """Velocities and efforts of a 2-joint arm whose joints trade energy: p1 + p2 = B (v1^2 + v2^2) >= 0."""
    w = 2 * np.pi
    vel = np.column_stack((0.5 * np.cos(w * t), 0.8 * np.sin(w * t)))
    effort = np.column_stack((K * vel[:, 1] + B * vel[:, 0], -K * vel[:, 0] + B * vel[:, 1]))
    return vel, effort


def _joint_log(tmp_path: Path, fmt: str, renamed: bool = False) -> tuple[Path, np.ndarray[Any, Any]]:
    t = np.arange(0, 2.0, DT)
    t_ns = 1_700_000_000_000_000_000 + np.rint(t * 1e9).astype(np.int64)
    vel, effort = _arm(t)
    pos = np.cumsum(vel, axis=0) * DT
    series: TopicSeries = joint_state_series("/joint_states", t_ns, ["shoulder", "elbow"], pos, vel, effort)
    if renamed:
        series = _Renamed(**{k: getattr(series, k) for k in series.__dataclass_fields__}, later=("j1", "j2"))
    path = tmp_path / f"arm.{fmt}"
    (write_mcap if fmt == "mcap" else write_rosbag1)(path, [series])
    return path, effort * vel  # the power into each joint


def _audit_json(path: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> dict[str, Any]:
    assert main(["audit", str(path), "--joint-ports", "/joint_states", "--json", "-", *extra]) == 0
    return dict(json.loads(capsys.readouterr().out))


@pytest.mark.parametrize("fmt", ["mcap", "bag"])
def test_joint_ports_make_one_arm_block_with_the_joints_as_axes(
    tmp_path: Path, fmt: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path, power = _joint_log(tmp_path, fmt)
    doc = _audit_json(path, capsys)
    assert doc["format"] == ("mcap" if fmt == "mcap" else "rosbag1")
    assert [(b["name"], b["kind"], b["ports"]) for b in doc["blocks"]] == [
        ("joint_states", "robot", ["joint_states.joints"])
    ]
    arm = doc["blocks"][0]
    # The verdict is on the sum: only friction acts on the arm as a whole.
    assert arm["verdict"] == "passive"
    assert arm["energy_final_J"] == pytest.approx(float(power.sum()) * DT, rel=1e-9)
    (port,) = doc["ports"]
    axes = {a["name"]: a for a in port["axes"]}
    assert list(axes) == ["joint_states.joints[shoulder]", "joint_states.joints[elbow]"]
    elbow = axes["joint_states.joints[elbow]"]
    e_elbow = np.cumsum(power[:, 1]) * DT
    assert elbow["energy_min_J"] == pytest.approx(float(e_elbow.min()), rel=1e-9)
    assert elbow["energy_min_J"] < -0.2  # the elbow alone gives back K*0.2/w J per cycle: "active" on its own
    assert elbow["verdict"] == "active"
    shoulder = axes["joint_states.joints[shoulder]"]
    assert shoulder["energy_final_J"] + elbow["energy_final_J"] == pytest.approx(arm["energy_final_J"], rel=1e-9)
    # No active_block finding for the arm; a joint_exchange note says why the elbow's minimum is no verdict.
    codes = {f["code"]: f for f in doc["findings"]}
    assert "active_block" not in codes
    note = codes["joint_exchange"]
    assert note["block"] == "joint_states" and note["severity"] == "info"
    assert note["evidence"]["joints_energy_min_J"]["joint_states.joints[elbow]"] == elbow["energy_min_J"]
    assert "not passive on its own" in note["message"]


def test_the_arm_reads_active_when_the_sum_generates(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # The same log read as the force the arm applies (:out): the sum is -B (v1^2 + v2^2), all generated.
    path, power = _joint_log(tmp_path, "mcap")
    assert main(["audit", str(path), "--joint-ports", "/joint_states:out", "--json", "-"]) == 0
    doc = json.loads(capsys.readouterr().out)
    arm = doc["blocks"][0]
    assert arm["verdict"] == "active"
    assert arm["generated_max_J"] == pytest.approx(float(power.sum()) * DT, rel=1e-9)
    assert {f["code"] for f in doc["findings"]} >= {"active_block", "joint_exchange"}


def test_joint_names_come_from_the_first_message(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, _ = _joint_log(tmp_path, "mcap", renamed=True)
    doc = _audit_json(path, capsys)
    assert [a["name"] for a in doc["ports"][0]["axes"]] == [
        "joint_states.joints[shoulder]",
        "joint_states.joints[elbow]",
    ]


def test_the_topic_is_decoded_once(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from pocli.io import pipeline

    decoded: list[str] = []
    real = pipeline.decode_topic

    def counting(data: Any, *args: Any, **kwargs: Any) -> Any:
        decoded.append(data.topic)
        return real(data, *args, **kwargs)

    monkeypatch.setattr(pipeline, "decode_topic", counting)
    path, _ = _joint_log(tmp_path, "bag")
    result = audit_file(path, joint_ports=["/joint_states"])
    assert decoded == ["/joint_states"]
    assert result.block("joint_states").verdict == "passive"


def test_terminal_table_and_html_report_show_the_joints(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from pocli.report.html import JOINT_NOTE as HTML_NOTE
    from pocli.report.terminal import JOINT_NOTE

    path, power = _joint_log(tmp_path, "mcap")
    html = tmp_path / "report.html"
    assert main(["audit", str(path), "--joint-ports", "/joint_states", "--html", str(html)]) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line.startswith("  joint_states.joints[")]
    assert [(r[0], r[1], r[2]) for r in rows] == [
        ("joint_states.joints[shoulder]", "joint", "-"),
        ("joint_states.joints[elbow]", "joint", "-"),
    ]
    e_min_elbow = float((np.cumsum(power[:, 1]) * DT).min())
    assert float(rows[1][4]) == pytest.approx(e_min_elbow, rel=1e-5)  # E_min column, 6 digits
    assert JOINT_NOTE in out
    page = html.read_text(encoding="utf-8")
    assert '<table class="joints">' in page and escape(HTML_NOTE, quote=True) in page
    assert page.count("joint_states.joints[elbow]</td>") == 1


def test_the_results_loader_reads_port_axes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, _ = _joint_log(tmp_path, "mcap")
    doc = _audit_json(path, capsys)
    (loaded,) = load_documents(doc, "audit result 'a.json'")
    assert isinstance(loaded, AuditDoc)
    ports = loaded.ports
    assert [p.name for p in ports] == ["joint_states.joints"]
    assert [(a.name, a.role) for a in ports[0].axes] == [
        ("joint_states.joints[shoulder]", "axis"),
        ("joint_states.joints[elbow]", "axis"),
    ]
    assert ports[0].axes[1].energy_min_J == doc["ports"][0]["axes"][1]["energy_min_J"]
    doc["ports"][0]["axes"][1]["energy_min_J"] = None
    with pytest.raises(ResultFileError, match=r"axis 'joint_states\.joints\[elbow\]'.*energy_min_J must be a finite"):
        load_documents(doc, "audit result 'a.json'")
    doc["ports"][0]["axes"] = {"x": 1}
    with pytest.raises(ResultFileError, match="axes must be a list of figures objects"):
        load_documents(doc, "audit result 'a.json'")
    doc["ports"] = "none"
    with pytest.raises(ResultFileError, match="ports must be a list, not the string 'none'"):
        load_documents(doc, "audit result 'a.json'")


def test_joint_ports_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, _ = _joint_log(tmp_path, "mcap")
    assert main(["audit", str(path), "--joint-ports", "/joint_state"]) == 2
    err = capsys.readouterr().err
    assert "/joint_states" in err and "Traceback" not in err  # the near match is named
    assert main(["audit", str(path), "--joint-ports", "/joint_states:sideways"]) == 2
    assert "must be :into or :out" in capsys.readouterr().err
    with pytest.raises(UsageError, match="the block name 'joint_states' is given twice"):
        audit_file(
            path, ports=["joint_states=/joint_states.effort,/joint_states.velocity"], joint_ports=["/joint_states"]
        )


def test_joint_ports_need_efforts_and_velocities_of_one_length(tmp_path: Path) -> None:
    t_ns = 1_000_000_000 + np.arange(100, dtype=np.int64) * 1_000_000
    vel = np.ones((100, 2))
    no_effort = tmp_path / "no_effort.mcap"
    write_mcap(no_effort, [joint_state_series("/js", t_ns, ["a", "b"], vel, vel, None)])
    with pytest.raises(RecordingError, match=r"'/js\.effort' is empty in every message"):
        audit_file(no_effort, joint_ports=["/js"])


def test_joint_block_builds_the_arm_without_reading() -> None:
    from pocli.inspect import JOINT_PORT, joint_block

    b = joint_block("/robot/joint_states", "out")
    assert (b.name, b.kind, [p.key for p in b.ports]) == (
        "robot_joint_states",
        "robot",
        [f"robot_joint_states.{JOINT_PORT}"],
    )
    port = b.ports[0]
    assert (port.force, port.velocity, port.position, port.direction) == (
        ("/robot/joint_states.effort",),
        ("/robot/joint_states.velocity",),
        (),
        "out",
    )
    assert joint_block("/2arm", position=True).name == "p_2arm"
    assert joint_block("/2arm", position=True).ports[0].position == ("/2arm.position",)
    with pytest.raises(UsageError, match="must be :into or :out"):
        joint_block("/js", "sideways")


def test_urdf_attaches_the_storage_to_the_arm(tmp_path: Path) -> None:
    from pocli.auditing import resolve_network

    path, _ = _joint_log(tmp_path, "mcap")
    urdf = tmp_path / "arm.urdf"
    urdf.write_text("<robot name='arm'/>\n", encoding="utf-8")
    net = resolve_network(path, None, None, ["/joint_states"], urdf)
    (arm,) = net.blocks
    assert arm.storage is not None and arm.storage.urdf == urdf and arm.storage.form == "urdf"
    # The model needs the joint angles: the port gains the JointState's position (same axes as velocity).
    assert arm.ports[0].position == ("/joint_states.position",)
    assert resolve_network(path, None, None, ["/joint_states"]).blocks[0].storage is None


def test_urdf_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, _ = _joint_log(tmp_path, "mcap")
    urdf = tmp_path / "arm.urdf"
    urdf.write_text("<robot name='arm'/>\n", encoding="utf-8")
    assert (
        main(["audit", str(path), "--urdf", str(urdf), "--port", "a=/joint_states.effort,/joint_states.velocity"]) == 2
    )
    err = capsys.readouterr().err
    assert "--urdf attaches a rigid-body model to the arm of one --joint-ports topic; give --joint-ports TOPIC" in err
    argv = ["audit", str(path), "--joint-ports", "/joint_states", "--joint-ports", "/other", "--urdf", str(urdf)]
    assert main(argv) == 2
    assert "not 2; for several arms declare storage" in capsys.readouterr().err
    assert main(["audit", str(path), "--joint-ports", "/joint_states", "--urdf", str(tmp_path / "no.urdf")]) == 2
    assert "--urdf" in (err := capsys.readouterr().err) and "is not a file" in err
    budget = tmp_path / "b.toml"
    budget.write_text('[[block]]\nname = "joint_states"\ngenerated_max_J = 1.0\n', encoding="utf-8")
    assert main(["gate", str(path), "--budget", str(budget), "--urdf", str(urdf)]) == 2
    assert "give --joint-ports TOPIC" in capsys.readouterr().err


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    coupling=st.floats(-50.0, 50.0, allow_nan=False),
    joints=st.integers(2, 7),
)
def test_trading_energy_between_joints_leaves_the_arm_unchanged(seed: int, coupling: float, joints: int) -> None:
    """Adding k v2 to joint 1's effort and -k v1 to joint 2's moves energy between them; the arm's sum is the same."""
    import pocli

    rng = np.random.default_rng(seed)
    n = 400
    t = np.arange(n) * DT
    vel = rng.normal(0, 1, (n, joints))
    effort = rng.normal(0, 1, (n, joints)) + 0.5 * vel
    traded = effort.copy()
    traded[:, 0] += coupling * vel[:, 1]
    traded[:, 1] -= coupling * vel[:, 0]
    net = pocli.Network.from_dict(
        {
            "block": [
                {
                    "name": "arm",
                    "kind": "robot",
                    "port": [{"name": "joints", "force": "f", "velocity": "v", "direction": "into"}],
                }
            ]
        }
    )
    a = pocli.audit(pocli.Recording.from_arrays(t, f=effort, v=vel), net)
    b = pocli.audit(pocli.Recording.from_arrays(t, f=traded, v=vel), net)
    scale = float(np.sum(np.abs(effort * vel)) + np.sum(np.abs(traded * vel))) * DT
    ea, eb = a.observation.block_energy["arm"], b.observation.block_energy["arm"]
    np.testing.assert_allclose(ea, eb, rtol=0, atol=1e-12 * max(scale, 1.0))
    for r in (a, b):
        arm = r.block("arm")
        axes = r.ports[0].axes
        assert len(axes) == joints
        assert sum(x.energy_final_J for x in axes) == pytest.approx(arm.energy_final_J, abs=1e-12 * max(scale, 1.0))
    # The joints' own energies differ by the traded work, which the sum does not see.
    moved = float(np.sum(coupling * vel[:, 0] * vel[:, 1])) * DT
    assert b.ports[0].axes[0].energy_final_J - a.ports[0].axes[0].energy_final_J == pytest.approx(
        moved, abs=1e-9 * max(scale, 1.0)
    )
