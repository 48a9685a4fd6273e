"""Findings: verdicts turned into named diagnoses with their evidence.

Each finding has a ``code`` (documented in docs/schema.md), the block it is
about, one readable sentence, and an ``evidence`` dict of the numbers behind it.
The detectors read the observer's energies and the bound port signals; they
never re-read a file.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from pocli._threads import halves
from pocli.network import BoundNetwork, BoundPort
from pocli.observer import GAP_LIMIT_FACTOR, Figures, Observation, Tolerances, flow
from pocli.recording import MAX_LOCATIONS, DataIssue, distinct_count, median

__all__ = ["SEVERITIES", "Finding", "diagnose"]

FloatArray = npt.NDArray[np.float64]
SEVERITIES = ("high", "warning", "info")

# A fit explains the data when its R^2 exceeds this.
R2_GOOD = 0.9
# Fits of long runs use an evenly strided subset of this many samples.
FIT_SAMPLES = 20_000
# A force is "constant" when its spread is below this fraction of its mean.
CONSTANT_SPREAD = 0.02
# The Coulomb law -A sgn(v) is preferred to a viscous -b v when its residual is smaller by at least this
# fraction of the gap between the two exact hypotheses (_sign_versus_viscous).
SIGN_MODEL_MARGIN = 0.5
# Two ends of a connection with different signal names carry "the same" force (velocity) when the two series
# differ at no sample by more than this fraction of their largest magnitude (docs/network.md).
SIGNAL_MATCH_RTOL = 1e-5


@dataclass
class Finding:
    """One diagnosis. ``start_s``/``end_s`` locate it in the run when it has a place."""

    code: str
    block: str
    severity: str
    message: str
    evidence: dict[str, Any] = field(default_factory=dict)
    start_s: float | None = None
    end_s: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "code": self.code,
            "block": self.block,
            "severity": self.severity,
            "message": self.message,
            "evidence": self.evidence,
            "start_s": self.start_s,
            "end_s": self.end_s,
        }


def _r2(y: FloatArray, yhat: FloatArray, centered: bool = True) -> float:
    ref = y - y.mean() if centered else y
    ss = float(np.dot(ref, ref))
    if ss <= 0.0:
        return 0.0
    res = y - yhat
    return 1.0 - float(np.dot(res, res)) / ss


def _block_port(bound: BoundNetwork, fig: Figures) -> BoundPort | None:
    """The one port of a one-port block (the detectors below read one port)."""
    if len(fig.ports) != 1:
        return None
    return bound.port(fig.ports[0])


def _coulomb(bound: BoundNetwork, obs: Observation, fig: Figures, tol: Tolerances) -> Finding | None:
    """Eq. (27): ``F_c = A sgn(v)`` applied to the device gives power ``-A|v|`` into the block."""
    bp = _block_port(bound, fig)
    if bp is None:
        return None
    if fig.generated_max_J <= fig.tol_J:
        return None
    # The fit's statistics come from an evenly strided subset of long runs; the path length below does not.
    stride = max(1, bp.velocity.shape[0] // FIT_SAMPLES)
    v = bp.velocity[::stride]
    speed = np.abs(v)
    g = bp.force[::stride] * bp.port.sign  # the force such that g * v is the power into the block
    moving = speed > 0.05 * speed.max(axis=0)
    # Both directions of motion must be present, or a constant force looks the same.
    ups = np.count_nonzero(moving & (v > 0), axis=0)
    downs = np.count_nonzero(moving & (v < 0), axis=0)
    if np.any(np.minimum(ups, downs) < 0.1 * np.maximum(ups, downs)) or np.any(ups + downs < 10):
        return None
    # Eq. (27): g = -A sgn(v) whatever the speed (a viscous term would scale with |v|).
    sgn = np.where(moving, np.sign(v), 0.0)
    amp = -np.einsum("ij,ij->j", g, sgn) / (ups + downs)
    if np.any(amp <= 0):
        return None
    r2 = _r2(g[moving], (-amp * sgn)[moving], centered=False)
    if r2 < R2_GOOD:
        return None
    versus = _sign_versus_viscous(g, v, sgn, moving, amp)
    if not versus["sign_model_wins"]:
        return None
    dt = obs.clock.dt_s
    path = np.einsum("ij,i->j", np.abs(bp.velocity), dt)
    predicted = float(np.dot(amp, path))
    amp_list = [float(a) for a in amp]
    amp_text = ", ".join(f"{a:.4g}" for a in amp_list)
    return Finding(
        "friction_compensation_signature",
        fig.name,
        "high",
        f"block {fig.name!r} behaves as Coulomb friction compensation (eq. 27): its power is "
        f"-A|v| with A = {amp_text} N (R^2 {r2:.3f}), so it generates A*path length: "
        f"{predicted:.4g} J predicted, {-fig.energy_final_J:.4g} J observed; it is active by construction, "
        "so its energy must be dissipated elsewhere (device damping or a PC)",
        {
            "A_N": amp_list,
            "r2": r2,
            "path_length": [float(x) for x in path],
            "predicted_generated_J": predicted,
            "energy_final_J": fig.energy_final_J,
            "r2_viscous": versus["r2_viscous"],
            "speed_levels": versus["speed_levels"],
        },
    )


def _sign_versus_viscous(
    g: FloatArray, v: FloatArray, sgn: FloatArray, moving: npt.NDArray[np.bool_], amp: FloatArray
) -> dict[str, Any]:
    """Which one-parameter law explains the moving samples better: ``-A sgn(v)`` or ``-b v``?

    Both are functions of the velocity alone, so on a quantised velocity with few
    levels either fits the other's data well (with speeds 0.1, 0.2, 0.3 a square
    wave fits a pure damper with R^2 0.9). Both have one parameter per axis, so an
    information criterion reduces to their residual sums, and the sign law must
    beat the viscous one by at least ``SIGN_MODEL_MARGIN`` of the gap between the
    two exact hypotheses: ``(1 - rho^2) sum g^2`` per axis, where ``rho^2`` is the
    uncentred R^2 of one regressor on the other. That gap shrinks to zero as the
    speed takes fewer levels (one level: the laws coincide), so the margin is the
    penalty on few levels; a tie goes to the viscous law (docs/method.md).
    """
    rss_sign = rss_visc = gap = 0.0
    levels = 0
    for j in range(g.shape[1]):
        m = moving[:, j]
        gj, vj, sj = g[m, j], v[m, j], sgn[m, j]
        vv = float(np.dot(vj, vj))
        if vv <= 0.0:
            return {"sign_model_wins": False, "r2_viscous": 0.0, "speed_levels": 0}
        b = -float(np.dot(gj, vj)) / vv
        rss_visc += float(np.sum((gj + b * vj) ** 2))
        rss_sign += float(np.sum((gj + amp[j] * sj) ** 2))
        rho2 = float(np.sum(np.abs(vj))) ** 2 / (sj.size * vv)
        gap += (1.0 - rho2) * float(np.dot(gj, gj))
        levels = max(levels, distinct_count(np.abs(vj)))
    total = float(np.sum(np.where(moving, g, 0.0) ** 2))
    r2_visc = 1.0 - rss_visc / total if total > 0 else 0.0
    wins = rss_visc - rss_sign > SIGN_MODEL_MARGIN * gap and gap > 0.0
    return {"sign_model_wins": bool(wins), "r2_viscous": r2_visc, "speed_levels": levels}


def _constant_force(bound: BoundNetwork, obs: Observation, fig: Figures, tol: Tolerances) -> Finding | None:
    """A constant force (gravity compensation) is passive over closed paths, active on the way (Sec. VI)."""
    bp = _block_port(bound, fig)
    if bp is None:
        return None
    if fig.generated_max_J <= fig.tol_J:
        return None
    f = bp.force[:: max(1, bp.force.shape[0] // FIT_SAMPLES)]
    mean = f.mean(axis=0)
    scale = float(np.max(np.abs(mean)))
    if scale <= 0.0:
        return None
    spread = float(np.max(f.std(axis=0)))
    if spread > CONSTANT_SPREAD * scale or fig.generated_max_J <= fig.tol_J:
        return None
    disp = np.einsum("ij,i->j", bp.velocity, obs.clock.dt_s)
    travel = np.einsum("ij,i->j", np.abs(bp.velocity), obs.clock.dt_s)
    closed = bool(np.all(np.abs(disp) <= 0.05 * np.maximum(travel, 1e-300)))
    mean_text = ", ".join(f"{m:.4g}" for m in mean)
    shape = "the path returns to its start, so it nets ~zero" if closed else "the path does not return to its start"
    return Finding(
        "constant_force_signature",
        fig.name,
        "info" if closed else "warning",
        f"block {fig.name!r} applies a nearly constant force ({mean_text} N, spread {spread:.3g} N), as gravity "
        f"compensation does: its energy follows the displacement along the force, passive over a closed "
        f"trajectory but active while moving along it ({fig.generated_max_J:.4g} J generated on the way); "
        f"{shape} (final {fig.energy_final_J:.4g} J)",
        {
            "force_mean_N": [float(m) for m in mean],
            "force_spread_N": spread,
            "displacement": [float(d) for d in disp],
            "closed_trajectory": closed,
            "generated_max_J": fig.generated_max_J,
            "energy_final_J": fig.energy_final_J,
        },
        fig.generated_max_start_s,
        fig.generated_max_end_s,
    )


def _position(bp: BoundPort, dt: FloatArray) -> FloatArray:
    if bp.position is not None:
        return bp.position[:, 0]
    return np.cumsum(bp.velocity[:, 0] * dt)


def _fit(columns: list[FloatArray], y: FloatArray) -> tuple[FloatArray, float]:
    """Least squares ``y ~ sum c_i columns_i`` by the normal equations; returns (c, centered R^2)."""
    a = np.column_stack(columns)
    gram = np.dot(a.T, a)
    rhs = np.dot(a.T, y)
    try:
        coef = np.linalg.solve(gram, rhs)
    except np.linalg.LinAlgError:
        return np.zeros(len(columns)), 0.0
    return coef, _r2(y, np.dot(a, coef))


def _lag_r2(g: FloatArray, x: FloatArray, idx: npt.NDArray[np.intp], lag: int) -> tuple[float, float]:
    """R^2 and slope of ``g(k) ~ k x(k - lag) + c`` over the samples ``idx`` (those >= lag)."""
    sel = idx[idx >= lag]
    if sel.size < 10:
        return 0.0, 0.0
    xs = x[sel - lag]
    gs = g[sel]
    xm, gm = xs.mean(), gs.mean()
    dx, dg = xs - xm, gs - gm
    sxx, sgg, sxg = float(np.dot(dx, dx)), float(np.dot(dg, dg)), float(np.dot(dx, dg))
    if sxx <= 0 or sgg <= 0:
        return 0.0, 0.0
    return sxg * sxg / (sxx * sgg), sxg / sxx


def _best_lag(g: FloatArray, x: FloatArray, idx: npt.NDArray[np.intp], max_lag: int) -> tuple[int, float, float]:
    """The lag in [0, max_lag] samples at which the force best follows the position: coarse grid, then refined."""
    coarse = sorted({int(lag) for lag in np.linspace(0, max_lag, 13).astype(int)})  # np.unique imports numpy.ma
    fits = {lag: _lag_r2(g, x, idx, lag) for lag in coarse}
    best = max(fits, key=lambda k: fits[k][0])
    step = max(1, coarse[1] - coarse[0]) if len(coarse) > 1 else 1
    for lag in range(max(0, best - step + 1), min(max_lag, best + step - 1) + 1):
        if lag not in fits:
            fits[lag] = _lag_r2(g, x, idx, lag)
    best = max(fits, key=lambda k: fits[k][0])
    return best, fits[best][0], fits[best][1]


def _spring_like(bound: BoundNetwork, obs: Observation, fig: Figures, tol: Tolerances) -> Finding | None:
    """A spring-damper-like 1-D block: flipped sign, negative damping, or a lag (delayed environment)."""
    bp = _block_port(bound, fig)
    if bp is None or bp.dim != 1 or fig.verdict != "active":
        return None
    dt = obs.clock.dt_s
    g = bp.force[:, 0] * bp.port.sign  # force such that p = g v is the power into the block
    v = bp.velocity[:, 0]
    x = _position(bp, dt)
    top = float(np.max(np.abs(g)))
    if top <= 0:
        return None
    mask = np.abs(g) > 1e-3 * top  # where the block acts ("in contact" for a wall)
    if np.count_nonzero(mask) < 20:
        return None
    idx = np.flatnonzero(mask)
    idx = idx[:: max(1, idx.size // FIT_SAMPLES)]  # a fit needs no more; keeps long runs fast
    gs, xs, vs = g[idx], x[idx], v[idx]
    coef, r2 = _fit([xs, vs, np.ones_like(xs)], gs)
    k, b = float(coef[0]), float(coef[1])
    spring_part = float(np.var(k * xs)) / max(float(np.var(gs)), 1e-300)
    damp_part = float(np.var(b * vs)) / max(float(np.var(gs)), 1e-300)
    e = obs.block_energy[fig.name]
    evidence: dict[str, Any] = {"k_N_per_m": k, "b_Ns_per_m": b, "r2": r2}
    if r2 >= R2_GOOD and k < 0 and spring_part > 0.5:
        flipped_min = float(-np.max(e))
        evidence["energy_min_if_flipped_J"] = flipped_min
        return Finding(
            "likely_flipped_sign",
            fig.name,
            "high",
            f"block {fig.name!r} acts like a spring of negative stiffness k = {k:.4g} N/m (R^2 {r2:.3f}): its "
            f"energy mirrors -1/2 k x^2, which is what a flipped force sign or a wrong port direction looks "
            f"like; with the sign flipped its minimum energy would be {flipped_min:.4g} J",
            evidence,
            fig.energy_min_time_s,
            fig.energy_min_time_s,
        )
    if r2 >= R2_GOOD and b < 0 and damp_part > 0.05:
        generated = float(-b * np.dot(v[mask] ** 2, dt[mask]))
        evidence["predicted_generated_J"] = generated
        return Finding(
            "negative_damping",
            fig.name,
            "high",
            f"block {fig.name!r} acts like a spring-damper with negative damping b = {b:.4g} Ns/m (R^2 "
            f"{r2:.3f}): it generates |b| * integral v^2 dt = {generated:.4g} J while it acts",
            evidence,
            fig.generated_max_start_s,
            fig.generated_max_end_s,
        )
    # A positive spring that still generates energy: look for the force lagging the position.
    step = float(median(dt))
    max_lag = int(min(0.1 / step, 300)) if step > 0 else 0
    if max_lag < 2:
        return None
    if k <= 0 or r2 < 0.3:
        return None
    best = _best_lag(g, x, idx, max_lag)
    r2_0 = _lag_r2(g, x, idx, 0)[0]
    if best[0] > 0 and best[1] >= R2_GOOD and best[2] > 0 and best[1] - r2_0 > 0.02:
        lag_s = best[0] * step
        evidence.update({"lag_s": lag_s, "r2_at_lag": best[1], "r2_at_zero_lag": r2_0, "k_at_lag_N_per_m": best[2]})
        return Finding(
            "delayed_environment",
            fig.name,
            "high",
            f"block {fig.name!r} is spring-like (k = {best[2]:.4g} N/m) but its force follows the position "
            f"{lag_s * 1e3:.3g} ms late (R^2 {best[1]:.3f} at that lag, {r2_0:.3f} without): a delayed or "
            "slowly updated environment, which is active (a sampled spring needs device damping > K*T/2)",
            evidence,
            fig.generated_max_start_s,
            fig.generated_max_end_s,
        )
    return None


def _deployed_pc(bound: BoundNetwork, obs: Observation, tol: Tolerances) -> list[Finding]:
    """A PC that ran on the device (a ``passivity_controller`` block with ``controls``): did it do its job?

    Its own power must never be negative (a damper, eq. 13), and the controlled
    energy ``E_pc + sum E_controlled`` must stay above its threshold
    ``-beta * sum |v|^2 dt`` (eqs. 18-19, 24). Where it does not, the deployed
    force is compared with a reference series PC recomputed from the log (a wrong
    sign, a missing previous-sample term or a dt error show up as a scale or a
    sign between the two).
    """
    out: list[Finding] = []
    dt = obs.clock.dt_s
    for block in bound.network.blocks:
        if block.kind != "passivity_controller" or not block.controls or len(block.ports) != 1:
            continue
        bp = bound.port(block.ports[0].key)
        e_pc = obs.block_energy[block.name]
        steps = np.diff(np.concatenate(([0.0], e_pc)))
        scale = max(float(np.max(np.abs(steps))), 1e-300)
        negative = np.flatnonzero(steps < -1e-9 * scale)
        t_s = obs.clock.t_s
        if negative.size:
            out.append(
                Finding(
                    "pc_generates",
                    block.name,
                    "high",
                    f"the deployed PC {block.name!r} put energy out at {negative.size} samples (first at "
                    f"{t_s[negative[0]]:.4g} s, {-float(steps[negative].sum()):.4g} J in all): a damper only absorbs, "
                    "so its force has the wrong sign or its port the wrong direction",
                    {"samples": int(negative.size), "generated_J": -float(steps[negative].sum())},
                    float(t_s[negative[0]]),
                    float(t_s[negative[-1]]),
                )
            )
        controlled = e_pc.copy()
        for name in block.controls:
            controlled += obs.block_energy[name]
        speed2 = np.einsum("ij,ij->i", bp.velocity, bp.velocity)
        threshold = -block.beta * np.cumsum(speed2 * dt)
        margin = controlled - threshold
        tol_J = tol.tol_J(flow(margin))
        worst = int(np.argmin(margin))
        if margin[worst] >= -tol_J:
            continue
        below = margin < -tol_J
        edges = np.flatnonzero(np.diff(np.concatenate(([0], below.view(np.int8), [0]))))
        spans = [(float(t_s[a]), float(t_s[b - 1])) for a, b in zip(edges[::2], edges[1::2], strict=True)]
        evidence: dict[str, Any] = {
            "margin_min_J": float(margin[worst]),
            "margin_min_time_s": float(t_s[worst]),
            "beta_Ns_per_m": block.beta,
            "violations": [{"start_s": a, "end_s": b} for a, b in spans[:20]],
            "violation_count": len(spans),
        }
        evidence.update(_compare_reference(bound, obs, block.controls, bp, block.beta, dt))
        cause = ""
        ratio = evidence.get("force_ratio_to_reference")
        if isinstance(ratio, float):
            if ratio < 0:
                cause = "; its force opposes the reference PC's: a wrong sign"
            elif abs(ratio - 1.0) > 0.1:
                cause = (
                    f"; its force is {ratio:.3g} times the reference PC's: a dt or unit error, or a PO that misses "
                    "the previous sample's PC term"
                )
        out.append(
            Finding(
                "deployed_pc_violation",
                block.name,
                "high",
                f"the deployed PC {block.name!r} did not keep {', '.join(block.controls)} passive: the controlled "
                f"energy fell {-float(margin[worst]):.4g} J below its threshold at {t_s[worst]:.4g} s "
                f"({len(spans)} stretch{'es' if len(spans) != 1 else ''} below, tolerance {tol_J:.3g} J){cause}",
                evidence,
                spans[0][0],
                spans[-1][1],
            )
        )
    return out


def _compare_reference(
    bound: BoundNetwork, obs: Observation, controls: tuple[str, ...], pc_port: BoundPort, beta: float, dt: FloatArray
) -> dict[str, Any]:
    """The deployed PC force against a series PC recomputed from the controlled blocks' power."""
    from pocli.controller import PCVariant, run

    ctrl = [bound.port(p.key) for b in bound.network.blocks if b.name in controls for p in b.ports]
    if len(ctrl) != 1 or ctrl[0].dim != pc_port.dim:
        return {}
    cp = ctrl[0]
    f2 = cp.force * cp.port.sign
    v = cp.velocity
    if cp.dim == 1:
        f2, v = f2[:, 0], v[:, 0]
    # dt is 0 over a time gap (the clock's split), which run's dt > 0 check refuses and the kernel takes as
    # "no step": check the rest here.
    gapped = obs.clock.gaps.size > 0
    if gapped and not (np.isfinite(f2).all() and np.isfinite(v).all()):
        return {}
    ref = run(PCVariant(causality="series", beta=beta), f2, v, dt, check=not gapped).fpc
    ref2 = ref.reshape(len(dt), -1)
    dep = pc_port.force * pc_port.port.sign
    den = float(np.einsum("ij,ij->", ref2, ref2))
    if den <= 0:
        return {"reference_pc_force_peak_N": 0.0}
    ratio = float(np.einsum("ij,ij->", dep, ref2)) / den
    return {"reference_pc_force_peak_N": float(np.max(np.abs(ref2))), "force_ratio_to_reference": ratio}


