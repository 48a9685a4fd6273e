"""Passivity controller (PC) kernels: series, parallel and hybrid (DESIGN.md §3).

A PC is an adaptive damper placed at the open-ended port of a block or
sub-network that, at each sample, dissipates the energy the passivity observer
(PO) says the network generated (Hannaford & Ryu, "Time-Domain Passivity
Control of Haptic Interfaces", IEEE T-RA 18(1), 2002; equation numbers below
are the paper's). Method notes, including where the printed paper is wrong:
``docs/controller.md``.

A variant is a :class:`PCVariant`; it is run either one sample at a time
(:meth:`PCVariant.initial_state`, :meth:`PCVariant.step`, for a closed-loop
simulator) or over whole arrays (:func:`run`, for the offline replay). Both go
through the same kernel helpers, so they agree sample for sample (bit for bit:
with one axis and float inputs, ``step`` runs the helpers on Python floats, a
few microseconds a call). The batch kernel is
compiled with numba when it is installed (``engine="auto"``); otherwise, or with
``engine="python"``, the same source runs as plain Python.

Sign convention (paper, Sec. II): ``f2 · v > 0`` means power flows into the
observed network. Energies are in joules with the per-sample step ``dt_n``.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from functools import cached_property
from typing import Any, Literal, TypeVar

import numpy as np
import numpy.typing as npt

from pocli._jit import use_compiled
from pocli._values import finite_number
from pocli.errors import UsageError

__all__ = [
    "CAUSALITIES",
    "Engine",
    "PCOutput",
    "PCState",
    "PCTrace",
    "PCVariant",
    "kernel_is_compiled",
    "run",
]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
Int8Array = npt.NDArray[np.int8]
Engine = Literal["auto", "numba", "python"]

CAUSALITIES = ("series", "parallel", "hybrid")
_LIMIT_MODES = ("norm", "per_axis")
_AXES = ("total", "per_axis")
_RESETS = ("none", "free_motion")
_OBSERVERS = ("velocity", "position")

# Mode codes in PCTrace.mode.
MODE_IDLE = 0
MODE_SERIES = 1
MODE_PARALLEL = 2

# Field order of the spec string and of to_dict(); name is handled apart.
_FLOAT_FIELDS = (
    "beta",
    "f_max",
    "alpha_max",
    "v_min",
    "v_max",
    "g_max",
    "f_min",
    "z_ref",
    "f_free",
    "t_free",
    "window_s",
)
_CHOICE_FIELDS = {
    "causality": CAUSALITIES,
    "f_max_mode": _LIMIT_MODES,
    "axes": _AXES,
    "reset": _RESETS,
    "observer": _OBSERVERS,
}
_OPTIONAL = frozenset({"f_max", "alpha_max", "v_max", "g_max", "z_ref", "f_free", "t_free", "window_s"})
_NON_NEGATIVE = frozenset({"beta", "v_min", "f_min", "t_free"})  # the others, when set, must be > 0


def _fmt(x: float) -> str:
    """Shortest exact text for a float in a spec string (35.0 -> "35")."""
    if x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return repr(x)


@dataclass(frozen=True)
class PCVariant:
    """Settings of one passivity controller variant.

    Parameters
    ----------
    causality
        ``"series"`` (impedance causality, velocity in, force out: a damper in
        series, eqs. 14, 16), ``"parallel"`` (admittance causality, force in,
        velocity out: a damper in parallel, eqs. 15, 20) or ``"hybrid"``
        (Sec. VII: at each sample the better-conditioned of the two, see
        ``z_ref``).
    beta
        Dissipation the load at the port is trusted to provide, in N·s/m (or
        N·m·s/rad), the threshold of eq. (24): the PC keeps the controlled
        energy above ``-beta * sum |v|^2 dt`` (series) or
        ``-(1/beta) * sum |f|^2 dt`` (parallel). 0 = no threshold.
    f_max
        Limit on the series PC force ``|fpc|`` (N); None = no limit.
    f_max_mode
        ``"norm"``: limit the vector norm of ``fpc`` (and of ``vpc`` for
        ``v_max``); ``"per_axis"``: limit each component.
    alpha_max
        Upper bound on the series damping ``alpha`` (N·s/m); None = none.
    v_min
        Velocity deadband of the series PC (m/s): it does not act while
        ``|v| <= v_min``.
    v_max
        Limit on the parallel PC velocity ``|vpc| = |f2| / alpha`` (m/s), the
        dual of ``f_max``; None = none.
    g_max
        Upper bound on the parallel conductance ``1/alpha`` (m/(N·s)), the dual
        of ``alpha_max``; None = none.
    f_min
        Force deadband of the parallel PC (N): it does not act while
        ``|f2| <= f_min``.
    z_ref
        Hybrid only: the impedance (N·s/m) at which it switches. The series
        element is used when ``z_ref * |v| >= |f2|``, else the parallel one.
        Defaults to ``beta`` when ``beta > 0``.
    axes
        ``"total"``: one PO on the total power ``f2 · v`` and a vector damper
        ``fpc = alpha * v``; ``"per_axis"``: one PO and PC per axis.
    reset
        ``"none"`` or ``"free_motion"`` (Sec. VI): the PO and the threshold sum
        restart from 0 at every sample where ``|f2|`` has stayed below
        ``f_free`` (N) for at least ``t_free`` (s).
    f_free, t_free
        Free-motion detector of ``reset="free_motion"``.
    window_s
        PO over the last ``window_s`` seconds only (None = the whole run).
    observer
        ``"velocity"``: the PO sums ``f2(n)·v(n) dt_n`` (eq. 3); ``"position"``:
        it sums ``f2(n-1)·(x(n) - x(n-1))``, the work of the held force
        (Ryu, Kim & Hannaford 2004), given the port position ``x`` to
        :func:`run`. The PC's own energy is its ``d(n)`` either way. Batch
        runs only (:func:`run` over a whole recorded run: ``pocli replay``),
        not :meth:`step`.
    name
        Label in reports; defaults to the canonical spec string.

    Raises
    ------
    UsageError
        If a value is out of range or an option does not apply to the
        causality; the message names the option and the fix.
    """

    causality: str = "series"
    beta: float = 0.0
    f_max: float | None = None
    f_max_mode: str = "norm"
    alpha_max: float | None = None
    v_min: float = 0.0
    v_max: float | None = None
    g_max: float | None = None
    f_min: float = 0.0
    z_ref: float | None = None
    axes: str = "total"
    reset: str = "none"
    f_free: float | None = None
    t_free: float | None = None
    window_s: float | None = None
    observer: str = "velocity"
    name: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        self._validate()
        if not self.name:
            object.__setattr__(self, "name", self.to_spec())

    # ----------------------------------------------------------- validation
    def _label(self) -> str:
        return self.name or self.to_spec()

    def _fail(self, what: str) -> UsageError:
        return UsageError(f"variant {self._label()!r}: {what}")

    def _fail_hint(self, key: str) -> Callable[[str], UsageError]:
        """:meth:`_fail`, with the way to say "no limit" for an optional setting."""
        hint = " (leave it out for no limit)" if key in _OPTIONAL else ""
        return lambda what: self._fail(what + hint)

    def _validate(self) -> None:
        for key, choices in _CHOICE_FIELDS.items():
            value = getattr(self, key)
            if value not in choices:
                raise self._fail(f"{key} must be one of {', '.join(choices)}, not {value!r}")
        for key in _FLOAT_FIELDS:
            value = getattr(self, key)
            if value is None:
                if key not in _OPTIONAL:
                    raise self._fail(f"{key} must be a number")
                continue
            finite_number(
                value,
                key,
                self._fail_hint(key),
                minimum=0.0 if key in _NON_NEGATIVE else None,
                positive=key not in _NON_NEGATIVE,
            )
        if not isinstance(self.name, str):
            raise self._fail("name must be a string")
        if self.causality == "series":
            self._reject_parallel_options()
        if self.causality == "parallel":
            self._reject_series_options()
        if self.causality != "hybrid" and self.z_ref is not None:
            raise self._fail("z_ref applies to the hybrid PC only; remove it or use hybrid")
        if self.causality == "hybrid" and self.z_ref is None and self.beta <= 0:
            raise self._fail(
                "hybrid needs z_ref (the impedance in N*s/m where it switches from "
                "series to parallel) or beta > 0 to default it"
            )
        if self.reset == "free_motion":
            if self.f_free is None or self.t_free is None:
                raise self._fail("reset=free_motion needs f_free (N) and t_free (s)")
        elif self.f_free is not None or self.t_free is not None:
            raise self._fail("f_free and t_free apply to reset=free_motion only; set it or remove them")

    def _reject_parallel_options(self) -> None:
        for key, dual in (("v_max", "f_max"), ("g_max", "alpha_max")):
            if getattr(self, key) is not None:
                raise self._fail(f"{key} limits the parallel PC; use {dual} for a series PC")
        if self.f_min:
            raise self._fail("f_min is the parallel PC deadband; use v_min for a series PC")

    def _reject_series_options(self) -> None:
        for key, dual in (("f_max", "v_max"), ("alpha_max", "g_max")):
            if getattr(self, key) is not None:
                raise self._fail(f"{key} limits the series PC; use {dual} for a parallel PC")
        if self.v_min:
            raise self._fail("v_min is the series PC deadband; use f_min for a parallel PC")

    # -------------------------------------------------------- serialisation
    def to_spec(self) -> str:
        """The CLI form, ``"series:beta=35,f_max=20"``, listing non-defaults."""
        default = _DEFAULTS
        items: list[str] = []
        for f in fields(self):
            if f.name in ("causality", "name"):
                continue
            value = getattr(self, f.name)
            if value == getattr(default, f.name):
                continue
            items.append(f"{f.name}={_fmt(float(value)) if isinstance(value, int | float) else value}")
        return str(self.causality) + (":" + ",".join(items) if items else "")

    def to_dict(self) -> dict[str, Any]:
        """A TOML ``[[variant]]`` table: every set field, None left out."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if value is not None:
                out[f.name] = value
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> PCVariant:
        """Read a TOML ``[[variant]]`` table (keys are the field names).

        Raises
        ------
        UsageError
            On an unknown key or a bad value.
        """
        known = {f.name for f in fields(cls)}
        label = d.get("name") or d.get("causality") or "variant"
        unknown = sorted(set(d) - known)
        if unknown:
            raise UsageError(
                f"variant {label!r}: unknown key {unknown[0]!r}; known keys are {', '.join(sorted(known))}"
            )
        kwargs: dict[str, Any] = {}
        for key, value in d.items():
            if key in _FLOAT_FIELDS and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            kwargs[key] = value
        return cls(**kwargs)

    @classmethod
    def from_spec(cls, spec: str) -> PCVariant:
        """Parse the CLI form ``CAUSALITY[:key=value,...]``.

        Example: ``"series:beta=35,f_max=20"``, ``"hybrid:z_ref=50,v_max=0.05"``,
        ``"series:reset=free_motion,f_free=0.5,t_free=0.2,name=reset"``. The name
        defaults to the spec string as written.

        Raises
        ------
        UsageError
            On a malformed item, an unknown key or a bad value.
        """
        text = spec.strip()
        head, _, rest = text.partition(":")
        causality = head.strip()
        if causality not in CAUSALITIES:
            raise UsageError(
                f"variant {text!r}: it must start with one of {', '.join(CAUSALITIES)}, as in 'series:beta=35,f_max=20'"
            )
        kwargs: dict[str, Any] = {"causality": causality, "name": text}
        known = {f.name for f in fields(cls)} - {"causality"}
        given: set[str] = set()
        for item in filter(None, (s.strip() for s in rest.split(","))):
            key, eq, raw = (s.strip() for s in item.partition("="))
            if not eq or not key or not raw:
                raise UsageError(f"variant {text!r}: {item!r} must have the form key=value")
            if key not in known:
                raise UsageError(f"variant {text!r}: unknown key {key!r}; known keys are {', '.join(sorted(known))}")
            if key in given:
                raise UsageError(f"variant {text!r}: {key} is given twice; give each key once")
            given.add(key)
            if key in _FLOAT_FIELDS:
                if raw.lower() == "none":
                    kwargs[key] = None
                    continue
                try:
                    kwargs[key] = float(raw)
                except ValueError:
                    raise UsageError(f"variant {text!r}: {key} must be a number, not {raw!r}") from None
            else:
                kwargs[key] = raw
        return cls(**kwargs)

    # --------------------------------------------------------------- running
    @property
    def _m_axes(self) -> bool:
        return self.axes == "per_axis"

    def initial_state(self, dim: int = 1) -> PCState:
        """State before the first sample (PO and threshold sum at 0).

        Parameters
        ----------
        dim
            Number of axes of the port (1 for a scalar port).
        """
        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
            raise UsageError(f"variant {self.name!r}: dim must be a positive integer, not {dim!r}")
        m = dim if self._m_axes else 1
        return PCState(
            dim=dim,
            control_J=np.zeros(m),
            credit_J=np.zeros(m),
            quiet_s=0.0,
            time_s=0.0,
            hist_t=np.zeros(0),
            hist_c=np.zeros((0, m)),
            hist_q=np.zeros((0, m)),
            ref=-1,
        )

    def step(
        self,
        state: PCState,
        f2: float | npt.ArrayLike,
        v: float | npt.ArrayLike,
        dt: float,
        *,
        x: float | npt.ArrayLike | None = None,
    ) -> tuple[PCState, PCOutput]:
        """Advance the PC by one sample.

        Parameters
        ----------
        state
            From :meth:`initial_state` or the previous :meth:`step`.
        f2
            Force at the port from the network side (series: the VE output
            ``f2(n)``; parallel: the input force ``f1(n) = f2(n)``), float or
            length-``dim`` array.
        v
            Velocity at the port (series: the input ``v1(n) = v2(n)``;
            parallel: the VE output ``v2(n)``), like ``f2``.
        dt
            Step ``dt_n`` in seconds (> 0).
        x
            Port position like ``v``, needed by ``observer="position"``
            (ignored otherwise): this sample's PO increment is the work of the
            previous sample's force over ``x - x_prev``, both kept in the
            state (0 at the first sample), as in :func:`run` with ``x``.

        Returns
        -------
        state, out
            The new state (the old one is not modified) and this sample's
            outputs. With float inputs the outputs are floats.
        """
        if self.observer != "velocity":
            if x is None:
                raise self._fail("observer=position needs the port position: step(state, f2, v, dt, x=...)")
            xs = np.asarray(x, dtype=np.float64).reshape(1, -1)
            f2p = np.asarray(f2, dtype=np.float64).reshape(1, -1)
            vp = np.asarray(v, dtype=np.float64).reshape(1, -1)
            trace = run(self, f2p, vp, np.array([float(dt)]), state=state, engine="python", x=xs)
            return trace.final_state, trace.sample(0, scalar=np.ndim(f2) == 0 and np.ndim(v) == 0)
        if state.dim == 1 and self.window_s is None and isinstance(f2, _SCALARS) and isinstance(v, _SCALARS):
            return self._step_scalar(state, float(f2), float(v), float(dt))
        scalar = np.ndim(f2) == 0 and np.ndim(v) == 0
        f2a = np.asarray(f2, dtype=np.float64).reshape(1, -1)
        va = np.asarray(v, dtype=np.float64).reshape(1, -1)
        if f2a.shape[1] != state.dim or va.shape[1] != state.dim:
            raise UsageError(
                f"variant {self.name!r}: f2 and v must have {state.dim} component(s) like the "
                f"state, got {f2a.shape[1]} and {va.shape[1]}"
            )
        trace = run(self, f2a, va, np.array([float(dt)]), state=state, engine="python")
        return trace.final_state, trace.sample(0, scalar=scalar)

    @cached_property
    def _scalar_params(self) -> tuple[Any, ...]:
        """The kernel's parameters (:func:`_params`) as Python numbers, for :meth:`_step_scalar`."""
        ipar, fpar = _params(self)
        f = [float(x) for x in fpar]
        beta = f[0]
        lims = (f[3] * f[3], f[6] * f[6], f[2], f[5], f[1], f[4])
        inv_beta = 1.0 / beta if beta > 0.0 else 0.0
        has_lim = f[1] < math.inf or f[4] < math.inf
        # One axis: the per-axis loop takes |v| as the limit's magnitude, like f_max_mode=per_axis.
        lim_axis = bool(ipar[1] or ipar[2])
        return (int(ipar[0]), beta, inv_beta, f[7] * f[7], lim_axis, has_lim, lims, bool(ipar[3]), f[8], f[9])

    def _step_scalar(self, state: PCState, f2: float, v: float, h: float) -> tuple[PCState, PCOutput]:
        """:meth:`step` for one axis, float inputs and no window: the kernel's operations on Python floats.

        It calls the kernel's helpers in the kernel's order, so it gives the
        batch kernel's numbers bit for bit (a test checks it), in a few
        microseconds instead of a run over one sample.
        """
        if not (math.isfinite(f2) and math.isfinite(v)):
            raise UsageError("f2 and v must be finite; clean the recording (NaN or inf found)")
        if not (h > 0.0 and math.isfinite(h)):
            raise UsageError("dt must be > 0 and finite at every sample; check the clock")
        caus, beta, inv_beta, z2, lim_axis, has_lim, lims, reset, f_free, t_free = self._scalar_params
        c = float(state.control_J[0])
        q = float(state.credit_J[0])
        quiet = state.quiet_s
        vsq = v * v
        fsq = f2 * f2
        reset_now = False
        if reset:
            quiet, reset_now = _free_motion(fsq, h, quiet, f_free, t_free)
        use_series, qi = _split(caus, vsq, fsq, h, beta, inv_beta, z2)
        cp = c + f2 * v * h
        qn = q + qi
        e, eth = (0.0, 0.0) if reset_now else (cp, -qn)
        dd, gain, flag = _damper(e, eth, use_series, vsq, fsq, abs(v), abs(f2), h, lim_axis, has_lim, lims)
        c, q = (0.0, 0.0) if reset_now else (cp + dd, qn)
        new_state = _built(
            PCState,
            {
                "dim": 1,
                "control_J": np.array([c]),
                "credit_J": np.array([q]),
                "quiet_s": quiet,
                "time_s": state.time_s + h,
                "hist_t": state.hist_t,
                "hist_c": state.hist_c,
                "hist_q": state.hist_q,
                "ref": -1,
                "prev_f": None,
                "prev_x": None,
            },
        )
        # The outputs as PCTrace forms them from the kernel's buffer.
        mode = flag & 3
        saturated = flag >= 4
        alpha = gain if mode == MODE_SERIES else 0.0
        conductance = gain if mode == MODE_PARALLEL else 0.0
        threshold = eth if beta > 0.0 else 0.0
        fpc = 0.0
        vpc = 0.0
        if caus != 1:
            fpc = alpha * v
            if lims[4] < math.inf:
                fpc = min(max(fpc, -lims[4]), lims[4])
        if caus != 0:
            vpc = conductance * f2
            if lims[5] < math.inf:
                vpc = min(max(vpc, -lims[5]), lims[5])
        short = (threshold - e) - dd
        carried = short if (saturated or mode == MODE_IDLE) and short > 0.0 else 0.0
        out = _built(
            PCOutput,
            {
                "fpc": fpc,
                "vpc": vpc,
                "f_out": f2 if caus == 1 else f2 + fpc,
                "v_out": v if caus == 0 else v + vpc,
                "alpha": alpha,
                "conductance": conductance,
                "energy_J": e,
                "threshold_J": threshold,
                "carried_J": carried,
                "dissipated_J": dd,
                "saturated": saturated,
                "mode": mode,
            },
        )
        return new_state, out


