"""The paper's results (Hannaford & Ryu 2002, Secs. IV-V, Figs. 6-16) as closed-loop tests.

Qualitative outcomes with stated bounds; the measured numbers are in
docs/simulation.md beside the paper's. Each run is deterministic (seed 0).
"""

from __future__ import annotations

import itertools
from functools import cache

import numpy as np
import pytest

import pocli
from pocli.simulate import SimResult, simulate

# Floating-point slack for "PO >= threshold" (J); the PC guarantees it exactly
# up to round-off (eqs. 18-19).
ROUND_OFF_J = 1e-9


@cache
def run(name: str, pc: bool, **kw: float) -> SimResult:
    return simulate(name, pc=None if not pc else "default", **kw)  # type: ignore[arg-type]


@cache
def wall(b: float, pc: bool) -> SimResult:
    return simulate("wall-sine", pc="series" if pc else None, overrides={"ve.damping_Ns_m": b})


def controlled_margin_J(r: SimResult) -> float:
    """min over n of (energy into the PC-controlled port) - (threshold of eq. 24)."""
    return float(np.min(r.observed_energy_J(with_pc=True) - r.threshold_J()))


def strictly_falling(values: list[float]) -> bool:
    return all(b < a for a, b in itertools.pairwise(values))


# --------------------------------------------------------------- wall-sine
def test_wall_sine_positive_damping_po_rises_bounce_after_bounce() -> None:
    """Fig. 7(b): b = +50 N*s/m, the PO grows with every bounce."""
    e = wall(50.0, pc=False).bounce_energies_J()
    assert len(e) == 3
    assert e[0] > 0 and all(b > a for a, b in itertools.pairwise(e))


def test_wall_sine_negative_damping_po_more_negative_after_each_bounce() -> None:
    """Fig. 7(c): b = -50 N*s/m, the PO returns more negative after each bounce."""
    e = wall(-50.0, pc=False).bounce_energies_J()
    assert len(e) == 3
    assert e[0] < 0 and strictly_falling(e)


def test_wall_sine_pc_keeps_po_non_negative_and_bounces_constant() -> None:
    """Fig. 7(d): with the series PC the PO stays >= 0 and the bounce amplitude is constant."""
    r = wall(-50.0, pc=True)
    assert float(np.min(r.observed_energy_J(with_pc=True))) >= -ROUND_OFF_J
    peaks = [float(np.max(np.abs(r.signals["f_cmd"][int(a / r.dt) : int(b / r.dt)]))) for a, b in r.contacts()]
    assert len(peaks) == 3
    assert max(peaks) / min(peaks) < 1.01
    assert r.pc_force_peak_N > 0.0  # the PC did act


# --------------------------------------------------------------- haptic-delay
def test_haptic_delay_without_pc_is_unstable_on_contact() -> None:
    """Fig. 9: no PC, the slow stiff wall throws the device off with growing energy."""
    r = run("haptic-delay", pc=False)
    assert not r.settled()
    assert r.tail_amplitude_m() > 5e-3
    e = r.bounce_energies_J()
    assert len(e) >= 3 and e[0] < 0 and strictly_falling(e)


def test_haptic_delay_with_pc_settles_in_about_three_bounces() -> None:
    """Fig. 10: stable contact after about 3 bounces (about 0.5 s); PC force about 350 N."""
    r = run("haptic-delay", pc=True)
    assert r.settled()
    bounces = r.bounces()
    assert bounces is not None and 2 <= bounces <= 5
    settle = r.settle_time_s()
    assert settle is not None and 0.2 <= settle <= 1.0
    assert r.tail_amplitude_m() < 0.5e-3
    assert 100.0 <= r.pc_force_first_contact_N() <= 1000.0
    assert controlled_margin_J(r) >= -ROUND_OFF_J


# --------------------------------------------------------------- excalibur
def test_excalibur_contact_without_pc_oscillates_and_po_falls_each_bounce() -> None:
    """Fig. 12: sustained contact oscillation; the first bounce passive, the PO falling after."""
    r = run("excalibur-contact", pc=False)
    assert not r.settled()
    assert len(r.contacts()) >= 20
    assert r.tail_amplitude_m() > 1e-3
    e = r.bounce_energies_J()
    assert e[0] > 0.0  # "the initial bounce was passive"
    assert strictly_falling(e[:10]) and e[9] < 0.0