def _nearly_equal(x: FloatArray, y: FloatArray) -> bool:
    """``x`` and ``y`` agree sample by sample within ``SIGNAL_MATCH_RTOL`` of their largest magnitude."""
    if x.shape != y.shape or x.size == 0:
        return False
    scale = max(float(np.max(np.abs(x))), float(np.max(np.abs(y))))
    if not np.isfinite(scale):
        return False
    return bool(np.all(np.abs(x - y) <= SIGNAL_MATCH_RTOL * scale))


def _connection_signs(bound: BoundNetwork, obs: Observation, tol: Tolerances) -> list[Finding]:
    """Two ends of a connection that carry the same signals must cancel (eqs. 10-12).

    The same signal names at both ends, or different names whose force and
    velocity series agree sample by sample within ``SIGNAL_MATCH_RTOL`` (each side
    logged its own copy of one signal). Such a pair is still a link for the
    observer; with the ends' directions right its energy is about zero, and with a
    flipped direction the two ends' energies add (about twice either) instead of
    cancelling, which is what the check below tells apart.
    """
    out = []
    for c in bound.network.connections:
        a, b = bound.port(c.a), bound.port(c.b)
        shared = a.port.force == b.port.force and a.port.velocity == b.port.velocity
        copied = not shared and _nearly_equal(a.force, b.force) and _nearly_equal(a.velocity, b.velocity)
        if not (shared or copied):
            continue
        s = obs.port_energy[c.a] + obs.port_energy[c.b]
        worst = float(np.max(np.abs(s)))
        scale = float(np.max(np.abs(obs.port_energy[c.a])))
        if worst <= max(tol.tol_abs_J, tol.tol_residual_rel * obs.total_flow_J) or worst <= 1e-6 * scale:
            continue
        if copied and worst <= scale:  # copies within the tolerance: the ends cancel up to their difference
            continue
        what = (
            "uses the same force and velocity at both ends"
            if shared
            else f"carries equal force and velocity at both ends (within {SIGNAL_MATCH_RTOL:g} of their peaks)"
        )
        out.append(
            Finding(
                "connection_sign",
                c.name,
                "high",
                f"the connection {c.a} ~ {c.b} {what} but both count "
                f"the power with the same sign (their energies add to {worst:.4g} J instead of cancelling); "
                f'one end should be direction = "{"out" if a.port.direction == "into" else "into"}"',
                {
                    "directions": [a.port.direction, b.port.direction],
                    "sum_max_abs_J": worst,
                    "shared_signals": shared,
                },
            )
        )
    return out