def _threshold_of(variant: PCVariant, f2: FloatArray, v: FloatArray, dt: FloatArray, credit0: float) -> FloatArray:
    """``Eth(n)`` of one PO without window or reset, from the inputs (eq. 24): ``-(credit0 + sum_{k<=n} q(k))``.

    ``q(k)`` is :func:`_split`'s increment with the kernel's operations and
    in its order (``|v|^2`` summed over the axes from the first, ``beta |v|^2
    dt``, ``|f2|^2 / beta dt``, the hybrid's smaller one as Python's ``min``
    picks it) and ``np.cumsum`` adds them one after the other from ``credit0``
    as the kernel does: the kernel's numbers bit for bit.
    """
    n = dt.shape[0]
    beta = float(variant.beta)
    inv_beta = 1.0 / beta if beta > 0.0 else 0.0

    def sq(x: FloatArray) -> FloatArray:
        x2 = x if x.ndim == 2 else x[:, None]
        out: FloatArray = x2[:, 0] * x2[:, 0]
        for j in range(1, x2.shape[1]):
            out += x2[:, j] * x2[:, j]
        return out

    if variant.causality == "series":
        q = beta * sq(v)
    elif variant.causality == "parallel":
        q = inv_beta * sq(f2)
    else:
        a = beta * sq(v)
        b = inv_beta * sq(f2)
        q = np.where(b < a, b, a)  # min(a, b)
    q *= dt
    if n:
        q[0] = credit0 + q[0]
    np.cumsum(q, out=q)
    np.negative(q, out=q)
    return q


