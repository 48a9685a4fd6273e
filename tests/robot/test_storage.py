"""Storage-aware observers on analytic arms: D = E - (S - S0) equals the friction work (docs/robots.md).

The pendulum's torque is its closed-form inverse dynamics, the 2-link arm's
pinocchio.rnea, both plus viscous and Coulomb friction; the friction work is
known in closed form along the trajectories, so the dissipated energy D the
audit reports can be checked against it, and the storage pinocchio computes
against the pendulum's closed-form energy.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import pocli
from pocli.cli import main
from pocli.errors import NetworkFileError
from pocli.io.writers import joint_state_series, write_mcap
from pocli.network import Network, Storage

from . import arms
from .arms import ARM_URDF, PENDULUM_URDF, coulomb_work, sine_motion, viscous_work, write

pin = pytest.importorskip("pinocchio")

RATE = 2000.0
T_END = 10.0
B, A = 0.05, 0.1  # viscous (N m s/rad) and Coulomb (N m) friction
C, W = 0.3, 2.0  # the pendulum's q = C + AMP cos(W t)
AMP = 1.0

PORT = 'port = [{ name = "joint", force = "tau_Nm", velocity = "qd_rad_s", position = "q_rad", direction = "into" }]'


def _pendulum(over: float = 0.0, stretch: tuple[float, float] = (2.0, 5.0)) -> dict[str, np.ndarray]:
    """The pendulum's log; ``over`` > 0: a compensator inside the block adds ``over sgn(v)`` during ``stretch``."""
    t = np.arange(0.0, T_END, 1.0 / RATE)
    q, qd, qdd = sine_motion(t, C, AMP, W)
    tau = arms.pendulum_torque(q, qd, qdd, B, A)
    if over:
        inside = (t >= stretch[0]) & (t < stretch[1])
        tau = tau - np.where(inside, over * np.sign(qd), 0.0)
    return {"t": t, "tau_Nm": tau, "qd_rad_s": qd, "q_rad": q, "S_J": arms.pendulum_storage(q, qd)}


def _run(tmp_path: Path, block_extra: str, cols: dict[str, np.ndarray], name: str = "run") -> Path:
    write(tmp_path / "pendulum.urdf", PENDULUM_URDF)
    path = tmp_path / f"{name}.csv"
    pd.DataFrame(cols).to_csv(path, index=False, float_format="%.17g")
    net = f'[recording]\ntime_unit = "s"\n\n[[block]]\nname = "arm"\nkind = "device"\n{block_extra}\n{PORT}\n'
    (tmp_path / f"{name}.pocli.toml").write_text(net, encoding="utf-8")
    return path


def _audit_json(path: Path, tmp_path: Path, *extra: str) -> dict:
    out = tmp_path / f"{path.stem}.json"
    assert main(["audit", str(path), "--json", str(out), "-q", *extra]) == 0
    return json.loads(out.read_text())


def _friction_work(t: np.ndarray) -> np.ndarray:
    return viscous_work(t, AMP, W, B) + coulomb_work(t, AMP, W, A)