def _storage_active(fig: Figures) -> Finding:
    """``active_block`` / ``marginal_block`` of a block with a storage: D, not the raw PO, fell."""
    st = fig.storage
    assert st is not None
    n = len(fig.active_intervals)
    return Finding(
        "active_block" if fig.verdict == "active" else "marginal_block",
        fig.name,
        "high" if fig.verdict == "active" else "warning",
        f"block {fig.name!r} ({fig.kind}) generated energy beyond its storage: D = E - (S - S0)"
        f"{' + E0' if st.initial_energy_J else ''} fell to {st.dissipated_min_J:.4g} J at "
        f"{st.dissipated_min_time_s:.4g} s, and it generated {fig.generated_max_J:.4g} J between "
        f"{fig.generated_max_start_s:.4g} s and {fig.generated_max_end_s:.4g} s "
        f"({n} active interval{'s' if n != 1 else ''}; tolerance {fig.tol_J:.3g} J; raw PO min "
        f"{fig.energy_min_J:.4g} J)",
        {
            "energy_min_J": fig.energy_min_J,
            "dissipated_min_J": st.dissipated_min_J,
            "dissipated_min_time_s": st.dissipated_min_time_s,
            "generated_max_J": fig.generated_max_J,
            "active_intervals": n,
            "tol_J": fig.tol_J,
        },
        fig.generated_max_start_s,
        fig.generated_max_end_s,
    )


