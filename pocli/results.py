"""The JSON documents pocli writes and reads back: their schema and the one typed loader.

:meth:`pocli.auditing.AuditResult.to_dict` and :meth:`pocli.replay.ReplayResult.to_dict`
write these documents (docs/schema.md) with :data:`SCHEMA_VERSION`; this module
holds the version and the fields that are read back (the tables ``*_FIELDS``:
key, type, bound), and :func:`load_documents` / :func:`read_documents` are the only
readers. The gate reads audits, replays and baselines through them, so a figure
that is missing, ``null``, a string, a boolean, NaN or infinite, or an unknown
``schema_version``, is bad input (an exception naming the file, the block and the
figure), never a number that lets a budget pass. A test round-trips the writers'
output through this loader, so writer and reader cannot drift.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pocli._schema import SCHEMA_VERSION  # the version pocli writes, re-exported
from pocli._values import finite_number
from pocli.errors import PocliError

__all__ = [
    "AUDIT_FIELDS",
    "FAILED_RUN_FIELDS",
    "FIGURE_FIELDS",
    "INTERVAL_FIELDS",
    "READABLE_SCHEMA_VERSIONS",
    "REPLAY_FIELDS",
    "SCHEMA_VERSION",
    "STORAGE_FIELDS",
    "VARIANT_FIELDS",
    "AuditDoc",
    "Document",
    "FailedRun",
    "Field",
    "ReplayDoc",
    "ResultFileError",
    "SubjectFigures",
    "VariantDoc",
    "load_documents",
    "read_documents",
]

READABLE_SCHEMA_VERSIONS: tuple[int, ...] = (1,)
"""The versions this pocli reads back; any other (or none) is refused."""


class ResultFileError(PocliError, ValueError):
    """An audit or replay JSON document cannot be read or does not hold what its schema says."""


Error = Callable[[str], Exception]


@dataclass(frozen=True)
class Field:
    """One field that is read back: its key, type (``string``, ``number``, ``list``) and lower bound."""

    key: str
    type: str
    minimum: float | None = None


# The fields read back, per object. A writer may write more (docs/schema.md lists them all); these must be there.
AUDIT_FIELDS = (
    Field("source", "string"),
    Field("duration_s", "number", 0.0),
    Field("tellegen_residual_rel", "number", 0.0),
    Field("blocks", "list"),
    Field("links", "list"),
)
FIGURE_FIELDS = (
    Field("name", "string"),
    Field("kind", "string"),
    Field("energy_min_J", "number"),
    Field("generated_max_J", "number", 0.0),
    Field("active_intervals", "list"),
)
STORAGE_FIELDS = (
    Field("storage", "string"),
    Field("initial_energy_J", "number", 0.0),
    Field("storage_start_J", "number"),
    Field("storage_end_J", "number"),
    Field("dissipated_final_J", "number"),
    Field("dissipated_min_J", "number"),
    Field("raw_verdict", "string"),
)
"""The fields of a block with a storage (docs/robots.md): all there when ``storage`` is, none otherwise."""
STORAGE_FORMS = ("urdf", "signal", "initial_energy")
VERDICTS = ("passive", "marginal", "active")
INTERVAL_FIELDS = (Field("start_s", "number"), Field("end_s", "number"))
REPLAY_FIELDS = (Field("source", "string"), Field("blocks", "list"), Field("variants", "list"))
VARIANT_FIELDS = (Field("name", "string"), Field("pc_force_peak_N", "number", 0.0))
FAILED_RUN_FIELDS = (Field("source", "string"), Field("error", "string"))


@dataclass(frozen=True)
class SubjectFigures:
    """The figures of one block, link, port or axis that a budget can limit (docs/gate.md).

    ``axes`` are a multi-axis port's per-axis figures (role ``axis``: a robot
    arm's joints, each a share of the arm's energy, not a passivity test).
    """

    name: str
    kind: str
    energy_min_J: float
    generated_max_J: float
    active_intervals: tuple[tuple[float, float], ...]
    role: str = "block"
    axes: tuple[SubjectFigures, ...] = ()
    storage: str | None = None
    """The storage form of a block that declares one (then ``generated_max_J`` and the intervals follow D)."""
    dissipated_min_J: float | None = None
    raw_verdict: str | None = None


@dataclass(frozen=True)
class AuditDoc:
    """One run's audit as read back; ``where`` names the file (and the run) for messages."""

    where: str
    source: str
    duration_s: float
    tellegen_residual_rel: float
    blocks: tuple[SubjectFigures, ...]
    links: tuple[SubjectFigures, ...]
    ports: tuple[SubjectFigures, ...] = ()

    @property
    def subjects(self) -> tuple[SubjectFigures, ...]:
        """Blocks and links: what a ``[[block]]`` rule can match."""
        return self.blocks + self.links


