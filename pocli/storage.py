"""The energy a block stores, S(n), for a storage-aware observer (docs/robots.md, docs/method.md).

A block that stores energy (an arm in gravity, a spring) is passive with the
storage S when the energy that went into it covers what it holds:
``E(n) >= S(n) - S(0)``, the paper's Definition 1 with its initial energy
E(0) taken from the state. The observer then reports the dissipated energy
``D(n) = E(n) - (S(n) - S(0)) + E0``, where ``E0`` is the block's
``initial_energy_J`` (0 unless declared; with only ``initial_energy_J``, S is
constant and ``D = E + E0``, Definition 1 literally).

S comes from one of :class:`pocli.network.Storage`'s forms: a recorded signal
(J), or a URDF rigid-body model whose kinetic plus potential energy pinocchio
computes from the port's joint angles (rad) and velocities (rad/s). pinocchio is
the optional extra ``pocli[robot]``, imported only here and only for a URDF.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pocli.errors import NetworkFileError
from pocli.network import Block, BoundNetwork, BoundPort, Storage

__all__ = ["StorageSeries", "block_storage", "urdf_energy"]

FloatArray = npt.NDArray[np.float64]


@dataclass
class StorageSeries:
    """S(n) of one block on the network's clock.

    ``delta`` is ``S(n) - S(0)`` (zeros when only ``initial_energy_J`` is given);
    ``start_J``/``end_J`` are S at the first and last sample; ``notes`` are
    ``(code, message, evidence)`` for findings (joints held at zero, joints
    matched by order).
    """

    block: str
    storage: Storage
    delta: FloatArray
    start_J: float
    end_J: float
    notes: list[tuple[str, str, dict[str, Any]]] = field(default_factory=list)

    @property
    def initial_energy_J(self) -> float:
        return self.storage.initial_energy_J


def block_storage(bound: BoundNetwork, block: Block) -> StorageSeries:
    """S(n) of ``block`` (which must have a storage) on ``bound``'s clock."""
    storage = block.storage
    if storage is None:
        raise ValueError(f"block {block.name!r} declares no storage")
    n = bound.t_ns.shape[0]
    notes: list[tuple[str, str, dict[str, Any]]] = []
    if storage.signal is not None:
        s = bound.storage_signals[block.name]
    elif storage.urdf is not None:
        where = f"network {bound.network.source!r}: block {block.name!r}"
        bp = _joint_port(where, bound, block, storage)
        s = urdf_energy(where, storage, bp, notes)
    else:
        z = np.zeros(n)
        return StorageSeries(block.name, storage, z, 0.0, 0.0, notes)
    delta = s - s[0]
    return StorageSeries(block.name, storage, delta, float(s[0]), float(s[-1]), notes)


def _joint_port(where: str, bound: BoundNetwork, block: Block, storage: Storage) -> BoundPort:
    keys = {p.name: p.key for p in block.ports}
    if storage.port is not None:
        if storage.port not in keys:
            raise NetworkFileError(f"{where}: storage port {storage.port!r} is not one of its ports")
        return bound.port(keys[storage.port])
    if len(block.ports) == 1:
        return bound.port(block.ports[0].key)
    with_position = [p for p in block.ports if p.position]
    if len(with_position) != 1:
        raise NetworkFileError(f'{where}: storage urdf: say which port carries the joints with port = "..."')
    return bound.port(with_position[0].key)


def _pinocchio() -> Any:
    try:
        import pinocchio
    except ImportError as err:
        raise NetworkFileError(
            "a storage = { urdf = ... } needs pinocchio, which is not installed: pip install 'pocli[robot]'"
        ) from err
    return pinocchio


_KEY = re.compile(r"\[([^\]]+)\]$")


def _candidates(name: str) -> tuple[str, ...]:
    """The names an axis may go by in a URDF: itself, the index in ``x[name]``, the part after the last . or /."""
    out = [name]
    m = _KEY.search(name)
    if m:
        out.append(m.group(1))
    tail = re.split(r"[./]", name)[-1]
    if tail:
        out.append(tail)
    return tuple(out)


def _load_model(where: str, path: Path) -> Any:
    pin = _pinocchio()
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise NetworkFileError(f"{where}: storage urdf {str(path)!r} cannot be read: {err}") from err
    try:
        return pin.buildModelFromXML(text)
    except (ValueError, RuntimeError) as err:
        raise NetworkFileError(
            f"{where}: storage urdf {str(path)!r} is not a URDF pinocchio can read ({err}); check the file"
        ) from err


