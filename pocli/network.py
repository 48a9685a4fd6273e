"""Network description: signals, ports, blocks and connections (DESIGN.md §1).

A network file (TOML, reference in docs/network.md) says which recorded signals
form the (force, velocity) pair of each port, which way positive power flows
(``into`` or ``out`` of the block: pocli never guesses), which ports belong to
which block, and which ports of two blocks are the same physical port.

:meth:`Network.bind` puts every signal a port needs onto one clock (causal
zero-order hold of slower signals, never interpolating into the future) and
returns a :class:`BoundNetwork` of plain arrays for the observer.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pocli._toml import read_toml
from pocli._values import finite_number
from pocli.errors import NetworkFileError, UsageError
from pocli.io import ReadOptions, read
from pocli.recording import DataIssue, Recording, Signal, median
from pocli.units import parse_unit

__all__ = [
    "BLOCK_KINDS",
    "Block",
    "BoundNetwork",
    "BoundPort",
    "Connection",
    "DerivedSignal",
    "Network",
    "NetworkOrigin",
    "Port",
    "RecordingSpec",
    "Storage",
    "Window",
    "parse_port_spec",
    "sidecar_for",
    "sidecars_for",
]

FloatArray = npt.NDArray[np.float64]

BLOCK_KINDS = (
    "virtual_environment",
    "friction_compensation",
    "gravity_compensation",
    "controller",
    "delay",
    "channel",
    "device",
    "operator",
    "passivity_controller",
    "robot",
    "link",
    "other",
)

_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*$")

# The numbers of [audit] and their bounds (pocli._values.finite_number keywords). Every [audit]
# number is checked by _audit_number against this table, so a new setting is one line here.
AUDIT_NUMBERS: dict[str, dict[str, Any]] = {
    "tol_abs_J": {"minimum": 0.0},
    "tol_rel": {"minimum": 0.0},
    "tol_residual_rel": {"minimum": 0.0},
    "max_gap_s": {"positive": True},
}
_WINDOW_KEYS = ("window_s", "reset", "f_free", "t_free")
_AUDIT_KEYS = ("clock", *AUDIT_NUMBERS, "observer", *_WINDOW_KEYS)
OBSERVERS = ("velocity", "position")
"""A port's passivity observer: eq. (3) on ``force * velocity``, or the position-based PO (docs/method.md)."""
_RECORDING_KEYS = ("time_column", "time_unit", "units", "columns", "rate_hz")
# the keys a [[recording]] table adds to the [recording] ones (docs/network.md "Several recordings")
_MULTI_KEYS = ("name", "path", "time_source", "clock_offset_s", "align")
_TIME_SOURCES = ("header", "log")


@dataclass(frozen=True)
class RecordingSpec:
    """One ``[[recording]]`` of a network that names several logs of one run (docs/network.md).

    ``options`` are its ``[recording]``-style keys (``time_column``, ``units``...).
    ``clock_offset_s`` is the seconds added to this log's clock to reach the
    first log's (``t_first = t_this + clock_offset_s``); ``None`` with
    ``estimate`` True when it is estimated from ``align`` (docs/teleoperation.md):
    ``{"signal": ..., "reference": ...}`` (one quantity both machines logged at
    the same instant) or ``{"forward": [sent, received], "backward": [sent,
    received]}`` (a round trip over the channel, equal delays both ways).
    """

    name: str
    path: Path
    options: dict[str, Any] = field(default_factory=dict)
    time_source: str | None = None
    clock_offset_s: float | None = 0.0
    estimate: bool = False
    align: dict[str, tuple[str, ...]] = field(default_factory=dict)


@dataclass(frozen=True)
class DerivedSignal:
    """A signal computed from recorded ones before binding.

    ``stack``: several 1-D signals become one d-axis signal. ``velocity``: the
    backward difference ``v(k) = (x(k) - x(k-1)) / dt_k`` of a position, as a
    real-time controller computes it (``v(0) = 0``). ``scale``: a signal times a
    constant (a sign flip or a unit the file does not state).
    """

    name: str
    op: str
    sources: tuple[str, ...]
    scale: float = 1.0
    unit: str = ""


@dataclass(frozen=True)
class Port:
    """A (force, velocity) pair; ``direction`` is ``into`` or ``out`` of its block.

    ``force`` and ``velocity`` are signal names; a tuple of names stacks 1-D
    signals into axes. ``position`` is optional (plots, spring fits, and the
    position-based PO). ``observer`` is the port's PO: ``"velocity"`` (eq. 3)
    or ``"position"`` (the exact work of the held force, ``sum f(k-1) (x(k) -
    x(k-1))``, Ryu, Kim & Hannaford 2004; needs ``position``).
    """

    block: str
    name: str
    force: tuple[str, ...]
    velocity: tuple[str, ...]
    direction: str
    position: tuple[str, ...] = ()
    observer: str = "velocity"

    @property
    def key(self) -> str:
        return f"{self.block}.{self.name}"

    @property
    def sign(self) -> float:
        return 1.0 if self.direction == "into" else -1.0


@dataclass(frozen=True)
class Storage:
    """The energy a block stores, so that its audit tests ``E(n) >= S(n) - S(0)`` (docs/robots.md).

    Exactly one form: ``urdf``, a rigid-body model whose kinetic plus potential
    energy is S (the joints are the axes of the block's port ``port``, or of its
    only port with a ``position``; ``joints`` names the URDF joint of each axis
    when the axis names are not the URDF's); ``signal``, a recorded signal
    holding S in J; or only ``initial_energy_J``, the constant ``E(0)`` of the
    paper's Definition 1 (the audit tests ``E(n) + E(0) >= 0``).
    """

    urdf: Path | None = None
    signal: str | None = None
    initial_energy_J: float = 0.0
    port: str | None = None
    joints: tuple[str, ...] = ()

    @property
    def form(self) -> str:
        """``"urdf"``, ``"signal"`` or ``"initial_energy"`` (the JSON ``storage.form``)."""
        if self.urdf is not None:
            return "urdf"
        if self.signal is not None:
            return "signal"
        return "initial_energy"


@dataclass(frozen=True)
class Window:
    """The windowed and/or resetting PO of the audit (``[audit]`` or a block's ``window_s``/``reset``).

    The same observer as the PC's ``window_s`` and ``reset="free_motion"``
    (:class:`pocli.controller.PCVariant`): ``E_W(n)`` sums ``p dt`` over the
    samples with ``t_n - window_s < t_k <= t_n`` (integrated time, as the PC
    counts it) and after the last reset, a reset being every sample where the
    force has stayed below ``f_free`` N for at least ``t_free`` s.
    """

    window_s: float | None = None
    reset: str = "none"
    f_free: float | None = None
    t_free: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"window_s": self.window_s, "reset": self.reset, "f_free": self.f_free, "t_free": self.t_free}


@dataclass(frozen=True)
class Block:
    """A network element with its ports (eq. 4 sums their powers).

    A block of kind ``passivity_controller`` that ran on the device may name the
    blocks it ``controls`` and the threshold ``beta`` it used (eq. 24); the audit
    then checks that it kept them passive. ``storage`` is the energy the block
    stores (:class:`Storage`); the verdict then follows ``E - (S - S0)``.
    """

    name: str
    kind: str
    ports: tuple[Port, ...]
    controls: tuple[str, ...] = ()
    beta: float = 0.0
    storage: Storage | None = None
    window: Window | None = None
    """The block's own windowed/resetting PO; None: the network's ``[audit]`` one (if any)."""
    delay_s: tuple[float, float] | None = None
    """A ``channel``'s one-way delays (master to slave, slave to master) in s; None: estimated from the logs."""


@dataclass(frozen=True)
class Connection:
    """Two ports of two blocks that are the same physical port."""

    a: str
    b: str

    @property
    def name(self) -> str:
        return f"{self.a}~{self.b}"


