"""Blocks of the closed-loop haptic simulator and the loop that connects them.

The system is the one of Hannaford & Ryu, "Time-Domain Passivity Control of
Haptic Interfaces", IEEE T-RA 18(1), 2002, Figs. 8 and 11 (equation and figure
numbers below are the paper's): a human operator (HO) holds a haptic interface
(HI); a 1 kHz haptic controller (HC) reads the HI's quantized position, adds
gravity and Coulomb friction compensation, a virtual environment (VE, possibly
updated more slowly and held) and the passivity controller (PC), and commands a
saturated, quantized force that is held until the next tick.

One axis, ``x`` positive *into* the wall (the wall surface is at ``x = 0``; for
the vertical axis of the Excalibur ``x`` points down, so gravity acts along
``+x``). Every force below is the force *applied to the device* (positive
pushes along ``+x``), so for a controller-side block the power into it is
``-f v`` (direction ``out`` in docs/network.md).

The continuous part (hand and device) is integrated with a fixed substep
``h = T / substeps`` (semi-implicit Euler, Karnopp stick-slip friction) between
the controller ticks, so the interaction of a held force with a moving mass
(what makes a sampled spring active, Colgate & Schenkel 1997) is resolved.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pocli.controller import MODE_IDLE, PCState, PCTrace, PCVariant, run
from pocli.errors import UsageError

__all__ = [
    "GRAVITY_M_S2",
    "Device",
    "HapticController",
    "LoopConfig",
    "Operator",
    "Probe",
    "VirtualEnvironment",
    "run_haptic_loop",
    "run_probe_loop",
]

FloatArray = npt.NDArray[np.float64]

GRAVITY_M_S2 = 9.81


def _sign(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@dataclass(frozen=True)
class Operator:
    """Human operator: a spring-damper hand driven by a motion intention.

    The hand pulls the device toward a reference ``x_r(t)`` that starts at
    ``start_m`` and moves at ``approach_m_s`` until it reaches ``target_m``
    (behind the wall, so that the hand keeps pressing once in contact):

        f_op(t) = k_h (x_r(t) - x) + b_h (v_r(t) - v) + n(t)

    where ``n`` is a tremor force: white noise of standard deviation
    ``tremor_N`` low-passed at ``tremor_hz`` and held per controller tick
    (reproducible from the simulation seed). The hand's mass ``mass_kg`` moves
    with the device (a firm grip), so it is added to the device mass.

    State: none besides the device's ``(x, v)``; the reference is a function of time.
    """

    mass_kg: float = 0.5
    stiffness_N_m: float = 300.0
    damping_Ns_m: float = 10.0
    start_m: float = -0.01
    approach_m_s: float = 0.2
    target_m: float = 0.02
    tremor_N: float = 0.0
    tremor_hz: float = 10.0

    def reference(self, t: float) -> tuple[float, float]:
        """The intention ``(x_r, v_r)`` at time ``t`` (s)."""
        x = self.start_m + self.approach_m_s * t
        if (self.approach_m_s >= 0.0 and x >= self.target_m) or (self.approach_m_s < 0.0 and x <= self.target_m):
            return self.target_m, 0.0
        return x, self.approach_m_s

    def force(self, t: float, x: float, v: float, noise: float = 0.0) -> float:
        """Hand force on the device (N)."""
        xr, vr = self.reference(t)
        return self.stiffness_N_m * (xr - x) + self.damping_Ns_m * (vr - v) + noise

    def tremor(self, n_ticks: int, dt: float, seed: int) -> FloatArray:
        """The tremor force per tick: filtered Gaussian noise, reproducible from ``seed``."""
        if self.tremor_N <= 0.0 or n_ticks == 0:
            return np.zeros(n_ticks)
        rng = np.random.default_rng(seed)
        white = rng.standard_normal(n_ticks)
        a = math.exp(-2.0 * math.pi * self.tremor_hz * dt)
        out = np.empty(n_ticks)
        y = 0.0
        gain = math.sqrt((1.0 + a) / (1.0 - a))  # keeps the filtered std at tremor_N
        for i, w in enumerate(white.tolist()):
            y = a * y + (1.0 - a) * w
            out[i] = y * gain * self.tremor_N
        return out


@dataclass(frozen=True)
class Device:
    """Haptic interface: mass, viscous damping, Coulomb friction, gravity, sensor and actuator.

    Dynamics, with ``M = mass_kg + operator mass``:

        M dv/dt = f_cmd + f_op + m_g g - b v - F_c sgn(v)

    Coulomb friction ``F_c`` sticks (Karnopp) when the velocity crosses zero and
    the other forces are below ``F_c``. ``gravity_mass_kg`` is the weight of
    the moving parts along the axis (``+x``, down). Sensor: the position is read
    in steps of ``position_resolution_m`` (0.1 mm on the Excalibur, Sec. V).
    Actuator: the commanded force is clipped at ``force_max_N`` (200 N) and
    rounded to ``force_resolution_N`` (0.096 N); 0 turns a feature off.

    State: position ``x`` (m) and velocity ``v`` (m/s).
    """

    mass_kg: float = 1.0
    damping_Ns_m: float = 10.0
    coulomb_N: float = 0.0
    gravity_mass_kg: float = 0.0
    position_resolution_m: float = 0.0
    force_resolution_N: float = 0.0
    force_max_N: float = 0.0

    @property
    def gravity_N(self) -> float:
        """Weight of the moving parts along ``+x`` (N)."""
        return self.gravity_mass_kg * GRAVITY_M_S2

    def sense(self, x: float) -> float:
        """The encoder reading of position ``x`` (quantized to the resolution)."""
        q = self.position_resolution_m
        return x if q <= 0.0 else math.floor(x / q + 0.5) * q

    def actuate(self, f: float) -> float:
        """The force the actuator produces for a command ``f``: saturated, then quantized."""
        top = self.force_max_N
        if top > 0.0:
            f = min(max(f, -top), top)
        r = self.force_resolution_N
        return f if r <= 0.0 else math.floor(f / r + 0.5) * r


@dataclass(frozen=True)
class HapticController:
    """The HC of Fig. 11: velocity estimate, gravity and Coulomb friction compensation.

    Velocity: backward difference of the sensed position,
    ``v(n) = (x_q(n) - x_q(n-1)) / T`` (the mean velocity over the previous
    tick), or with ``velocity_sensor`` the device velocity at the tick (a
    tachometer, as in a continuous-time simulation); optionally low-passed at
    ``velocity_filter_hz`` (0 = raw).

    Gravity compensation: a constant force ``-gravity_gain * m_g g`` (up);
    passive over any closed path, active along the way (Sec. VI).

    Friction compensation (Sec. VI, eq. 27): ``f_fc = A sgn(v)`` with
    ``A = friction_gain * F_c``; ``friction_gain > 1`` over-compensates (a
    mis-tuned compensator). Its power into the block is ``-A |v|``: active by
    construction. It acts only where ``|v| > friction_deadband_m_s``.

    State: the previous sensed position and the filtered velocity.
    """

    gravity_gain: float = 0.0
    friction_gain: float = 0.0
    friction_deadband_m_s: float = 0.0
    velocity_filter_hz: float = 0.0
    velocity_sensor: bool = False

    def gravity_force(self, device: Device) -> float:
        """Gravity compensation force on the device (N)."""
        return -self.gravity_gain * device.gravity_N

    def friction_force(self, device: Device, v: float) -> float:
        """Coulomb friction compensation ``A sgn(v)`` (N), eq. (27)."""
        if abs(v) <= self.friction_deadband_m_s:
            return 0.0
        return self.friction_gain * device.coulomb_N * _sign(v)


@dataclass(frozen=True)
class VirtualEnvironment:
    """Penalty wall ``f = k x + b v`` for ``x > 0`` (Fig. 6), possibly slow.

    The VE returns the wall's reaction ``f_wall = k x + b v`` (the force needed
    to push into it; the device receives ``-f_wall``). With ``divider = D > 1``
    it is updated every D-th tick and its output is held in between (66.67 Hz =
    held for 15 samples of 1 kHz, Secs. IV and V-C); with ``compute_delay`` the
    new value is computed from the input sampled D ticks earlier ("replaced with
    the new force value based on its input 15 samples prior", Sec. V-C).

    State: the held output and, with ``compute_delay``, the pending one.
    """

    stiffness_N_m: float = 30000.0
    damping_Ns_m: float = 0.0
    divider: int = 1
    compute_delay: bool = False

    def wall(self, x: float, v: float) -> float:
        """The wall's reaction force (N) for penetration ``x`` and velocity ``v``."""
        if x <= 0.0:
            return 0.0
        return self.stiffness_N_m * x + self.damping_Ns_m * v


@dataclass(frozen=True)
class Probe:
    """The velocity-driven probe of Figs. 6-7: ``v(t) = V sin(2 pi f t)``.

    Position ``x(t) = center_m - V / (2 pi f) cos(2 pi f t)``, so the probe
    enters the wall (``x > 0``) once per period when ``center_m`` is above
    ``-V / (2 pi f)``.
    """

    amplitude_m_s: float = 0.1
    frequency_hz: float = 1.0
    center_m: float = -0.005

    def motion(self, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Position and velocity at times ``t`` (vectorised)."""
        w = 2.0 * math.pi * self.frequency_hz
        v = self.amplitude_m_s * np.sin(w * t)
        x = self.center_m - (self.amplitude_m_s / w) * np.cos(w * t)
        return x, v


@dataclass(frozen=True)
class LoopConfig:
    """Timing of the loop and what the PC observes.

    ``tick_s`` is the controller period T (1 ms), ``substeps`` the number of
    integration steps per tick (10: a 10 kHz substep). ``pc_observes`` lists
    the controller blocks whose energy the PO of the PC sums (``"ve"`` only in
    Sec. IV; ``"ve"``, ``"fc"``, ``"gc"`` for the HC, PC and VE of Sec. V-A).
    """

    tick_s: float = 1e-3
    substeps: int = 10
    pc_observes: tuple[str, ...] = ("ve",)


# Longest stretch of ticks simulated ahead while the PC is idle (see run_haptic_loop).
MAX_LOOKAHEAD = 256

_LOG_KEYS = (
    "t", "x", "xq", "v", "v_true", "f_wall", "f_ve", "f_pc", "f_fc", "f_gc", "f_cmd", "f_op",
    "f_grav", "pc_energy", "pc_threshold", "pc_alpha",
)  # fmt: skip


def _first_action(trace: PCTrace) -> int:
    """Index of the first sample where the PC acted (-1: idle throughout)."""
    acted = np.flatnonzero((trace.mode != MODE_IDLE) | (trace.fpc != 0.0))
    return int(acted[0]) if acted.size else -1


def run_haptic_loop(
    operator: Operator,
    device: Device,
    controller: HapticController,
    ve: VirtualEnvironment,
    config: LoopConfig,
    pc: PCVariant | None,
    n_ticks: int,
    seed: int = 0,
    *,
    lookahead: int = MAX_LOOKAHEAD,
) -> dict[str, FloatArray]:
    """Simulate the loop of Figs. 8 and 11 for ``n_ticks`` controller ticks.

    At each tick ``n`` (time ``nT``): sense ``x_q(n)``, estimate ``v(n)``,
    update the VE, the compensators and the PC (series, impedance causality:
    ``f2 = -`` the sum of the observed blocks' forces, eqs. 14, 16, 24-26),
    sum, saturate and quantize the command, and hold it while the hand and
    device are integrated over ``[nT, (n+1)T)`` with ``substeps`` steps.

    The PC is the engine of :mod:`pocli.controller` (the offline replay's), run
    with :func:`pocli.controller.run` from its state of the previous tick. Its
    output at tick ``n`` depends only on its state and on ``f2(n), v(n)``
    (and, for ``observer="position"``, the encoder reading ``x_q(n)``), which
    do not depend on its own output at ``n``; so while it is idle the
    loop simulates up to :data:`MAX_LOOKAHEAD` ticks ahead with no PC force,
    runs the engine over them in one batch, and rewinds to the first tick where
    the PC acts, which is then applied. This gives the same trajectory as
    stepping the PC at every tick (a test checks it against
    :meth:`pocli.controller.PCVariant.step`), far faster.

    Parameters
    ----------
    operator, device, controller, ve, config
        The blocks and the timing.
    pc
        The PC variant (series only: a parallel or hybrid one is refused with
        a UsageError); None runs without PC.
    n_ticks
        Number of controller ticks.
    seed
        Seed of the operator's tremor.
    lookahead
        Most ticks simulated ahead while the PC is idle; 0 calls
        :meth:`pocli.controller.PCVariant.step` at every tick instead (the
        reference the batched loop is tested against; slow).

    Returns
    -------
    dict
        Per-tick arrays (SI): ``t``, ``x`` (true), ``xq`` (sensed), ``v``
        (estimate), ``v_true``, ``f_wall`` (the VE's reaction ``kx + bv``),
        ``f_ve = -f_wall``, ``f_pc``, ``f_fc``, ``f_gc``, ``f_cmd`` (applied),
        ``f_op``, ``f_grav``, ``pc_energy`` and ``pc_threshold`` (the PC's PO
        before it acts and its threshold, eqs. 24, 26; 0 without PC),
        ``pc_alpha``.
    """
    if pc is not None and pc.causality != "series":
        raise UsageError(
            f"PC variant {pc.name!r}: the closed-loop simulator places the PC in series (impedance causality, "
            f"force out) and cannot apply a {pc.causality} PC's velocity; use causality series"
        )
    return _HapticLoop(operator, device, controller, ve, config, n_ticks, seed).run(pc, lookahead)


class _HapticLoop:
    """State and per-tick halves of :func:`run_haptic_loop` (plain floats: fast in CPython)."""

    def __init__(
        self,
        operator: Operator,
        device: Device,
        controller: HapticController,
        ve: VirtualEnvironment,
        config: LoopConfig,
        n_ticks: int,
        seed: int,
    ) -> None:
        self.op = operator
        self.dev = device
        self.hc = controller
        self.ve = ve
        self.T = config.tick_s
        self.n_sub = config.substeps
        self.h = self.T / self.n_sub
        self.inv_m = 1.0 / (device.mass_kg + operator.mass_kg)
        self.f_gc = controller.gravity_force(device)
        self.obs_fc = "fc" in config.pc_observes
        self.obs_gc = "gc" in config.pc_observes
        self.divider = max(1, int(ve.divider))
        fh = controller.velocity_filter_hz
        self.a_v = math.exp(-2.0 * math.pi * fh * self.T) if fh > 0 else 0.0
        self.tremor: list[float] = operator.tremor(n_ticks, self.T, seed).tolist()
        self.n_ticks = n_ticks
        self.log: dict[str, list[float]] = {k: [0.0] * n_ticks for k in _LOG_KEYS}

    # A loop state is a tuple (x, v, xq_prev, v_filtered, held, pending).
    def initial(self) -> tuple[float, ...]:
        x = self.op.start_m
        return (x, 0.0, self.dev.sense(x), 0.0, 0.0, 0.0)

    def sense(self, n: int, st: tuple[float, ...]) -> tuple[tuple[float, ...], float, float, float, float]:
        """First half of tick n: sensor, velocity, VE, friction compensation; returns (state, f2, v, f_wall, f_fc)."""
        x, v, xq_prev, v_f, held, pending = st
        xq = self.dev.sense(x)
        v_raw = v if self.hc.velocity_sensor else (xq - xq_prev) / self.T
        v_f = self.a_v * v_f + (1.0 - self.a_v) * v_raw
        if n % self.divider == 0:
            new = self.ve.wall(xq, v_f)
            if self.ve.compute_delay:
                held, pending = pending, new
            else:
                held = new
        f_fc = self.hc.friction_force(self.dev, v_f)
        f2 = held
        if self.obs_fc:
            f2 -= f_fc
        if self.obs_gc:
            f2 -= self.f_gc
        return (x, v, xq, v_f, held, pending), f2, v_f, held, f_fc

    def act(self, n: int, st: tuple[float, ...], f_wall: float, f_fc: float, f_pc: float) -> tuple[float, ...]:
        """Second half of tick n: command, log, and integrate the hand and device over the tick."""
        x, v, xq, v_f, held, pending = st
        dev = self.dev
        f_gc = self.f_gc
        f_cmd = dev.actuate(-f_wall + f_pc + f_fc + f_gc)
        noise = self.tremor[n]
        log = self.log
        log["t"][n] = n * self.T
        log["x"][n] = x
        log["xq"][n] = xq
        log["v"][n] = v_f
        log["v_true"][n] = v
        log["f_wall"][n] = f_wall
        log["f_ve"][n] = -f_wall
        log["f_pc"][n] = f_pc
        log["f_fc"][n] = f_fc
        log["f_gc"][n] = f_gc
        log["f_cmd"][n] = f_cmd
        op = self.op
        k_h = op.stiffness_N_m
        b_h = op.damping_Ns_m
        b = dev.damping_Ns_m
        fc = dev.coulomb_N
        h = self.h
        inv_m = self.inv_m
        t = n * self.T
        f_held = f_cmd + dev.gravity_N + noise
        for j in range(self.n_sub):
            xr, vr = op.reference(t + j * h)
            f_op = k_h * (xr - x) + b_h * (vr - v)
            if j == 0:
                log["f_op"][n] = f_op + noise
            f_other = f_held + f_op - b * v
            if v == 0.0:
                if abs(f_other) <= fc:
                    continue  # stuck: static friction balances the other forces
                v = h * (f_other - fc * _sign(f_other)) * inv_m
            else:
                v_new = v + h * (f_other - fc * _sign(v)) * inv_m
                # Karnopp: friction stops the motion, it cannot reverse it within a step.
                v = 0.0 if (fc > 0.0 and v_new * v < 0.0) else v_new
            x += h * v
        return (x, v, xq, v_f, held, pending)

    def run(self, pc: PCVariant | None, lookahead: int) -> dict[str, FloatArray]:
        n_ticks = self.n_ticks
        st = self.initial()
        if pc is None:
            for n in range(n_ticks):
                st, _, _, f_wall, f_fc = self.sense(n, st)
                st = self.act(n, st, f_wall, f_fc, 0.0)
        elif lookahead <= 0:
            self._step_pc(pc, st)
        else:
            self._run_pc(pc, st, min(lookahead, MAX_LOOKAHEAD))
        out = {k: np.asarray(val, dtype=np.float64) for k, val in self.log.items()}
        out["f_grav"] = np.full(n_ticks, self.dev.gravity_N)
        return out

    def _step_pc(self, pc: PCVariant, st: tuple[float, ...]) -> None:
        """The reference: one :meth:`PCVariant.step` per tick."""
        log = self.log
        state = pc.initial_state(1)
        pos = pc.observer == "position"
        for n in range(self.n_ticks):
            st, f2, v, f_wall, f_fc = self.sense(n, st)
            state, out = pc.step(state, f2, v, self.T, x=st[2] if pos else None)
            st = self.act(n, st, f_wall, f_fc, -float(out.fpc))
            log["pc_energy"][n] = float(out.energy_J)
            log["pc_threshold"][n] = float(out.threshold_J)
            log["pc_alpha"][n] = float(out.alpha)

    def _run_pc(self, pc: PCVariant, st: tuple[float, ...], max_ahead: int) -> None:
        """Batches of the PC engine over the ticks where it stays idle (exact, see run_haptic_loop)."""
        T = self.T
        log = self.log
        state: PCState = pc.initial_state(1)
        n = 0
        ahead = 1
        f2s = np.empty(MAX_LOOKAHEAD)
        vs = np.empty(MAX_LOOKAHEAD)
        xs = np.empty(MAX_LOOKAHEAD)
        dts = np.full(MAX_LOOKAHEAD, T)
        pos = pc.observer == "position"
        while n < self.n_ticks:
            m = min(ahead, self.n_ticks - n)
            snaps: list[tuple[tuple[float, ...], float, float]] = []
            cur = st
            for i in range(m):
                cur, f2, v, f_wall, f_fc = self.sense(n + i, cur)
                snaps.append((cur, f_wall, f_fc))
                f2s[i] = f2
                vs[i] = v
                xs[i] = cur[2]
                cur = self.act(n + i, cur, f_wall, f_fc, 0.0)
            trace = run(pc, f2s[:m], vs[:m], dts[:m], state=state, check=False, x=xs[:m] if pos else None)
            j = _first_action(trace)
            if j < 0:
                accepted, st, state = m, cur, trace.final_state
                ahead = min(2 * ahead, max_ahead)
            else:
                accepted = j + 1
                if j < m - 1:
                    state = run(
                        pc, f2s[:accepted], vs[:accepted], dts[:accepted], state=state, check=False,
                        x=xs[:accepted] if pos else None,
                    ).final_state  # fmt: skip
                else:
                    state = trace.final_state
                pre, f_wall, f_fc = snaps[j]
                st = self.act(n + j, pre, f_wall, f_fc, -float(trace.fpc[j]))
                ahead = 1
            e = trace.energy_J[:accepted].tolist()
            th = trace.threshold_J[:accepted].tolist()
            al = trace.alpha[:accepted].tolist()
            log["pc_energy"][n : n + accepted] = e
            log["pc_threshold"][n : n + accepted] = th
            log["pc_alpha"][n : n + accepted] = al
            n += accepted


def run_probe_loop(
    probe: Probe,
    ve: VirtualEnvironment,
    config: LoopConfig,
    pc: PCVariant | None,
    n_ticks: int,
) -> dict[str, FloatArray]:
    """The wall of Fig. 6 probed by the prescribed velocity of Fig. 7(a).

    The probe is an ideal velocity source, so the PC's force does not change
    the motion (it changes the energy the wall + PC network returns, Fig.
    7(d)); the whole run is one batch of the PC engine
    (:func:`pocli.controller.run`). Returns the keys of
    :func:`run_haptic_loop` (``f_fc``, ``f_gc``, ``f_grav``, ``f_op`` are 0;
    ``f_cmd = f_ve + f_pc`` is the force on the probe).
    """
    T = config.tick_s
    t: FloatArray = np.arange(n_ticks, dtype=np.float64) * T
    x, v = probe.motion(t)
    divider = max(1, int(ve.divider))
    f_wall = np.zeros(n_ticks)
    xs = x.tolist()
    vs = v.tolist()
    held = 0.0
    pending = 0.0
    for n in range(n_ticks):
        if n % divider == 0:
            new = ve.wall(xs[n], vs[n])
            if ve.compute_delay:
                held, pending = pending, new
            else:
                held = new
        f_wall[n] = held
    zeros = np.zeros(n_ticks)
    if pc is not None:
        trace = run(pc, f_wall, v, np.full(n_ticks, T), x=x)
        f_pc = -np.asarray(trace.fpc, dtype=np.float64)
        e = np.asarray(trace.energy_J, dtype=np.float64)
        th = np.asarray(trace.threshold_J, dtype=np.float64)
        al = np.asarray(trace.alpha, dtype=np.float64)
    else:
        f_pc, e, th, al = zeros.copy(), zeros.copy(), zeros.copy(), zeros.copy()
    return {
        "t": t,
        "x": x,
        "xq": x.copy(),
        "v": v,
        "v_true": v.copy(),
        "f_wall": f_wall,
        "f_ve": -f_wall,
        "f_pc": f_pc,
        "f_fc": zeros.copy(),
        "f_gc": zeros.copy(),
        "f_cmd": -f_wall + f_pc,
        "f_op": zeros.copy(),
        "f_grav": zeros.copy(),
        "pc_energy": e,
        "pc_threshold": th,
        "pc_alpha": al,
    }