def urdf_energy(
    where: str, storage: Storage, bp: BoundPort, notes: list[tuple[str, str, dict[str, Any]]] | None = None
) -> FloatArray:
    """Kinetic plus potential energy of the URDF model along the port's joint angles and velocities (J).

    Axis ``i`` of the port is the URDF joint ``storage.joints[i]``, else the
    joint named like the axis (the port's velocity, force or position names, or
    the axes of the bound signal, e.g. a JointState's ``name[]``), else, when
    the port has as many axes as the model has one-degree-of-freedom joints, the
    model's joints in order (a note says so). The model's other joints are held
    at zero (a note names them). Angles in rad, velocities in rad/s (prismatic
    joints: m, m/s).
    """
    notes = notes if notes is not None else []
    path = storage.urdf
    if path is None:
        raise ValueError("storage has no urdf")
    if bp.position is None:
        raise NetworkFileError(
            f"{where}: storage urdf needs the joint angles: give port {bp.port.name!r} position = [...] (rad)"
        )
    pin = _pinocchio()
    model = _load_model(where, path)
    movable = [j for j in range(1, model.njoints) if model.joints[j].nv == 1]
    names = [str(model.names[j]) for j in movable]
    others = [str(model.names[j]) for j in range(1, model.njoints) if model.joints[j].nv > 1]
    if others:
        raise NetworkFileError(
            f"{where}: storage urdf {str(path)!r} has joint(s) {', '.join(others)} with more than one degree of "
            "freedom (floating or spherical); pocli models arms of revolute, continuous and prismatic joints"
        )
    d = bp.dim
    order = _joint_order(where, storage, bp, names, notes)
    for k in order:
        kind = str(model.joints[movable[k]].shortname())
        prismatic = "JointModelP" in kind
        unit = bp.velocity_unit
        expected = "m/s" if prismatic else "rad/s"
        if unit and unit != expected:
            raise NetworkFileError(
                f"{where}: the URDF joint {names[k]!r} is {'prismatic' if prismatic else 'revolute'} but the "
                f"port's velocity is in {unit}; give it in {expected}"
            )
    held = [names[k] for k in range(len(names)) if k not in order]
    if held:
        notes.append(
            (
                "storage_joints_held",
                f"the URDF {path.name!r} has {len(held)} joint(s) the port does not carry ({', '.join(held)}); "
                "pocli held them at zero to compute the stored energy: if they moved, S is wrong",
                {"joints": held, "urdf": str(path)},
            )
        )
    q0 = pin.neutral(model)
    data = model.createData()
    x = bp.position
    v = bp.velocity
    n = x.shape[0]
    out = np.empty(n)
    q = q0.copy()
    qd = np.zeros(model.nv)
    idx_q = [int(model.joints[movable[k]].idx_q) for k in order]
    idx_v = [int(model.joints[movable[k]].idx_v) for k in order]
    wrapped = [int(model.joints[movable[k]].nq) == 2 for k in order]  # continuous: (cos, sin)
    if not (np.isfinite(x).all() and np.isfinite(v).all()):
        raise NetworkFileError(
            f"{where}: the port {bp.port.key!r} has non-finite joint angles or velocities; the stored energy "
            "needs every sample (drop or fill those rows)"
        )
    for i in range(n):
        for a in range(d):
            if wrapped[a]:
                q[idx_q[a]] = np.cos(x[i, a])
                q[idx_q[a] + 1] = np.sin(x[i, a])
            else:
                q[idx_q[a]] = x[i, a]
            qd[idx_v[a]] = v[i, a]
        out[i] = pin.computeKineticEnergy(model, data, q, qd) + pin.computePotentialEnergy(model, data, q)
    return out


def _joint_order(
    where: str, storage: Storage, bp: BoundPort, names: list[str], notes: list[tuple[str, str, dict[str, Any]]]
) -> list[int]:
    """Index into ``names`` (the model's one-dof joints) of each axis of the port."""
    d = bp.dim
    lookup = {n: i for i, n in enumerate(names)}
    if storage.joints:
        if len(storage.joints) != d:
            raise NetworkFileError(
                f"{where}: storage joints names {len(storage.joints)} joints for a port of {d} axes; give one each"
            )
        missing = [j for j in storage.joints if j not in lookup]
        if missing:
            raise NetworkFileError(
                f"{where}: storage joints {', '.join(map(repr, missing))} are not joints of the URDF "
                f"{str(storage.urdf)!r}; its joints: {', '.join(names)}"
            )
        return [lookup[j] for j in storage.joints]
    lists = [bp.axes, bp.port.velocity, bp.port.force, bp.port.position, bp.position_axes]
    for axes in lists:
        if len(axes) != d:
            continue
        found = []
        for a in axes:
            hit = next((lookup[c] for c in _candidates(a) if c in lookup), None)
            found.append(hit)
        if all(h is not None for h in found) and len(set(found)) == d:
            return [int(h) for h in found if h is not None]
    if d == len(names):
        notes.append(
            (
                "storage_joints_by_order",
                f"the port's axes ({', '.join(bp.axes or bp.port.velocity)}) are not URDF joint names, so pocli took "
                f"them as the URDF's joints in order ({', '.join(names)}); give storage joints = [...] to say so",
                {"joints": names},
            )
        )
        return list(range(d))
    raise NetworkFileError(
        f"{where}: the port's {d} axes do not name joints of the URDF {str(storage.urdf)!r} (its joints: "
        f"{', '.join(names)}); give storage = {{ urdf = ..., joints = [...] }} with one joint per axis"
    )