_SCALARS = (float, int, np.floating, np.integer)
_T = TypeVar("_T")


def _built(cls: type[_T], values: dict[str, Any]) -> _T:
    """An instance of a frozen dataclass from all its fields, without the generated ``__init__``.

    The same object as ``cls(**values)``, in a third of the time (the
    generated ``__init__`` of a frozen dataclass sets each field through
    ``object.__setattr__``); for :meth:`PCVariant.step`, called once a tick.
    """
    obj = object.__new__(cls)
    object.__setattr__(obj, "__dict__", values)
    return obj


_DEFAULTS = PCVariant(name="-")


@dataclass(frozen=True)
class PCState:
    """What the PC carries from one sample to the next (treat as opaque).

    ``control_J`` is the energy into the controlled port since the start or the
    last reset, ``sum (f1·v1) dt`` (one entry per PO), ``credit_J`` the
    threshold sum of eq. (24) (>= 0; the threshold is its negative),
    ``quiet_s`` the time ``|f2|`` has been under ``f_free``, ``time_s`` the
    time of the last sample, and ``hist_*`` the cumulative values inside the
    window (``window_s``) with ``ref`` the row the window starts after
    (-1: the start of the run). For ``observer="position"``, ``prev_f`` and
    ``prev_x`` are the force and position of the last sample (None before the
    first), which the next sample's held-force work ``f(n-1)·(x(n) - x(n-1))``
    needs.
    """

    dim: int
    control_J: FloatArray
    credit_J: FloatArray
    quiet_s: float
    time_s: float
    hist_t: FloatArray
    hist_c: FloatArray
    hist_q: FloatArray
    ref: int
    prev_f: FloatArray | None = None
    prev_x: FloatArray | None = None


@dataclass(frozen=True)
class PCOutput:
    """Outputs of one :meth:`PCVariant.step`; fields as in :class:`PCTrace`."""

    fpc: Any
    vpc: Any
    f_out: Any
    v_out: Any
    alpha: Any
    conductance: Any
    energy_J: Any
    threshold_J: Any
    carried_J: Any
    dissipated_J: Any
    saturated: Any
    mode: Any