def _issue_finding(issue: DataIssue) -> Finding:
    severity = "info" if issue.code in ("time_unit_inferred", "held_samples", "clock_trimmed") else "warning"
    start = issue.times_s[0] if issue.times_s else None
    return Finding(
        issue.code,
        "",
        severity,
        (f"{issue.signal!r}: " if issue.signal else "") + issue.message,
        {"count": issue.count, "rows": list(issue.rows), "times_s": list(issue.times_s)},
        start,
        start,
    )


def _time_gaps(bound: BoundNetwork, obs: Observation) -> Finding | None:
    """The steps of the network clock longer than ``max_gap_s``, where the observer was split (eq. 3 not integrated)."""
    clock = obs.clock
    n = int(clock.gaps.size)
    if n == 0:
        return None
    starts = clock.t_s[clock.gaps - 1]
    steps = clock.gap_steps_s
    longest = int(np.argmax(steps))
    how = "[audit] max_gap_s" if bound.network.max_gap_s is not None else f"{GAP_LIMIT_FACTOR:g}x the median step"
    return Finding(
        "time_gap_split",
        "",
        "warning",
        f"the clock {bound.clock!r} has {n} gap{'s' if n != 1 else ''} longer than {clock.max_gap_s:.6g} s "
        f"({how}), the longest {float(steps[longest]):.6g} s at {float(starts[longest]):.6g} s; the power over a "
        f"gap is unknown, so pocli split every observer there and counted no energy over "
        f"{clock.gap_time_s:.6g} s of the run; set [audit] max_gap_s in the network file to change the limit",
        {
            "count": n,
            "max_gap_s": clock.max_gap_s,
            "longest_s": float(steps[longest]),
            "time_lost_s": clock.gap_time_s,
            "times_s": [float(x) for x in starts[:MAX_LOCATIONS]],
            "steps_s": [float(x) for x in steps[:MAX_LOCATIONS]],
        },
        float(starts[0]),
        float(clock.t_s[clock.gaps[0]]),
    )