def test_pendulum_urdf_storage_reads_passive_and_d_is_the_friction_work(tmp_path: Path) -> None:
    cols = _pendulum()
    path = _run(tmp_path, 'storage = { urdf = "pendulum.urdf" }', cols)
    doc = _audit_json(path, tmp_path)
    arm = doc["blocks"][0]
    # the raw PO goes negative from gravity alone: the arm gave back potential energy
    assert arm["raw_verdict"] == "active" and arm["energy_min_J"] < -3.0
    assert arm["verdict"] == "passive" and arm["active_intervals"] == [] and arm["storage"] == "urdf"
    s = cols["S_J"]
    scale = float(np.ptp(s))
    assert arm["storage_start_J"] == pytest.approx(s[0], abs=1e-9 * scale)
    assert arm["storage_end_J"] == pytest.approx(s[-1], abs=1e-9 * scale)
    work = _friction_work(cols["t"])
    assert arm["dissipated_final_J"] == pytest.approx(work[-1], abs=1e-3 * scale)
    assert arm["dissipated_final_J"] == pytest.approx(arm["energy_final_J"] - (s[-1] - s[0]), abs=1e-9 * scale)
    assert arm["generated_max_J"] < 1e-3 * scale
    # the whole D(n), through the Python API on the same files
    res = pocli.audit_file(path)
    d = res.observation.block_dissipated["arm"]
    assert np.max(np.abs(d - work)) < 1e-3 * scale
    # pinocchio's S against the closed form, independent of it
    assert np.max(np.abs(res.observation.block_storage["arm"] - (s - s[0]))) < 1e-9 * scale
    assert res.block("arm").to_dict() == arm
    frame = res.energy_frame()
    assert np.array_equal(frame["dissipated:arm"].to_numpy(), d)
    assert res.to_frame().loc["arm", "raw_verdict"] == "active"
    assert not any(f["code"] in ("active_block", "stored_energy") for f in doc["findings"])


def test_the_python_api_gives_the_cli_figures(tmp_path: Path) -> None:
    path = _run(tmp_path, 'storage = { urdf = "pendulum.urdf" }', _pendulum(over=0.6))
    doc = _audit_json(path, tmp_path)
    rec = pocli.read(path, pocli.ReadOptions(time_unit="s"))
    res = pocli.audit(rec, Network.from_toml(path.with_name("run.pocli.toml")))
    assert res.block("arm").to_dict() == doc["blocks"][0]


def test_an_over_compensated_stretch_reads_active_with_the_generated_energy(tmp_path: Path) -> None:
    over = 0.6  # the compensator adds 0.6 sgn(v) N m where friction is A = 0.1: it generates (over - A)|v|
    cols = _pendulum(over=over)
    doc = _audit_json(_run(tmp_path, 'storage = { urdf = "pendulum.urdf" }', cols), tmp_path)
    arm = doc["blocks"][0]
    assert arm["verdict"] == "active"
    t0, t1 = 2.0, 5.0
    travel = coulomb_work(np.array([t0, t1]), AMP, W, 1.0)
    viscous = viscous_work(np.array([t0, t1]), AMP, W, B)
    # inside the stretch dD/dt = b v^2 - (over - A)|v| <= 0 (|v| <= 2 < (over - A)/b): D falls all through it
    generated = (over - A) * (travel[1] - travel[0]) - (viscous[1] - viscous[0])
    scale = float(np.ptp(cols["S_J"]))
    assert arm["generated_max_J"] == pytest.approx(generated, abs=1e-3 * scale)
    assert arm["generated_max_start_s"] == pytest.approx(t0, abs=2e-3)
    assert arm["generated_max_end_s"] == pytest.approx(t1, abs=2e-3)
    (iv,) = arm["active_intervals"]
    assert iv["start_s"] == pytest.approx(t0, abs=2e-3) and iv["end_s"] == pytest.approx(t1, abs=2e-3)
    assert arm["dissipated_min_J"] == pytest.approx(_friction_work(np.array([t0]))[0] - generated, abs=1e-3 * scale)
    (active,) = [f for f in doc["findings"] if f["code"] == "active_block"]
    assert "beyond its storage" in active["message"] and active["evidence"]["dissipated_min_J"] < 0


def test_stored_energy_finding_for_gravity_but_never_for_a_generator(tmp_path: Path) -> None:
    # no storage declared: the raw PO of a pendulum with friction only is negative, and energy returns with the state
    doc = _audit_json(_run(tmp_path, "", _pendulum(), "gravity"), tmp_path)
    assert doc["blocks"][0]["verdict"] == "active"
    (found,) = [f for f in doc["findings"] if f["code"] == "stored_energy"]
    assert found["block"] == "arm" and found["evidence"]["net_min_J"] >= -doc["blocks"][0]["tol_J"]
    assert "storage" in found["message"] and found["evidence"]["returns"] >= 2
    # the same arm with the over-tuned compensator: the loops lose energy, so no excuse is offered
    doc = _audit_json(_run(tmp_path, "", _pendulum(over=0.6), "generator"), tmp_path)
    assert doc["blocks"][0]["verdict"] == "active"
    assert not [f for f in doc["findings"] if f["code"] == "stored_energy"]