@dataclass(frozen=True)
class PCTrace:
    """A PC variant run over arrays (open-loop: the motion is as recorded).

    Port quantities (``fpc``, ``vpc``, ``f_out``, ``v_out``) have the shape of
    the input, ``(n,)`` or ``(n, d)``. PO quantities have shape ``(n,)`` for
    ``axes="total"`` or a 1-D input and ``(n, d)`` for ``axes="per_axis"``.
    The PO quantities are strided views into one buffer; the port quantities,
    ``alpha``/``conductance`` (from ``gain``) and ``mode``/``saturated`` (from
    ``flags``) are formed when first read, and so is ``threshold_J`` of one
    PO without window or reset (``threshold_column`` None: the kernel does
    not write it; it is formed from ``f2``, ``v``, ``dt`` and
    ``credit_start_J``, the threshold sum before the first sample).

    Attributes
    ----------
    fpc
        Series PC force ``f1 - f2 = alpha * v`` (eq. 14), 0 where idle.
    vpc
        Parallel PC velocity ``v1 - v2 = f2 / alpha`` (eqs. 15, 20), 0 where idle.
    f_out, v_out
        The controlled port ``f1``, ``v1`` (one of them equals the input).
    alpha
        Series damping (N·s/m), >= 0.
    conductance
        Parallel conductance ``1/alpha`` (m/(N·s)), >= 0.
    gain
        ``alpha`` where ``mode == 1``, ``conductance`` where ``mode == 2``.
    energy_J
        The PO ``E(n)`` as the PC sees it before acting at sample n: the energy
        into the controlled port up to n-1 (so including the PC's own
        dissipation, eq. 17) plus ``f2(n)·v(n) dt_n``; over the window if set.
    threshold_J
        ``Eth(n)`` of eq. (24), <= 0 (0 without a threshold).
    carried_J
        Energy still to be dissipated after sample n, ``max(Eth - E - d, 0)``,
        left by a limit or a deadband; it stays in the PO and is dissipated
        later (Sec. III).
    dissipated_po_J
        Energy the PC absorbed at sample n, ``d(n) = (f1·v1 - f2·v) dt_n``
        >= 0 (equal to ``alpha |v|^2 dt_n`` to rounding), per PO.
    dissipated_J
        The same summed over the POs, shape ``(n,)``.
    saturated
        True where ``alpha_max``, ``f_max``, ``g_max`` or ``v_max`` clamped.
    mode
        0 idle, 1 the series element acted, 2 the parallel element acted.
    flags
        The kernel's per-PO code, ``mode + 4`` where saturated (int8); ``mode``
        and ``saturated`` are formed from it when first read.
    final_state
        State after the last sample, to continue with :meth:`PCVariant.step`
        or another :func:`run`.
    threshold_column
        The kernel's ``Eth`` column, or None where ``threshold_J`` is formed
        from ``f2``, ``v``, ``dt`` (the run's steps) and ``credit_start_J``
        (the threshold sum of the state the run started from) when read.

    The trace holds read-only views of the inputs ``f2``, ``v`` and ``dt``
    (no copies of the run's arrays): the port quantities and ``threshold_J``
    are formed from them when first read, so the caller must not change
    those arrays in place until it has read what it needs.
    """

    variant: PCVariant
    gain: FloatArray
    energy_J: FloatArray
    threshold_column: FloatArray | None = field(repr=False)
    dissipated_po_J: FloatArray
    flags: Int8Array = field(repr=False)
    final_state: PCState
    f2: FloatArray = field(repr=False)
    v: FloatArray = field(repr=False)
    dt: FloatArray | None = field(default=None, repr=False)
    credit_start_J: float = 0.0

    def __len__(self) -> int:
        return int(self.gain.shape[0])

    @cached_property
    def threshold_J(self) -> FloatArray:
        # The kernel's column, or (one PO without window or reset: the threshold sum is then a running sum of the
        # inputs, which the kernel does not write) that sum formed here with the kernel's operations.
        if self.threshold_column is not None:
            return self.threshold_column
        if self.dt is None:
            raise UsageError("a PCTrace without threshold_column needs dt (the run's steps) to form threshold_J")
        return _threshold_of(self.variant, self.f2, self.v, self.dt, self.credit_start_J)

    @cached_property
    def mode(self) -> Int8Array:
        out: Int8Array = self.flags & 3
        return out

    @cached_property
    def saturated(self) -> BoolArray:
        out: BoolArray = self.flags >= 4
        return out

    @cached_property
    def carried_J(self) -> FloatArray:
        # The kernel's (Eth - E) - d, where a limit or deadband held the PC back.
        short = (self.threshold_J - self.energy_J) - self.dissipated_po_J
        held = self.saturated | (self.mode == MODE_IDLE)
        out: FloatArray = np.where(held & (short > 0.0), short, 0.0)
        return out

    @property
    def carried_final_J(self) -> float:
        """``carried_J`` after the last sample, summed over the POs (0.0 for an empty run).

        The same number as ``carried_J[-1]`` (its sum over the axes per axis),
        computed from the last sample alone rather than over the whole run.
        """
        if len(self) == 0:
            return 0.0
        last = slice(-1, None)
        # the threshold after the last sample is the final state's: no need to form the whole array
        thr = self.threshold_J[last] if self.threshold_column is not None else -self.final_state.credit_J
        short = (thr - self.energy_J[last]) - self.dissipated_po_J[last]
        flags = self.flags[last]
        held = (flags >= 4) | ((flags & 3) == MODE_IDLE)
        out: FloatArray = np.where(held & (short > 0.0), short, 0.0)
        return float(out[0] if out.ndim == 1 else out.sum(axis=1)[0])

    @cached_property
    def alpha(self) -> FloatArray:
        out: FloatArray = np.where(self.mode == MODE_SERIES, self.gain, 0.0)
        return out

    @cached_property
    def conductance(self) -> FloatArray:
        out: FloatArray = np.where(self.mode == MODE_PARALLEL, self.gain, 0.0)
        return out

    def _port(self, name: str, code: int, x: FloatArray, limit: float | None) -> FloatArray:
        """``gain * x`` of the element ``code`` (``alpha`` or ``conductance``, by ``name``), clamped to ``limit``."""
        out: FloatArray
        if name not in self.__dict__ and self.gain.ndim == x.ndim:
            # alpha (or conductance) not read yet: formed in the output array itself, then times x in place
            out = np.where(self.mode == code, self.gain, 0.0)
            np.multiply(out, x, out=out)
        else:
            gain = getattr(self, name)
            out = (gain if (gain.ndim == x.ndim) else gain[:, None]) * x
        if limit is not None:
            # Rounding can put alpha * v one ulp past f_max. (In place: no second array of n.)
            np.maximum(out, -limit, out=out)
            np.minimum(out, limit, out=out)
        return out

    @cached_property
    def fpc(self) -> FloatArray:
        if self.variant.causality == "parallel":
            return np.zeros(self.v.shape)
        return self._port("alpha", MODE_SERIES, self.v, self.variant.f_max)

    @cached_property
    def vpc(self) -> FloatArray:
        if self.variant.causality == "series":
            return np.zeros(self.v.shape)
        return self._port("conductance", MODE_PARALLEL, self.f2, self.variant.v_max)

    @cached_property
    def f_out(self) -> FloatArray:
        if self.variant.causality == "parallel":
            return self.f2
        out: FloatArray = self.f2 + self.fpc
        return out

    @cached_property
    def v_out(self) -> FloatArray:
        if self.variant.causality == "series":
            return self.v
        out: FloatArray = self.v + self.vpc
        return out

    @cached_property
    def dissipated_J(self) -> FloatArray:
        d = self.dissipated_po_J
        out: FloatArray = d if d.ndim == 1 else d.sum(axis=1)
        return out

    @property
    def controlled_energy_J(self) -> FloatArray:
        """``E(n) + d(n)``: energy into the controlled port after sample n (eq. 19), per PO."""
        out: FloatArray = self.energy_J + self.dissipated_po_J
        return out

    def sample(self, n: int, *, scalar: bool = False) -> PCOutput:
        """Outputs of sample ``n``; with ``scalar`` as Python numbers."""

        def pick(a: npt.NDArray[Any]) -> Any:
            x = a[n]
            if scalar:
                return x.reshape(-1)[0].item()
            return x.copy() if isinstance(x, np.ndarray) else x.item()

        return PCOutput(
            fpc=pick(self.fpc),
            vpc=pick(self.vpc),
            f_out=pick(self.f_out),
            v_out=pick(self.v_out),
            alpha=pick(self.alpha),
            conductance=pick(self.conductance),
            energy_J=pick(self.energy_J),
            threshold_J=pick(self.threshold_J),
            carried_J=pick(self.carried_J),
            dissipated_J=pick(self.dissipated_J),
            saturated=pick(self.saturated),
            mode=pick(self.mode),
        )


# --------------------------------------------------------------------- kernel
# The kernel and its helpers are plain Python over arrays and floats. With
# numba installed the helpers are registered with
# ``numba.extending.register_jitable(inline="always")`` and the kernel compiled
# (the helpers inlined into it, so the loops run as fast as one hand-written
# function); without numba, or with engine="python", the same source runs as
# plain Python, the reference. PCVariant.step calls the same helpers on Python
# floats, so it agrees with the kernel bit for bit. The kernel has a lean loop
# for one PO without window or reset (the common case: the window and reset
# code, even when skipped, slows the loop down), a full loop for one PO, and a
# loop for one PO per axis.

_TINY = 1.0e-290  # |v|^2 dt (or |f2|^2 dt) at or below it counts as the deadband


def _pick(cond: bool, a: float, b: float) -> float:
    """``a if cond else b`` on floats, compiled as one ``select`` instruction (:func:`_register_pick`).

    numba compiles a conditional expression as a branch, and LLVM merges the
    hybrid's several choices on one condition (series or parallel element)
    into one branch, which the CPU mispredicts wherever the element switches
    (about every third sample on a noisy port): the select has no branch.
    """
    return a if cond else b


def _register_pick() -> None:
    """Compile :func:`_pick` as LLVM's ``select`` (an intrinsic), so that it never becomes a branch."""
    from numba import types
    from numba.extending import intrinsic, overload

    @intrinsic
    def select(typingctx: Any, cond: Any, a: Any, b: Any) -> Any:
        sig = types.float64(types.boolean, types.float64, types.float64)

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.select(args[0], args[1], args[2])

        return sig, codegen

    @overload(_pick, inline="always")
    def impl(cond: Any, a: Any, b: Any) -> Any:
        def pick(cond: Any, a: Any, b: Any) -> float:
            return select(bool(cond), float(a), float(b))  # type: ignore[call-arg]  # typed by numba: (cond, a, b)

        return pick


def _reduce(f2: FloatArray, v: FloatArray, k: int, d: int) -> tuple[float, float, float, float, float]:
    """Sample k of a ``(n, d)`` port: ``f2·v``, ``|v|^2``, ``|f2|^2``, ``max|v_j|``, ``max|f2_j|``."""
    if d == 1:
        # Same values as the loop below (0 + x == x), without the loop.
        fj = f2[k, 0]
        vj = v[k, 0]
        return fj * vj, vj * vj, fj * fj, abs(vj), abs(fj)
    p = 0.0
    vsq = 0.0
    fsq = 0.0
    vabs = 0.0
    fabs = 0.0
    for j in range(d):
        fj = f2[k, j]
        vj = v[k, j]
        p += fj * vj
        vsq += vj * vj
        fsq += fj * fj
        vabs = max(vabs, abs(vj))
        fabs = max(fabs, abs(fj))
    return p, vsq, fsq, vabs, fabs


