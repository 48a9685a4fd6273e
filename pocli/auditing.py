"""The audit: reader -> Recording -> Network.bind -> observe -> diagnose -> AuditResult."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pocli._jit import WARM_UP_BYTES
from pocli._schema import SCHEMA_VERSION
from pocli.errors import NetworkFileError, RecordingError, UsageError
from pocli.findings import Finding, diagnose
from pocli.network import Block, BoundNetwork, Network, NetworkOrigin, sidecars_for
from pocli.observer import Figures, Observation, Tolerances, load_compiled, observe
from pocli.recording import Recording

if TYPE_CHECKING:
    import pandas as pd

    from pocli.teleop import ChannelFigures

__all__ = ["SCHEMA_VERSION", "AuditResult", "audit", "audit_file", "resolve_network", "unchecked_warning"]

_VERDICT_ORDER = {"passive": 0, "marginal": 1, "active": 2}


@dataclass
class AuditResult:
    """Everything an audit found; reports and the gate read this, never the file."""

    source: str
    recording: Recording
    network: Network
    bound: BoundNetwork
    observation: Observation
    findings: list[Finding]
    tolerances: Tolerances
    metadata: dict[str, str] = field(default_factory=dict)
    channels: list[ChannelFigures] = field(default_factory=list)
    """The TDPN observer of each ``channel`` block (docs/teleoperation.md)."""

    @property
    def blocks(self) -> list[Figures]:
        return self.observation.blocks

    @property
    def ports(self) -> list[Figures]:
        return self.observation.ports

    @property
    def links(self) -> list[Figures]:
        return self.observation.links

    @property
    def verdict(self) -> str:
        """The worst verdict of any block or link, and of any channel's TDPN observer (docs/teleoperation.md).

        A channel can keep its plain PO passive while energy leaves one end
        before it entered the other; the run is then not passive either.
        """
        verdicts = [f.verdict for f in self.blocks + self.links] + [c.verdict for c in self.channels]
        return max(verdicts, key=_VERDICT_ORDER.__getitem__, default="passive")

    @property
    def samples(self) -> int:
        return int(self.bound.t_ns.shape[0])

    @property
    def duration_s(self) -> float:
        t = self.bound.t_ns
        return float((t[-1] - t[0]) * 1e-9) if t.size else 0.0

    @property
    def sample_rate_hz(self) -> float:
        step = self.bound.median_step_ns() * 1e-9  # the observer's dt_0, measured once
        return 1.0 / step if step > 0 else 0.0

    def block(self, name: str) -> Figures:
        for f in self.blocks + self.links:
            if f.name == name:
                return f
        raise KeyError(name)

    def to_dict(self) -> dict[str, Any]:
        """The JSON document of docs/schema.md; :func:`pocli.results.load_documents` reads it back."""
        from pocli import __version__

        obs = self.observation
        return {
            "schema_version": SCHEMA_VERSION,
            "pocli_version": __version__,
            "source": self.source,
            "format": self.recording.metadata.get("format", ""),
            "network_source": self.network.source,
            "network_origin": network_origin(self.network),
            "verdict": self.verdict,
            "duration_s": self.duration_s,
            "samples": self.samples,
            "sample_rate_hz": self.sample_rate_hz,
            "clock": self.bound.clock,
            "max_gap_s": obs.clock.max_gap_s if math.isfinite(obs.clock.max_gap_s) else None,
            "gaps_split": int(obs.clock.gaps.size),
            "gap_time_s": obs.clock.gap_time_s,
            "time": {
                "unit": self.recording.metadata.get("time_unit", ""),
                "unit_source": self.recording.metadata.get("time_unit_source", ""),
            },
            "tolerances": {
                "tol_abs_J": self.tolerances.tol_abs_J,
                "tol_rel": self.tolerances.tol_rel,
                "tol_residual_rel": self.tolerances.tol_residual_rel,
            },
            "blocks": [f.to_dict() for f in obs.blocks],
            "links": [f.to_dict() for f in obs.links],
            "ports": [f.to_dict() for f in obs.ports],
            "open_ports": list(obs.open_ports),
            "tellegen_residual_J": obs.residual_J,
            "tellegen_residual_final_J": obs.residual_final_J,
            "tellegen_residual_rel": obs.residual_rel,
            "total_flow_J": obs.total_flow_J,
            "findings": [f.to_dict() for f in self.findings],
            **self._teleop_dict(),
        }

    def _teleop_dict(self) -> dict[str, Any]:
        """``clocks`` (a run of several logs) and ``channels`` (channel blocks), only when there are any."""
        out: dict[str, Any] = {}
        if self.recording.clocks:
            out["clocks"] = [c.to_dict() for c in self.recording.clocks]
        if self.channels:
            out["channels"] = [c.to_dict() for c in self.channels]
        return out

    def to_json(self, indent: int | None = 2) -> str:
        import json

        return json.dumps(self.to_dict(), indent=indent, allow_nan=False)

    def to_frame(self) -> pd.DataFrame:
        """One row per block, link and port with its figures (pandas).

        ``raw_verdict`` is the raw PO's verdict (``verdict`` itself for a block without a
        storage); ``dissipated_*`` are NaN there.
        """
        import pandas as pd

        rows = []
        for role, figs in (("block", self.blocks), ("link", self.links), ("port", self.ports)):
            for f in figs:
                rows.append(
                    {
                        "role": role,
                        "name": f.name,
                        "kind": f.kind,
                        "verdict": f.verdict,
                        "energy_final_J": f.energy_final_J,
                        "energy_min_J": f.energy_min_J,
                        "energy_min_time_s": f.energy_min_time_s,
                        "generated_max_J": f.generated_max_J,
                        "flow_J": f.flow_J,
                        "active_intervals": len(f.active_intervals),
                        "raw_verdict": f.storage.raw_verdict if f.storage else f.verdict,
                        "dissipated_min_J": f.storage.dissipated_min_J if f.storage else float("nan"),
                        "dissipated_final_J": f.storage.dissipated_final_J if f.storage else float("nan"),
                    }
                )
        return pd.DataFrame(rows).set_index("name")

    def energy_frame(self) -> pd.DataFrame:
        """The observers' E(n) over time, one column per port, block and link (pandas).

        A block with a storage adds ``storage:NAME`` (S(n) - S(0)) and ``dissipated:NAME`` (D(n)); a block
        or link with a window or reset (``[audit] window_s``) ``window:NAME`` (its windowed PO E_W(n)).
        """
        import pandas as pd

        obs = self.observation
        cols: dict[str, Any] = {}
        cols.update({f"port:{k}": v for k, v in obs.port_energy.items()})
        for k in obs.port_energy:  # E_in(n) = sum max(p, 0) dt, E_out(n) = sum max(-p, 0) dt
            cols[f"in:{k}"], cols[f"out:{k}"] = obs.energy_in_out(k)
        cols.update({f"block:{k}": v for k, v in obs.block_energy.items()})
        cols.update({f"link:{k}": v for k, v in obs.link_energy.items()})
        cols.update({f"storage:{k}": v for k, v in obs.block_storage.items()})  # S(n) - S(0)
        cols.update({f"dissipated:{k}": v for k, v in obs.block_dissipated.items()})  # D(n)
        cols.update({f"window:{k}": v for k, v in obs.window_energy.items()})  # E_W(n), [audit] window_s/reset
        cols["tellegen_residual"] = obs.residual
        return pd.DataFrame(cols, index=pd.Index(obs.clock.t_s, name="time_s"))


def audit(recording: Recording, network: Network, tolerances: Tolerances | None = None) -> AuditResult:
    """Audit a recording against a network: per-port and per-block observers, Tellegen check, findings.

    >>> import pocli
    >>> net = pocli.Network.from_toml("sample_logs/wall-sine.pocli.toml")  # doctest: +SKIP
    >>> pocli.audit(net.read("sample_logs/wall-sine.csv"), net).to_frame()  # doctest: +SKIP

    ``net.read(path)`` reads the run as the network's ``[recording]`` table says
    (units, time unit), as ``pocli audit`` does, and gives the CLI's figures.

    Raises
    ------
    UsageError
        If ``recording`` was not read as the network's ``[recording]`` table says
        (:meth:`Network.unread_options`: ``pocli.read(path)`` of a run whose
        velocity is in mm/s): its energies would be wrong, not just different.
    """
    unread = network.unread_options(recording)
    if unread:
        raise UsageError(
            f"the recording {recording.source!r} was not read as the network {network.source!r} says in "
            f"[recording]: {'; '.join(unread)}; its energies would be wrong: read it with net.read(path) "
            "(what pocli audit does), or give Recording.from_frame/from_arrays the same time_unit and units"
        )
    return _audit(recording, network, tolerances)


def _audit(recording: Recording, network: Network, tolerances: Tolerances | None) -> AuditResult:
    tol = tolerances or _tolerances_from(network)
    bound = network.bind(recording)
    obs = observe(bound, tol)
    found = diagnose(bound, obs, [*recording.issues, *bound.issues], tol)
    channels: list[ChannelFigures] = []
    if recording.clocks or any(b.kind == "channel" for b in network.blocks):  # several logs, or a channel
        from pocli.teleop import channel_findings, observe_channels

        channels = observe_channels(bound, obs, tol)
        found = [*channel_findings(channels), *found, *_skew_findings(recording, network, tol, channels, obs)]
    meta = dict(recording.metadata)
    return AuditResult(recording.source, recording, network, bound, obs, found, tol, meta, channels)


def _verdicts(obs: Observation, channels: list[ChannelFigures]) -> dict[str, str]:
    out = {f.name: f.verdict for f in obs.blocks + obs.links}
    out.update({f"{c.name} (TDPN)": c.verdict for c in channels})
    return out


def _skew_findings(
    recording: Recording, network: Network, tol: Tolerances, channels: list[ChannelFigures], obs: Observation
) -> list[Finding]:
    """``clock_skew_verdict``: an estimated clock offset moved by its uncertainty changes a verdict."""
    from pocli.teleop import observe_channels, shifted

    found: list[Finding] = []
    base = _verdicts(obs, channels)
    for clock in recording.clocks:
        if clock.how != "estimated" or clock.uncertainty_s <= 0.0:
            continue
        for sign in (-1.0, 1.0):
            moved = shifted(recording, clock.recording, sign * clock.uncertainty_s)
            bound = network.bind(moved)
            o = observe(bound, tol)
            now = _verdicts(o, observe_channels(bound, o, tol))
            changed = {k: (base[k], w) for k, w in now.items() if k in base and base[k] != w}
            if changed:
                name, (was, after) = next(iter(changed.items()))
                found.append(
                    Finding(
                        "clock_skew_verdict",
                        name.split(" ")[0],
                        "warning",
                        f"the clock offset of {clock.recording!r} was estimated as {clock.offset_s:.6g} s +- "
                        f"{clock.uncertainty_s:.3g} s; moved by {sign * clock.uncertainty_s:+.3g} s, {name} reads "
                        f"{after} instead of {was}: the verdict depends on the clock alignment; declare "
                        "clock_offset_s from a shared time source, or log at a higher rate",
                        {
                            "recording": clock.recording,
                            "offset_s": clock.offset_s,
                            "uncertainty_s": clock.uncertainty_s,
                            "shift_s": sign * clock.uncertainty_s,
                            "changed": {k: list(v) for k, v in changed.items()},
                        },
                    )
                )
                break
    return found


def _tolerances_from(network: Network, **override: float | None) -> Tolerances:
    values: dict[str, float] = {k: float(v) for k, v in network.settings.items()}
    values.update({k: float(v) for k, v in override.items() if v is not None})
    return Tolerances(**values)


def joint_blocks(topics: list[str], urdf: str | Path | None = None) -> list[Block]:
    """One ``robot`` block per JointState topic of ``--joint-ports TOPIC[:out]`` (:func:`pocli.inspect.joint_block`).

    The direction defaults to ``into`` the driven side: ``effort * velocity > 0``
    is power the actuators put into the arm and what it touches, so an active
    arm is one the load pushed energy back into through the joints (their sum).
    ``urdf`` (``--urdf``) is the storage of the one arm: the rigid-body model's
    energy (docs/robots.md).
    """
    from pocli.inspect import joint_block

    if urdf is not None and len(topics) != 1:
        raise UsageError(
            "--urdf attaches a rigid-body model to the arm of one --joint-ports topic"
            + (
                "; give --joint-ports TOPIC with it (or declare storage = { urdf = ... } on a block of a network file)"
                if not topics
                else f", not {len(topics)}; for several arms declare storage = {{ urdf = ... }} per block "
                "in a network file"
            )
        )
    out = []
    for item in topics:
        topic, _, direction = item.partition(":")
        if direction not in ("", "into", "out"):
            raise UsageError(f"--joint-ports {item!r}: the direction must be :into or :out")
        out.append(joint_block(topic, direction or "into", urdf=urdf))
    return out


def resolve_network(
    path: Path,
    network: str | Path | None,
    ports: list[str] | None,
    joint_ports: list[str] | None = None,
    urdf: str | Path | None = None,
) -> Network:
    """The network for ``path``: ``--network``, else ``--port``/``--joint-ports`` specs, else the sidecar file.

    The network's :attr:`~pocli.network.Network.origin` says which, and which other
    sidecar files beside the run were passed over (``RUN.csv.pocli.toml`` wins over
    ``RUN.pocli.toml``).
    """
    if network is not None and (ports or joint_ports):
        raise UsageError("give either --network or --port/--joint-ports, not both")
    if urdf is not None and not joint_ports:
        joint_blocks([], urdf)  # the one error for --urdf without --joint-ports
    if network is not None:
        net = Network.from_toml(network)
        net.origin = NetworkOrigin(str(Path(network)), "--network")
        return net
    if ports or joint_ports:
        return Network.from_port_specs(list(ports or []), joint_blocks(joint_ports or [], urdf))
    found = sidecars_for(path)
    if not found:
        from pocli.inspect import no_network_hint

        raise NetworkFileError(f"{str(path)!r} has no network description: {no_network_hint(path)}")
    net = Network.from_toml(found[0])
    net.origin = NetworkOrigin(str(found[0]), "sidecar", tuple(str(p) for p in found[1:]))
    return net


def network_origin(network: Network) -> dict[str, Any]:
    """The JSON ``network_origin`` object: ``path``, ``how``, ``ignored`` (docs/schema.md)."""
    origin = network.origin or NetworkOrigin(network.source, "inline")
    return {**origin.to_dict(), "unchecked_directions": list(network.unchecked_directions)}


def unchecked_warning(network: Network) -> str:
    """The warning for a network whose directions still carry ``# CHECK`` (``""`` when none does)."""
    return unchecked_text(network.source, network.unchecked_directions)