# stored_energy: a return is a visit within RETURN_EPS of an earlier state (each coordinate, as a fraction of its
# range) after the state went RETURN_AWAY away; at least RETURN_MIN returns; states from at most RETURN_SAMPLES.
RETURN_EPS = 0.02
RETURN_AWAY = 0.25
RETURN_MIN = 2
RETURN_SAMPLES = 1500


_PIECE = 1 << 16  # rows of an integrated velocity computed at a time (bounded memory)


def _integrated(v: FloatArray, dt: FloatArray, idx: npt.NDArray[np.intp]) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Max, min and rows ``idx`` of ``np.cumsum(v * dt[:, None], axis=0)``, computed piece by piece.

    The same floats as the whole-array expression: ``cumsum`` adds in order, and
    each piece's first row is added to the previous piece's last sum before the
    piece is summed, exactly the sum the whole-array ``cumsum`` takes there.
    """
    n = v.shape[0]
    rows: list[FloatArray] = []
    hi = lo = None
    carry = None
    for a in range(0, n, _PIECE):
        b = min(a + _PIECE, n)
        # Column-major: the sum down each column and its max/min run over contiguous memory.
        piece = np.multiply(v[a:b], dt[a:b, None], order="F")
        if carry is not None:
            piece[0] += carry
        np.cumsum(piece, axis=0, out=piece)
        carry = piece[-1].copy()
        p_hi, p_lo = piece.max(axis=0), piece.min(axis=0)
        hi = p_hi if hi is None else np.maximum(hi, p_hi)
        lo = p_lo if lo is None else np.minimum(lo, p_lo)
        sel = idx[(idx >= a) & (idx < b)]
        rows.append(piece[sel - a])
    assert hi is not None and lo is not None
    return hi, lo, np.concatenate(rows)


def _column_range(x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Max and min of each column of ``x`` (``x.max(axis=0)``, ``x.min(axis=0)``), a column at a time.

    A reduction down a row-major ``(n, 3)`` array steps three values at a time;
    one column at a time is about three times faster, and max and min are exact.
    """
    cols = range(x.shape[1])
    return np.array([x[:, j].max() for j in cols]), np.array([x[:, j].min() for j in cols])