@pytest.mark.parametrize(
    ("over", "stretch"),
    [(0.25, (6.0, 7.0)), (0.3, (1.0, 9.0)), (0.2, (0.0, 10.0)), (0.12, (0.0, 10.0)), (1.0, (4.0, 4.5))],
)
def test_stored_energy_never_excuses_what_the_storage_audit_flags(
    tmp_path: Path, over: float, stretch: tuple[float, float]
) -> None:
    # the finding says "declare a storage": it may fire only where the storage-aware audit does not read active
    cols = _pendulum(over=over, stretch=stretch)
    raw = pocli.audit_file(_run(tmp_path, "", cols, "raw"))
    fired = [f for f in raw.findings if f.code == "stored_energy"]
    aware = pocli.audit_file(_run(tmp_path, 'storage = { urdf = "pendulum.urdf" }', cols, "aware")).block("arm")
    assert raw.block("arm").verdict == "active"
    if aware.verdict == "active":
        assert not fired
    # the over-compensation over the whole run (0.2 > A = 0.1) generates on every loop: never excused
    if stretch == (0.0, 10.0) and over > 2 * A:
        assert aware.verdict == "active" and not fired


SAMPLE_LOGS = Path(__file__).parent.parent.parent / "sample_logs"


@pytest.mark.parametrize("log", sorted(p.name for p in SAMPLE_LOGS.glob("*.csv")))
def test_sample_logs_keep_their_generators_and_get_no_stored_energy(log: str) -> None:
    res = pocli.audit_file(SAMPLE_LOGS / log)
    assert not [f for f in res.findings if f.code == "stored_energy"]
    names = {b.name: b.verdict for b in res.blocks}
    if "fc" in names:  # the over-tuned friction compensator (docs/simulation.md)
        assert names["fc"] == "active"


def test_storage_signal_form_equals_the_urdf_form(tmp_path: Path) -> None:
    cols = _pendulum(over=0.6)
    urdf = pocli.audit_file(_run(tmp_path, 'storage = { urdf = "pendulum.urdf" }', cols, "urdf")).block("arm")
    sig = pocli.audit_file(_run(tmp_path, 'storage = "S_J"', cols, "signal")).block("arm")
    assert sig.storage is not None and urdf.storage is not None and sig.storage.form == "signal"
    assert sig.verdict == urdf.verdict == "active"
    scale = float(np.ptp(cols["S_J"]))
    assert sig.generated_max_J == pytest.approx(urdf.generated_max_J, abs=1e-9 * scale)
    assert sig.storage.dissipated_min_J == pytest.approx(urdf.storage.dissipated_min_J, abs=1e-9 * scale)


def test_initial_energy_is_definition_1(tmp_path: Path) -> None:
    cols = _pendulum()
    raw = pocli.audit_file(_run(tmp_path, "", cols, "raw")).block("arm")
    e0 = -raw.energy_min_J
    for given, verdict in ((1.01 * e0, "passive"), (0.5 * e0, "active")):
        fig = pocli.audit_file(_run(tmp_path, f"initial_energy_J = {given!r}", cols, f"e{verdict}")).block("arm")
        assert fig.storage is not None and fig.storage.form == "initial_energy"
        assert fig.verdict == verdict and fig.storage.raw_verdict == "active"
        # D = E + E0: a constant moves no interval and no fall
        assert fig.storage.dissipated_min_J == pytest.approx(raw.energy_min_J + given, rel=1e-12)
        assert fig.storage.dissipated_final_J == pytest.approx(raw.energy_final_J + given, rel=1e-12)
        assert fig.generated_max_J == pytest.approx(raw.generated_max_J, rel=1e-12)
        assert fig.storage.storage_start_J == fig.storage.storage_end_J == 0.0
        assert fig.storage.allowance_J == 0.0  # no S to meet: Definition 1 exactly


