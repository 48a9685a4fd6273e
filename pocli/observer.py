"""Passivity observer kernels and the network bookkeeping (DESIGN.md §2).

Numpy in, numpy out, no I/O. Sign convention (paper, Sec. II): power ``p > 0``
flows *into* the block.

References: B. Hannaford and J.-H. Ryu, "Time-Domain Passivity Control of Haptic
Interfaces", IEEE T-RA 18(1), 2002. Equation numbers are the paper's.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from pocli._jit import compiled, inline_into, use_compiled, warm_up
from pocli._threads import pair
from pocli.network import BoundNetwork, BoundPort, Window
from pocli.recording import median

__all__ = [
    "GAP_LIMIT_FACTOR",
    "Clock",
    "Figures",
    "Interval",
    "Observation",
    "StorageFigures",
    "Tolerances",
    "WindowFigures",
    "active_intervals",
    "axis_energy",
    "energy",
    "energy_by_direction",
    "figures",
    "flow",
    "generated_max",
    "load_compiled",
    "observe",
    "port_power",
    "position_energy",
    "scan",
    "storage_verdict",
    "verdict",
    "window_refs",
    "windowed",
    "with_storage",
]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Tolerances:
    """What counts as generated energy rather than noise.

    A block's tolerance is ``tol_J = max(tol_abs_J, tol_rel * flow_J)`` where
    ``flow_J = sum |p| dt`` is the total energy that went through it either way.
    Verdicts (docs/method.md): ``passive`` when ``energy_min_J >= -floor``
    (``floor`` = 1e-9 of the flow: float round-off), ``marginal`` when it dips
    below that by no more than ``tol_J``, ``active`` beyond. Active intervals are
    falls of E by more than ``tol_J``. The Tellegen residual is flagged above
    ``tol_residual_rel`` of the network's total flow.
    """

    tol_abs_J: float = 1e-6
    tol_rel: float = 1e-3
    tol_residual_rel: float = 1e-6
    float_rel: float = 1e-9

    def tol_J(self, flow_J: float) -> float:
        return max(self.tol_abs_J, self.tol_rel * flow_J)


# A step longer than this many median steps is a gap the observer does not integrate across.
GAP_LIMIT_FACTOR = 10.0


@dataclass(frozen=True)
class Clock:
    """Sample times and per-sample steps (``dt_0`` = the median step), split at time gaps.

    A step ``t_k - t_{k-1}`` longer than ``max_gap_s`` (default ``GAP_LIMIT_FACTOR``
    times the median step) is a gap: the power over it is unknown, so eq. (3) is
    not integrated across it and ``dt_k = 0`` there (docs/method.md). Every
    observer, the Tellegen sum and the replayed PC read this one ``dt_s``, so they
    all skip the same gaps. ``gaps`` holds the indices ``k`` of the split steps,
    ``gap_steps_s`` their lengths.
    """

    t_s: FloatArray
    dt_s: FloatArray
    uniform_dt: float | None
    max_gap_s: float = math.inf
    gaps: npt.NDArray[np.intp] = field(default_factory=lambda: np.empty(0, dtype=np.intp))
    gap_steps_s: FloatArray = field(default_factory=lambda: np.empty(0, dtype=np.float64))

    @classmethod
    def from_bound(cls, bound: BoundNetwork, max_gap_s: float | None = None) -> Clock:
        """The clock of a bound network; ``max_gap_s`` defaults to its ``[audit] max_gap_s``."""
        limit = max_gap_s if max_gap_s is not None else bound.network.max_gap_s
        t_s, dt = pair(bound.t_ns.shape[0], lambda: bound.t_s, bound.dt_s)  # two threads for a long run
        return cls._split(t_s, dt, limit)

    @classmethod
    def from_seconds(cls, t_s: npt.ArrayLike, max_gap_s: float | None = None) -> Clock:
        t = np.asarray(t_s, dtype=np.float64)
        dt = np.empty_like(t)
        dt[1:] = np.diff(t)
        dt[0] = median(dt[1:]) if t.size > 1 else 0.0
        return cls._split(t, dt, max_gap_s)

    @classmethod
    def _split(cls, t: FloatArray, dt: FloatArray, max_gap_s: float | None) -> Clock:
        if max_gap_s is not None:
            limit = float(max_gap_s)
        else:  # dt[0] is the median step: the default limit costs no second median
            limit = GAP_LIMIT_FACTOR * float(dt[0]) if dt.size else 0.0
        if dt.size > 1 and limit > 0.0:
            gaps = np.flatnonzero(dt[1:] > limit) + 1
        else:
            gaps = np.empty(0, dtype=np.intp)
        steps = dt[gaps]
        if gaps.size:
            dt[gaps] = 0.0
            uniform = None
        else:
            uniform = float(dt[0]) if dt.size and bool(np.all(dt == dt[0])) else None
        return cls(t, dt, uniform, limit if limit > 0.0 else math.inf, gaps, steps)

    @property
    def gap_time_s(self) -> float:
        """Time not integrated: the summed length of the split steps."""
        return float(self.gap_steps_s.sum())


def port_power(force: FloatArray, velocity: FloatArray, sign: float = 1.0) -> FloatArray:
    """Power into the block through one port, ``p(k) = sign * sum_i f_i(k) v_i(k)``.

    ``force`` and ``velocity`` are ``(n,)`` or ``(n, d)``; ``sign`` is +1 for a
    port declared ``into`` the block and -1 for ``out`` (DESIGN.md §1).
    """
    if force.ndim == 1:
        p = force * velocity
    else:
        p = np.einsum("ij,ij->i", force, velocity)
    if sign != 1.0:
        p *= sign
    return p


def energy(power: FloatArray, clock: Clock, *, overwrite: bool = False) -> FloatArray:
    """Passivity observer, eq. (3) with per-sample steps: ``E(n) = sum_{k<=n} p(k) dt_k``.

    On a uniform clock this is exactly the paper's ``dT * sum_{k<=n} p(k)``.
    Works on ``(n,)`` and, axis by axis, on ``(n, d)``. With ``overwrite`` the
    result is computed in ``power``'s memory (no new array).
    """
    e = power if overwrite else power.copy()
    if clock.uniform_dt is not None:
        np.cumsum(e, axis=0, out=e)
        e *= clock.uniform_dt
        return e
    e *= clock.dt_s if power.ndim == 1 else clock.dt_s[:, None]
    np.cumsum(e, axis=0, out=e)
    return e


def position_energy(force: FloatArray, position: FloatArray, clock: Clock, sign: float = 1.0) -> FloatArray:
    """Position-based PO (Ryu, Kim & Hannaford 2004): ``E(n) = sign * sum_{k=1..n} f(k-1) . (x(k) - x(k-1))``.

    The exact work of a force held (zero-order hold) over each tick while the
    position moves from ``x(k-1)`` to ``x(k)``; ``E(0) = 0``. ``force`` and
    ``position`` are ``(n,)`` or ``(n, d)``: ``(n, d)`` gives each axis's share
    (sum them for the port). A step the clock split as a gap is not integrated
    (the force over it is unknown), as in :func:`energy`.
    """
    inc = np.zeros(force.shape, dtype=np.float64)
    inc[1:] = force[:-1] * (position[1:] - position[:-1])
    if clock.gaps.size:
        inc[clock.gaps] = 0.0
    if sign != 1.0:
        inc *= sign
    np.cumsum(inc, axis=0, out=inc)
    return inc


def window_refs(clock: Clock, window: Window, force_sq: FloatArray | None = None) -> npt.NDArray[np.intp]:
    """For each sample ``n``, the row the windowed/resetting PO starts after (-1: the start of the run).

    The PC's definitions (:class:`pocli.controller.PCVariant`, ``window_s`` and
    ``reset="free_motion"``), shared with it: time is the integrated time
    ``cumsum(dt)`` (a split gap does not count); the window of ``W`` seconds at
    ``n`` starts after the last row ``k < n`` with ``time_k <= time_n - W``
    (``pocli.controller._window_start``, here by a sorted search); a reset at
    ``n`` (``pocli.controller._free_motion`` on ``force_sq``, the squared norm of
    the force: it has stayed below ``f_free`` for ``t_free``) makes ``n`` itself
    the start, so ``E_W(n) = 0`` there.
    """
    dt = clock.dt_s
    n = dt.shape[0]
    rows = np.arange(n, dtype=np.intp)
    refs = np.full(n, -1, dtype=np.intp)
    if window.window_s is not None:
        time = np.cumsum(dt)
        refs = np.searchsorted(time, time - window.window_s, side="right").astype(np.intp) - 1
        np.minimum(refs, rows - 1, out=refs)
    if window.reset == "free_motion":
        from pocli.controller import _free_motion

        if force_sq is None:
            raise ValueError("a free-motion reset needs the squared force norm")
        f_free = float(window.f_free or 0.0)
        t_free = float(window.t_free or 0.0)
        last = np.full(n, -1, dtype=np.intp)
        quiet = 0.0
        mark = -1
        for k in range(n):
            quiet, now = _free_motion(float(force_sq[k]), float(dt[k]), quiet, f_free, t_free)
            if now:
                mark = k
            last[k] = mark
        np.maximum(refs, last, out=refs)
    return refs


def windowed(e: FloatArray, refs: npt.NDArray[np.intp]) -> FloatArray:
    """``E_W(n) = E(n) - E(refs[n])`` with ``E(-1) = 0``: the PO over the window (and since the last reset)."""
    base = np.concatenate(([0.0], e))
    return e - base[refs + 1]


def generated_max(e: FloatArray) -> tuple[float, int, int]:
    """Largest energy generated over any interval: ``max_{t1 < t2} E(t1) - E(t2)``.

    ``E`` before the first sample is 0 (Definition 1 with E(0) = 0), so the
    interval may start at the beginning of the run (start index -1). O(n).
    Returns ``(generated_J, start_index, end_index)``; ``(0.0, -1, -1)`` when E
    never falls.
    """
    if e.size == 0:
        return 0.0, -1, -1
    drop = np.maximum.accumulate(e)
    np.maximum(drop, 0.0, out=drop)
    np.subtract(drop, e, out=drop)  # running peak minus E, in place
    end = int(np.argmax(drop))
    gen = float(drop[end])
    if gen <= 0.0:
        return 0.0, -1, -1
    head = e[: end + 1]
    start = int(np.argmax(head))
    if head[start] < 0.0:
        start = -1
    return gen, start, end


@dataclass(frozen=True)
class Interval:
    """A stretch where E fell by more than the tolerance: the block generated ``generated_J``."""

    start_s: float
    end_s: float
    generated_J: float

    def to_dict(self) -> dict[str, float]:
        return {"start_s": self.start_s, "end_s": self.end_s, "generated_J": self.generated_J}


def _extrema(e: FloatArray) -> npt.NDArray[np.intp]:
    """Indices into ``[0, *e]`` of its turning points (plus both ends), plateaus skipped."""
    ext = np.concatenate(([0.0], e))
    d = np.diff(ext)
    nz = np.flatnonzero(d)
    if nz.size == 0:
        return np.array([0, ext.size - 1], dtype=np.intp)
    s = np.sign(d[nz])
    turn = nz[np.flatnonzero(s[1:] != s[:-1])] + 1
    # turn is sorted and lies strictly inside (0, ext.size - 1); nz[-1] + 1 starts a final plateau, so the
    # first sample of the last extreme is kept, as over every sample.
    tail = [nz[-1] + 1] if nz[-1] + 1 < ext.size - 1 else []
    return np.concatenate(([0], turn, tail, [ext.size - 1])).astype(np.intp)


def _zigzag(
    first: float,
    vals: FloatArray,
    tol: float,
    starts: npt.NDArray[np.intp],
    ends: npt.NDArray[np.intp],
    drops: FloatArray,
) -> int:
    """Zig-zag with hysteresis over the sequence ``first, *vals``; returns the number of falls > tol.

    Writes each fall's peak and trough as indices into that sequence (0 =
    ``first``). Points inside a monotone run do not change what it finds, so it
    may run over the turning points only or over every sample (tested to agree).
    """
    m = 0
    hi_i = 0
    hi_v = first
    lo_i = 0
    lo_v = first
    falling = False
    for j in range(vals.shape[0]):
        i = j + 1
        v = vals[j]
        if not falling:
            if v > hi_v:
                hi_i = i
                hi_v = v
            elif hi_v - v > tol:
                falling = True
                lo_i = i
                lo_v = v
        elif v < lo_v:
            lo_i = i
            lo_v = v
        elif v - lo_v > tol:
            starts[m] = hi_i
            ends[m] = lo_i
            drops[m] = hi_v - lo_v
            m += 1
            falling = False
            hi_i = i
            hi_v = v
    if falling:
        starts[m] = hi_i
        ends[m] = lo_i
        drops[m] = hi_v - lo_v
        m += 1
    return m


def active_intervals(e: FloatArray, tol_J: float, *, jit: bool = True) -> list[tuple[int, int, float]]:
    """Falls of E by more than ``tol_J``: a zig-zag with hysteresis.

    A fall ends at a trough once E has risen back by more than ``tol_J`` (or at
    the end of the run). Returns ``(start, end, generated_J)`` with indices into
    ``e`` (start -1 = before the first sample, where E = 0). Long runs (more than
    ``pocli._jit.JIT_MIN_SAMPLES["observer"]`` samples) use the numba-compiled loop over every sample when
    numba is installed, and so do runs estimated to have at least
    ``JIT_MIN_SAMPLES["observer_turns"]`` turning points (:func:`_compiled_pays`);
    otherwise the Python loop runs over the turning points (``jit=False``:
    always the latter, the reference).
    """
    if jit and _compiled_pays(e):
        fn = compiled(_zigzag)
        if fn is not _zigzag:
            return _run_zigzag(fn, e, None, tol_J)
    return _run_zigzag(_zigzag, e, _extrema(e), tol_J)


# Samples at the start of E whose turning points estimate those of the whole run.
_PROBE = 1 << 16


def _compiled_pays(e: FloatArray) -> bool:
    """Whether the observer's compiled loops pay for numba's import on ``e``.

    From ``JIT_MIN_SAMPLES["observer"]`` samples, or when E is estimated (from
    its first ``_PROBE`` samples) to turn at least ``JIT_MIN_SAMPLES["observer_turns"]``
    times: the Python zig-zag costs per turning point, and a noisy E turns
    about every second sample.
    """
    n = e.shape[0]
    if use_compiled(n, "observer"):
        return True
    if not use_compiled(n, "observer_turns"):
        return False
    head = np.diff(e[:_PROBE])
    steps = head[head != 0.0]
    turns = int(np.count_nonzero((steps[1:] > 0) != (steps[:-1] > 0)))
    return use_compiled(turns * n // max(head.shape[0], 1), "observer_turns")


def load_compiled() -> threading.Thread | None:
    """Load the observer's compiled loops (numba's import, its cache) on a thread, ahead of :func:`observe`.

    For an input large enough that they will likely run
    (``pocli._jit.WARM_UP_BYTES``): each loop is called once on a tiny run with
    the argument types :func:`observe` passes, which loads it from numba's
    cache (or compiles it, once per install).
    """

    def load() -> None:
        zigzag, scan_ = compiled(_zigzag), compiled(_scan)
        if zigzag is _zigzag:
            return
        e = np.zeros(2)
        zigzag(0.0, e, 1.0, np.empty(3, np.intp), np.empty(3, np.intp), np.empty(3))
        scan_(e, np.empty(6))

    return warm_up(load)


def _run_zigzag(
    fn: Callable[..., int], e: FloatArray, pts: npt.NDArray[np.intp] | None, tol_J: float
) -> list[tuple[int, int, float]]:
    """Run a zig-zag kernel over ``0, *e`` (every sample) or over its turning points ``pts`` (indices into it)."""
    if pts is None:
        first, vals = 0.0, e
    else:
        ext_pts = np.concatenate(([0.0], e))[pts]
        first, vals = float(ext_pts[0]), np.ascontiguousarray(ext_pts[1:])
    k = vals.shape[0] // 2 + 2
    starts = np.empty(k, dtype=np.intp)
    ends = np.empty(k, dtype=np.intp)
    drops = np.empty(k, dtype=np.float64)
    m = fn(first, vals, float(tol_J), starts, ends, drops)
    a, b = starts[:m], ends[:m]
    if pts is not None:
        a, b = pts[a], pts[b]
    # Indices into the sequence 0, *e are one ahead of indices into e.
    return [(int(a[i]) - 1, int(b[i]) - 1, float(drops[i])) for i in range(m)]


def verdict(energy_min_J: float, flow_J: float, tol: Tolerances) -> str:
    """``passive``, ``marginal`` or ``active`` from the observer's minimum (Definition 1)."""
    floor = tol.float_rel * flow_J
    if energy_min_J >= -floor:
        return "passive"
    if energy_min_J >= -tol.tol_J(flow_J):
        return "marginal"
    return "active"


