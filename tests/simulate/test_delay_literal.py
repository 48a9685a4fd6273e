"""Sec. V-C under the paper's literal setting (``ve.compute_delay = true``): why the PC fails there.

The claims of docs/simulation.md ("Sec. V-C with the literal delay"), as bounds
with their physical reason, not snapshots. Deterministic runs (seed 0).
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest

from pocli.simulate import SimResult, simulate

LITERAL = {"ve.compute_delay": True}
EQ3 = "series:beta=35"
POSITION = "series:beta=35,observer=position"


@cache
def literal(pc: str | None, **extra: float) -> SimResult:
    overrides: dict[str, object] = dict(LITERAL)
    overrides.update({k.replace("__", "."): v for k, v in extra.items()})
    return simulate("excalibur-delay", pc=pc, overrides=overrides)


def failed(r: SimResult) -> bool:
    """No stable contact and many contacts: at least 15 in 3 s, and over 2 mm of residual motion."""
    return not r.settled() and len(r.contacts()) >= 15 and r.tail_amplitude_m() > 2e-3


def test_without_pc_the_literal_delay_is_highly_unstable() -> None:
    r = literal(None)
    assert not r.settled()
    assert r.tail_amplitude_m() > 20e-3  # tens of mm: the device is thrown off the wall
    assert r.force_peak_N > 190.0  # Fig. 15's pulses up to the 200 N saturation


def test_the_paper_pc_barely_saturates_under_the_literal_delay() -> None:
    """Saturation is not the story: the command reaches the 200 N limit on a handful of ticks at most."""
    f = literal(EQ3).signals["f_cmd"]
    assert np.count_nonzero(np.abs(f) >= 199.9) <= 5


@pytest.mark.parametrize(
    ("pc", "extra"),
    [
        (EQ3, {}),
        (EQ3, {"device__force_max_N": 0.0}),  # not saturation: no force limit, same failure
        ("series:beta=0", {}),  # not the threshold: beta = 0, same failure
        (POSITION, {}),  # not the velocity PO's blind spot alone: the position-based PO fails too
        (POSITION, {"device__force_max_N": 0.0}),
    ],
)
def test_pc_fails_with_the_paper_encoder_whatever_the_po_limit_or_threshold(pc: str, extra: dict) -> None:
    assert failed(literal(pc, **extra))


@pytest.mark.parametrize("pc", [EQ3, POSITION])
@pytest.mark.parametrize("sensor", [{"device__position_resolution_m": 0.0}, {"device__position_resolution_m": 1e-5}])
def test_a_finer_encoder_settles_it_within_a_bounce_or_two(pc: str, sensor: dict) -> None:
    """The decisive factor: the 0.1 mm encoder (a velocity in steps of 0.1 m/s at 1 kHz).

    With an ideal or a 10x finer encoder the same PC, either PO, settles the
    contact within a bounce or two.
    """
    r = literal(pc, **sensor)
    assert r.settled()
    bounces = r.bounces()
    assert bounces is not None and bounces <= 3
    assert r.tail_amplitude_m() < 1e-3


def test_a_tachometer_settles_it_for_the_eq3_pc() -> None:
    r = literal(EQ3, controller__velocity_sensor=True)
    bounces = r.bounces()
    assert r.settled() and bounces is not None and bounces <= 1


def _held_work_J(s: dict) -> tuple[float, float, float]:
    """Into the observed blocks (VE + compensators): true work of the held force, eq. 3 PO, position PO."""
    f2 = s["f_wall"] - s["f_fc"] - s["f_gc"]
    true = float(np.sum(f2[:-1] * np.diff(s["x"])))
    eq3 = float(np.sum(f2 * s["v"] * 1e-3))
    pos = float(np.sum(f2[:-1] * np.diff(s["xq"])))
    return true, eq3, pos


@pytest.mark.parametrize("pc", [EQ3, POSITION])
def test_the_pos_see_the_generated_energy_the_loop_generates_more_with_the_coarse_encoder(pc: str) -> None:
    """Not a blind PO: both POs book the observed blocks' generation within 5 % of the held forces' true work.

    What the coarse encoder changes is the loop: with the PC acting, the
    observed blocks generate over 3x the energy they do with an ideal encoder.
    """
    coarse = _held_work_J(literal(pc).signals)
    ideal = _held_work_J(literal(pc, device__position_resolution_m=0.0).signals)
    for true, eq3, pos in (coarse, ideal):
        assert true < 0.0  # generated (power out of the blocks)
        assert abs(eq3 - true) < 0.05 * abs(true) and abs(pos - true) < 0.05 * abs(true)
    assert coarse[0] < 3.0 * ideal[0]


@pytest.mark.parametrize("sensor", [{}, {"device__position_resolution_m": 0.0}])
def test_the_pc_books_more_dissipation_than_its_held_force_does(sensor: dict) -> None:
    """The PC books alpha v(n)^2 T per tick; its held force does f_pc(n) (x(n+1) - x(n)) on the device.

    v(n) is the velocity over the tick before n, the force acts over the tick
    after; the two differ, and over these runs the booked dissipation exceeds
    the done one by more than 5 %, whichever encoder (so this is not what the
    encoder decides).
    """
    for pc in (EQ3, POSITION):
        s = literal(pc, **sensor).signals
        booked = float(np.sum(s["pc_alpha"] * s["v"] ** 2 * 1e-3))
        done = -float(np.sum(s["f_pc"][:-1] * np.diff(s["x"])))
        assert booked > 1.05 * done > 0.0


def test_hold_only_the_scenario_default_settles_with_either_po() -> None:
    """Without the extra computation delay (hold only, the scenario's default) both PCs settle."""
    for pc in (EQ3, POSITION):
        r = simulate("excalibur-delay", pc=pc)
        bounces = r.bounces()
        assert r.settled() and bounces is not None and bounces <= 3


def test_haptic_delay_hold_only_beside_the_extra_delay() -> None:
    """Sec. IV: without PC neither setting settles; the eq. 3 PC settles both, later when hold-only."""
    for delay in (True, False):
        assert not simulate("haptic-delay", pc=None, overrides={"ve.compute_delay": delay}).settled()
    with_delay = simulate("haptic-delay", overrides={"ve.compute_delay": True})
    hold_only = simulate("haptic-delay", overrides={"ve.compute_delay": False})
    b_delay, b_hold = with_delay.bounces(), hold_only.bounces()
    assert b_delay is not None and b_hold is not None
    assert b_delay <= 4 and b_hold <= 10
    # hold-only stores less energy per VE period, so the PC's pulses are smaller (tens of N, not hundreds)
    assert hold_only.pc_force_peak_N < 0.5 * with_delay.pc_force_peak_N
    # and without PC the wall throws the device out less far
    no_pc = {d: simulate("haptic-delay", pc=None, overrides={"ve.compute_delay": d}) for d in (True, False)}
    assert no_pc[False].tail_amplitude_m() < 0.5 * no_pc[True].tail_amplitude_m()
    # the position-based PC (no alpha_max) does not settle the delayed run
    assert not simulate("haptic-delay", pc="series:beta=20,observer=position").settled()


def test_cli_refuses_a_parallel_pc_in_the_loop(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from pocli.cli import main

    out = tmp_path / "p.csv"
    assert main(["simulate", "haptic-delay", "--pc", "parallel:beta=20", "--duration", "0.1", "--out", str(out)]) == 2
    assert "cannot apply a parallel PC's velocity; use causality series" in capsys.readouterr().err
    assert not out.exists()