@dataclass(frozen=True)
class VariantDoc:
    """One replayed PC variant: its name and the figures a budget can limit."""

    name: str
    pc_force_peak_N: float


@dataclass(frozen=True)
class ReplayDoc:
    """A replay as read back: the sub-network's blocks and each variant; ``audit`` when the object brought one."""

    where: str
    source: str
    blocks: tuple[str, ...]
    variants: tuple[VariantDoc, ...]
    audit: AuditDoc | None = field(default=None, compare=False)


@dataclass(frozen=True)
class FailedRun:
    """A run of a multi-run document that could not be audited: ``{"source": ..., "error": ...}``."""

    where: str
    source: str
    error: str


Document = AuditDoc | ReplayDoc | FailedRun


def read_documents(path: str | Path, what: str = "audit result", error: Error = ResultFileError) -> list[Document]:
    """Read a JSON file written by ``pocli audit --json`` or ``pocli replay --json`` (see :func:`load_documents`).

    ``what`` names the file's role in messages (``"baseline"``); ``error`` is the
    exception raised, with one sentence naming the file.
    """
    p = Path(path)
    where = f"{what} {str(p)!r}"
    try:
        if p.exists() and not p.is_file():
            raise error(f"{where} is not a regular file; give a JSON file written by pocli audit --json")
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        raise error(f"{where} does not exist") from err
    except OSError as err:
        raise error(f"{where} cannot be read: {err.strerror or err}") from err
    except UnicodeDecodeError as err:
        raise error(f"{where} is not valid JSON: {err}") from err
    try:
        import json

        data = json.loads(text)
    except (ValueError, RecursionError) as err:  # JSONDecodeError, an over-long integer, a deep nest
        raise error(f"{where} is not valid JSON: {err}") from err
    return load_documents(data, where, error)


def load_documents(data: Any, where: str, error: Error = ResultFileError) -> list[Document]:
    """The documents in a parsed JSON value: an audit, a replay, or ``{"schema_version": 1, "runs": [...]}``.

    ``where`` names the source in messages (``"audit result 'a.json'"``). The
    ``schema_version`` must be one of :data:`READABLE_SCHEMA_VERSIONS`, every
    field of the ``*_FIELDS`` tables present with its type, and every number
    finite (not a boolean) and within its bound; anything else raises ``error``.
    A ``runs`` entry with an ``error`` key is a :class:`FailedRun`.
    """
    doc = _mapping(data, where, error, "is not an audit result (a pocli audit --json document)")
    _check_version(doc, where, error)
    if "runs" in doc:
        runs = doc["runs"]
        if not isinstance(runs, list):
            raise error(f"{where}: 'runs' must be a list of run documents, not {_kind(runs)}")
        out: list[Document] = []
        for i, entry in enumerate(runs):
            ctx = f"{where}, runs[{i}]"
            run = _mapping(entry, ctx, error, "is not a run document")
            if "error" in run:
                v = _fields(run, FAILED_RUN_FIELDS, ctx, error)
                out.append(FailedRun(ctx, v["source"], v["error"]))
                continue
            _check_version(run, ctx, error)
            out.append(_document(run, ctx, error))
        return out
    return [_document(doc, where, error)]