@dataclass(frozen=True)
class NetworkOrigin:
    """Where a network came from: the JSON ``network_origin`` object (docs/schema.md).

    ``how`` is ``"sidecar"`` (found beside the run), ``"--network"`` (named by the
    user), ``"--port"`` or ``"--joint-ports"`` (built from specs, ``path`` None),
    ``"file"`` (:meth:`Network.from_toml` called directly) or ``"inline"``
    (:meth:`Network.from_dict`). ``ignored`` lists the other sidecar files beside
    the run that were not used (the more specific name wins, docs/network.md).
    """

    path: str | None
    how: str
    ignored: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {"path": self.path, "how": self.how, "ignored": list(self.ignored)}

    def why(self) -> str:
        """How the network was chosen, in words: the terminal's ``network:`` line."""
        return {
            "sidecar": "the sidecar beside the run",
            "--network": "given with --network",
            "--port": "built from --port",
            "--joint-ports": "built from --joint-ports/--port",
            "file": "loaded from the file",
        }.get(self.how, "built in Python")

    def note(self) -> str:
        """One sentence for the terminal when another sidecar was passed over, else ``""``."""
        if not self.ignored:
            return ""
        others = ", ".join(self.ignored)
        return (
            f"network: used the sidecar {self.path} and ignored {others} beside the same run "
            "(the full name RUN.EXT.pocli.toml wins over RUN.pocli.toml); delete or rename the one you do not mean"
        )