def test_initial_energy_adds_to_a_storage(tmp_path: Path) -> None:
    cols = _pendulum(over=0.6)
    plain = pocli.audit_file(_run(tmp_path, 'storage = "S_J"', cols, "plain")).block("arm")
    both = pocli.audit_file(_run(tmp_path, 'storage = "S_J"\ninitial_energy_J = 5.0', cols, "both")).block("arm")
    assert plain.storage is not None and both.storage is not None
    assert both.storage.dissipated_min_J == pytest.approx(plain.storage.dissipated_min_J + 5.0, rel=1e-12)
    assert both.generated_max_J == pytest.approx(plain.generated_max_J, rel=1e-12)
    assert plain.verdict == "active" and both.verdict == "passive"  # 5 J of initial energy covers what it generated


def _two_link(tmp_path: Path, names: list[str]) -> tuple[Path, np.ndarray, float]:
    """The 2-link arm as a JointState MCAP log; torques by pinocchio.rnea (wrist held at 0) plus friction."""
    model = pin.buildModelFromXML(ARM_URDF)
    data = model.createData()
    t = np.arange(0.0, 8.0, 1.0 / RATE)
    q1, qd1, qdd1 = sine_motion(t, 0.4, 0.8, 1.5)
    q2, qd2, qdd2 = sine_motion(t, -0.5, 1.1, 2.3)
    q = np.column_stack([q1, q2])
    qd = np.column_stack([qd1, qd2])
    tau = np.empty_like(q)
    s = np.empty(t.size)
    for i in range(t.size):
        # pinocchio's configuration: shoulder (revolute), elbow (continuous: cos, sin), wrist at 0
        qq = np.array([q1[i], np.cos(q2[i]), np.sin(q2[i]), 0.0])
        vv = np.array([qd1[i], qd2[i], 0.0])
        aa = np.array([qdd1[i], qdd2[i], 0.0])
        tau[i] = pin.rnea(model, data, qq, vv, aa)[:2]
        s[i] = pin.computeKineticEnergy(model, data, qq, vv) + pin.computePotentialEnergy(model, data, qq)
    tau += B * qd + A * np.sign(qd)
    work = viscous_work(t, 0.8, 1.5, B) + coulomb_work(t, 0.8, 1.5, A)
    work += viscous_work(t, 1.1, 2.3, B) + coulomb_work(t, 1.1, 2.3, A)
    path = write_mcap(
        tmp_path / "arm.mcap", [joint_state_series("/joint_states", (t * 1e9).astype(np.int64), names, q, qd, tau)]
    )
    write(tmp_path / "arm.urdf", ARM_URDF)
    return path, work, float(np.ptp(s))


ARM_NET = """[[block]]
name = "arm"
kind = "device"
storage = {storage}
[[block.port]]
name = "joints"
force = "/joint_states.effort"
velocity = "/joint_states.velocity"
position = "/joint_states.position"
direction = "into"
"""


def test_two_link_arm_from_a_jointstate_mcap(tmp_path: Path) -> None:
    path, work, scale = _two_link(tmp_path, ["shoulder", "elbow"])
    path.with_name("arm.mcap.pocli.toml").write_text(ARM_NET.format(storage='{ urdf = "arm.urdf" }'))
    doc = _audit_json(path, tmp_path)
    arm = doc["blocks"][0]
    assert arm["raw_verdict"] == "active" and arm["energy_min_J"] < -1.0
    assert arm["verdict"] == "passive"
    res = pocli.audit_file(path)
    d = res.observation.block_dissipated["arm"]
    assert np.max(np.abs(d - work)) < 1e-3 * scale
    assert arm["dissipated_final_J"] == pytest.approx(work[-1], abs=1e-3 * scale)
    (held,) = [f for f in doc["findings"] if f["code"] == "storage_joints_held"]
    assert held["evidence"]["joints"] == ["wrist"] and held["block"] == "arm"
    # the per-axis energies stay raw: single joints exchange energy through the links
    assert len(doc["ports"][0]["axes"]) == 2