def _document(doc: Mapping[str, Any], where: str, error: Error) -> AuditDoc | ReplayDoc:
    kind = doc.get("kind", "audit")
    if kind == "replay":
        return _replay(doc, where, error)
    if kind != "audit":
        raise error(f"{where}: kind = {kind!r} is not an audit or a replay document")
    if "blocks" not in doc or "source" not in doc:
        raise error(f"{where} is not an audit result: it has no 'blocks' or 'source' (pocli audit --json writes one)")
    return load_audit(doc, where, error)


def load_audit(doc: Mapping[str, Any], where: str, error: Error = ResultFileError) -> AuditDoc:
    """One audit document (``AuditResult.to_dict()``) as an :class:`AuditDoc`; its version is checked by the caller."""
    source = _fields(doc, [f for f in AUDIT_FIELDS if f.key == "source"], where, error)["source"]
    ctx = f"{where}, run {source!r}"
    v = _fields(doc, AUDIT_FIELDS, ctx, error)
    blocks = tuple(_subject(b, ctx, "block", i, error) for i, b in enumerate(v["blocks"]))
    links = tuple(_subject(b, ctx, "link", i, error) for i, b in enumerate(v["links"]))
    seen: set[str] = set()
    for s in blocks + links:
        if s.name in seen:
            raise error(f"{ctx}: two blocks or links are named {s.name!r}; each must be unique")
        seen.add(s.name)
    # ports (with their axes) are read when present: a document written before they were read back may lack them
    ports_raw = doc.get("ports", [])
    if not isinstance(ports_raw, list):
        raise error(f"{ctx}: ports must be a list, not {_kind(ports_raw)}")
    ports = tuple(_subject(p, ctx, "port", i, error) for i, p in enumerate(ports_raw))
    return AuditDoc(ctx, v["source"], v["duration_s"], v["tellegen_residual_rel"], blocks, links, ports)


def _subject(raw: Any, run: str, role: str, index: int, error: Error) -> SubjectFigures:
    plural = "axes" if role == "axis" else f"{role}s"
    fig = _mapping(raw, f"{run}, {plural}[{index}]", error, f"is not a {role}'s figures object")
    name = fig.get("name")
    ctx = f"{run}, {role} {name!r}" if isinstance(name, str) else f"{run}, {plural}[{index}]"
    v = _fields(fig, FIGURE_FIELDS, ctx, error)
    intervals = []
    for i, iv in enumerate(v["active_intervals"]):
        start, end = (iv.get("start_s"), iv.get("end_s")) if type(iv) is dict else (None, None)
        if type(start) is float and type(end) is float and math.isfinite(start) and math.isfinite(end) and start <= end:
            intervals.append((start, end))  # what pocli writes, taken without building an error's context
            continue
        ictx = f"{ctx}, active_intervals[{i}]"
        w = _fields(_mapping(iv, ictx, error, "is not an interval {start_s, end_s}"), INTERVAL_FIELDS, ictx, error)
        if w["end_s"] < w["start_s"]:
            raise error(f"{ictx}: end_s = {w['end_s']!r} is before start_s = {w['start_s']!r}")
        intervals.append((w["start_s"], w["end_s"]))
    axes_raw = fig.get("axes", [])
    if not isinstance(axes_raw, list) or (axes_raw and role != "port"):
        raise error(f"{ctx}: axes must be a list of figures objects, and only a port has them")
    axes = tuple(_subject(a, ctx, "axis", i, error) for i, a in enumerate(axes_raw))
    extra: dict[str, Any] = {}
    if "storage" in fig:
        w = _fields(fig, STORAGE_FIELDS, ctx, error)
        if w["storage"] not in STORAGE_FORMS:
            raise error(f"{ctx}: storage = {w['storage']!r} is not one of {', '.join(STORAGE_FORMS)}")
        if w["raw_verdict"] not in VERDICTS:
            raise error(f"{ctx}: raw_verdict = {w['raw_verdict']!r} is not one of {', '.join(VERDICTS)}")
        extra = {"storage": w["storage"], "dissipated_min_J": w["dissipated_min_J"], "raw_verdict": w["raw_verdict"]}
    return SubjectFigures(
        v["name"], v["kind"], v["energy_min_J"], v["generated_max_J"], tuple(intervals), role, axes, **extra
    )