@dataclass
class Network:
    """A network description, before it meets a recording."""

    blocks: list[Block]
    connections: list[Connection] = field(default_factory=list)
    derived: dict[str, DerivedSignal] = field(default_factory=dict)
    clock: str | None = None
    settings: dict[str, Any] = field(default_factory=dict)
    recording_options: dict[str, Any] = field(default_factory=dict)
    source: str = "<inline>"
    origin: NetworkOrigin | None = None
    observer: str = "port"
    """``[audit] observer``: ``"port"`` (each port's own PO) or ``"both"`` (both POs side by side)."""
    window: Window | None = None
    """``[audit] window_s``/``reset``: the windowed/resetting PO of every block and link (None: none)."""
    recordings: tuple[RecordingSpec, ...] = ()
    """``[[recording]]`` tables: the logs of one run (their signals named ``recording:signal``); () for one log."""

    def __post_init__(self) -> None:
        if self.origin is None:
            self.origin = NetworkOrigin(None if self.source.startswith("<") else self.source, "inline")
        _check_derived_graph(f"network {self.source!r}", self.derived)

    max_gap_s: float | None = None
    unchecked_directions: tuple[str, ...] = ()
    """Ports (``block.port``) whose ``direction`` line in the file still carries ``# CHECK``.

    ``pocli inspect --emit-network`` writes every direction as ``"into"   # CHECK``:
    a log does not say which way power flows, so a port whose comment is still
    there was never checked (the audit warns; JSON ``network_origin``)."""

    # ---- construction -------------------------------------------------

    @classmethod
    def from_toml(cls, path: str | Path) -> Network:
        """Load a network file (docs/network.md)."""
        data = read_toml(path, "network file", NetworkFileError)
        net = cls.from_dict(data, source=str(Path(path)))
        net.origin = NetworkOrigin(str(Path(path)), "file")
        net.unchecked_directions = unchecked_directions(Path(path).read_text(encoding="utf-8"))
        return net

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<inline>") -> Network:
        """Build a network from the parsed TOML tables (a notebook's dict of the same shape, docs/guide.md).

        ``{"block": [{"name": ..., "port": [{...}]}], "connection": [...],
        "recording": {...}, "audit": {...}}``, checked exactly as
        :meth:`from_toml` checks a file (lists where TOML has arrays).
        """
        where = f"network file {source!r}"
        if not isinstance(data, dict):
            raise NetworkFileError(
                f"{where}: a network is a dict of TOML tables such as {{'block': [{{'name': 've', 'port': [...]}}]}}, "
                f"not {type(data).__name__}"
            )
        known = {"block", "connection", "signals", "audit", "recording"}
        for key in data:
            if key not in known:
                from difflib import get_close_matches

                hint = get_close_matches(key, sorted(known), n=1)
                also = f" (did you mean {hint[0]!r}?)" if hint else ""
                raise NetworkFileError(f"{where}: unknown table [{key}]{also}; known: {', '.join(sorted(known))}")
        derived = {name: _derived(where, name, spec) for name, spec in _table(where, data, "signals").items()}
        _check_derived_graph(where, derived)
        blocks_raw = data.get("block", [])
        if not isinstance(blocks_raw, list) or not blocks_raw:
            raise NetworkFileError(f"{where}: no [[block]] tables; describe at least one block with a port")
        base = None if source.startswith("<") else Path(source).parent
        blocks = [_block(where, i, b, base) for i, b in enumerate(blocks_raw)]
        names = [b.name for b in blocks]
        for n in names:
            if names.count(n) > 1:
                raise NetworkFileError(f"{where}: the block name {n!r} is used twice; names must be unique")
        for b in blocks:
            for c in b.controls:
                if c not in names or c == b.name:
                    raise NetworkFileError(
                        f"{where}: block {b.name!r} controls {c!r}, which is not another block{_near(c, names)}"
                    )
        ports = {p.key for b in blocks for p in b.ports}
        connections = []
        connections_raw = data.get("connection", [])
        if not isinstance(connections_raw, list):
            raise NetworkFileError(f'{where}: connection must be [[connection]] tables with between = ["a.p", "b.q"]')
        for i, c in enumerate(connections_raw):
            between = c.get("between") if isinstance(c, dict) else None
            if not (isinstance(between, list) and len(between) == 2 and all(isinstance(x, str) for x in between)):
                raise NetworkFileError(f'{where}: [[connection]] #{i + 1} needs between = ["block.port", "block.port"]')
            for end in between:
                if end not in ports:
                    raise NetworkFileError(
                        f"{where}: [[connection]] #{i + 1} names the port {end!r}, which no block has"
                        f"{_near(end, ports)}"
                    )
            if between[0].split(".")[0] == between[1].split(".")[0]:
                raise NetworkFileError(
                    f"{where}: [[connection]] #{i + 1} joins two ports of the block "
                    f"{between[0].split('.')[0]!r}; a connection joins ports of two blocks"
                )
            pa, pb = (next(p for bl in blocks for p in bl.ports if p.key == end) for end in between)
            if pa.force == pb.force and pa.velocity == pb.velocity and pa.observer != pb.observer:
                raise NetworkFileError(
                    f"{where}: [[connection]] #{i + 1} joins {between[0]!r} (observer {pa.observer!r}) and "
                    f"{between[1]!r} (observer {pb.observer!r}), which use the same signals: they are one physical "
                    "port, whose energy must cancel between its two ends; give both the same observer"
                )
            connections.append(Connection(between[0], between[1]))
        used = [e for c in connections for e in (c.a, c.b)]
        for e in used:
            if used.count(e) > 1:
                raise NetworkFileError(f"{where}: the port {e!r} is in more than one [[connection]]")
        audit = _table(where, data, "audit")
        settings: dict[str, Any] = {}
        clock = audit.get("clock")
        if clock is not None and not (isinstance(clock, str) and clock):
            raise NetworkFileError(f'{where}: [audit] clock must be a signal name such as clock = "v", not {clock!r}')
        for key, value in audit.items():
            if key not in _AUDIT_KEYS:
                raise NetworkFileError(
                    f"{where}: unknown key {key!r} in [audit]{_near(key, _AUDIT_KEYS)}; known: {', '.join(_AUDIT_KEYS)}"
                )
            if key in AUDIT_NUMBERS:
                settings[key] = _audit_number(where, key, value)
        observer = audit.get("observer", "port")
        if observer not in ("port", "both"):
            raise NetworkFileError(
                f'{where}: [audit] observer = {observer!r}; use "both" (the eq. 3 and the position-based PO side '
                'by side) or "port" (each port\'s own, the default); a port chooses with observer = "position"'
            )
        window = _window(f"{where}: [audit]", audit)
        # seconds; a step longer than this is not integrated across (docs/method.md)
        max_gap = settings.pop("max_gap_s", None)
        recordings: tuple[RecordingSpec, ...] = ()
        if isinstance(data.get("recording"), list):
            recordings = _recordings(where, data["recording"], base)
            recording: dict[str, Any] = {}
            _check_prefixes(where, recordings, blocks, derived, clock)
        else:
            recording = _recording(where, _table(where, data, "recording"))
        return cls(
            blocks,
            connections,
            derived,
            clock,
            settings,
            recording,
            source,
            observer=str(observer),
            window=window,
            max_gap_s=max_gap,
            recordings=recordings,
        )

    @classmethod
    def from_port_specs(cls, specs: list[str], blocks: list[Block] | None = None) -> Network:
        """The quick form of ``--port NAME=FORCE,VELOCITY`` (one block per spec), after ``blocks``.

        ``blocks`` are blocks built elsewhere (``--joint-ports``:
        :func:`pocli.inspect.joint_block`); the origin is ``--joint-ports`` when
        there are any.
        """
        all_blocks = [*(blocks or []), *(parse_port_spec(s) for s in specs)]
        names = [b.name for b in all_blocks]
        for n in names:
            if names.count(n) > 1:
                raise UsageError(
                    f"--port/--joint-ports: the block name {n!r} is given twice; names must be unique "
                    "(a --joint-ports block is named after its topic)"
                )
        how = "--joint-ports" if blocks else "--port"
        return cls(all_blocks, source=how, origin=NetworkOrigin(None, how))

    # ---- queries --------------------------------------------------------

    @property
    def ports(self) -> list[Port]:
        return [p for b in self.blocks for p in b.ports]

    def port(self, key: str) -> Port:
        for p in self.ports:
            if p.key == key:
                return p
        raise KeyError(key)

    def block(self, name: str) -> Block:
        for b in self.blocks:
            if b.name == name:
                return b
        raise KeyError(name)

    def signal_names(self) -> list[str]:
        """Names of the recorded signals the network needs (derived ones resolved)."""
        _check_derived_graph(f"network {self.source!r}", self.derived)  # self.derived may have been edited
        out: list[str] = []

        def need(name: str) -> None:
            if name in self.derived:
                for s in self.derived[name].sources:
                    need(s)
            elif name not in out:
                out.append(name)

        for p in self.ports:
            for n in (*p.force, *p.velocity, *p.position):
                need(n)
        for b in self.blocks:
            if b.storage is not None and b.storage.signal is not None:
                need(b.storage.signal)
        if self.clock:
            need(self.clock)
        return out

    def read_options(
        self,
        *,
        time_source: str | None = None,
        time_column: str | None = None,
        time_unit: str | None = None,
        rate_hz: float | None = None,
    ) -> ReadOptions:
        """How to read a run for this network: its ``[recording]`` table and the signals it needs.

        ``time_column``, ``time_unit`` and ``rate_hz`` (the CLI's ``--time-column``,
        ``--time-unit``, ``--rate-hz``) win over the table's; ``time_source`` is for message logs.
        """
        rec = self.recording_options
        return ReadOptions(
            time_column=time_column or rec.get("time_column"),
            time_unit=time_unit or rec.get("time_unit"),
            units=dict(rec.get("units", {})),
            wanted=tuple(self.signal_names()),
            time_source=time_source,
            columns=tuple(rec["columns"]) if "columns" in rec else None,
            rate_hz=rate_hz if rate_hz is not None else rec.get("rate_hz"),
        )

    def read(
        self,
        path: str | Path | None = None,
        *,
        time_source: str | None = None,
        time_column: str | None = None,
        time_unit: str | None = None,
        rate_hz: float | None = None,
    ) -> Recording:
        """Read a run as this network says (:meth:`read_options`): what ``pocli audit`` reads.

        >>> net = pocli.Network.from_toml("run.pocli.toml")  # doctest: +SKIP
        >>> result = pocli.audit(net.read("run.csv"), net)   # doctest: +SKIP
        """
        if self.recordings:
            return self._read_several(path, time_source, time_column, time_unit, rate_hz)
        if path is None:
            raise UsageError(f"network {self.source!r} names no [[recording]]; give the path of the run to read")
        options = self.read_options(
            time_source=time_source, time_column=time_column, time_unit=time_unit, rate_hz=rate_hz
        )
        return read(Path(path), options)

    def _read_several(self, path: str | Path | None, *overrides: Any) -> Recording:
        """The logs of the ``[[recording]]`` tables as one run (:func:`pocli.multilog.read_recordings`)."""
        if any(o is not None for o in overrides):
            raise UsageError(
                f"network {self.source!r} names several recordings: give time_source, time_column, time_unit "
                "and rate_hz per log inside its [[recording]] table, not for the whole run"
            )
        if path is not None:
            p = Path(path).resolve()
            mine = [Path(self.source).resolve(), *(r.path.resolve() for r in self.recordings)]
            if p not in mine:
                logs = ", ".join(str(r.path) for r in self.recordings)
                raise UsageError(
                    f"network {self.source!r} names its own recordings ({logs}); {str(path)!r} is not one of them: "
                    "audit the network file itself"
                )
        from pocli.multilog import read_recordings

        return read_recordings(self)

    def unread_options(self, recording: Recording) -> list[str]:
        """What this network's ``[recording]`` table says that ``recording`` was not read with ([] when none).

        Compared by outcome: the time column and unit the reader used
        (``metadata``) and each declared signal's ``source_unit``. A recording
        read without the table (``pocli.read(path)`` of a run with a velocity in
        mm/s) would give wrong energies (1000x): :func:`pocli.audit` refuses it.
        """
        rec = self.recording_options
        meta = recording.metadata
        out: list[str] = []
        unit = rec.get("time_unit")
        if unit and "time_unit" in meta and meta["time_unit"] != unit:
            how = meta.get("time_unit_source", "")
            out.append(f"time_unit = {unit!r} (read as {meta['time_unit']!r}{', ' + how if how else ''})")
        column = rec.get("time_column")
        if column and "time_column" in meta and meta["time_column"] != column:
            out.append(f"time_column = {column!r} (read from {meta['time_column']!r})")
        rate = rec.get("rate_hz")
        if rate is not None and meta.get("time_unit_source") != f"assumed (rate_hz = {rate:g})":
            how = meta.get("time_unit_source", "")
            out.append(f"rate_hz = {rate:g} (read {'with ' + how if how else 'without it'})")
        for name, declared in rec.get("units", {}).items():
            sig = recording.signals.get(name)
            if sig is not None and sig.source_unit != declared:
                out.append(f"units {name} = {declared!r} (read as {sig.source_unit or 'no unit'!r})")
        return out

    # ---- binding --------------------------------------------------------

    def bind(self, recording: Recording) -> BoundNetwork:
        """Resolve every port's signals in ``recording`` onto one clock."""
        where = f"network {self.source!r}"
        _check_derived_graph(where, self.derived)
        _check_shadowing(where, self.derived, recording)
        cache: dict[str, Signal] = {}

        def get(name: str, trail: tuple[str, ...] = ()) -> Signal:
            if name in cache:
                return cache[name]
            if name in self.derived:
                sig = _compute_derived(
                    where, self.derived[name], [get(s, (*trail, name)) for s in self.derived[name].sources]
                )
            elif name in recording.signals:
                sig = recording.signals[name]
            else:
                candidates = list(recording.signals) + list(self.derived)
                raise NetworkFileError(
                    f"{where}: the signal {name!r} is not in {recording.source!r}{_near(name, candidates)}; "
                    f"signals there: {', '.join(sorted(recording.signals)[:20])}"
                )
            cache[name] = sig
            return sig

        def stacked(names: tuple[str, ...]) -> Signal:
            if len(names) == 1:
                return get(names[0])
            key = "[" + ";".join(names) + "]"
            if key not in cache:
                cache[key] = _compute_derived(where, DerivedSignal(key, "stack", names), [get(n) for n in names])
            return cache[key]

        resolved: list[tuple[Port, Signal, Signal, Signal | None]] = []
        for p in self.ports:
            f = stacked(p.force)
            v = stacked(p.velocity)
            x = stacked(p.position) if p.position else None
            if f.dim != v.dim:
                raise NetworkFileError(
                    f"{where}: port {p.key!r} pairs a {f.dim}-axis force ({f.name!r}) with a "
                    f"{v.dim}-axis velocity ({v.name!r}); give both the same axes"
                )
            if x is not None and x.dim != v.dim:
                raise NetworkFileError(
                    f"{where}: port {p.key!r} has a {x.dim}-axis position for a {v.dim}-axis velocity"
                )
            if p.observer == "position" and x is not None and not _work_units(f.unit, x.unit):
                raise NetworkFileError(
                    f'{where}: port {p.key!r} has observer = "position" with a position {x.name!r} in '
                    f"{x.unit} and a force in {f.unit or 'no unit'}; force*displacement is a work only for "
                    "N with m or N*m with rad"
                )
            resolved.append((p, f, v, x))
        used: dict[str, Signal] = {}
        for _, f, v, x in resolved:
            for s in (f, v, x):
                if s is not None:
                    used[s.name] = s
        stored: dict[str, str] = {}  # block -> its storage signal
        for b in self.blocks:
            if b.storage is not None and b.storage.signal is not None:
                sig = get(b.storage.signal)
                if sig.dim != 1 or (sig.unit and sig.unit != "J"):
                    what = f"{sig.dim} axes" if sig.dim != 1 else f"a value in {sig.unit}"
                    raise NetworkFileError(
                        f"{where}: block {b.name!r} has storage = {b.storage.signal!r}, a signal with {what}; "
                        "the storage signal is one stored energy in J"
                    )
                used[sig.name] = sig
                stored[b.name] = sig.name
        if self.clock:
            used[self.clock] = get(self.clock)
        for s in used.values():
            if len(s) < 2:
                raise NetworkFileError(
                    f"{where}: the signal {s.name!r} has {len(s)} valid sample(s); a port needs at least 2"
                )
        clock_sig = used[self.clock] if self.clock else max(used.values(), key=len)
        start = max(int(s.t_ns[0]) for s in used.values())
        stop = min(int(s.t_ns[-1]) + _median_step(s) for s in used.values())
        t = clock_sig.t_ns[(clock_sig.t_ns >= start) & (clock_sig.t_ns <= stop)]
        if t.size < 2:
            raise NetworkFileError(
                f"{where}: the signals of the ports do not overlap in time in {recording.source!r}; "
                "they form no force-velocity pair"
            )
        issues: list[DataIssue] = []
        aligned: dict[str, FloatArray] = {}
        t0 = int(recording.t0_ns or 0)
        for name, s in used.items():
            values, held, age_mean, age_max = _hold(s, t)
            aligned[name] = values
            if held > 0:
                issues.append(
                    DataIssue(
                        "held_samples",
                        f"signal {name!r} has no sample at {held} of {t.size} clock ticks of "
                        f"{clock_sig.name!r} ({100.0 * held / t.size:.3g}%); pocli held its previous value "
                        f"(zero-order hold, as a sampled system does): the value used is {age_mean * 1e3:.3g} ms "
                        f"old on average, {age_max * 1e3:.3g} ms at most",
                        name,
                        int(held),
                    )
                )
        trimmed = len(clock_sig) - t.size
        if trimmed:
            issues.append(
                DataIssue(
                    "clock_trimmed",
                    f"{trimmed} samples of {clock_sig.name!r} lie outside the span where every port signal "
                    "has a value; the audit covers "
                    f"{(t[0] - t0) * 1e-9:.6g} s to {(t[-1] - t0) * 1e-9:.6g} s",
                    clock_sig.name,
                    int(trimmed),
                )
            )
        bports = [
            BoundPort(
                port=p,
                force=_as2d(aligned[f.name]),
                velocity=_as2d(aligned[v.name]),
                position=_as2d(aligned[x.name]) if x is not None else None,
                force_unit=f.unit,
                velocity_unit=v.unit,
                axes=(v.axes or f.axes or tuple(str(i) for i in range(v.dim))) if v.dim > 1 else (),
                position_axes=x.axes if x is not None else (),
            )
            for p, f, v, x in resolved
        ]
        for bp in bports:
            _check_units(where, bp)
        storage_signals = {b: np.ascontiguousarray(aligned[name]) for b, name in stored.items()}
        bound = BoundNetwork(self, np.ascontiguousarray(t), t0, clock_sig.name, bports, issues, storage_signals)
        if not trimmed and clock_sig._step_ns is not None:  # the clock as a whole: its median step is known
            bound._step_ns = clock_sig._step_ns
        return bound