def _range_rows(x: FloatArray, idx: npt.NDArray[np.intp]) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Max and min of each column of ``x`` (:func:`_column_range`) and its rows ``idx``."""
    hi, lo = _column_range(x)
    return hi, lo, x[idx]


def _state(bound: BoundNetwork, obs: Observation, fig: Figures, idx: npt.NDArray[np.intp]) -> FloatArray | None:
    """The block's configuration and speed at the samples ``idx``: positions (or integrated velocities) and velocities.

    Each coordinate is scaled to [0, 1] by its range over every sample; ``None``
    if a coordinate is not finite somewhere or none varies. Computed block by
    block (the range of a column is its max - min, as ``np.ptp`` takes it), so
    only the rows ``idx`` are scaled and no full-length copy of the state is made
    (an integrated velocity is summed in pieces: :func:`_integrated`).
    """
    dt = obs.clock.dt_s
    jobs: list[Callable[[], tuple[FloatArray, FloatArray, FloatArray]]] = []
    for key in fig.ports:
        bp = bound.port(key)
        if bp.position is not None:
            x = np.asarray(bp.position, dtype=np.float64).reshape(bp.position.shape[0], -1)
            jobs.append(functools.partial(_range_rows, x, idx))
        else:
            jobs.append(functools.partial(_integrated, bp.velocity, dt, idx))
        v = np.asarray(bp.velocity, dtype=np.float64).reshape(bp.velocity.shape[0], -1)
        jobs.append(functools.partial(_range_rows, v, idx))
    # Each coordinate's range and rows on their own: two halves on two threads for a long run.
    parts = halves(dt.shape[0], jobs, lambda job: job())
    picked: list[FloatArray] = []
    for hi, lo, rows in parts:
        if not (np.isfinite(hi).all() and np.isfinite(lo).all()):  # max and min carry any NaN or infinity
            return None
        span = hi - lo
        keep = span > 0
        if np.any(keep):
            picked.append((rows[:, keep] - lo[keep]) / span[keep])
    if not picked:
        return None
    return np.asarray(np.column_stack(picked), dtype=np.float64)


_RETURN_ROWS = 64  # rows i of the returns scan computed at a time: 64 x 1500 distances, under 1 MB


def _returns(
    z: FloatArray, e: FloatArray, t: FloatArray, g0: int, g1: int, tol_J: float
) -> tuple[int, float, tuple[float, float], bool] | None:
    """The returns of the state ``z`` (rows: samples) to an earlier one, and their energies ``e``.

    For each sample ``i`` (but the last two) and each later ``j``, ``r = max_k |z[j, k] - z[i, k]|``; a
    return is a ``j`` with ``r <= RETURN_EPS`` after ``r`` reached ``RETURN_AWAY`` (since ``i``), the first
    of each run of such ``j``. Gives (returns, the smallest ``e[j] - e[i]``, its two times, whether a row
    ``i <= g0`` returns at ``j >= g1``), or ``None`` once the smallest is below ``-tol_J``. The smallest is
    the one a row-by-row scan finds first (in ``(i, j)`` order; a row whose nets include a NaN gives none).
    Rows are taken ``_RETURN_ROWS`` at a time, each coordinate a contiguous column, which is several times
    faster than a distance row per sample; the distances, and so every return and net, are the same floats.
    """
    m = z.shape[0]
    cols = np.ascontiguousarray(z.T)
    later = np.tri(_RETURN_ROWS, dtype=bool).T  # later[j - a, i - a]: j <= i, so not a later sample
    returns = 0
    worst = np.inf
    worst_at = (0.0, 0.0)
    covered = False
    for a in range(0, m - 2, _RETURN_ROWS):
        b = min(a + _RETURN_ROWS, m - 2)
        h = b - a
        # r[j - a, i - a] for columns j in [a, m) and rows i in [a, b), laid out so that the running max over j
        # is a max of whole rows; 0 where j <= i (never away, never back)
        r = np.abs(cols[0, a:, None] - cols[0, None, a:b])
        for c in cols[1:]:
            np.maximum(r, np.abs(c[a:, None] - c[None, a:b]), out=r)
        r[:h][later[:h, :h]] = 0.0
        back = (np.maximum.accumulate(r, axis=0) >= RETURN_AWAY) & (r <= RETURN_EPS)
        back[1:] &= ~back[:-1]  # one return per excursion: the first sample back
        rows, cols_j = np.nonzero(back.T)  # in (i, j) order
        if rows.size == 0:
            continue
        rows += a
        cols_j += a
        net = e[cols_j] - e[rows]
        returns += int(rows.size)
        nan = np.isnan(net)
        if nan.any():
            bad = np.zeros(m, dtype=bool)
            bad[rows[nan]] = True
            keep = ~bad[rows]
            net, at_i, at_j = net[keep], rows[keep], cols_j[keep]
        else:
            at_i, at_j = rows, cols_j
        if net.size:
            k = int(np.argmin(net))
            if net[k] < worst:
                worst = float(net[k])
                worst_at = (float(t[at_i[k]]), float(t[at_j[k]]))
        if worst < -tol_J:
            return None
        covered = covered or bool(np.any((rows <= max(g0, 0)) & (cols_j >= g1)))
    return returns, worst, worst_at, covered


def _stored_energy(bound: BoundNetwork, obs: Observation, fig: Figures, tol: Tolerances) -> Finding | None:
    """A raw PO that falls but whose energy comes back whenever the state does: a storage, not a generator.

    Conservative (docs/robots.md): every return of the block's state (configuration
    and velocity, so kinetic energy too) to an earlier one must net
    ``E(t2) - E(t1) >= -tol_J``, there must be at least ``RETURN_MIN`` returns,
    and the block's largest fall must lie inside one of those loops. A
    generator (a friction compensator, a delayed or negative-damping wall)
    loses energy around every loop and never qualifies; the finding never
    changes a verdict.
    """
    if fig.storage is not None or fig.verdict not in ("active", "marginal") or fig.name not in obs.block_energy:
        return None
    n = obs.clock.t_s.shape[0]
    stride = max(1, -(-n // RETURN_SAMPLES))
    idx = np.arange(0, n, stride)
    z = _state(bound, obs, fig, idx)
    if z is None:
        return None
    e = obs.block_energy[fig.name][idx]
    t = obs.clock.t_s[idx]
    g0 = int(np.searchsorted(t, fig.generated_max_start_s, side="right")) - 1
    g1 = int(np.searchsorted(t, fig.generated_max_end_s, side="left"))
    scan = _returns(z, e, t, g0, g1, tol.tol_J(fig.flow_J))
    if scan is None:
        return None
    returns, worst, worst_at, covered = scan
    if returns < RETURN_MIN or not covered:
        return None
    return Finding(
        "stored_energy",
        fig.name,
        "warning",
        f"block {fig.name!r}'s PO fell to {fig.energy_min_J:.4g} J, but at all {returns} returns of its state "
        f"(positions and velocities) to an earlier one its energy came back too (worst net "
        f"{worst:.4g} J, tolerance {fig.tol_J:.3g} J), and its largest fall ({fig.generated_max_J:.4g} J) lies "
        "inside such a loop: that is energy stored and returned (gravity, a spring), which Definition 1 allows; "
        'declare the block\'s storage (storage = { urdf = "arm.urdf" } or storage = "S_J", docs/robots.md) to '
        "audit E - (S - S0)",
        {
            "returns": returns,
            "net_min_J": worst,
            "net_min_from_s": worst_at[0],
            "net_min_to_s": worst_at[1],
            "generated_max_J": fig.generated_max_J,
            "tol_J": fig.tol_J,
        },
        fig.generated_max_start_s,
        fig.generated_max_end_s,
    )


def _storage_findings(obs: Observation) -> list[Finding]:
    """The notes made while computing the blocks' storages (joints held at zero, joints matched by order)."""
    severity = {"storage_joints_held": "warning", "storage_joints_by_order": "info"}
    return [
        Finding(code, block, severity.get(code, "info"), msg, dict(ev)) for block, code, msg, ev in obs.storage_notes
    ]