def _replay(doc: Mapping[str, Any], where: str, error: Error) -> ReplayDoc:
    source = _fields(doc, [f for f in REPLAY_FIELDS if f.key == "source"], where, error)["source"]
    ctx = f"{where}, replay of {source!r}"
    v = _fields(doc, REPLAY_FIELDS, ctx, error)
    blocks = v["blocks"]
    if not blocks or not all(isinstance(b, str) and b for b in blocks):
        raise error(f"{ctx}: 'blocks' must be a non-empty list of block names, not {blocks!r}")
    variants = []
    names: set[str] = set()
    for i, raw in enumerate(v["variants"]):
        vr = _mapping(raw, f"{ctx}, variants[{i}]", error, "is not a variant object")
        name = vr.get("name")
        vctx = f"{ctx}, variant {name!r}" if isinstance(name, str) else f"{ctx}, variants[{i}]"
        w = _fields(vr, VARIANT_FIELDS, vctx, error)
        if w["name"] in names:
            raise error(f"{ctx}: two variants are named {w['name']!r}; each must be unique")
        names.add(w["name"])
        variants.append(VariantDoc(w["name"], w["pc_force_peak_N"]))
    return ReplayDoc(ctx, v["source"], tuple(blocks), tuple(variants))


def _check_version(doc: Mapping[str, Any], where: str, error: Error) -> None:
    readable = ", ".join(map(str, READABLE_SCHEMA_VERSIONS))
    if "schema_version" not in doc:
        raise error(
            f"{where} has no schema_version; this pocli reads schema_version {readable} "
            "(write the file with pocli audit --json or pocli replay --json)"
        )
    version = doc["schema_version"]
    # bool is an int in Python (true == 1) and 1.0 == 1: only an integer that is a readable version counts
    if type(version) is not int or version not in READABLE_SCHEMA_VERSIONS:
        raise error(
            f"{where} has schema_version {version!r}; this pocli reads schema_version {readable} "
            "(a newer pocli wrote it, or it is not a pocli document: upgrade pocli or audit the run again)"
        )


def _fields(doc: Mapping[str, Any], spec: Sequence[Field], where: str, error: Error) -> dict[str, Any]:
    """The values of ``spec``'s fields in ``doc``, each checked for presence, type and bound."""
    out: dict[str, Any] = {}
    for f in spec:
        if f.key not in doc:
            raise error(f"{where} has no {f.key!r} ({f.type}); pocli writes it in schema_version {SCHEMA_VERSION}")
        value = doc[f.key]
        what = f"{where}: {f.key}"
        if f.type == "number":
            try:
                out[f.key] = finite_number(value, what, error, minimum=f.minimum)
            except OverflowError as err:  # an integer beyond float range: not a finite float either
                raise error(f"{what} must be a finite number, not an integer of {len(str(value))} digits") from err
        elif f.type == "string":
            if not isinstance(value, str):
                raise error(f"{what} must be a string, not {_kind(value)}")
            out[f.key] = value
        else:
            if not isinstance(value, list):
                raise error(f"{what} must be a list, not {_kind(value)}")
            out[f.key] = value
    return out


def _mapping(value: Any, where: str, error: Error, what: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise error(f"{where} {what}")
    return value


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return f"the boolean {str(value).lower()}"
    if isinstance(value, str):
        return f"the string {value!r}" if len(value) <= 40 else "a string"
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, list):
        return "a list"
    return repr(value)