@dataclass
class BoundPort:
    """A port with its force, velocity (and position) as (n, d) arrays on the common clock."""

    port: Port
    force: FloatArray
    velocity: FloatArray
    position: FloatArray | None
    force_unit: str = ""
    velocity_unit: str = ""
    axes: tuple[str, ...] = ()
    position_axes: tuple[str, ...] = ()

    @property
    def dim(self) -> int:
        return int(self.velocity.shape[1])


@dataclass
class BoundNetwork:
    """A network whose ports are arrays on one clock ``t_ns`` (what the observer reads)."""

    network: Network
    t_ns: npt.NDArray[np.int64]
    t0_ns: int
    clock: str
    ports: list[BoundPort]
    issues: list[DataIssue]
    storage_signals: dict[str, FloatArray] = field(default_factory=dict)
    """Block name -> its ``storage = "S_J"`` signal on the clock (J)."""
    _step_ns: float | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def t_s(self) -> FloatArray:
        """``(t_ns - t0_ns) * 1e-9``: seconds from ``t0_ns``, the int64 difference scaled in its own memory."""
        rel = self.t_ns - self.t0_ns
        if rel.dtype != np.int64:  # a clock given as another dtype: scaled into a new array, as before
            return np.asarray(rel * 1e-9, dtype=np.float64)
        # numpy defines a ufunc whose output overlaps its input as if it did not (each element cast, then scaled)
        return np.multiply(rel, 1e-9, out=rel.view(np.float64))

    def dt_s(self) -> FloatArray:
        """Per-sample steps ``dt_k = t_k - t_{k-1}`` with ``dt_0`` = the median step (DESIGN §2)."""
        d = np.empty(self.t_ns.shape[0], dtype=np.float64)
        np.subtract(self.t_ns[1:], self.t_ns[:-1], out=d[1:], casting="unsafe")
        d[0] = self._step_ns = median(d[1:]) if self._step_ns is None else self._step_ns
        d *= 1e-9
        return d

    def median_step_ns(self) -> float:
        """The median of ``np.diff(t_ns)`` (ns; 0 with fewer than 2 samples), kept from :meth:`dt_s` if it ran.

        The median of the steps as float64 is that of the int64 steps: the
        conversion keeps their order, so the same middle values are averaged.
        """
        if self.t_ns.shape[0] < 2:
            return 0.0
        if self._step_ns is None:
            self._step_ns = float(median(np.diff(self.t_ns)))
        return float(self._step_ns)

    def port(self, key: str) -> BoundPort:
        for bp in self.ports:
            if bp.port.key == key:
                return bp
        raise KeyError(key)


