"""Every shipped sample log audits with no other argument, and says what the paper says."""

from __future__ import annotations

from pathlib import Path

import pytest

import pocli

LOGS = Path(__file__).parent.parent / "sample_logs"
RUNS = sorted(LOGS.glob("*.csv"))


def test_there_is_a_log_with_and_without_pc_for_every_scenario() -> None:
    from pocli.simulate import SCENARIOS

    names = {p.name for p in RUNS}
    for scenario in SCENARIOS:
        assert f"{scenario}-pc.csv" in names and f"{scenario}-nopc.csv" in names


@pytest.mark.parametrize("path", RUNS, ids=[p.stem for p in RUNS])
def test_sample_log_audits_with_its_sidecar(path: Path) -> None:
    before = path.read_bytes()
    result = pocli.audit_file(path)
    assert result.observation.residual_rel < 1e-9  # the sidecar networks keep Tellegen's books
    codes = {f.code for f in result.findings}
    if path.stem.endswith("-pc") and "limit" not in path.stem:
        # The PC that ran kept its observed blocks above the threshold (eqs. 18-19, 24).
        assert "deployed_pc_violation" not in codes and "pc_generates" not in codes
    assert path.read_bytes() == before


def test_excalibur_contact_without_pc_names_the_friction_compensator() -> None:
    result = pocli.audit_file(LOGS / "excalibur-contact-nopc.csv")
    assert result.block("fc").verdict == "active"
    fc = [f for f in result.findings if f.code == "friction_compensation_signature"]
    assert [f.block for f in fc] == ["fc"]


def test_a_force_limited_pc_leaves_energy_for_later_and_the_audit_says_so() -> None:
    # Sec. III: a clamped PC carries the undissipated energy to later samples, so the controlled energy
    # dips below the threshold for a while (Fig. 14's longer pulses).
    result = pocli.audit_file(LOGS / "excalibur-limit-pc.csv")
    found = [f for f in result.findings if f.code == "deployed_pc_violation"]
    assert found and found[0].block == "pc"
    assert found[0].evidence["margin_min_J"] < 0