@dataclass
class Figures:
    """What every audit reports for a port, a block or a link (docs/schema.md)."""

    name: str
    kind: str
    verdict: str
    energy_final_J: float
    energy_min_J: float
    energy_min_time_s: float
    generated_max_J: float
    generated_max_start_s: float
    generated_max_end_s: float
    flow_J: float
    tol_J: float
    active_intervals: list[Interval]
    ports: list[str] = field(default_factory=list)
    axes: list[Figures] = field(default_factory=list)
    storage: StorageFigures | None = None
    observer: str | None = None
    """A port's PO: ``"velocity"`` (eq. 3) or ``"position"`` (None for blocks and links)."""
    observers: dict[str, Figures] = field(default_factory=dict)
    """``[audit] observer = "both"``: ``{"velocity": ..., "position": ...}``, the figures of each PO."""
    window: WindowFigures | None = None
    energy_in_J: float | None = None
    """A port's ``E_in(N) = sum max(p, 0) dt``: the energy that entered its block (None for blocks and links)."""
    energy_out_J: float | None = None
    """A port's ``E_out(N) = sum max(-p, 0) dt``: the energy that left its block (``E = E_in - E_out``)."""

    def to_dict(self) -> dict[str, object]:
        d: dict[str, object] = {
            "name": self.name,
            "kind": self.kind,
            "verdict": self.verdict,
            "energy_final_J": self.energy_final_J,
            "energy_min_J": self.energy_min_J,
            "energy_min_time_s": self.energy_min_time_s,
            "generated_max_J": self.generated_max_J,
            "generated_max_start_s": self.generated_max_start_s,
            "generated_max_end_s": self.generated_max_end_s,
            "flow_J": self.flow_J,
            "tol_J": self.tol_J,
            "active_intervals": [iv.to_dict() for iv in self.active_intervals],
        }
        if self.ports:
            d["ports"] = list(self.ports)
        if self.axes:
            d["axes"] = [a.to_dict() for a in self.axes]
        if self.storage is not None:
            d.update(self.storage.to_dict())
        if self.observer is not None:
            d["observer"] = self.observer
        for which, fig in self.observers.items():
            d[f"{which}_observer"] = fig.to_dict()
        if self.window is not None:
            d.update(self.window.to_dict())
        if self.energy_in_J is not None:
            d["energy_in_J"] = self.energy_in_J
            d["energy_out_J"] = self.energy_out_J
        return d