# ---- helpers ------------------------------------------------------------


def _audit_number(where: str, key: str, value: Any) -> float:
    """An ``[audit]`` number, checked against its bounds in :data:`AUDIT_NUMBERS`."""
    return finite_number(value, f"{where}: [audit] {key}", NetworkFileError, **AUDIT_NUMBERS[key])


def _recording(where: str, table: dict[str, Any]) -> dict[str, Any]:
    for key, value in table.items():
        if key not in _RECORDING_KEYS:
            raise NetworkFileError(
                f"{where}: unknown key {key!r} in [recording]{_near(key, _RECORDING_KEYS)}; "
                f"known: {', '.join(_RECORDING_KEYS)}"
            )
        if key == "units":
            if not isinstance(value, dict) or not all(isinstance(u, str) and u for u in value.values()):
                raise NetworkFileError(f'{where}: [recording] units must be a table of unit names, e.g. {{ x = "mm" }}')
            for column, unit in value.items():
                try:
                    parse_unit(unit)
                except UsageError as err:
                    raise NetworkFileError(f"{where}: [recording] units, {column!r}: {err}") from err
        elif key == "columns":
            if not (isinstance(value, list) and value and all(isinstance(c, str) and c for c in value)):
                raise NetworkFileError(
                    f'{where}: [recording] columns must be a list of column names, e.g. ["t", "x", "f"]'
                )
            twice = sorted({c for c in value if value.count(c) > 1})
            if twice:
                raise NetworkFileError(f"{where}: [recording] columns names {twice[0]!r} twice; name each column once")
        elif key == "rate_hz":
            table[key] = finite_number(value, f"{where}: [recording] rate_hz", NetworkFileError, positive=True)
        elif not (isinstance(value, str) and value):
            example = 'time_unit = "ms"' if key == "time_unit" else 'time_column = "t"'
            raise NetworkFileError(f"{where}: [recording] {key} must be a non-empty string such as {example}")
    return table


def _check_derived_graph(where: str, derived: dict[str, DerivedSignal]) -> None:
    """Refuse a derived signal that needs itself, directly or through others (a -> b -> a)."""
    done: set[str] = set()

    def visit(name: str, trail: list[str]) -> None:
        if name in trail:
            cycle = [*trail[trail.index(name) :], name]
            if len(cycle) == 2:
                raise NetworkFileError(
                    f"{where}: [signals.{name}] is computed from itself; a derived signal cannot have the "
                    f"name of its source: rename it (e.g. [signals.{name}_derived]) and use that name in the ports"
                )
            raise NetworkFileError(
                f"{where}: the derived signals form a cycle {' -> '.join(cycle)}; each must come, in the end, "
                "from recorded signals: point one of them at a recorded signal"
            )
        if name in done or name not in derived:
            return
        for s in derived[name].sources:
            visit(s, [*trail, name])
        done.add(name)

    for name in derived:
        visit(name, [])


def _check_shadowing(where: str, derived: dict[str, DerivedSignal], recording: Recording) -> None:
    """Refuse a derived signal named like a signal of the recording (it would hide the recorded one)."""
    if not derived:
        return
    from pocli.io.msgpath import split_topic

    topics = list(recording.topics)
    for name in derived:
        if name in recording.signals:
            hidden = f"the signal {name!r} of {recording.source!r}"
        elif split_topic(name, topics) is not None:
            hidden = f"a message path of {recording.source!r}"
        else:
            continue
        raise NetworkFileError(
            f"{where}: [signals.{name}] has the name of {hidden} and would hide it; rename the derived signal "
            f"(e.g. [signals.{name.replace('.', '_').strip('/')}_derived]) and use the new name in the ports"
        )


def _table(where: str, data: dict[str, Any], key: str) -> dict[str, Any]:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise NetworkFileError(f"{where}: [{key}] must be a table")
    return value


def _names(where: str, what: str, value: Any) -> tuple[str, ...]:
    if isinstance(value, str) and value:
        return (value,)
    if isinstance(value, list) and value and all(isinstance(v, str) and v for v in value):
        return tuple(value)
    raise NetworkFileError(f"{where}: {what} must be a signal name or a list of signal names")


def _derived(where: str, name: str, spec: Any) -> DerivedSignal:
    ctx = f"{where}: [signals.{name}]"
    if not isinstance(spec, dict):
        raise NetworkFileError(f'{ctx} must be a table such as {{ derive = "velocity", from = "x" }}')
    unknown = sorted(set(spec) - {"derive", "from", "columns", "scale", "unit"})
    if unknown:
        raise NetworkFileError(
            f"{ctx} has unknown key(s) {', '.join(map(repr, unknown))}; known: derive, from, columns, scale, unit"
        )
    unit = spec.get("unit", "")
    if not isinstance(unit, str):
        raise NetworkFileError(f'{ctx}: unit must be a unit name such as unit = "N", not {unit!r}')
    if unit:
        try:
            parse_unit(unit)
        except UsageError as err:
            raise NetworkFileError(f"{ctx}: {err}") from err
    scale = finite_number(spec.get("scale", 1.0), f"{ctx} scale", NetworkFileError)
    if scale == 0:
        raise NetworkFileError(f"{ctx}: scale = 0 would make the signal zero; give the factor (-1 flips a sign)")
    if "columns" in spec:
        if "from" in spec or "derive" in spec:
            raise NetworkFileError(f"{ctx}: columns = [...] stacks signals as they are; remove from and derive")
        return DerivedSignal(name, "stack", _names(ctx, "columns", spec["columns"]), scale, unit)
    if "from" not in spec:
        raise NetworkFileError(f'{ctx} needs from = "signal" (or columns = [...] to stack axes)')
    derive = spec.get("derive", "scale")
    if derive not in ("velocity", "scale"):
        raise NetworkFileError(f'{ctx}: derive = {derive!r} is not one of "velocity", "scale"')
    return DerivedSignal(name, str(derive), _names(ctx, "from", spec["from"]), scale, unit)


_STORAGE_KEYS = ("urdf", "port", "joints")


def _storage(where: str, name: str, raw: dict[str, Any], base: Path | None) -> Storage | None:
    """The block's ``storage`` and ``initial_energy_J`` keys as a :class:`Storage` (None when neither)."""
    ctx = f"{where}: block {name!r}"
    e0 = 0.0
    if "initial_energy_J" in raw:
        e0 = finite_number(raw["initial_energy_J"], f"{ctx}: initial_energy_J", NetworkFileError, minimum=0.0)
    if "storage" not in raw:
        return Storage(initial_energy_J=e0) if "initial_energy_J" in raw else None
    spec = raw["storage"]
    form = 'storage = { urdf = "arm.urdf" } or storage = "S_J" (a signal holding the stored energy in J)'
    if isinstance(spec, str):
        if not spec:
            raise NetworkFileError(f"{ctx}: storage is an empty string; use {form}")
        return Storage(signal=spec, initial_energy_J=e0)
    if not isinstance(spec, dict):
        raise NetworkFileError(f"{ctx}: storage = {spec!r}; use {form}")
    unknown = sorted(set(spec) - set(_STORAGE_KEYS))
    if unknown:
        raise NetworkFileError(
            f"{ctx}: storage has unknown key(s) {', '.join(map(repr, unknown))}{_near(unknown[0], _STORAGE_KEYS)}; "
            f"known: {', '.join(_STORAGE_KEYS)}"
        )
    urdf = spec.get("urdf")
    if not (isinstance(urdf, str) and urdf):
        raise NetworkFileError(f'{ctx}: storage needs urdf = "arm.urdf" (a path relative to the network file)')
    path = _relative(base, urdf)
    if not path.is_file():
        raise NetworkFileError(
            f"{ctx}: storage urdf {str(path)!r} is not a file; give the path relative to the network file"
        )
    port = spec.get("port")
    if port is not None and not (isinstance(port, str) and _NAME.match(port)):
        raise NetworkFileError(f'{ctx}: storage port must be the name of one of its ports, e.g. port = "joints"')
    joints = _names(f"{ctx}: storage", "joints", spec["joints"]) if "joints" in spec else ()
    if len(set(joints)) != len(joints):
        raise NetworkFileError(f"{ctx}: storage joints names a URDF joint twice; give each axis its own joint")
    return Storage(urdf=path, initial_energy_J=e0, port=port, joints=joints)


