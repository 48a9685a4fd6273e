"""The simulator's blocks, and the batched loop against a PC stepped at every tick."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from pocli.controller import PCVariant
from pocli.errors import UsageError
from pocli.simulate import load_scenario, simulate
from pocli.simulate.models import (
    GRAVITY_M_S2,
    Device,
    HapticController,
    LoopConfig,
    Operator,
    Probe,
    VirtualEnvironment,
    run_haptic_loop,
)


def test_device_sensor_quantizes_to_the_encoder_step() -> None:
    dev = Device(position_resolution_m=1e-4)
    assert dev.sense(0.00012) == pytest.approx(1e-4)
    assert dev.sense(0.00016) == pytest.approx(2e-4)
    assert dev.sense(-0.00016) == pytest.approx(-2e-4)
    assert Device().sense(0.000123) == 0.000123  # resolution 0: ideal sensor


def test_device_actuator_saturates_then_rounds_to_the_force_resolution() -> None:
    dev = Device(force_resolution_N=0.096, force_max_N=200.0)
    assert dev.actuate(1.0) == pytest.approx(10 * 0.096)  # 1.0 / 0.096 = 10.4 -> 10 steps
    assert dev.actuate(-1.0) == pytest.approx(-10 * 0.096)
    assert abs(dev.actuate(500.0)) <= 200.0
    assert dev.actuate(500.0) == pytest.approx(round(200.0 / 0.096) * 0.096)
    assert dev.actuate(-500.0) == pytest.approx(-round(200.0 / 0.096) * 0.096)
    assert Device().actuate(123.456) == 123.456


def test_gravity_compensation_cancels_the_weight_when_tuned() -> None:
    dev = Device(gravity_mass_kg=1.5)
    assert dev.gravity_N == pytest.approx(1.5 * GRAVITY_M_S2)
    assert HapticController(gravity_gain=1.0).gravity_force(dev) == pytest.approx(-dev.gravity_N)


def test_friction_compensation_is_A_sgn_v_and_its_power_is_minus_A_abs_v() -> None:
    """Eq. (27): power into the compensator -f_fc v = -A |v| <= 0."""
    dev = Device(coulomb_N=4.0)
    hc = HapticController(friction_gain=1.5)
    for v in (-0.3, -0.01, 0.02, 0.5):
        f = hc.friction_force(dev, v)
        assert f == pytest.approx(6.0 * math.copysign(1.0, v))
        assert -f * v == pytest.approx(-6.0 * abs(v))
    assert hc.friction_force(dev, 0.0) == 0.0


def test_wall_pushes_only_inside() -> None:
    ve = VirtualEnvironment(stiffness_N_m=710.0, damping_Ns_m=50.0)
    assert ve.wall(-0.001, 0.1) == 0.0
    assert ve.wall(0.002, 0.1) == pytest.approx(710.0 * 0.002 + 5.0)


def test_operator_reference_stops_at_the_target_and_tremor_is_seeded() -> None:
    op = Operator(start_m=-0.01, approach_m_s=0.2, target_m=0.03, tremor_N=0.05)
    assert op.reference(0.1) == pytest.approx((0.01, 0.2))
    assert op.reference(1.0) == (0.03, 0.0)
    a = op.tremor(5000, 1e-3, seed=3)
    assert_array_equal(a, op.tremor(5000, 1e-3, seed=3))
    assert not np.array_equal(a, op.tremor(5000, 1e-3, seed=4))
    assert float(np.std(a)) == pytest.approx(0.05, rel=0.15)
    assert_array_equal(Operator().tremor(10, 1e-3, 0), np.zeros(10))


def test_probe_position_integrates_its_velocity() -> None:
    probe = Probe(amplitude_m_s=0.1, frequency_hz=1.0, center_m=-0.008)
    t = np.arange(0, 2.0, 1e-4)
    x, v = probe.motion(t)
    assert_allclose(np.diff(x) / 1e-4, 0.5 * (v[1:] + v[:-1]), atol=1e-6)
    assert float(x.max()) == pytest.approx(-0.008 + 0.1 / (2 * math.pi), rel=1e-6)


def test_slow_ve_changes_its_output_only_every_divider_ticks() -> None:
    r = simulate("haptic-delay", pc=None, duration_s=0.6)
    f = r.signals["f_wall"]
    changes = np.flatnonzero(np.diff(f) != 0.0) + 1
    assert changes.size > 0
    assert np.all(changes % 15 == 0)


def test_free_fall_matches_the_analytic_motion_at_the_substep() -> None:
    """A mass with damping and constant force: x(t) of the ODE, within the substep's error."""
    op = Operator(mass_kg=0.0, stiffness_N_m=0.0, damping_Ns_m=0.0, start_m=-1.0, approach_m_s=0.0, target_m=-1.0)
    dev = Device(mass_kg=2.0, damping_Ns_m=4.0, gravity_mass_kg=1.0)
    r = run_haptic_loop(op, dev, HapticController(), VirtualEnvironment(), LoopConfig(substeps=10), None, 500)
    t = r["t"]
    tau = 2.0 / 4.0
    v_inf = GRAVITY_M_S2 / 4.0
    x_exact = -1.0 + v_inf * (t - tau * (1 - np.exp(-t / tau)))
    # semi-implicit Euler is first order: |error| <= v * h
    assert_allclose(r["x"], x_exact, atol=v_inf * 1e-4)
    assert float(np.max(np.abs(r["x"] - x_exact))) > 0.0
    assert_allclose(r["v_true"], v_inf * (1 - np.exp(-t / tau)), atol=2e-4)