def energy_by_direction(e: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``E_in(n) = sum max(p, 0) dt`` and ``E_out(n) = sum max(-p, 0) dt`` from a port's PO ``E(n)``.

    The increments of E are the ``p(k) dt_k`` of eq. (3) (or the position PO's
    work steps), so ``E = E_in - E_out``: the input and output energy flows of
    the Time Delay Power Network (Artigas et al. 2011, docs/teleoperation.md).
    """
    d = np.empty_like(e)
    if e.size:
        d[0] = e[0]
        np.subtract(e[1:], e[:-1], out=d[1:])
    return np.cumsum(np.maximum(d, 0.0)), np.cumsum(np.maximum(-d, 0.0))


@dataclass(frozen=True)
class WindowFigures:
    """The windowed/resetting PO of a block or link (``[audit] window_s``/``reset``, docs/schema.md)."""

    window: Window
    energy_min_J: float
    energy_min_time_s: float
    verdict: str
    resets: int

    def to_dict(self) -> dict[str, object]:
        return {
            "window_s": self.window.window_s,
            "window_reset": self.window.reset,
            "window_f_free": self.window.f_free,
            "window_t_free": self.window.t_free,
            "window_energy_min_J": self.energy_min_J,
            "window_energy_min_time_s": self.energy_min_time_s,
            "window_verdict": self.verdict,
            "window_resets": self.resets,
        }


@dataclass(frozen=True)
class StorageFigures:
    """The storage-aware figures of a block that declares a storage (docs/schema.md, docs/robots.md).

    ``D(n) = E(n) - (S(n) - S(0)) + initial_energy_J``: the energy the block
    dissipated. With a storage the block's ``verdict``, ``generated_max_*`` and
    ``active_intervals`` follow D; ``energy_*`` stay the raw PO's and
    ``raw_verdict`` is the raw PO's verdict.
    """

    form: str
    initial_energy_J: float
    storage_start_J: float
    storage_end_J: float
    dissipated_final_J: float
    dissipated_min_J: float
    dissipated_min_time_s: float
    raw_verdict: str
    allowance_J: float

    def to_dict(self) -> dict[str, object]:
        return {
            "storage": self.form,
            "initial_energy_J": self.initial_energy_J,
            "storage_start_J": self.storage_start_J,
            "storage_end_J": self.storage_end_J,
            "dissipated_final_J": self.dissipated_final_J,
            "dissipated_min_J": self.dissipated_min_J,
            "dissipated_min_time_s": self.dissipated_min_time_s,
            "raw_verdict": self.raw_verdict,
            "storage_allowance_J": self.allowance_J,
        }


def storage_verdict(dissipated_min_J: float, flow_J: float, allowance_J: float, tol: Tolerances) -> str:
    """The verdict of a storage-aware observer: :func:`verdict` of D with a sampling allowance.

    A sum of sampled powers meets a storage computed from the state only to
    within about one sample's energy (the rectangle rule of eq. 3 against an
    exact S), so D down to ``-(float floor + allowance_J)`` is ``passive``;
    ``allowance_J`` is twice the largest one-sample energy ``|p(k)| dt_k``.
    """
    floor = tol.float_rel * flow_J + allowance_J
    if dissipated_min_J >= -floor:
        return "passive"
    if dissipated_min_J >= -max(tol.tol_J(flow_J), floor):
        return "marginal"
    return "active"


def with_storage(
    raw: Figures,
    e: FloatArray,
    delta: FloatArray,
    series_start_J: float,
    series_end_J: float,
    form: str,
    initial_energy_J: float,
    t_s: FloatArray,
    tol: Tolerances,
) -> tuple[Figures, FloatArray]:
    """The figures of a block with a storage, and its D(n) (docs/robots.md).

    ``generated_max_*`` and ``active_intervals`` are those of ``E - (S - S0)``
    (the constant ``initial_energy_J`` moves no interval); ``verdict`` follows
    the minimum of D by :func:`storage_verdict`.
    """
    g = e - delta
    fig = figures(raw.name, raw.kind, g, raw.flow_J, t_s, tol)
    d = g + initial_energy_J if initial_energy_J else g
    i_min = int(np.argmin(d))
    # a sampled sum meets an exact S to about one sample's energy; a constant E0 alone needs no allowance
    steps = np.abs(np.diff(e, prepend=0.0))
    allowance = 2.0 * float(steps.max()) if steps.size and form != "initial_energy" else 0.0
    dmin = float(d[i_min])
    fig.verdict = storage_verdict(dmin, raw.flow_J, allowance, tol)
    fig.energy_final_J = raw.energy_final_J
    fig.energy_min_J = raw.energy_min_J
    fig.energy_min_time_s = raw.energy_min_time_s
    fig.ports = list(raw.ports)
    fig.storage = StorageFigures(
        form=form,
        initial_energy_J=initial_energy_J,
        storage_start_J=series_start_J,
        storage_end_J=series_end_J,
        dissipated_final_J=float(d[-1]),
        dissipated_min_J=dmin,
        dissipated_min_time_s=float(t_s[i_min]),
        raw_verdict=raw.verdict,
        allowance_J=allowance,
    )
    return fig, d


def _scan_step(
    x: float, i: int, e_min: float, i_min: int, run_max: float, run_i: int, best: float, b_start: int, b_end: int
) -> tuple[float, int, float, int, float, int, int]:
    """One sample ``x = E(i)`` of :func:`_scan`'s minimum and largest-fall recursion (numba-compilable, inlined).

    The state ``(e_min, i_min, run_max, run_i, best, b_start, b_end)``: the
    minimum so far and its index, the running maximum and its index, and the
    largest fall ``max(run_max, 0) - x`` so far with its start (-1: before the
    first sample, where E = 0) and end. Its body is the one :func:`_scan` had inline
    (branches, which a compiled loop predicts well: a new minimum, maximum or
    fall is rare), so both callers (:func:`_scan`,
    :func:`pocli.replay._figures_loop`) give the numbers they gave before.
    """
    if x < e_min:
        e_min = x
        i_min = i
    if x > run_max:
        run_max = x
        run_i = i
    peak = run_max if run_max > 0.0 else 0.0
    drop = peak - x
    if drop > best:
        best = drop
        b_end = i
        b_start = run_i if run_max >= 0.0 else -1
    return e_min, i_min, run_max, run_i, best, b_start, b_end


def _scan(e: FloatArray, out: FloatArray) -> None:
    """One pass over E: ``out = [i_min, e_min, generated, start, end, flow]`` (numba-compilable).

    The same numbers as ``argmin``, :func:`generated_max` and :func:`flow`
    (``flow`` summed in order rather than pairwise: equal to round-off).
    """
    n = e.shape[0]
    e_min = e[0]
    i_min = 0
    run_max = e[0]
    run_i = 0
    best = 0.0
    b_start = -1
    b_end = -1
    total = abs(e[0])
    prev = e[0]
    for i in range(n):
        x = e[i]
        if i > 0:
            total += abs(x - prev)
            prev = x
        e_min, i_min, run_max, run_i, best, b_start, b_end = _scan_step(
            x, i, e_min, i_min, run_max, run_i, best, b_start, b_end
        )
    out[0] = i_min
    out[1] = e_min
    out[2] = best
    out[3] = b_start
    out[4] = b_end
    out[5] = total


inline_into(_scan, _scan_step)


def scan(e: FloatArray, *, jit: bool = True) -> tuple[int, float, float, int, int, float]:
    """``(i_min, energy_min, generated_max, start, end, flow)`` of one observer.

    Long runs use one compiled pass (:func:`_scan`) when numba is installed;
    otherwise (and with ``jit=False``) numpy: ``argmin``, :func:`generated_max`
    and :func:`flow`.
    """
    if jit and _compiled_pays(e):
        fn = compiled(_scan)
        if fn is not _scan:
            out = np.empty(6)
            fn(e, out)
            return int(out[0]), float(out[1]), float(out[2]), int(out[3]), int(out[4]), float(out[5])
    i_min = int(np.argmin(e))
    gen, g0, g1 = generated_max(e)
    return i_min, float(e[i_min]), gen, g0, g1, flow(e)


def figures(name: str, kind: str, e: FloatArray, flow_J: float | None, t_s: FloatArray, tol: Tolerances) -> Figures:
    """All figures of one observer E(n) (DESIGN.md §2); ``flow_J=None``: that of ``e`` itself."""
    i_min, e_min, gen, g0, g1, e_flow = scan(e)
    flow_J = e_flow if flow_J is None else flow_J
    t_start = float(t_s[0])
    tol_J = tol.tol_J(flow_J)
    intervals = [
        Interval(float(t_s[a]) if a >= 0 else t_start, float(t_s[b]), float(g))
        for a, b, g in active_intervals(e, tol_J)
    ]
    return Figures(
        name=name,
        kind=kind,
        verdict=verdict(e_min, flow_J, tol),
        energy_final_J=float(e[-1]),
        energy_min_J=e_min,
        energy_min_time_s=float(t_s[i_min]),
        generated_max_J=gen,
        generated_max_start_s=float(t_s[g0]) if g0 >= 0 else t_start,
        generated_max_end_s=float(t_s[g1]) if g1 >= 0 else t_start,
        flow_J=flow_J,
        tol_J=tol_J,
        active_intervals=intervals,
    )


def argmax_abs(x: FloatArray) -> int:
    """``np.argmax(np.abs(x))`` of a non-empty array from its argmax and argmin (no ``abs`` copy).

    The largest magnitude is the maximum's or the minimum's, first found at
    their first index (the earlier one when both have it); a NaN, which both
    return first, is numpy's answer too.
    """
    i, j = int(np.argmax(x)), int(np.argmin(x))
    a, b = abs(float(x[i])), abs(float(x[j]))
    if math.isnan(a) or a == b:
        return min(i, j)
    return i if a > b else j


def flow(e: FloatArray) -> float:
    """``sum |p| dt`` of an observer, from its increments (E(0) = p(0) dt_0)."""
    if e.size == 0:
        return 0.0
    d = np.diff(e)
    np.abs(d, out=d)
    return float(abs(e[0]) + d.sum())


@dataclass
class Observation:
    """Energies of every port, block and implicit link on the network's clock.

    ``port_energy[key]``, ``block_energy[name]``, ``link_energy[name]`` are E(n)
    arrays, ``axis_energy[key]`` the ``(n, d)`` per-axis E(n) of a multi-axis port
    (a robot arm's joints: each joint's share, not a passivity test on its own);
    ``residual`` is eq. (10) minus eq. (12): the sum of block and link
    energies minus the energy through the open ports, which Tellegen's theorem
    makes zero when the bookkeeping is right.
    """

    clock: Clock
    ports: list[Figures]
    blocks: list[Figures]
    links: list[Figures]
    port_energy: dict[str, FloatArray]
    block_energy: dict[str, FloatArray]
    link_energy: dict[str, FloatArray]
    open_ports: list[str]
    residual: FloatArray
    residual_J: float
    residual_final_J: float
    residual_rel: float
    total_flow_J: float
    block_storage: dict[str, FloatArray] = field(default_factory=dict)
    """Block name -> ``S(n) - S(0)`` for a block with a storage (docs/robots.md)."""
    block_dissipated: dict[str, FloatArray] = field(default_factory=dict)
    """Block name -> ``D(n) = E(n) - (S(n) - S(0)) + E0`` for a block with a storage."""
    storage_notes: list[tuple[str, str, str, dict[str, object]]] = field(default_factory=list)
    """``(block, code, message, evidence)`` from computing the storages (findings)."""
    axis_energy: Mapping[str, FloatArray] = field(default_factory=dict)
    """Port key -> the ``(n, d)`` per-axis E(n) of a multi-axis port, formed when first read (then kept)."""
    window_energy: dict[str, FloatArray] = field(default_factory=dict)
    """Block or link name -> its windowed/resetting PO ``E_W(n)`` (``[audit] window_s``/``reset``)."""

    def energy_in_out(self, key: str) -> tuple[FloatArray, FloatArray]:
        """``E_in(n)`` and ``E_out(n)`` of the port ``key`` (:func:`energy_by_direction` of its PO)."""
        return energy_by_direction(self.port_energy[key])


def axis_energy(bp: BoundPort, clock: Clock, i: int, out: FloatArray | None = None) -> FloatArray:
    """Axis ``i``'s share of a port's PO, ``E_i(n) = sign * sum_{k<=n} f_i(k) v_i(k) dt_k`` (in ``out`` if given).

    The same floats as column ``i`` of :func:`energy` of the port's per-axis
    power (each product, sign and running sum is taken element by element in
    the same order).
    """
    out = np.multiply(bp.force[:, i], bp.velocity[:, i], out=out)
    if bp.port.sign != 1.0:
        out *= bp.port.sign
    return energy(out, clock, overwrite=True)


class _AxisEnergies(Mapping[str, FloatArray]):
    """``Observation.axis_energy``: each port's ``(n, d)`` per-axis E(n), computed when first read, then kept.

    The audit's figures need one axis at a time (:func:`axis_energy`), so the
    ``(n, d)`` array (86 MB for an hour at 1 kHz with 3 axes) is formed only
    for a reader that wants it (the HTML report): column-major, each axis's E
    contiguous, the same floats as :func:`axis_energy` of each axis.
    """

    def __init__(self) -> None:
        self._done: dict[str, FloatArray] = {}
        self._todo: dict[str, tuple[BoundPort, Clock]] = {}
        self._order: list[str] = []

    def keep(self, key: str, e: FloatArray) -> None:
        self._done[key] = e
        self._order.append(key)

    def defer(self, key: str, bp: BoundPort, clock: Clock) -> None:
        self._todo[key] = (bp, clock)
        self._order.append(key)

    def __getitem__(self, key: str) -> FloatArray:
        if key not in self._done:
            bp, clock = self._todo[key]  # KeyError for a key that is not a multi-axis port
            ea = np.empty(bp.force.shape, dtype=np.float64, order="F")
            for i in range(bp.dim):
                axis_energy(bp, clock, i, ea[:, i])
            self._done[key] = ea
            del self._todo[key]  # only once formed: a failure leaves the key to be formed again
        return self._done[key]

    def __contains__(self, key: object) -> bool:
        # Mapping's own would form the array to answer.
        return key in self._done or key in self._todo

    def __iter__(self) -> Iterator[str]:
        return iter(self._order)

    def __len__(self) -> int:
        return len(self._order)


def _deferred_axes(bp: BoundPort) -> bool:
    """Whether a port's axes are computed one at a time (:func:`axis_energy`): a multi-axis port of eq. (3)."""
    return bp.dim > 1 and not (bp.port.observer == "position" and bp.position is not None)