def _split(caus: int, vsq: float, fsq: float, h: float, beta: float, inv_beta: float, z2: float) -> tuple[bool, float]:
    """Which element acts (True: series) and the threshold increment of eq. (24)."""
    use_series = (caus == 0) | ((caus == 2) & (z2 * vsq >= fsq))
    if caus == 0:
        qi = beta * vsq * h
    elif caus == 1:
        qi = inv_beta * fsq * h
    else:
        qi = min(beta * vsq, inv_beta * fsq) * h
    return use_series, qi


def _damper(
    e: float,
    eth: float,
    use_series: bool,
    vsq: float,
    fsq: float,
    vabs: float,
    fabs: float,
    h: float,
    lim_axis: bool,
    has_lim: bool,
    lims: tuple[float, float, float, float, float, float],
) -> tuple[float, float, int]:
    """One damper step: the energy ``d`` it absorbs, its gain and the flag (mode + 4 if saturated).

    ``e`` and ``eth`` are the PO and threshold before it acts; ``lims`` is
    ``(v_min^2, f_min^2, alpha_max, g_max, f_max, v_max)``.
    """
    v_min2, f_min2, a_max, g_max, f_max, v_max = lims
    # First what depends only on this sample's v and f2 ...
    mag2 = _pick(use_series, vsq, fsq)
    dead2 = _pick(use_series, v_min2, f_min2)
    den = mag2 * h
    cap = _pick(use_series, a_max, g_max)
    if has_lim:
        mag = _pick(use_series, vabs, fabs) if lim_axis else math.sqrt(mag2)
        lim = _pick(use_series, f_max, v_max)
        cap = min(cap, lim / (mag if mag > 0.0 else 1.0))
    # Outside the deadband, and a damper that cannot overflow.
    live = (mag2 > dead2) & (den > _TINY)
    capden = cap * den if live else 0.0
    cap_live = cap if live else 0.0
    den_live = den if live else 1.0
    # ... then the recursion, free of data-dependent branches (min and max
    # compile to minsd/maxsd): mispredicted branches cost more than the
    # arithmetic, and the chain c -> deficit -> dd -> c is kept short.
    deficit = eth - e
    dd = max(min(deficit, capden), 0.0)
    gain = max(min(deficit / den_live, cap_live), 0.0)
    acts = (deficit > 0.0) & live
    clamped = acts & (deficit > capden)
    md = int(acts) * (MODE_PARALLEL - int(use_series))  # 0, 1 series or 2 parallel
    return dd, gain, md + 4 * int(clamped)


def _lean_step(
    c: float,
    q: float,
    p: float,
    vsq: float,
    fsq: float,
    vabs: float,
    fabs: float,
    h: float,
    pars: tuple[bool, float, float, float, tuple[float, float, float, float, float, float]],
    caus: int,
    has_lim: bool,
) -> tuple[float, float, float, float, int]:
    """One sample of one PO without window or reset: ``(E, Eth sum, d, gain, flag)`` from ``C(n-1)``, its sum."""
    lim_axis, beta, inv_beta, z2, lims = pars
    use_series, qi = _split(caus, vsq, fsq, h, beta, inv_beta, z2)
    cp = c + p * h
    qn = q + qi
    dd, gain, flag = _damper(cp, -qn, use_series, vsq, fsq, vabs, fabs, h, lim_axis, has_lim, lims)
    return cp, qn, dd, gain, flag


def _free_motion(fsq: float, h: float, quiet: float, f_free: float, t_free: float) -> tuple[float, bool]:
    """Free-motion detector on the whole force vector (Sec. VI): the quiet time and whether to reset."""
    if math.sqrt(fsq) < f_free:
        quiet += h
    else:
        quiet = 0.0
    return quiet, quiet >= t_free


def _window_start(hist_t: FloatArray, ref: int, row: int, time: float, window: float) -> int:
    """The row the window of ``window`` seconds ending at ``time`` starts after."""
    while ref + 1 < row and hist_t[ref + 1] <= time - window:
        ref += 1
    return ref


def _lean_loop(
    f2: FloatArray,
    v: FloatArray,
    dt: FloatArray,
    buf: FloatArray,
    flags: Int8Array,
    cols: tuple[Any, Any, Any, Any],
    pars: tuple[bool, float, float, float, tuple[float, float, float, float, float, float]],
    caus: int,
    has_lim: bool,
    c: float,
    q: float,
    time: float,
    hmin: float,
) -> tuple[float, float, float, float]:
    """The kernel's loop for one PO without window or reset (the common case).

    Returns (C, Eth sum, time, smallest dt).
    """
    ce, ct, cd, cg = cols
    d = f2.shape[1]
    for k in range(f2.shape[0]):
        h = dt[k]
        time += h
        hmin = min(hmin, h)
        p, vsq, fsq, vabs, fabs = _reduce(f2, v, k, d)
        cp, qn, dd, gain, flag = _lean_step(c, q, p, vsq, fsq, vabs, fabs, h, pars, caus, has_lim)
        buf[k, ct] = -qn  # ct == ce when there is no threshold column
        buf[k, ce] = cp
        buf[k, cd] = dd
        buf[k, cg] = gain
        flags[k, 0] = flag
        c = cp + dd
        q = qn
    return c, q, time, hmin


_HELPERS = (_reduce, _split, _damper, _lean_step, _free_motion, _window_start, _lean_loop)


