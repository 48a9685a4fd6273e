"""Scenario loading, the simulate() API, the written log and its sidecar, and the plot."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

import pocli
from pocli.errors import UsageError
from pocli.io import read
from pocli.network import Network
from pocli.simulate import SCENARIO_DEFAULT, SCENARIOS, Scenario, load_scenario, simulate

NAMES = ["wall-sine", "haptic-delay", "excalibur-contact", "excalibur-limit", "excalibur-delay"]


def test_scenarios_lists_the_five_experiments_with_descriptions() -> None:
    assert list(SCENARIOS) == NAMES
    for name, text in SCENARIOS.items():
        assert text and load_scenario(name).name == name


def test_scenario_files_state_the_paper_parameters() -> None:
    c = load_scenario("excalibur-contact")
    assert c.ve.stiffness_N_m == 90000.0 and c.loop.tick_s == 1e-3
    assert c.device.position_resolution_m == 1e-4 and c.device.force_resolution_N == 0.096
    assert c.device.force_max_N == 200.0 and c.operator.approach_m_s == 0.2
    assert c.pc == "series:beta=35"
    assert load_scenario("excalibur-limit").pc == "series:beta=35,f_max=20"
    d = load_scenario("excalibur-delay")
    assert d.ve.stiffness_N_m == 30000.0 and d.ve.divider == 15
    h = load_scenario("haptic-delay")
    assert h.ve.stiffness_N_m == 30000.0 and h.ve.divider == 15 and h.loop.substeps == 10
    w = load_scenario("wall-sine")
    assert (w.ve.stiffness_N_m, w.ve.damping_Ns_m) == (710.0, -50.0)


def test_unknown_scenario_names_the_choices() -> None:
    with pytest.raises(UsageError, match="unknown scenario 'wall'; choose one of wall-sine, haptic-delay"):
        simulate("wall")


def test_bad_pc_spec_duration_and_override_are_usage_errors() -> None:
    with pytest.raises(UsageError, match="must start with one of series"):
        simulate("wall-sine", pc="damper:beta=3")
    with pytest.raises(UsageError, match="duration must be a number of seconds > 0"):
        simulate("wall-sine", duration_s=-1.0)
    with pytest.raises(UsageError, match="shorter than two ticks"):
        simulate("wall-sine", duration_s=0.001)
    with pytest.raises(UsageError, match=r"override device\.mass: unknown key"):
        simulate("haptic-delay", overrides={"device.mass": 1.0})
    with pytest.raises(UsageError, match=r"must be SECTION\.KEY"):
        simulate("haptic-delay", overrides={"mass": 1.0})
    with pytest.raises(UsageError, match=r"override \[device\]: mass_kg must be a finite number, not .heavy."):
        simulate("haptic-delay", overrides={"device.mass_kg": "heavy"})


def test_scenario_file_errors_name_the_file_and_key(tmp_path: Path) -> None:
    bad = tmp_path / "mine.toml"
    bad.write_text('kind = "haptic"\n[device]\nmas_kg = 1.0\n')
    with pytest.raises(UsageError, match=r"mine.toml' \[device\]: unknown key 'mas_kg'"):
        load_scenario(str(bad))
    bad.write_text('kind = "haptic"\n[devices]\n')
    with pytest.raises(UsageError, match="unknown key 'devices'"):
        load_scenario(str(bad))
    bad.write_text("kind = \n")
    with pytest.raises(UsageError, match="is not valid TOML"):
        load_scenario(str(bad))


def test_a_scenario_file_path_runs_too(tmp_path: Path) -> None:
    text = (Path(pocli.__file__).parent / "simulate" / "scenarios" / "wall-sine.toml").read_text()
    p = tmp_path / "custom.toml"
    p.write_text(text.replace('name = "wall-sine"', 'name = "custom"'))
    r = simulate(str(p), duration_s=1.0)
    assert r.scenario.name == "custom" and len(r) == 1000


def test_pc_default_none_and_explicit_variant() -> None:
    assert simulate("wall-sine", duration_s=0.5).pc == "series"
    assert simulate("wall-sine", pc=SCENARIO_DEFAULT, duration_s=0.5).pc == "series"
    none = simulate("wall-sine", pc=None, duration_s=0.5)
    assert none.pc is None and not np.any(none.signals["f_pc"])
    assert simulate("excalibur-contact", pc="series:beta=10,f_max=5", duration_s=0.5).pc == "series:beta=10,f_max=5"


def test_runs_are_deterministic_and_the_seed_moves_the_tremor() -> None:
    a = simulate("excalibur-contact", duration_s=0.8, seed=1)
    b = simulate("excalibur-contact", duration_s=0.8, seed=1)
    c = simulate("excalibur-contact", duration_s=0.8, seed=2)
    for k in a.signals:
        assert np.array_equal(a.signals[k], b.signals[k])
    assert not np.array_equal(a.signals["f_op"], c.signals["f_op"])


def test_commanded_force_is_the_sum_saturated_and_quantized() -> None:
    r = simulate("excalibur-delay", pc=None)
    s = r.signals
    total = s["f_ve"] + s["f_pc"] + s["f_fc"] + s["f_gc"]
    assert float(np.max(np.abs(s["f_cmd"]))) <= 200.0
    steps = s["f_cmd"] / 0.096
    assert_allclose(steps, np.round(steps), atol=1e-6)
    inside = np.abs(total) < 199.0
    assert_allclose(s["f_cmd"][inside], total[inside], atol=0.048 + 1e-9)
    assert_allclose(s["xq"] / 1e-4, np.round(s["xq"] / 1e-4), atol=1e-6)


def test_with_overrides_returns_a_changed_copy() -> None:
    base = load_scenario("haptic-delay")
    changed = base.with_overrides({"ve.stiffness_N_m": 1000, "loop.pc_observes": ["ve", "fc"]})
    assert isinstance(changed, Scenario)
    assert changed.ve.stiffness_N_m == 1000.0 and base.ve.stiffness_N_m == 30000.0
    assert changed.loop.pc_observes == ("ve", "fc")


@pytest.mark.parametrize("name", NAMES)
def test_to_csv_writes_the_log_and_a_sidecar_that_audits(name: str, tmp_path: Path) -> None:
    r = simulate(name, duration_s=1.0)
    path = r.to_csv(tmp_path / f"{name}.csv")
    side = tmp_path / f"{name}.pocli.toml"
    assert path.is_file() and side.is_file()
    header = path.read_text().splitlines()[0].split(",")
    assert header[0] == "t"
    for col in ("x_m", "v_m_s", "f_ve_N", "f_pc_N", "f_cmd_N"):
        assert col in header
    if name != "wall-sine":
        for col in ("f_fc_N", "f_gc_N", "f_op_N", "v_true_m_s", "xq_m"):
            assert col in header
    net = Network.from_toml(side)
    tomllib.loads(side.read_text())
    rec = read(path)
    assert_allclose(rec.signals["x_m"].values, r.signals["x"], rtol=1e-8, atol=1e-12)
    result = pocli.audit_file(path)
    assert {b.name for b in result.blocks} == {b.name for b in net.blocks}
    assert result.observation.residual_rel < 1e-9
    # The audit's PO of the VE is the simulator's (same signals, eq. 3).
    e_ve = -np.cumsum(r.signals["f_ve"] * r.signals["v"]) * r.dt
    assert result.block("ve").energy_final_J == pytest.approx(float(e_ve[-1]), rel=1e-6, abs=1e-9)


def test_to_csv_into_a_missing_directory_is_a_usage_error(tmp_path: Path) -> None:
    r = simulate("wall-sine", duration_s=0.2)
    with pytest.raises(UsageError, match="cannot be written"):
        r.to_csv(tmp_path / "missing" / "run.csv")


def test_plot_draws_four_panels(tmp_path: Path) -> None:
    import matplotlib

    r = simulate("excalibur-contact", duration_s=0.5)
    out = r.plot(tmp_path / "run.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert matplotlib.get_backend().lower() == "agg"


def test_importing_the_simulator_does_not_import_matplotlib() -> None:
    code = "import sys, pocli.simulate; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_summary_has_the_documented_figures() -> None:
    s = simulate("excalibur-contact").summary()
    assert set(s) >= {"bounces", "settle_time_s", "tail_amplitude_mm", "pc_force_peak_N", "po_final_J"}