def _axis_name(bp: BoundPort, i: int) -> str:
    labels = bp.axes or tuple(str(k) for k in range(bp.dim))
    return f"{bp.port.key}[{labels[i]}]"


class _AxisWork:
    """The figures of the axes of ``ports``, each axis's E in a buffer of the thread that computes it.

    :meth:`run` takes axes until none is left; called on two threads
    (:func:`pocli._threads.pair`) the axes are shared out between them, and
    each axis's figures are what one call alone gives (nothing is summed
    across axes or threads). ``buffers`` are the threads' buffers, free once
    every axis is done.
    """

    def __init__(self, ports: list[BoundPort], clock: Clock, tol: Tolerances) -> None:
        self.jobs = [(bp, i) for bp in ports for i in range(bp.dim)]
        self.buffers: list[FloatArray] = []
        self._figs: list[Figures | None] = [None] * len(self.jobs)
        self._clock = clock
        self._tol = tol
        self._next = 0
        self._lock = threading.Lock()

    def _take(self) -> int | None:
        with self._lock:
            k = self._next
            self._next += 1
        return k if k < len(self.jobs) else None

    def run(self) -> None:
        buf: FloatArray | None = None
        t_s = self._clock.t_s
        while (k := self._take()) is not None:
            if buf is None:
                buf = np.empty_like(t_s)
                self.buffers.append(buf)
            bp, i = self.jobs[k]
            e = axis_energy(bp, self._clock, i, buf)
            self._figs[k] = figures(_axis_name(bp, i), "axis", e, None, t_s, self._tol)

    def figures_of(self, bp: BoundPort) -> list[Figures]:
        """The figures of ``bp``'s axes, in axis order (once :meth:`run` has returned on every thread)."""
        return [f for (b, _), f in zip(self.jobs, self._figs, strict=True) if b is bp and f is not None]