def _pc_kernel(
    f2: FloatArray,
    v: FloatArray,
    dt: FloatArray,
    ipar: npt.NDArray[np.int64],
    fpar: FloatArray,
    control: FloatArray,
    credit: FloatArray,
    scal: FloatArray,
    hist_t: FloatArray,
    hist_c: FloatArray,
    hist_q: FloatArray,
    h0: int,
    ref0: int,
    buf: FloatArray,
    flags: Int8Array,
    work: FloatArray,
) -> int:
    """The PC recursion over n samples; numba-compilable, plain Python too.

    Per PO and sample, series form (eqs. 14, 16, 17, 24 with per-sample dt)::

        E(n)    = C(n-1) + f2(n)·v(n) dt_n        C(n) = sum_{k<=n} f1·v1 dt
        Eth(n)  = -beta sum_{k<=n} |v(k)|^2 dt_k
        D       = Eth(n) - E(n)                   deficit
        cap     = min(alpha_max, f_max / |v|)
        d(n)    = min(D, cap |v|^2 dt_n)  if D > 0 and |v| > v_min, else 0
        alpha   = D / (|v|^2 dt_n), or cap where clamped
        C(n)    = E(n) + d(n)

    The parallel form is the dual (eqs. 15, 20, 24): ``g = 1/alpha`` in place
    of alpha, ``|f2|^2`` in place of ``|v|^2``, ``g_max``, ``v_max``, ``f_min``
    and ``Eth = -(1/beta) sum |f2|^2 dt``. Hybrid uses the series element where
    ``z_ref^2 |v|^2 >= |f2|^2`` and the parallel one elsewhere, with the
    threshold increment ``min(beta |v|^2, |f2|^2 / beta) dt``.

    Per PO, the kernel writes E, Eth (unless ``ipar[6] == ipar[5]``), d and
    the gain (alpha or g) into one row of ``buf`` at the columns ``ipar[5:9]``, and the
    mode plus 4 if saturated into ``flags``: one write stream instead of
    many, which is what keeps the loop fast. The port outputs (``alpha v``
    etc.) and the carried energy are formed from these by :class:`PCTrace`.
    Mutates ``control``, ``credit`` and ``scal`` (quiet time, time) into the
    final state, writes the smallest ``dt_n`` into ``scal[2]`` (for the check
    of the inputs after the kernel) and returns the final window reference row.
    With ``ipar[9] != 0`` (``observer="position"``) the PO's increment
    ``f2(n)·v(n) dt_n`` is ``work[n]`` instead (one column per PO); such a run
    takes the full loops, not the lean one.
    """
    n = f2.shape[0]
    d = f2.shape[1]
    m = control.shape[0]
    caus = ipar[0]
    per_axis = ipar[1] != 0
    lim_axis = ipar[2] != 0
    do_reset_mode = ipar[3] != 0
    use_work = ipar[9] != 0
    windowed = ipar[4] != 0
    # Columns of buf (the threshold's is the energy's when there is none:
    # it is written first and overwritten). Unsigned, so that indexing needs
    # no negative-index wraparound; the per-axis loop adds an int64 axis.
    cei = ipar[5]
    cti = ipar[6]
    cdi = ipar[7]
    cgi = ipar[8]
    ce = np.uint64(cei)
    ct = np.uint64(cti)
    cd = np.uint64(cdi)
    cg = np.uint64(cgi)
    beta = fpar[0]
    f_max = fpar[1]
    v_max = fpar[4]
    lims = (fpar[3] * fpar[3], fpar[6] * fpar[6], fpar[2], fpar[5], f_max, v_max)
    z2 = fpar[7] * fpar[7]
    f_free = fpar[8]
    t_free = fpar[9]
    window = fpar[10]
    inv_beta = 1.0 / beta if beta > 0.0 else 0.0
    inf = math.inf
    has_lim = f_max < inf or v_max < inf
    # One axis: the norm of f2 or v is its absolute value (sqrt(x*x) == |x|
    # unless x*x overflows), so the limit needs no square root.
    lim_axis = lim_axis or d == 1
    quiet = scal[0]
    time = scal[1]
    hmin = inf  # the smallest dt, for run's check after the kernel
    ref = ref0

    if not per_axis and not windowed and not do_reset_mode and not use_work:
        # Each causality, with and without a limit, gets a loop of its own
        # (numba inlines _lean_loop with the constants): the selects between
        # the series and the parallel element, and the limit, are compiled
        # only where they apply.
        cols = (ce, ct, cd, cg)
        pars = (lim_axis, beta, inv_beta, z2, lims)
        c = control[0]
        q = credit[0]
        if caus == 0 and has_lim:
            c, q, time, hmin = _lean_loop(f2, v, dt, buf, flags, cols, pars, 0, True, c, q, time, hmin)
        elif caus == 0:
            c, q, time, hmin = _lean_loop(f2, v, dt, buf, flags, cols, pars, 0, False, c, q, time, hmin)
        elif caus == 1 and has_lim:
            c, q, time, hmin = _lean_loop(f2, v, dt, buf, flags, cols, pars, 1, True, c, q, time, hmin)
        elif caus == 1:
            c, q, time, hmin = _lean_loop(f2, v, dt, buf, flags, cols, pars, 1, False, c, q, time, hmin)
        elif has_lim:
            c, q, time, hmin = _lean_loop(f2, v, dt, buf, flags, cols, pars, 2, True, c, q, time, hmin)
        else:
            c, q, time, hmin = _lean_loop(f2, v, dt, buf, flags, cols, pars, 2, False, c, q, time, hmin)
        control[0] = c
        credit[0] = q
        scal[1] = time
        scal[2] = hmin
        return ref

    if not per_axis:
        # One PO on the total power, with window and/or reset.
        c = control[0]
        q = credit[0]
        for k in range(n):
            h = dt[k]
            time += h
            hmin = min(hmin, h)
            p, vsq, fsq, vabs, fabs = _reduce(f2, v, k, d)
            reset_now = False
            if do_reset_mode:
                quiet, reset_now = _free_motion(fsq, h, quiet, f_free, t_free)
            row = h0 + k
            if windowed and not reset_now:
                ref = _window_start(hist_t, ref, row, time, window)
            use_series, qi = _split(caus, vsq, fsq, h, beta, inv_beta, z2)
            cp = c + (work[k, 0] if use_work else p * h)
            qn = q + qi
            if windowed and ref >= 0:
                e = cp - hist_c[ref, 0]
                eth = -(qn - hist_q[ref, 0])
            else:
                e = cp
                eth = -qn
            if reset_now:
                e = 0.0
                eth = 0.0
            dd, gain, flag = _damper(e, eth, use_series, vsq, fsq, vabs, fabs, h, lim_axis, has_lim, lims)
            buf[k, ct] = eth  # ct == ce when there is no threshold column
            buf[k, ce] = e
            buf[k, cd] = dd
            buf[k, cg] = gain
            flags[k, 0] = flag
            if reset_now:
                c = 0.0
                q = 0.0
            else:
                c = cp + dd
                q = qn
            if windowed:
                hist_t[row] = time
                hist_c[row, 0] = c
                hist_q[row, 0] = q
                if reset_now:
                    ref = row
        control[0] = c
        credit[0] = q
        scal[0] = quiet
        scal[1] = time
        scal[2] = hmin
        return ref

    # One PO and PC per axis (m == d).
    for k in range(n):
        h = dt[k]
        time += h
        hmin = min(hmin, h)
        reset_now = False
        if do_reset_mode:
            fn = 0.0
            for j in range(d):
                fn += f2[k, j] * f2[k, j]
            quiet, reset_now = _free_motion(fn, h, quiet, f_free, t_free)
        row = h0 + k
        if windowed and not reset_now:
            ref = _window_start(hist_t, ref, row, time, window)
        # Pass 1: each axis on its own.
        for i in range(m):
            fi = f2[k, i]
            vi = v[k, i]
            vsq = vi * vi
            fsq = fi * fi
            use_series, qi = _split(caus, vsq, fsq, h, beta, inv_beta, z2)
            cp = control[i] + (work[k, i] if use_work else fi * vi * h)
            qn = credit[i] + qi
            if windowed and ref >= 0:
                e = cp - hist_c[ref, i]
                eth = -(qn - hist_q[ref, i])
            else:
                e = cp
                eth = -qn
            if reset_now:
                e = 0.0
                eth = 0.0
            dd, gain, flag = _damper(e, eth, use_series, vsq, fsq, abs(vi), abs(fi), h, True, has_lim, lims)
            buf[k, cti + i] = eth
            buf[k, cei + i] = e
            buf[k, cdi + i] = dd
            buf[k, cgi + i] = gain
            flags[k, i] = flag
            credit[i] = qn
        # Pass 2: a norm limit couples the axes: scale the whole vector (and
        # the energies the scaled axes dissipate) so that its norm fits.
        if m > 1 and not lim_axis and has_lim:
            for md_limited in (MODE_SERIES, MODE_PARALLEL):
                lim = f_max if md_limited == MODE_SERIES else v_max
                if lim < inf:
                    nrm = 0.0
                    for i in range(m):
                        if (flags[k, i] & 3) == md_limited:
                            x = buf[k, cgi + i] * (v[k, i] if md_limited == MODE_SERIES else f2[k, i])
                            nrm += x * x
                    nrm = math.sqrt(nrm)
                    if nrm > lim:
                        s = lim / nrm
                        for i in range(m):
                            if (flags[k, i] & 3) == md_limited:
                                y = v[k, i] if md_limited == MODE_SERIES else f2[k, i]
                                buf[k, cgi + i] = buf[k, cgi + i] * s
                                buf[k, cdi + i] = buf[k, cgi + i] * (y * y * h)
                                flags[k, i] = flags[k, i] | 4
        # Pass 3: the state (C(n-1) + p recomputed with the same operations).
        for i in range(m):
            if reset_now:
                control[i] = 0.0
                credit[i] = 0.0
            else:
                control[i] = (control[i] + (work[k, i] if use_work else f2[k, i] * v[k, i] * h)) + buf[k, cdi + i]
            if windowed:
                hist_c[row, i] = control[i]
                hist_q[row, i] = credit[i]
        if windowed:
            hist_t[row] = time
            if reset_now:
                ref = row
    scal[0] = quiet
    scal[1] = time
    scal[2] = hmin
    return ref


_COMPILED: list[Callable[..., int]] = []


def _compiled_kernel() -> Callable[..., int] | None:
    """The numba-compiled kernel (compiled or loaded from cache once), or None.

    None when numba is not installed or ``POCLI_NO_JIT`` is set (as for
    :func:`pocli._jit.compiled`).
    """
    if os.environ.get("POCLI_NO_JIT"):
        return None
    if _COMPILED:
        return _COMPILED[0]
    try:
        import numba  # noqa: F401
    except ImportError:
        return None
    from numba.extending import register_jitable

    from pocli._jit import njit_cached

    # The kernel calls the helpers by their global names: registered, numba
    # compiles each call as the helper's body inlined (numba IR inlining).
    _register_pick()
    for helper in _HELPERS:
        register_jitable(inline="always")(helper)
    # error_model="numpy": every division is guarded, so skip numba's checks.
    fn: Callable[..., int] = njit_cached(_pc_kernel, error_model="numpy")
    _COMPILED.append(fn)
    return fn


def kernel_is_compiled() -> bool:
    """True if numba is installed, so ``run(engine="auto")`` is compiled."""
    return _compiled_kernel() is not None


def _params(variant: PCVariant) -> tuple[npt.NDArray[np.int64], FloatArray]:
    inf = math.inf

    def lim(x: float | None) -> float:
        return inf if x is None else float(x)

    ipar = np.array(
        [
            CAUSALITIES.index(variant.causality),
            int(variant.axes == "per_axis"),
            int(variant.f_max_mode == "per_axis"),
            int(variant.reset == "free_motion"),
            int(variant.window_s is not None),
        ],
        dtype=np.int64,
    )
    z_ref = variant.z_ref if variant.z_ref is not None else variant.beta
    fpar = np.array(
        [
            variant.beta,
            lim(variant.f_max),
            lim(variant.alpha_max),
            variant.v_min,
            lim(variant.v_max),
            lim(variant.g_max),
            variant.f_min,
            z_ref,
            lim(variant.f_free),
            lim(variant.t_free),
            lim(variant.window_s),
        ],
        dtype=np.float64,
    )
    return ipar, fpar


_HUGE_PAGE = 2 << 20  # bytes of an x86-64 transparent huge page