def _block(where: str, i: int, raw: Any, base: Path | None = None) -> Block:
    if not isinstance(raw, dict):
        raise NetworkFileError(f"{where}: [[block]] #{i + 1} must be a table")
    name = raw.get("name")
    if not isinstance(name, str) or not _NAME.match(name):
        raise NetworkFileError(
            f'{where}: [[block]] #{i + 1} needs name = "..." (letters, digits, _ and -, not starting with a digit)'
        )
    kind = raw.get("kind", "other")
    if kind not in BLOCK_KINDS:
        raise NetworkFileError(
            f"{where}: block {name!r} has kind {kind!r}{_near(str(kind), BLOCK_KINDS)}; kinds: {', '.join(BLOCK_KINDS)}"
        )
    unknown = set(raw) - {
        "name",
        "kind",
        "port",
        "controls",
        "beta",
        "storage",
        "initial_energy_J",
        "delay_s",
        *_WINDOW_KEYS,
    }
    if "delay_s" in raw and kind != "channel":
        raise NetworkFileError(f'{where}: block {name!r}: delay_s belongs to a block of kind "channel"')
    if unknown:
        raise NetworkFileError(f"{where}: block {name!r} has unknown key(s) {', '.join(sorted(unknown))}")
    controls: tuple[str, ...] = ()
    beta = 0.0
    if "controls" in raw or "beta" in raw:
        if kind != "passivity_controller":
            raise NetworkFileError(
                f'{where}: block {name!r}: controls and beta belong to a block of kind "passivity_controller"'
            )
        if "controls" not in raw:
            raise NetworkFileError(f'{where}: block {name!r} needs controls = ["block", ...] with its beta')
        controls = _names(f"{where}: block {name!r}", "controls", raw["controls"])
        beta = finite_number(
            raw.get("beta", 0.0), f"{where}: block {name!r}: beta (N*s/m)", NetworkFileError, minimum=0
        )
    ports_raw = raw.get("port", [])
    if not isinstance(ports_raw, list) or not ports_raw:
        raise NetworkFileError(f"{where}: block {name!r} has no [[block.port]]; give it at least one port")
    ports = []
    for j, pr in enumerate(ports_raw):
        ctx = f"{where}: block {name!r}, port #{j + 1}"
        if not isinstance(pr, dict):
            raise NetworkFileError(f"{ctx} must be a table")
        unknown = set(pr) - {"name", "force", "velocity", "direction", "position", "observer"}
        if unknown:
            raise NetworkFileError(f"{ctx} has unknown key(s) {', '.join(sorted(unknown))}")
        pname = pr.get("name", f"p{j + 1}")
        if not isinstance(pname, str) or not _NAME.match(pname):
            raise NetworkFileError(f"{ctx}: name must be letters, digits, _ and -")
        for req in ("force", "velocity", "direction"):
            if req not in pr:
                extra = ' ("into" or "out" of the block: pocli does not guess)' if req == "direction" else ""
                raise NetworkFileError(f"{ctx} needs {req} = ...{extra}")
        direction = pr["direction"]
        if direction not in ("into", "out"):
            raise NetworkFileError(
                f'{ctx}: direction = {direction!r}; use "into" when force*velocity > 0 means power into '
                'the block, "out" when the force is what the block applies (power out)'
            )
        position = _names(ctx, "position", pr["position"]) if "position" in pr else ()
        observer = pr.get("observer", "velocity")
        if observer not in OBSERVERS:
            raise NetworkFileError(
                f'{ctx}: observer = {observer!r}; use "velocity" (eq. 3, the default) or "position" '
                "(the work of the held force, needs position = ...)"
            )
        if observer == "position" and not position:
            raise NetworkFileError(
                f'{ctx}: observer = "position" needs the port\'s position: add position = "x" '
                "(the signal the force was computed from, in m or rad)"
            )
        ports.append(
            Port(
                name,
                pname,
                _names(ctx, "force", pr["force"]),
                _names(ctx, "velocity", pr["velocity"]),
                direction,
                position,
                str(observer),
            )
        )
    pnames = [p.name for p in ports]
    for n in pnames:
        if pnames.count(n) > 1:
            raise NetworkFileError(f"{where}: block {name!r} has two ports named {n!r}")
    storage = _storage(where, name, raw, base)
    if storage is not None:
        if kind == "passivity_controller":
            raise NetworkFileError(
                f"{where}: block {name!r}: a passivity_controller stores no energy; remove storage/initial_energy_J"
            )
        _check_storage_port(f"{where}: block {name!r}", storage, ports)
    delay = _channel_delay(f"{where}: block {name!r}", raw, ports) if kind == "channel" else None
    window = _window(f"{where}: block {name!r}", raw)
    return Block(name, kind, tuple(ports), controls, beta, storage, window, delay)


def _channel_delay(ctx: str, raw: dict[str, Any], ports: list[Port]) -> tuple[float, float] | None:
    """A ``channel`` block's ``delay_s`` as (master to slave, slave to master) seconds; None: ``"estimate"``."""
    if len(ports) != 2:
        raise NetworkFileError(
            f"{ctx}: a channel has exactly two ports, the master side first and the slave side second, not {len(ports)}"
        )
    value = raw.get("delay_s", "estimate")
    if value == "estimate":
        return None
    form = 'delay_s = 0.05 (one way, both directions), [0.05, 0.06] (master to slave, slave to master) or "estimate"'
    if isinstance(value, list):
        if len(value) != 2:
            raise NetworkFileError(f"{ctx}: delay_s has {len(value)} numbers; use {form}")
        one, two = (finite_number(v, f"{ctx}: delay_s", NetworkFileError, minimum=0.0) for v in value)
        return (one, two)
    if isinstance(value, str):
        raise NetworkFileError(f"{ctx}: delay_s = {value!r}; use {form}")
    d = finite_number(value, f"{ctx}: delay_s", NetworkFileError, minimum=0.0)
    return (d, d)


def _relative(base: Path | None, name: str) -> Path:
    """A path a network file names: relative to the file's directory (``base``; None: the working directory)."""
    path = Path(name).expanduser()
    return base / path if not path.is_absolute() and base is not None else path