def test_excalibur_contact_audit_names_the_friction_compensator(tmp_path: pytest.TempPathFactory) -> None:
    """Sec. VI: the active behaviour of Fig. 12 was due to the friction compensation module."""
    path = run("excalibur-contact", pc=False).to_csv(tmp_path / "contact.csv")  # type: ignore[operator]
    result = pocli.audit_file(path)
    assert result.block("fc").verdict == "active"
    codes = {(f.code, f.block) for f in result.findings}
    assert ("friction_compensation_signature", "fc") in codes
    assert ("active_block", "fc") in codes
    assert result.block("ve").verdict == "passive"
    assert result.observation.residual_rel < 1e-9  # the network file's bookkeeping closes (eqs. 10-12)


def test_excalibur_contact_with_pc_settles_in_about_six_bounces() -> None:
    """Fig. 13: stable in about 6 bounces, PC force below 40 N."""
    r = run("excalibur-contact", pc=True)
    assert r.settled()
    bounces = r.bounces()
    assert bounces is not None and 3 <= bounces <= 10
    assert 0.0 < r.pc_force_peak_N < 40.0
    assert r.pc_force_first_contact_N() == 0.0  # the first bounce is passive: the PC waits
    assert r.tail_amplitude_m() < 0.3e-3
    assert controlled_margin_J(r) >= -ROUND_OFF_J


def test_excalibur_limit_still_stable_with_pc_force_within_20_N() -> None:
    """Fig. 14: PC force limited to +-20 N, still stable, slightly longer PC pulses."""
    limited = run("excalibur-limit", pc=True)
    free = run("excalibur-contact", pc=True)
    assert limited.settled()
    bounces = limited.bounces()
    assert bounces is not None and 3 <= bounces <= 12
    assert limited.pc_force_peak_N <= 20.0 + 1e-9
    active = int(np.count_nonzero(limited.signals["f_pc"]))
    assert active > int(np.count_nonzero(free.signals["f_pc"]))  # longer pulses


def test_excalibur_delay_without_pc_is_highly_unstable() -> None:
    """Fig. 15: slowed VE, large force pulses, no stable contact."""
    r = run("excalibur-delay", pc=False)
    assert not r.settled()
    assert r.tail_amplitude_m() > 5e-3
    assert r.force_peak_N > 100.0
    e = r.bounce_energies_J()
    assert strictly_falling(e[:8])


def test_excalibur_delay_with_pc_settles_within_a_bounce_or_two() -> None:
    """Fig. 16: stable within a single bounce (ours: at most 3)."""
    r = run("excalibur-delay", pc=True)
    assert r.settled()
    bounces = r.bounces()
    assert bounces is not None and bounces <= 3
    assert r.tail_amplitude_m() < 0.3e-3
    assert controlled_margin_J(r) >= -ROUND_OFF_J


# --------------------------------------------------------------- Colgate's bound
B_COLGATE = 20.0  # device damping (N*s/m), the hand's set to 0
T_COLGATE = 1e-3


def colgate(k_ratio: float) -> SimResult:
    k = k_ratio * 2.0 * B_COLGATE / T_COLGATE
    return simulate(
        "haptic-delay",
        pc=None,
        duration_s=2.0,
        overrides={
            "ve.divider": 1,
            "ve.compute_delay": False,
            "ve.stiffness_N_m": k,
            "device.damping_Ns_m": B_COLGATE,
            "operator.damping_Ns_m": 0.0,
            "operator.approach_m_s": 0.1,
        },
    )


@pytest.mark.parametrize("k_ratio", [0.4, 0.7])
def test_colgate_sampled_spring_below_the_bound_settles(k_ratio: float) -> None:
    """b > K T / 2 (Colgate & Schenkel): the sampled spring is passive, the contact settles."""
    r = colgate(k_ratio)
    assert r.settled(min_s=0.5)


@pytest.mark.parametrize("k_ratio", [1.4, 2.0])
def test_colgate_sampled_spring_above_the_bound_oscillates(k_ratio: float) -> None:
    """b < K T / 2: the same loop keeps bouncing (the contact never settles)."""
    r = colgate(k_ratio)
    assert not r.settled(min_s=0.3)
    assert len([c for c in r.contacts() if c[0] > 1.0]) >= 5  # still bouncing in the second half