def _huge_empty(shape: tuple[int, int], dtype: type[np.generic]) -> npt.NDArray[Any]:
    """``np.empty(shape, dtype)``, starting at a 2 MiB boundary when it is large.

    numpy asks Linux to back an allocation of 4 MiB or more with transparent
    huge pages (``madvise(MADV_HUGEPAGE)``, which is what THP's ``madvise``
    mode waits for), but only from its first 2 MiB boundary on: the head
    before it is faulted in 4 KiB pages, about 500 page faults per array. An
    array that starts at the boundary is faulted in 2 MiB pages only (one
    fault per 2 MiB; the unused head is never touched, so it costs address
    space, not memory).
    """
    dt = np.dtype(dtype)
    nbytes = shape[0] * shape[1] * dt.itemsize
    if nbytes < 2 * _HUGE_PAGE:
        return np.empty(shape, dt)
    raw = np.empty(nbytes + _HUGE_PAGE, np.uint8)
    start = -raw.ctypes.data % _HUGE_PAGE
    return raw[start : start + nbytes].view(dt).reshape(shape)


def _as_port_array(name: str, x: npt.ArrayLike) -> FloatArray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim not in (1, 2):
        raise UsageError(f"{name} must have shape (n,) or (n, d), got {a.shape}")
    return a


def _check_inputs(f2: FloatArray, v: FloatArray, dt: FloatArray) -> None:
    """Raise UsageError unless f2, v and dt are finite and dt > 0 (``run(check=True)``)."""
    # A finite sum proves every term finite (a NaN or inf would propagate);
    # only an overflowing or non-finite sum needs the element-wise test.
    for x in (f2, v):
        if not (math.isfinite(float(x.sum())) or np.isfinite(x).all()):
            raise UsageError("f2 and v must be finite; clean the recording (NaN or inf found)")
    if dt.size and not (dt.min() > 0 and (math.isfinite(float(dt.sum())) or np.isfinite(dt).all())):
        raise UsageError("dt must be > 0 and finite at every sample; check the clock")


def _held_work(
    variant: PCVariant, f2: FloatArray, x: npt.ArrayLike | None, dt: FloatArray, m: int, state: PCState | None
) -> tuple[FloatArray, FloatArray | None]:
    """The position-based PO's increments ``f2(n-1)·(x(n) - x(n-1))``, ``(n, m)``, and the positions ``(n, d)``.

    Empty increments (and no positions) for ``observer="velocity"``. The first
    sample's increment uses the force and position of the sample before it,
    kept in ``state`` (0 at the start of a run).
    """
    n, d = f2.shape
    if variant.observer == "velocity":
        return np.empty((0, m)), None
    if x is None:
        raise UsageError(f"variant {variant.name!r}: observer=position needs the port position: run(..., x=...)")
    if state is not None and state.prev_x is None and state.time_s > 0.0:
        raise UsageError(
            f"variant {variant.name!r}: observer=position needs the force of the sample before the first, and "
            "this state has none (it comes from a run without x); run it over the whole recording"
        )
    xa = np.asarray(x, dtype=np.float64).reshape(n, -1) if np.size(x) == n * d else None
    if xa is None or xa.shape[1] != d:
        raise UsageError(f"x must have the shape of v, ({n},) or ({n}, {d}), got {np.shape(x)}")
    inc = np.zeros((n, d))
    inc[1:] = f2[:-1] * np.diff(xa, axis=0)
    if n and state is not None and state.prev_x is not None and state.prev_f is not None:
        inc[0] = state.prev_f * (xa[0] - state.prev_x)
    inc[dt <= 0.0] = 0.0  # a zero step is no step (a split time gap)
    if not np.isfinite(inc).all():
        raise UsageError("x must be finite; clean the recording (NaN or inf found)")
    return np.ascontiguousarray(inc if m == d else inc.sum(axis=1, keepdims=True)), xa


def run(
    variant: PCVariant,
    f2: npt.ArrayLike,
    v: npt.ArrayLike,
    dt: npt.ArrayLike,
    *,
    state: PCState | None = None,
    engine: Engine = "auto",
    check: bool = True,
    x: npt.ArrayLike | None = None,
) -> PCTrace:
    """Run a PC variant over arrays (the batch kernel of DESIGN.md §3).

    Parameters
    ----------
    variant
        The PC settings.
    f2, v
        Port force and velocity, shape ``(n,)`` or ``(n, d)``, with the sign
        convention ``f2·v > 0`` = power into the network (see
        :meth:`PCVariant.step` for which is input and which output).
    dt
        Per-sample step ``dt_n`` in seconds, shape ``(n,)``, all > 0.
    state
        Continue from this state (default: :meth:`PCVariant.initial_state`).
    engine
        ``"numba"``: the compiled kernel (numba must be installed);
        ``"python"``: the same kernel as plain Python (slow; the reference);
        ``"auto"``: numba if installed and the run has at least
        ``pocli._jit.JIT_MIN_SAMPLES["pc"]`` samples, else plain Python.
    check
        Check that the inputs are finite and ``dt > 0`` (one extra pass).
    x
        Port position like ``v``: needed by ``observer="position"`` (the PO
        then sums ``f2(n-1)·(x(n) - x(n-1))``, 0 at the first sample and at a
        step ``dt_n <= 0``), ignored otherwise. Continued from a ``state``,
        the first sample's increment uses the state's last force and
        position (so a run split in pieces gives the whole run's numbers).

    Returns
    -------
    PCTrace

    Raises
    ------
    UsageError
        On mismatched shapes, non-finite values, ``dt <= 0`` or a missing numba.
    """
    fa = _as_port_array("f2", f2)
    va = _as_port_array("v", v)
    dta = np.ascontiguousarray(dt, dtype=np.float64)
    if fa.shape != va.shape:
        raise UsageError(f"f2 and v must have the same shape, got {fa.shape} and {va.shape}")
    n = fa.shape[0]
    if dta.shape != (n,):
        raise UsageError(f"dt must have shape ({n},) like f2 and v, got {dta.shape}")
    one_d = fa.ndim == 1
    f2d = np.ascontiguousarray(fa.reshape(n, 1) if one_d else fa)
    v2d = np.ascontiguousarray(va.reshape(n, 1) if one_d else va)
    d = f2d.shape[1]
    given = state
    if state is None:
        state = variant.initial_state(d)
    elif state.dim != d:
        raise UsageError(f"variant {variant.name!r}: the state is for {state.dim} axes but f2 has {d}")
    m = state.control_J.shape[0]
    work, xa = _held_work(variant, f2d, x, dta, m, given)
    if engine == "python":
        kernel: Callable[..., int] = _pc_kernel
    elif engine in ("auto", "numba"):
        # "auto": a short run is faster as plain Python than importing numba and loading the kernel.
        compiled = _compiled_kernel() if engine == "numba" or use_compiled(n, "pc") else None
        if compiled is None and engine == "numba":
            raise UsageError("engine 'numba' needs the numba package (pip install numba) and POCLI_NO_JIT unset")
        kernel = compiled if compiled is not None else _pc_kernel
    else:
        raise UsageError(f"engine must be auto, numba or python, not {engine!r}")
    # Compiled and without a reset, the check comes after the kernel, for
    # free: a NaN or inf stays in the final energy (and in the final time),
    # so finite ones prove the inputs finite, and the kernel returns the
    # smallest dt; only otherwise (or after an overflow) are the inputs
    # tested. (The kernel takes a dt <= 0 as a step without PC action, so
    # running it first is safe; the Python kernel would warn on a NaN, so
    # its inputs are checked first.)
    post_check = check and variant.reset == "none" and kernel is not _pc_kernel
    if check and n and not post_check:
        _check_inputs(fa, va, dta)

    ipar, fpar = _params(variant)
    windowed = variant.window_s is not None
    h0 = state.hist_t.shape[0]
    hn = h0 + n if windowed else 0
    hist_t = np.empty(hn)
    hist_c = np.empty((hn, m))
    hist_q = np.empty((hn, m))
    if windowed and h0:
        hist_t[:h0] = state.hist_t
        hist_c[:h0] = state.hist_c
        hist_q[:h0] = state.hist_q
    # Column layout of the one output buffer (see _pc_kernel); no threshold
    # column when it is identically 0, nor for one PO without window or
    # reset (the kernel's lean loop), whose threshold PCTrace forms from the
    # inputs when it is read: 80 MB less to write per 10 M samples.
    lean = variant.axes == "total" and not windowed and variant.reset == "none" and work.size == 0
    has_thr = variant.beta > 0 and not lean
    names = ("energy", "thr", "diss", "gain")
    cols: dict[str, int] = {}
    width = 0
    for key in names:
        if key == "thr" and not has_thr:
            cols[key] = cols["energy"]
            continue
        cols[key] = width
        width += m
    ipar = np.concatenate(
        [ipar, np.array([cols[key] for key in names], dtype=np.int64), np.array([int(work.size > 0)], dtype=np.int64)]
    )
    buf = _huge_empty((n, width), np.float64)
    flags = _huge_empty((n, m), np.int8)
    control = state.control_J.copy()
    credit = state.credit_J.copy()
    scal = np.array([state.quiet_s, state.time_s, math.inf])
    args = (f2d, v2d, dta, ipar, fpar, control, credit, scal, hist_t, hist_c, hist_q, h0, state.ref, buf, flags, work)
    if kernel is not _pc_kernel:
        # A call with new argument types compiles (or loads the cache). numba's
        # IR inlining of the helpers trips a pedantic internal check that warns
        # and changes nothing (NumbaIRAssumptionWarning); keep it out of the
        # user's output.
        from numba.core.errors import NumbaIRAssumptionWarning

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NumbaIRAssumptionWarning)
            ref = kernel(*args)
    else:
        ref = kernel(*args)
    clean = math.isfinite(float(control.sum())) and math.isfinite(float(scal[1])) and scal[2] > 0.0
    if post_check and n and not clean:
        _check_inputs(fa, va, dta)
    if xa is not None and n:
        prev_f: FloatArray | None = f2d[-1].copy()
        prev_x: FloatArray | None = xa[-1].copy()
    else:
        prev_f, prev_x = state.prev_f, state.prev_x
    if windowed:
        start = max(ref, 0)
        new_state = PCState(
            d, control, credit, float(scal[0]), float(scal[1]),
            hist_t[start:].copy(), hist_c[start:].copy(), hist_q[start:].copy(),
            0 if ref >= 0 else -1, prev_f, prev_x,
        )  # fmt: skip
    else:
        new_state = PCState(
            d, control, credit, float(scal[0]), float(scal[1]),
            state.hist_t, state.hist_c, state.hist_q, -1, prev_f, prev_x,
        )  # fmt: skip

    squeeze = m == 1 and (one_d or variant.axes == "total")

    def po(key: str) -> FloatArray:
        c = cols[key]
        view: FloatArray = buf[:, c] if squeeze else buf[:, c : c + m]
        return view

    if has_thr:
        threshold: FloatArray | None = po("thr")
    elif variant.beta > 0:
        threshold = None  # PCTrace.threshold_J, from the inputs
    else:
        threshold = np.zeros(n if squeeze else (n, m))
    # Views, so that marking them read-only leaves the caller's arrays alone.
    f2_in = (f2d[:, 0] if one_d else f2d).view()
    v_in = (v2d[:, 0] if one_d else v2d).view()
    dt_in = dta.view()
    f2_in.flags.writeable = False
    v_in.flags.writeable = False
    dt_in.flags.writeable = False
    return PCTrace(
        variant=variant,
        gain=po("gain"),
        energy_J=po("energy"),
        threshold_column=threshold,
        dissipated_po_J=po("diss"),
        flags=flags[:, 0] if squeeze else flags,
        final_state=new_state,
        f2=f2_in,
        v=v_in,
        dt=dt_in,
        credit_start_J=float(state.credit_J[0]),
    )