def _same_signals(a: BoundPort, b: BoundPort) -> bool:
    return a.port.force == b.port.force and a.port.velocity == b.port.velocity


def observe(bound: BoundNetwork, tol: Tolerances | None = None) -> Observation:
    """Run the passivity observer over every port and block of ``bound``.

    A port's PO is eq. (3) or, with ``observer = "position"``, the
    position-based PO (:func:`position_energy`); ``[audit] observer = "both"``
    adds both POs' figures side by side (``Figures.observers``). Block energy is
    eq. (4): the sum of its ports' energies with their signs.
    A connection whose two ends are computed from different signals is an
    implicit two-port *link* block with ``E_link = -(E_a + E_b)``: the energy the
    connection itself absorbed (positive) or created (negative: sample-and-hold,
    delay, quantization). The Tellegen residual (eqs. 10-12) is computed
    literally, as ``sum(blocks) + sum(links) - sum(open ports)``. A block or link
    with a window (``[audit] window_s``/``reset``) gets its windowed PO's figures.
    """
    tol = tol or Tolerances()
    clock = Clock.from_bound(bound)
    t_s = clock.t_s
    both = bound.network.observer == "both"
    port_e: dict[str, FloatArray] = {}
    axis_e = _AxisEnergies()
    flows: dict[str, float] = {}
    sets: dict[str, dict[str, FloatArray]] = {"velocity": {}, "position": {}}
    with_position: set[str] = set()
    # A multi-axis port's axes (but those of a position PO): one at a time, on a second thread for a long run.
    axis_work = _AxisWork([bp for bp in bound.ports if _deferred_axes(bp)], clock, tol)

    def one_port(bp: BoundPort) -> Figures:
        key = bp.port.key
        f = bp.force[:, 0] if bp.dim == 1 else bp.force
        v = bp.velocity[:, 0] if bp.dim == 1 else bp.velocity
        e = energy(port_power(f, v, bp.port.sign), clock, overwrite=True)
        e_pos = ea_pos = None
        if bp.position is not None and (both or bp.port.observer == "position"):
            x = bp.position[:, 0] if bp.dim == 1 else bp.position
            ea_pos = position_energy(f, x, clock, bp.port.sign)
            e_pos = ea_pos if bp.dim == 1 else ea_pos.sum(axis=1)
            with_position.add(key)
        sets["velocity"][key] = e
        sets["position"][key] = e if e_pos is None else e_pos
        primary = e_pos if bp.port.observer == "position" and e_pos is not None else e
        port_e[key] = primary
        fig = figures(key, "port", primary, None, t_s, tol)
        fig.observer = bp.port.observer
        # E_in + E_out is the flow sum |p| dt and E_in - E_out the PO: both final values at no extra pass
        fig.energy_in_J = 0.5 * (fig.flow_J + fig.energy_final_J)
        fig.energy_out_J = 0.5 * (fig.flow_J - fig.energy_final_J)
        if both and e_pos is not None:
            fig.observers = {
                "velocity": replace(figures(key, "port", e, None, t_s, tol), observer="velocity"),
                "position": replace(figures(key, "port", e_pos, None, t_s, tol), observer="position"),
            }
        flows[key] = fig.flow_J
        if _deferred_axes(bp):
            axis_e.defer(key, bp, clock)  # the (n, d) array is formed when Observation.axis_energy is read
        elif bp.dim > 1 and ea_pos is not None:
            axis_e.keep(key, ea_pos)
            fig.axes = [
                figures(_axis_name(bp, i), "axis", np.ascontiguousarray(ea_pos[:, i]), None, t_s, tol)
                for i in range(bp.dim)
            ]
        return fig

    def ports_then_axes() -> list[Figures]:
        figs = [one_port(bp) for bp in bound.ports]
        axis_work.run()  # what the other thread has not taken yet
        return figs

    _, port_figs = pair(t_s.shape[0] if axis_work.jobs else 0, axis_work.run, ports_then_axes)
    for bp, fig in zip(bound.ports, port_figs, strict=True):
        if _deferred_axes(bp):
            fig.axes = axis_work.figures_of(bp)
    scratch = axis_work.buffers[0] if axis_work.buffers else None  # free now: the residual's memory

    def both_sets(name: str, kind: str, keys: list[str]) -> dict[str, Figures]:
        """The figures of the sum over ``keys`` with each PO (``[audit] observer = "both"``)."""
        if not both or not with_position.intersection(keys):
            return {}
        out = {}
        for which, energies in sets.items():
            total = energies[keys[0]].copy()
            for k in keys[1:]:
                total += energies[k]
            out[which] = figures(name, kind, -total if kind == "link" else total, None, t_s, tol)
        return out

    window_e: dict[str, FloatArray] = {}

    def window_figures(name: str, e: FloatArray, keys: list[str], window: Window | None, flow_J: float) -> None:
        if window is None:
            return
        force_sq = None
        if window.reset == "free_motion":
            force_sq = np.zeros_like(t_s)
            for k in keys:
                fk = bound.port(k).force
                force_sq += np.einsum("ij,ij->i", fk, fk)
        refs = window_refs(clock, window, force_sq)
        ew = windowed(e, refs)
        window_e[name] = ew
        i = int(np.argmin(ew))
        rows = np.arange(refs.size)
        at = refs == rows
        resets = int(np.count_nonzero(at[1:] & ~at[:-1]) + (1 if at.size and at[0] else 0))
        win_figs[name] = WindowFigures(window, float(ew[i]), float(t_s[i]), verdict(float(ew[i]), flow_J, tol), resets)

    win_figs: dict[str, WindowFigures] = {}
    block_e: dict[str, FloatArray] = {}
    block_figs: list[Figures] = []
    stored: dict[str, FloatArray] = {}
    dissipated: dict[str, FloatArray] = {}
    notes: list[tuple[str, str, str, dict[str, object]]] = []
    for block in bound.network.blocks:
        keys = [p.key for p in block.ports]
        if len(keys) == 1:  # the block's observer is its port's: reuse the figures
            e = port_e[keys[0]]
            port_fig = next(f for f in port_figs if f.name == keys[0])
            fig = replace(
                port_fig,
                name=block.name,
                kind=block.kind,
                axes=[],
                observer=None,
                observers={},
                energy_in_J=None,
                energy_out_J=None,
            )
        else:
            e = port_e[keys[0]].copy()
            for k in keys[1:]:
                e += port_e[k]
            fig = figures(block.name, block.kind, e, None, t_s, tol)
        block_e[block.name] = e
        fig.ports = keys
        if len(keys) == 1:  # its port's two POs, renamed
            observers = {
                which: replace(f, name=block.name, kind=block.kind, observer=None)
                for which, f in port_fig.observers.items()
            }
        else:
            observers = both_sets(block.name, block.kind, keys)
        if block.storage is not None:
            from pocli.storage import block_storage

            series = block_storage(bound, block)
            fig, d = with_storage(
                fig,
                e,
                series.delta,
                series.start_J,
                series.end_J,
                block.storage.form,
                block.storage.initial_energy_J,
                t_s,
                tol,
            )
            stored[block.name] = series.delta
            dissipated[block.name] = d
            notes.extend((block.name, code, msg, ev) for code, msg, ev in series.notes)
        fig.observers = observers
        window_figures(block.name, e, keys, block.window or bound.network.window, fig.flow_J)
        fig.window = win_figs.get(block.name)
        block_figs.append(fig)

    link_e: dict[str, FloatArray] = {}
    link_figs: list[Figures] = []
    connected: set[str] = set()
    for c in bound.network.connections:
        connected.update((c.a, c.b))
        a, b = bound.port(c.a), bound.port(c.b)
        if _same_signals(a, b):
            continue
        e = -(port_e[c.a] + port_e[c.b])
        link_e[c.name] = e
        fig = figures(c.name, "link", e, None, t_s, tol)
        fig.ports = [c.a, c.b]
        fig.observers = both_sets(c.name, "link", [c.a, c.b])
        window_figures(c.name, e, [c.a, c.b], bound.network.window, fig.flow_J)
        fig.window = win_figs.get(c.name)
        link_figs.append(fig)

    open_ports = [bp.port.key for bp in bound.ports if bp.port.key not in connected]
    terms = [*block_e.values(), *link_e.values()]
    # 0 + E as E + 0.0 (IEEE addition commutes; -0.0 becomes 0.0 either way): no pass writing zeros first.
    if not terms:
        total = np.zeros_like(t_s)
    elif scratch is not None and scratch.shape == terms[0].shape:
        total = np.add(terms[0], 0.0, out=scratch)  # the axes' buffer, no longer needed: no fresh memory
    else:
        total = np.add(terms[0], 0.0)
    for e in terms[1:]:
        total += e
    for key in open_ports:
        total -= port_e[key]
    i_res = argmax_abs(total) if total.size else 0
    residual_J = float(abs(total[i_res])) if total.size else 0.0
    total_flow = float(sum(flows.values()))
    return Observation(
        clock=clock,
        ports=port_figs,
        blocks=block_figs,
        links=link_figs,
        port_energy=port_e,
        block_energy=block_e,
        link_energy=link_e,
        open_ports=open_ports,
        residual=total,
        residual_J=residual_J,
        residual_final_J=float(total[-1]) if total.size else 0.0,
        residual_rel=residual_J / total_flow if total_flow > 0 else 0.0,
        total_flow_J=total_flow,
        block_storage=stored,
        block_dissipated=dissipated,
        storage_notes=notes,
        axis_energy=axis_e,
        window_energy=window_e,
    )