def _joint_exchange(obs: Observation, fig: Figures) -> Finding | None:
    """``joint_exchange`` (info): a robot block's joints fall below zero on their own, whatever the arm's sum does.

    The joints of an arm exchange energy through the links (DESIGN.md §2), so a
    joint whose own PO is negative says nothing about passivity: the block's
    verdict is on the sum. The finding says so, with each joint's minimum.
    """
    if fig.kind != "robot":
        return None
    axes = [a for p in obs.ports if p.name in fig.ports for a in p.axes]
    negative = [a for a in axes if a.verdict != "passive"]
    if not negative:
        return None
    worst = min(negative, key=lambda a: a.energy_min_J)
    return Finding(
        "joint_exchange",
        fig.name,
        "info",
        f"{len(negative)} of the {len(axes)} joints of {fig.name!r} fall below zero on their own (the lowest, "
        f"{worst.name}, to {worst.energy_min_J:.4g} J at {worst.energy_min_time_s:.4g} s) while the arm's sum "
        f"reaches {fig.energy_min_J:.4g} J ({fig.verdict}): the joints of an arm exchange energy through the "
        "links, so a single joint is not passive on its own; the verdict is on the sum (docs/robots.md)",
        {
            "joints_energy_min_J": {a.name: a.energy_min_J for a in axes},
            "energy_min_J": fig.energy_min_J,
            "verdict": fig.verdict,
        },
    )