# --------------------------------------------------------------- two-port PC (Fig. 4, Sec. II-C)


@dataclass
class TwoPortTrace:
    """A PC of one variant at each of the two ports of a two-port, on one two-port PO (:func:`run_two_port`).

    ``gain`` is the damping common to both PCs at each sample: ``alpha(n)``
    (N·s/m, series) or ``1/alpha(n)`` (m/(N·s), parallel). ``energy_J`` is the
    two-port PO before the PCs act at ``n`` (eq. 4 over both ports plus the
    PCs' energy up to ``n - 1``, the two-port form of step 3 and eq. 17);
    ``controlled_energy_J`` adds their energy at ``n`` (eqs. 18-19 summed over
    the ports). ``dissipated_J[:, i]`` is port ``i``'s PC energy per sample.
    """

    causality: str
    gain: FloatArray
    energy_J: FloatArray
    controlled_energy_J: FloatArray
    dissipated_J: FloatArray
    out: tuple[FloatArray, FloatArray]

    def pc_output(self, i: int) -> FloatArray:
        """Port ``i``'s PC output: its force ``alpha * v_i`` (series) or velocity ``f2_i / alpha`` (parallel)."""
        return self.out[i]


_TWO_PORT_DEFAULTS = PCVariant()


def check_two_port_variant(variant: PCVariant) -> None:
    """Refuse the options the two-port PC does not implement (limits, thresholds, windows, resets, hybrid)."""
    if variant.causality not in ("series", "parallel"):
        raise UsageError(
            f"variant {variant.name!r}: a two-port PC is series or parallel (Fig. 4), not {variant.causality!r}; "
            "give causality=series or causality=parallel"
        )
    for f in fields(PCVariant):
        if f.name in ("causality", "name"):
            continue
        if getattr(variant, f.name) != getattr(_TWO_PORT_DEFAULTS, f.name):
            raise UsageError(
                f"variant {variant.name!r}: option {f.name} is not supported by the two-port PC (it implements "
                "eq. 16/20 on one two-port PO, without limits, thresholds, windows or resets); drop it"
            )


def _sq(x: FloatArray) -> FloatArray:
    return x * x if x.ndim == 1 else np.einsum("ij,ij->i", x, x)


def run_two_port(
    variant: PCVariant,
    f2: tuple[FloatArray, FloatArray],
    v: tuple[FloatArray, FloatArray],
    dt: FloatArray,
) -> TwoPortTrace:
    """Run ``variant`` as a PC at each port of a two-port on one PO of both ports (open-loop, whole run).

    ``f2[i]``, ``v[i]``: port ``i``'s force (into the two-port) and velocity,
    ``(n,)`` or ``(n, d)``; ``dt``: the step of each sample (0 over a gap: no
    step). The PO is eq. (4) over both ports plus the PCs' own energy:
    ``E(n) = sum_{k<=n} (f2_a.v_a + f2_b.v_b) dt_k + sum_{k<n} d(k)``. When
    ``E(n) < 0`` both PCs act with one damping, the two-port extension of
    eq. (16) (series, ``alpha(n) = -E(n) / (dt_n (|v_a|^2 + |v_b|^2))``) or of
    eq. (20) (parallel, ``1/alpha(n) = -E(n) / (dt_n (|f2_a|^2 + |f2_b|^2))``):
    port ``i`` dissipates ``d_i(n) = alpha(n) |v_i(n)|^2 dt_n`` (or
    ``|f2_i|^2 / alpha``), its share of ``-E(n)`` in proportion to its
    ``|v_i|^2`` (or ``|f2_i|^2``), and ``d_a + d_b = -E(n)``: the controlled
    PO ``E(n) + d(n)`` is 0 then, >= 0 always.

    Computed without a loop: the PCs' total energy up to ``n`` is
    ``D(n) = max(0, max over k <= n with something to act on of -S(k))``,
    ``S`` being eq. (4) without the PCs.
    """
    check_two_port_variant(variant)
    fa, fb = (np.asarray(x, dtype=np.float64) for x in f2)
    va, vb = (np.asarray(x, dtype=np.float64) for x in v)
    dt = np.asarray(dt, dtype=np.float64)
    n = dt.shape[0]
    for name, x in (("f2_a", fa), ("v_a", va), ("f2_b", fb), ("v_b", vb)):
        if x.shape[0] != n:
            raise UsageError(f"{name} has {x.shape[0]} samples but dt has {n}; give all of one length")
        if not np.isfinite(x).all():
            raise UsageError(f"{name} must be finite; clean the recording (NaN or inf found)")
    power = (fa * va if fa.ndim == 1 else np.einsum("ij,ij->i", fa, va)) + (
        fb * vb if fb.ndim == 1 else np.einsum("ij,ij->i", fb, vb)
    )
    s = np.cumsum(power * dt)
    series = variant.causality == "series"
    wa, wb = (_sq(va), _sq(vb)) if series else (_sq(fa), _sq(fb))
    cap = dt * (wa + wb)
    can = cap > 0.0
    d_cum = np.maximum.accumulate(np.where(can, -s, 0.0))
    np.maximum(d_cum, 0.0, out=d_cum)
    prev = np.concatenate(([0.0], d_cum[:-1]))
    d = d_cum - prev  # the PCs' energy at n, together
    gain = np.divide(d, cap, out=np.zeros(n), where=can)
    share = np.divide(wa, wa + wb, out=np.zeros(n), where=can)
    dissipated = np.empty((n, 2))
    dissipated[:, 0] = d * share
    dissipated[:, 1] = d - dissipated[:, 0]
    xa, xb = (va, vb) if series else (fa, fb)
    out_a = gain * xa if xa.ndim == 1 else gain[:, None] * xa
    out_b = gain * xb if xb.ndim == 1 else gain[:, None] * xb
    return TwoPortTrace(variant.causality, gain, s + prev, s + d_cum, dissipated, (out_a, out_b))