def unchecked_text(source: str, ports: tuple[str, ...] | list[str]) -> str:
    """:func:`unchecked_warning` from an audit document's ``network_source`` and ``unchecked_directions``."""
    if not ports:
        return ""
    n = len(ports)
    named = ", ".join(ports[:4]) + (f" and {n - 4} more" if n > 4 else "")
    return (
        f"the direction of {n} port{'s' if n != 1 else ''} in {source} still carr{'ies' if n == 1 else 'y'} "
        f"'# CHECK' (never checked since `pocli inspect --emit-network` wrote it): {named}; a wrong "
        "direction flips the sign of that port's energy and so its verdict: set each to \"into\" or \"out\" "
        "(docs/quickstart.md) and delete the '# CHECK'"
    )


def audit_file(
    path: str | Path,
    network: str | Path | Network | None = None,
    ports: list[str] | None = None,
    *,
    joint_ports: list[str] | None = None,
    urdf: str | Path | None = None,
    time_source: str | None = None,
    time_column: str | None = None,
    time_unit: str | None = None,
    rate_hz: float | None = None,
    tol_abs_J: float | None = None,
    tol_rel: float | None = None,
    tol_residual_rel: float | None = None,
) -> AuditResult:
    """Read ``path`` and audit it (what ``pocli audit FILE`` does).

    The network is ``network`` (a file or a :class:`Network`), else the quick
    ``ports`` specs (and ``joint_ports`` topics, ``urdf`` the storage of their
    arm), else the sidecar ``FILE.pocli.toml`` beside the run.
    """
    p = Path(path)
    if not p.exists():
        raise RecordingError(f"{str(p)!r} does not exist; check the path")
    several = p.suffix == ".toml" and network is None and not ports and not joint_ports
    if several:  # a network file that names its own logs ([[recording]] tables) is the run
        net = Network.from_toml(p)
        if not net.recordings:
            raise NetworkFileError(
                f"{str(p)!r} is a network file without [[recording]] tables; audit the run it describes "
                "(RUN.csv with --network, or its sidecar), or name the logs in [[recording]] tables"
            )
    else:
        net = network if isinstance(network, Network) else resolve_network(p, network, ports, joint_ports, urdf)
    run = None if several else p
    if run is not None and run.is_file() and run.stat().st_size >= WARM_UP_BYTES:
        load_compiled()  # numba's import and cache, while the file is read
    recording = net.read(run, time_source=time_source, time_column=time_column, time_unit=time_unit, rate_hz=rate_hz)
    tol = _tolerances_from(net, tol_abs_J=tol_abs_J, tol_rel=tol_rel, tol_residual_rel=tol_residual_rel)
    return _audit(recording, net, tol)  # --time-unit/--time-column may override [recording]: read as asked