def test_coulomb_friction_sticks_below_the_breakaway_force() -> None:
    op = Operator(mass_kg=0.0, stiffness_N_m=0.0, damping_Ns_m=0.0, start_m=-0.5, approach_m_s=0.0, target_m=-0.5)
    stuck = run_haptic_loop(
        op, Device(mass_kg=1.0, damping_Ns_m=0.0, coulomb_N=3.0, gravity_mass_kg=0.25), HapticController(),
        VirtualEnvironment(), LoopConfig(), None, 200,
    )  # fmt: skip
    assert_array_equal(stuck["x"], np.full(200, -0.5))  # 2.45 N of weight < 3 N of friction
    slides = run_haptic_loop(
        op, Device(mass_kg=1.0, damping_Ns_m=0.0, coulomb_N=2.0, gravity_mass_kg=0.25), HapticController(),
        VirtualEnvironment(), LoopConfig(), None, 200,
    )  # fmt: skip
    # a = (2.4525 - 2) / 1 m/s^2
    assert float(slides["v_true"][-1]) == pytest.approx((0.25 * GRAVITY_M_S2 - 2.0) * 0.199, rel=1e-3)


@pytest.mark.parametrize("name", ["haptic-delay", "excalibur-contact", "excalibur-limit", "excalibur-delay"])
def test_batched_loop_equals_stepping_the_pc_every_tick(name: str) -> None:
    """The look-ahead batches give exactly the trajectory of one PCVariant.step per tick."""
    s = load_scenario(name)
    assert s.pc is not None
    pc = PCVariant.from_spec(s.pc)
    args = (s.operator, s.device, s.controller, s.ve, s.loop, pc, 700, 0)
    batched = run_haptic_loop(*args)
    stepped = run_haptic_loop(*args, lookahead=0)
    assert float(np.max(np.abs(batched["f_pc"]))) > 0.0  # the PC acted in this window
    for key in batched:
        assert_array_equal(batched[key], stepped[key], err_msg=key)


@pytest.mark.parametrize("name", ["haptic-delay", "excalibur-delay"])
def test_position_pc_batched_loop_equals_stepping_and_the_batch_kernel(name: str) -> None:
    """observer=position in the loop: the look-ahead batches, one step per tick and the batch kernel agree."""
    from pocli.controller import run

    s = load_scenario(name)
    assert s.pc is not None
    pc = PCVariant.from_spec(s.pc + ",observer=position")
    args = (s.operator, s.device, s.controller, s.ve, s.loop, pc, 700, 0)
    batched = run_haptic_loop(*args)
    stepped = run_haptic_loop(*args, lookahead=0)
    assert float(np.max(np.abs(batched["f_pc"]))) > 0.0
    for key in batched:
        assert_allclose(batched[key], stepped[key], rtol=0, atol=1e-9, err_msg=key)
    # The kernel over the loop's own signals: f2 = -(observed forces), x = the sensed position.
    f2 = batched["f_wall"].copy()
    if "fc" in s.loop.pc_observes:
        f2 -= batched["f_fc"]
    if "gc" in s.loop.pc_observes:
        f2 -= batched["f_gc"]
    tr = run(pc, f2, batched["v"], np.full(700, s.loop.tick_s), x=batched["xq"])
    assert_allclose(-tr.fpc, batched["f_pc"], rtol=0, atol=1e-9)
    assert_allclose(tr.energy_J, batched["pc_energy"], rtol=0, atol=1e-12)


@pytest.mark.parametrize("causality", ["parallel", "hybrid"])
def test_loop_rejects_a_pc_it_cannot_apply(causality: str) -> None:
    s = load_scenario("haptic-delay")
    pc = PCVariant.from_spec(f"{causality}:beta=20")
    with pytest.raises(UsageError, match=f"cannot apply a {causality} PC's velocity; use causality series"):
        run_haptic_loop(s.operator, s.device, s.controller, s.ve, s.loop, pc, 10, 0)