def test_joints_matched_by_name_whatever_their_order_in_the_log(tmp_path: Path) -> None:
    path, work, scale = _two_link(tmp_path, ["shoulder", "elbow"])
    # the same log with the columns' names swapped would be wrong; the explicit joints list names each axis
    path.with_name("arm.mcap.pocli.toml").write_text(
        ARM_NET.format(storage='{ urdf = "arm.urdf", joints = ["shoulder", "elbow"] }')
    )
    d = pocli.audit_file(path).observation.block_dissipated["arm"]
    assert np.max(np.abs(d - work)) < 1e-3 * scale
    path.with_name("arm.mcap.pocli.toml").write_text(
        ARM_NET.format(storage='{ urdf = "arm.urdf", joints = ["elbow", "shoulder"] }')
    )
    d = pocli.audit_file(path).observation.block_dissipated["arm"]
    assert np.max(np.abs(d - work)) > 0.1 * scale  # the wrong order is a wrong S


def test_unknown_joint_names_need_a_joints_list(tmp_path: Path) -> None:
    path, _, _ = _two_link(tmp_path, ["j1", "j2"])
    path.with_name("arm.mcap.pocli.toml").write_text(ARM_NET.format(storage='{ urdf = "arm.urdf" }'))
    with pytest.raises(NetworkFileError, match=r"do not name joints of the URDF .*shoulder, elbow, wrist.*joints = "):
        pocli.audit_file(path)
    assert main(["audit", str(path), "-q"]) == 2
    path.with_name("arm.mcap.pocli.toml").write_text(
        ARM_NET.format(storage='{ urdf = "arm.urdf", joints = ["shoulder", "knee"] }')
    )
    with pytest.raises(NetworkFileError, match=r"storage joints 'knee' are not joints of the URDF"):
        pocli.audit_file(path)


def test_axes_as_many_as_the_urdf_joints_are_taken_in_order(tmp_path: Path) -> None:
    cols = _pendulum()
    cols["theta"] = cols.pop("q_rad")
    path = _run(tmp_path, 'storage = { urdf = "pendulum.urdf" }', cols)
    net = path.with_name("run.pocli.toml")
    net.write_text(net.read_text().replace('position = "q_rad"', 'position = "theta"'))
    res = pocli.audit_file(path)
    (note,) = [f for f in res.findings if f.code == "storage_joints_by_order"]
    assert note.evidence["joints"] == ["hinge"] and res.block("arm").verdict == "passive"