def diagnose(bound: BoundNetwork, obs: Observation, issues: list[DataIssue], tol: Tolerances) -> list[Finding]:
    """Every finding of an audit, most severe first."""
    found: list[Finding] = []
    for fig in obs.blocks:
        signature = (
            _coulomb(bound, obs, fig, tol)
            or _constant_force(bound, obs, fig, tol)
            or _spring_like(bound, obs, fig, tol)
        )
        if signature is None:
            signature = _stored_energy(bound, obs, fig, tol)
        if fig.verdict in ("active", "marginal") and fig.storage is not None:
            found.append(_storage_active(fig))
        elif fig.verdict in ("active", "marginal"):
            n = len(fig.active_intervals)
            found.append(
                Finding(
                    "active_block" if fig.verdict == "active" else "marginal_block",
                    fig.name,
                    "high" if fig.verdict == "active" else "warning",
                    f"block {fig.name!r} ({fig.kind}) generated energy: its PO fell to {fig.energy_min_J:.4g} J at "
                    f"{fig.energy_min_time_s:.4g} s, and it generated {fig.generated_max_J:.4g} J between "
                    f"{fig.generated_max_start_s:.4g} s and {fig.generated_max_end_s:.4g} s "
                    f"({n} active interval{'s' if n != 1 else ''}; tolerance {fig.tol_J:.3g} J)",
                    {
                        "energy_min_J": fig.energy_min_J,
                        "energy_min_time_s": fig.energy_min_time_s,
                        "generated_max_J": fig.generated_max_J,
                        "active_intervals": n,
                        "tol_J": fig.tol_J,
                    },
                    fig.generated_max_start_s,
                    fig.generated_max_end_s,
                )
            )
        if signature is not None:
            found.append(signature)
        exchange = _joint_exchange(obs, fig)
        if exchange is not None:
            found.append(exchange)
    for fig in obs.links:
        if fig.verdict == "active":
            found.append(
                Finding(
                    "link_active",
                    fig.name,
                    "high",
                    f"the connection {fig.name} created {fig.generated_max_J:.4g} J: its two ends are logged from "
                    "different signals and the difference (sample-and-hold, delay, quantization) is an energy leak",
                    {"energy_min_J": fig.energy_min_J, "generated_max_J": fig.generated_max_J},
                    fig.generated_max_start_s,
                    fig.generated_max_end_s,
                )
            )
    found.extend(_storage_findings(obs))
    found.extend(_connection_signs(bound, obs, tol))
    found.extend(_deployed_pc(bound, obs, tol))
    if obs.residual_rel > tol.tol_residual_rel:
        found.append(
            Finding(
                "tellegen_residual",
                "",
                "high",
                f"the block energies do not add up to the energy through the open ports (eqs. 10-12): residual "
                f"{obs.residual_J:.4g} J, {obs.residual_rel:.3g} of the total flow; a missing block, a flipped "
                "sign or a clock skew",
                {"residual_J": obs.residual_J, "residual_rel": obs.residual_rel, "tol_rel": tol.tol_residual_rel},
            )
        )
    if len(bound.network.blocks) > 1 and not bound.network.connections:
        found.append(
            Finding(
                "no_connections",
                "",
                "info",
                "the network declares no connections, so every port is open and the Tellegen check is trivially "
                "zero; add [[connection]] tables to check the bookkeeping",
            )
        )
    gaps = _time_gaps(bound, obs)
    if gaps is not None:
        found.append(gaps)
    found.extend(_issue_finding(i) for i in issues)
    found.extend(_sampling_activity(obs))
    order = {s: i for i, s in enumerate(SEVERITIES)}
    found.sort(key=lambda f: order[f.severity])
    return found


def _sampling_activity(obs: Observation) -> list[Finding]:
    """``[audit] observer = "both"``: a port, block or link the two POs disagree on (one passive, one active).

    The eq. (3) PO reads a held force with a backward-difference velocity as a
    spring plus a damper of ``K*T/2``; the position-based PO reads the exact
    work of the held force (docs/method.md). When one says passive and the other
    active, the sampling itself (hold, differencing) made or hid the energy.
    """
    out = []
    alone = {b.ports[0] for b in obs.blocks if len(b.ports) == 1}  # the block's finding covers its one port
    for fig in [*(p for p in obs.ports if p.name not in alone), *obs.blocks, *obs.links]:
        vel, pos = fig.observers.get("velocity"), fig.observers.get("position")
        if vel is None or pos is None or {vel.verdict, pos.verdict} != {"passive", "active"}:
            continue
        active = "position" if pos.verdict == "active" else "velocity"
        hides = (
            "the held force generated energy that the backward-difference velocity hides"
            if active == "position"
            else "the eq. 3 PO sees energy generated that the held force's work does not"
        )
        out.append(
            Finding(
                "sampling_activity",
                fig.name,
                "high" if active == "position" else "warning",
                f"{fig.kind} {fig.name!r}: the eq. 3 PO reads {vel.verdict} (min {vel.energy_min_J:.4g} J, final "
                f"{vel.energy_final_J:.4g} J) but the position-based PO reads {pos.verdict} (min "
                f"{pos.energy_min_J:.4g} J, final {pos.energy_final_J:.4g} J): {hides} (docs/method.md)",
                {
                    "velocity_verdict": vel.verdict,
                    "position_verdict": pos.verdict,
                    "velocity_energy_min_J": vel.energy_min_J,
                    "position_energy_min_J": pos.energy_min_J,
                    "velocity_energy_final_J": vel.energy_final_J,
                    "position_energy_final_J": pos.energy_final_J,
                },
                pos.energy_min_time_s if active == "position" else vel.energy_min_time_s,
                None,
            )
        )
    return out