def _recordings(where: str, raw: list[Any], base: Path | None) -> tuple[RecordingSpec, ...]:
    """The ``[[recording]]`` tables of a network that names several logs (docs/network.md)."""
    out: list[RecordingSpec] = []
    if not raw:
        raise NetworkFileError(f'{where}: [[recording]] is empty; give each log name = "..." and path = "..."')
    for i, table in enumerate(raw):
        ctx = f"{where}: [[recording]] #{i + 1}"
        if not isinstance(table, dict):
            raise NetworkFileError(f"{ctx} must be a table")
        known = (*_MULTI_KEYS, *_RECORDING_KEYS)
        for key in table:
            if key not in known:
                raise NetworkFileError(f"{ctx}: unknown key {key!r}{_near(key, known)}; known: {', '.join(known)}")
        name = table.get("name")
        if not (isinstance(name, str) and _NAME.match(name)):
            raise NetworkFileError(
                f'{ctx} needs name = "..." (letters, digits, _ and -), the prefix of its signals ("master:f_N")'
            )
        if any(r.name == name for r in out):
            raise NetworkFileError(f"{ctx}: the recording name {name!r} is used twice; names must be unique")
        ctx = f"{where}: [[recording]] {name!r}"
        path_raw = table.get("path")
        if not (isinstance(path_raw, str) and path_raw):
            raise NetworkFileError(f'{ctx} needs path = "run.csv" (relative to the network file)')
        path = _relative(base, path_raw)
        time_source = table.get("time_source")
        if time_source is not None and time_source not in _TIME_SOURCES:
            raise NetworkFileError(f'{ctx}: time_source = {time_source!r}; use "header" or "log"')
        options = _recording(ctx, {k: v for k, v in table.items() if k in _RECORDING_KEYS})
        offset_raw = table.get("clock_offset_s")
        align = _align(ctx, table.get("align"))
        if i == 0 and (offset_raw is not None or align):
            raise NetworkFileError(
                f"{ctx} is the first recording, whose clock is the run's: clock_offset_s and align belong to the "
                "other recordings (the seconds added to their clocks to reach this one's)"
            )
        estimate = offset_raw == "estimate"
        offset: float | None = None
        if estimate:
            if not align:
                raise NetworkFileError(
                    f'{ctx}: clock_offset_s = "estimate" needs align = {{ signal = "{name}:x", reference = "...:x" }} '
                    "or align = { forward = [sent, received], backward = [sent, received] }"
                )
        elif align:
            raise NetworkFileError(f'{ctx}: align is used by clock_offset_s = "estimate" only; set it or remove align')
        elif isinstance(offset_raw, str):
            raise NetworkFileError(f'{ctx}: clock_offset_s = {offset_raw!r}; use a number of seconds or "estimate"')
        else:
            offset = (
                0.0 if offset_raw is None else finite_number(offset_raw, f"{ctx}: clock_offset_s", NetworkFileError)
            )
        out.append(RecordingSpec(name, path, options, time_source, offset, estimate, align))
    return tuple(out)


def _align(ctx: str, raw: Any) -> dict[str, tuple[str, ...]]:
    """A ``[[recording]]``'s ``align`` table: ``signal``/``reference`` names, or ``forward``/``backward`` pairs."""
    if raw is None:
        return {}
    form = (
        'align = { signal = "slave:x", reference = "master:x" } (one quantity logged on both machines at the same '
        'instant) or align = { forward = ["master:v", "slave:v_recv"], backward = ["slave:f", "master:f_recv"] }'
    )
    if not isinstance(raw, dict):
        raise NetworkFileError(f"{ctx}: align must be a table: {form}")
    keys = set(raw)
    if keys == {"signal", "reference"}:
        if all(isinstance(raw[k], str) and raw[k] for k in ("signal", "reference")):
            return {"signal": (raw["signal"],), "reference": (raw["reference"],)}
    elif keys == {"forward", "backward"}:
        pairs = [raw[k] for k in ("forward", "backward")]
        if all(isinstance(p, list) and len(p) == 2 and all(isinstance(x, str) and x for x in p) for p in pairs):
            return {"forward": tuple(raw["forward"]), "backward": tuple(raw["backward"])}
    raise NetworkFileError(f"{ctx}: align = {raw!r}; use {form}")


def _check_prefixes(
    where: str,
    recordings: tuple[RecordingSpec, ...],
    blocks: list[Block],
    derived: dict[str, DerivedSignal],
    clock: str | None,
) -> None:
    """In a network of several logs, every recorded signal is ``recording:signal`` with a known recording."""
    from pocli.multilog import split_signal

    names = [r.name for r in recordings]

    def check(what: str, signal: str) -> None:
        if signal in derived:
            return
        split = split_signal(signal)
        if split is None:
            raise NetworkFileError(
                f"{where}: {what} names the signal {signal!r} without its recording; in a network of several "
                f"[[recording]] tables write RECORDING:SIGNAL, e.g. {names[0] + ':' + signal!r}"
            )
        if split[0] not in names:
            raise NetworkFileError(
                f"{where}: {what} names the signal {signal!r} of the recording {split[0]!r}, which no "
                f"[[recording]] is{_near(split[0], names)}; recordings: {', '.join(names)}"
            )

    for b in blocks:
        for p in b.ports:
            for s in (*p.force, *p.velocity, *p.position):
                check(f"port {p.key!r}", s)
        if b.storage is not None and b.storage.signal is not None:
            check(f"block {b.name!r} storage", b.storage.signal)
    for d in derived.values():
        for s in d.sources:
            check(f"[signals.{d.name}]", s)
    if clock:
        check("[audit] clock", clock)
    for r in recordings:
        for pair in r.align.values():
            for s in pair:
                check(f"[[recording]] {r.name!r} align", s)


def _window(ctx: str, table: dict[str, Any]) -> Window | None:
    """The ``window_s``/``reset``/``f_free``/``t_free`` keys of ``table`` as a :class:`Window` (None when none)."""
    if not any(k in table for k in _WINDOW_KEYS):
        return None
    window_s = None
    if "window_s" in table:
        window_s = finite_number(table["window_s"], f"{ctx} window_s", NetworkFileError, positive=True)
    reset = table.get("reset", "none")
    if reset not in ("none", "free_motion"):
        raise NetworkFileError(f'{ctx} reset = {reset!r}; use "free_motion" (with f_free and t_free) or "none"')
    free = {
        k: finite_number(table[k], f"{ctx} {k}", NetworkFileError, minimum=0.0)
        for k in ("f_free", "t_free")
        if k in table
    }
    if reset == "free_motion" and len(free) != 2:
        raise NetworkFileError(f'{ctx} reset = "free_motion" needs f_free (N) and t_free (s)')
    if reset != "free_motion" and free:
        raise NetworkFileError(f'{ctx} f_free and t_free apply to reset = "free_motion" only; set it or remove them')
    if window_s is None and reset == "none":
        raise NetworkFileError(f'{ctx}: give window_s = SECONDS or reset = "free_motion" (or neither)')
    return Window(window_s, str(reset), free.get("f_free"), free.get("t_free"))


def _check_storage_port(ctx: str, storage: Storage, ports: list[Port] | tuple[Port, ...]) -> Port | None:
    """The port whose axes are the URDF joints (None for other forms), or a NetworkFileError."""
    if storage.urdf is None:
        if storage.port is not None or storage.joints:
            raise NetworkFileError(f"{ctx}: storage port and joints belong to the urdf form")
        return None
    names = [p.name for p in ports]
    if storage.port is not None:
        if storage.port not in names:
            raise NetworkFileError(
                f"{ctx}: storage port {storage.port!r} is not one of its ports{_near(storage.port, names)}"
            )
        chosen = next(p for p in ports if p.name == storage.port)
    elif len(ports) == 1:
        chosen = ports[0]
    else:
        with_position = [p for p in ports if p.position]
        if len(with_position) != 1:
            raise NetworkFileError(
                f"{ctx}: storage urdf: say which port carries the joints with "
                f'storage = {{ urdf = "...", port = "{names[0]}" }}'
            )
        chosen = with_position[0]
    if not chosen.position:
        raise NetworkFileError(
            f"{ctx}: storage urdf needs the joint angles: give port {chosen.name!r} position = [...] "
            "(one signal per joint, in rad) beside its force and velocity"
        )
    if storage.joints and len(storage.joints) != len(chosen.velocity) and len(chosen.velocity) > 1:
        raise NetworkFileError(
            f"{ctx}: storage joints names {len(storage.joints)} joints but port {chosen.name!r} has "
            f"{len(chosen.velocity)} axes; give one URDF joint name per axis"
        )
    return chosen