def test_missing_pinocchio_names_the_extra(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    path = _run(tmp_path, 'storage = { urdf = "pendulum.urdf" }', _pendulum())
    monkeypatch.setitem(sys.modules, "pinocchio", None)
    with pytest.raises(
        NetworkFileError, match=r"needs pinocchio, which is not installed: pip install 'pocli\[robot\]'"
    ):
        pocli.audit_file(path)
    assert main(["audit", str(path)]) == 2
    err = capsys.readouterr().err
    assert "pip install 'pocli[robot]'" in err and "Traceback" not in err
    # a network without a URDF storage never imports it
    assert pocli.audit_file(_run(tmp_path, 'storage = "S_J"', _pendulum(), "sig")).block("arm").verdict == "passive"


@pytest.mark.parametrize(
    ("urdf", "match"),
    [
        ("<robot name='x'><link name='a'/>", "is not a URDF pinocchio can read"),
        (
            "<robot name='x'><link name='a'/><link name='b'/><joint name='f' type='floating'>"
            "<parent link='a'/><child link='b'/></joint></robot>",
            "more than one degree of freedom",
        ),
    ],
)
def test_bad_urdf_is_one_sentence(tmp_path: Path, urdf: str, match: str) -> None:
    path = _run(tmp_path, 'storage = { urdf = "bad.urdf" }', _pendulum())
    write(tmp_path / "bad.urdf", urdf)
    with pytest.raises(NetworkFileError, match=match):
        pocli.audit_file(path)


def test_storage_signal_must_be_one_energy_in_joules(tmp_path: Path) -> None:
    cols = _pendulum()
    cols["S_W"] = cols.pop("S_J")
    path = _run(tmp_path, 'storage = "S_W"', cols)
    with pytest.raises(NetworkFileError, match=r"storage = 'S_W', a signal with a value in W; .* in J"):
        pocli.audit_file(path)


def test_a_velocity_in_m_s_for_a_revolute_joint_is_refused(tmp_path: Path) -> None:
    cols = _pendulum()
    cols["qd_m_s"] = cols.pop("qd_rad_s")
    cols["tau_N"] = cols.pop("tau_Nm")
    path = _run(tmp_path, 'storage = { urdf = "pendulum.urdf" }', cols)
    net = path.with_name("run.pocli.toml")
    net.write_text(net.read_text().replace("qd_rad_s", "qd_m_s").replace("tau_Nm", "tau_N"))
    with pytest.raises(NetworkFileError, match=r"'hinge' is revolute but the port's velocity is in m/s"):
        pocli.audit_file(path)


def test_storage_in_python_without_a_file(tmp_path: Path) -> None:
    write(tmp_path / "pendulum.urdf", PENDULUM_URDF)
    cols = _pendulum()
    t_ns = (cols["t"] * 1e9).astype(np.int64)
    rec = pocli.Recording(
        "inline",
        {
            "tau": pocli.Signal("tau", t_ns, cols["tau_Nm"], "N*m"),
            "qd": pocli.Signal("qd", t_ns, cols["qd_rad_s"], "rad/s"),
            "q": pocli.Signal("q", t_ns, cols["q_rad"], "rad"),
        },
    )
    port = {"name": "hinge", "force": "tau", "velocity": "qd", "position": "q", "direction": "into"}
    net = Network.from_dict(
        {"block": [{"name": "arm", "storage": {"urdf": str(tmp_path / "pendulum.urdf")}, "port": [port]}]}
    )
    assert net.block("arm").storage == Storage(urdf=tmp_path / "pendulum.urdf")
    fig = pocli.audit(rec, net).block("arm")
    assert fig.verdict == "passive" and fig.storage is not None
    assert fig.storage.dissipated_final_J == pytest.approx(
        _friction_work(cols["t"])[-1], abs=1e-3 * np.ptp(cols["S_J"])
    )


def test_joint_ports_with_urdf_equal_the_network_file_form(tmp_path: Path) -> None:
    """``--joint-ports /joint_states --urdf arm.urdf`` is the arm block of ARM_NET: the same D, the same verdicts."""
    path, work, scale = _two_link(tmp_path, ["shoulder", "elbow"])
    quick = _audit_json(path, tmp_path, "--joint-ports", "/joint_states", "--urdf", str(tmp_path / "arm.urdf"))
    (arm,) = quick["blocks"]
    assert arm["kind"] == "robot" and arm["storage"] == "urdf"
    assert arm["raw_verdict"] == "active" and arm["verdict"] == "passive"
    assert arm["dissipated_final_J"] == pytest.approx(work[-1], abs=1e-3 * scale)
    path.with_name("arm.mcap.pocli.toml").write_text(ARM_NET.format(storage='{ urdf = "arm.urdf" }'))
    (full,) = _audit_json(path, tmp_path)["blocks"]
    for key in ("energy_min_J", "storage_start_J", "storage_end_J", "dissipated_final_J", "dissipated_min_J"):
        assert arm[key] == full[key], key