_CHECK_LINE = re.compile(r"^\s*direction\s*=[^#]*#\s*CHECK\b")
_TABLE_LINE = re.compile(r"^\s*\[\[\s*(block(?:\s*\.\s*port)?)\s*\]\]")


def unchecked_directions(text: str) -> tuple[str, ...]:
    """The ports (``block.port``) of a network file's text whose ``direction`` line ends in ``# CHECK``.

    Reads the lines as ``pocli inspect --emit-network`` writes them: a
    ``[[block]]`` table with its ``name``, then its ``[[block.port]]`` tables
    (a port without a name is ``p1``, ``p2`` ... as the parser names it).
    """
    import tomllib

    out: list[str] = []
    block, port, ports_seen, in_port = "", "", 0, False
    pending = False

    def flush() -> None:
        if pending and block:
            out.append(f"{block}.{port or f'p{ports_seen}'}")

    for line in text.splitlines():
        table = _TABLE_LINE.match(line)
        if table:
            flush()
            pending = False
            if table.group(1) == "block":
                block, port, ports_seen = "", "", 0
            else:
                port, ports_seen = "", ports_seen + 1
            in_port = table.group(1) != "block"
            continue
        if re.match(r"^\s*name\s*=", line):
            try:
                name = tomllib.loads(line).get("name")
            except tomllib.TOMLDecodeError:
                continue
            if isinstance(name, str):
                if in_port:
                    port = name
                else:
                    block = name
        elif in_port and _CHECK_LINE.match(line):
            pending = True
    flush()
    return tuple(out)


def parse_port_spec(spec: str) -> Block:
    """``NAME[:out]=FORCE,VELOCITY`` -> a one-port block (direction ``into`` unless ``:out``).

    Axes are separated by ``;``: ``ve=fx;fy;fz,vx;vy;vz``.
    """
    form = (
        "use NAME=FORCE,VELOCITY (axes joined by ';', e.g. ve=fx;fy;fz,vx;vy;vz; "
        "NAME:out=... for a force the block applies)"
    )
    if "=" not in spec:
        raise UsageError(f"--port {spec!r}: {form}")
    head, _, body = spec.partition("=")
    name, _, direction = head.partition(":")
    direction = direction or "into"
    if not _NAME.match(name):
        raise UsageError(f"--port {spec!r}: the block name {name!r} must be letters, digits, _ and -")
    if direction not in ("into", "out"):
        raise UsageError(f"--port {spec!r}: the direction must be :into or :out, not :{direction}")
    parts = body.split(",")
    if len(parts) != 2 or not all(parts):
        raise UsageError(f"--port {spec!r}: {form}")
    force = tuple(s.strip() for s in parts[0].split(";"))
    velocity = tuple(s.strip() for s in parts[1].split(";"))
    if not all(force) or not all(velocity):
        raise UsageError(f"--port {spec!r}: an axis name is empty; {form}")
    if len(force) != len(velocity):
        raise UsageError(f"--port {spec!r}: {len(force)} force axes but {len(velocity)} velocity axes")
    return Block(name, "other", (Port(name, "p1", force, velocity, direction),))


def sidecars_for(path: Path) -> list[Path]:
    """The network files beside a run, the one pocli uses first: ``run.csv.pocli.toml``, ``run.pocli.toml``.

    The full name wins, so ``run.csv`` and ``run.mcap`` of the same run can each
    have their own (their signals are named differently).
    """
    base = path.name.rstrip("/")
    stem = base[: -len(path.suffix)] if path.suffix else base
    out: list[Path] = []
    for cand in (path.with_name(base + ".pocli.toml"), path.with_name(stem + ".pocli.toml")):
        if cand.is_file() and cand not in out:
            out.append(cand)
    return out


def sidecar_for(path: Path) -> Path | None:
    """The network file beside a run that pocli uses (the first of :func:`sidecars_for`), or None."""
    found = sidecars_for(path)
    return found[0] if found else None


def _near(name: str, options: Any) -> str:
    from difflib import get_close_matches

    close = get_close_matches(name, list(options), n=3)
    return f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""


def _median_step(s: Signal) -> int:
    return int(s.median_step_ns())


def _hold(s: Signal, t: npt.NDArray[np.int64]) -> tuple[FloatArray, int, float, float]:
    """Values of ``s`` at times ``t`` by causal zero-order hold.

    Returns the values, how many ticks were held (no sample of ``s`` at that
    tick), and the mean and largest age of the value used (s): the skew a
    consumer of the held signal sees.
    """
    if s.t_ns.shape == t.shape and np.array_equal(s.t_ns, t):
        return s.values, 0, 0.0, 0.0
    idx = np.maximum(np.searchsorted(s.t_ns, t, side="right") - 1, 0)
    age = t - s.t_ns[idx]
    held = int(np.count_nonzero(age))
    return np.ascontiguousarray(s.values[idx]), held, float(age.mean()) * 1e-9, float(age.max()) * 1e-9


def _as2d(a: FloatArray) -> FloatArray:
    return a.reshape(-1, 1) if a.ndim == 1 else a


def _compute_derived(where: str, d: DerivedSignal, sources: list[Signal]) -> Signal:
    unit = parse_unit(d.unit).si if d.unit else ""
    factor = parse_unit(d.unit).factor if d.unit else 1.0
    if d.op == "stack":
        base = sources[0]
        for s in sources:
            if s.dim != 1:
                raise NetworkFileError(
                    f"{where}: {d.name!r} stacks {s.name!r}, which has {s.dim} axes; stack 1-D signals"
                )
        if all(s.t_ns.shape == base.t_ns.shape and np.array_equal(s.t_ns, base.t_ns) for s in sources):
            t = base.t_ns
            cols = [s.values for s in sources]
        else:
            t = max(sources, key=len).t_ns
            t = t[t >= max(int(s.t_ns[0]) for s in sources)]
            cols = [_hold(s, t)[0] for s in sources]
        values = np.column_stack(cols) * (d.scale * factor)
        units = {s.unit for s in sources}
        return Signal(
            d.name, t, values, unit or (units.pop() if len(units) == 1 else ""), axes=tuple(s.name for s in sources)
        )
    src = sources[0]
    if d.op == "velocity":
        if src.unit and src.unit not in ("m", "rad"):
            raise NetworkFileError(
                f"{where}: {d.name!r} derives a velocity from {src.name!r}, which is in {src.unit}, not a position"
            )
        x = src.values * (d.scale * factor)
        v = np.zeros_like(x)
        dt = np.diff(src.t_ns).astype(np.float64) * 1e-9
        v[1:] = np.diff(x, axis=0) / (dt if x.ndim == 1 else dt[:, None])
        vunit = {"m": "m/s", "rad": "rad/s"}.get(src.unit, "")
        return Signal(d.name, src.t_ns, v, vunit, axes=src.axes)
    return Signal(d.name, src.t_ns, src.values * (d.scale * factor), unit or src.unit, axes=src.axes)


_POWER_PAIRS = {("N", "m/s"), ("N*m", "rad/s")}
_WORK_PAIRS = {("N", "m"), ("N*m", "rad")}


def _work_units(force_unit: str, position_unit: str) -> bool:
    """Whether force times displacement is a work (a signal with no stated unit is taken as SI)."""
    if not position_unit:
        return True
    if position_unit not in ("m", "rad"):
        return False
    return not force_unit or (force_unit, position_unit) in _WORK_PAIRS


def _check_units(where: str, bp: BoundPort) -> None:
    fu, vu = bp.force_unit, bp.velocity_unit
    if fu and vu and (fu, vu) not in _POWER_PAIRS:
        raise NetworkFileError(
            f"{where}: port {bp.port.key!r} pairs a force in {fu} with a velocity in {vu}; "
            "force*velocity is a power only for N with m/s or N*m with rad/s"
        )
