"""Energy budgets for CI: ``pocli gate`` (docs/gate.md).

A budget file (TOML) sets limits on the figures of an audit, per block (by name
or kind, with globs) and per run; :func:`evaluate` checks audits against it,
per run or over a whole fleet of runs (the worst run counts), and optionally
against a baseline (a previous audit's JSON): a figure that got worse by more
than the stated tolerance fails like a benchmark regression. The result
(:class:`GateResult`) says whether everything held; its JUnit XML and Markdown
forms for CI are written by :mod:`pocli.report.junit` and :mod:`pocli.report.markdown`.

The gate fails closed: it reads audits, replays and baselines only through the
typed loader of :mod:`pocli.results`, so an unknown ``schema_version`` or a
figure that is missing, null, a string, a boolean or not finite is bad input
(:class:`GateError`, exit 2), never a pass.

Figures (docs/gate.md defines each):

- ``generated_max_J`` (upper limit): the largest energy the block generated
  over any interval, ``max_{t1<t2} E(t1) - E(t2)``;
- ``energy_min_J`` (lower limit): the minimum of the block's PO;
- ``active_fraction`` (upper limit): the fraction of the run's duration that
  lies inside the block's active intervals;
- ``tellegen_residual_rel`` (upper limit, per run): the Tellegen residual
  relative to the total flow (eqs. 10-12);
- ``pc_force_peak_N`` (upper limit): the PC force peak after a given replay
  variant, read from the replay documents of the run (``pocli replay --json``).

Exit semantics: :attr:`GateResult.exit_code` is 0 when every check holds and 1
when any fails; bad input (an unreadable budget, a budget naming a block no run
has, a result document that does not hold what its schema says, a failed run)
raises :class:`GateError`, which the CLI turns into exit 2.
"""

from __future__ import annotations

import fnmatch
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeAlias

from pocli._toml import read_toml
from pocli._values import finite_number
from pocli.errors import PocliError
from pocli.results import (
    AuditDoc,
    Document,
    FailedRun,
    ReplayDoc,
    SubjectFigures,
    VariantDoc,
    load_documents,
    read_documents,
)

if TYPE_CHECKING:
    from fractions import Fraction

    from pocli.auditing import AuditResult
    from pocli.fleet import Progress
    from pocli.replay import ReplayResult

__all__ = [
    "AGGREGATES",
    "FIGURES",
    "BlockLimit",
    "Budget",
    "Check",
    "GateError",
    "GateResult",
    "active_fraction",
    "evaluate",
    "gate_files",
    "load_budget",
    "load_results",
]


class GateError(PocliError, ValueError):
    """A budget file, a baseline or the runs given to the gate are unusable (exit 2)."""


# figure -> (which way is worse, unit). "upper": the figure must stay <= the limit; "lower": >= the limit.
FIGURES: dict[str, tuple[str, str]] = {
    "generated_max_J": ("upper", "J"),
    "energy_min_J": ("lower", "J"),
    "active_fraction": ("upper", ""),
    "pc_force_peak_N": ("upper", "N"),
    "tellegen_residual_rel": ("upper", ""),
}
BLOCK_FIGURES = ("generated_max_J", "energy_min_J", "active_fraction", "pc_force_peak_N")
RUN_FIGURES = ("tellegen_residual_rel",)
AGGREGATES = ("per_run", "fleet")
# Keys of a rule ([[block]] or [run]) that say how a fleet aggregates its limits (docs/gate.md).
FLEET_KEYS = ("statistic", "max_runs_over")
# Top-level keys of a budget file.
BUDGET_KEYS = ("aggregate", "statistic", "failed_runs_max", "run", "block", "baseline")
# Most run names listed in one message.
MAX_NAMED_RUNS = 10

# Default absolute tolerances of a baseline comparison, per figure (the relative one is tolerance_rel).
DEFAULT_TOLERANCE_ABS: dict[str, float] = {
    "generated_max_J": 1e-6,
    "energy_min_J": 1e-6,
    "active_fraction": 1e-3,
    "pc_force_peak_N": 1e-3,
    "tellegen_residual_rel": 1e-9,
}
DEFAULT_TOLERANCE_REL = 0.10


@dataclass(frozen=True)
class BlockLimit:
    """One ``[[block]]`` table: which blocks (globs on name and kind) and their limits."""

    index: int
    name: str | None
    kind: str | None
    limits: dict[str, float]
    variant: str | None = None
    statistic: str | None = None
    """With ``aggregate = "fleet"``: ``"max"`` or a quantile ``"pNN"`` (None: the budget's ``statistic``)."""
    max_runs_over: int | None = None
    """With ``aggregate = "fleet"``: a count rule, at most this many runs may break each limit."""

    @property
    def label(self) -> str:
        sel = []
        if self.name is not None:
            sel.append(f"name = {self.name!r}")
        if self.kind is not None:
            sel.append(f"kind = {self.kind!r}")
        return f"[[block]] #{self.index + 1} ({', '.join(sel)})"

    def matches(self, subject: SubjectFigures) -> bool:
        """Whether the block (or link) matches the rule's name and kind globs."""
        name_ok = self.name is None or fnmatch.fnmatchcase(subject.name, self.name)
        kind_ok = self.kind is None or fnmatch.fnmatchcase(subject.kind, self.kind)
        return name_ok and kind_ok


@dataclass(frozen=True)
class Budget:
    """A parsed budget file (docs/gate.md).

    ``statistic`` is the fleet's default statistic (``aggregate = "fleet"``);
    ``run_statistic`` / ``run_max_runs_over`` are the ``[run]`` table's own;
    ``failed_runs_max`` (None: not set) is how many runs may fail to be audited
    before the gate fails; unset, a failed run is bad input (exit 2).
    """

    source: str
    aggregate: str = "per_run"
    blocks: list[BlockLimit] = field(default_factory=list)
    run_limits: dict[str, float] = field(default_factory=dict)
    tolerance_rel: float = DEFAULT_TOLERANCE_REL
    tolerance_abs: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_TOLERANCE_ABS))
    statistic: str = "max"
    run_statistic: str | None = None
    run_max_runs_over: int | None = None
    failed_runs_max: int | None = None

    def aggregation(self, rule: str) -> tuple[str, int | None]:
        """How the fleet aggregates the rule labelled ``rule``: ``(statistic, max_runs_over)``.

        The statistic is ``"max"``, ``"pNN"`` or ``"count"`` (then
        ``max_runs_over`` is the count allowed); ``"per_run"`` without fleet
        aggregation.
        """
        if self.aggregate != "fleet":
            return "per_run", None
        if rule == "[run]":
            stat, over = self.run_statistic, self.run_max_runs_over
        else:
            bl = next(b for b in self.blocks if b.label == rule)
            stat, over = bl.statistic, bl.max_runs_over
        if over is not None:
            return "count", over
        return stat or self.statistic, None

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "<inline>") -> Budget:
        """Check and build a budget from the parsed TOML tables."""
        where = f"budget file {source!r}"
        for key in data:
            if key not in BUDGET_KEYS:
                raise GateError(
                    f"{where}: unknown key {key!r}{_near(key, BUDGET_KEYS)}; known: {', '.join(sorted(BUDGET_KEYS))}"
                )
        aggregate = data.get("aggregate", "per_run")
        if aggregate not in AGGREGATES:
            raise GateError(f'{where}: aggregate = {aggregate!r}; use "per_run" or "fleet" (max over runs)')
        fleet = aggregate == "fleet"
        statistic = _statistic(where, "statistic", data.get("statistic", "max"), fleet)
        failed_max = data.get("failed_runs_max")
        if failed_max is not None:
            failed_max = _count(where, "failed_runs_max", failed_max)
        run_raw = data.get("run", {})
        if not isinstance(run_raw, dict):
            raise GateError(f"{where}: [run] must be a table such as [run] tellegen_residual_rel = 1e-6")
        run_limits = {}
        for key, value in run_raw.items():
            if key in FLEET_KEYS:
                continue
            if key not in RUN_FIGURES:
                raise GateError(
                    f"{where}: unknown key {key!r} in [run]{_near(key, RUN_FIGURES + BLOCK_FIGURES + FLEET_KEYS)}; "
                    f"known: {', '.join(RUN_FIGURES + FLEET_KEYS)} (block figures go in [[block]] tables)"
                )
            run_limits[key] = _limit(where, f"[run] {key}", key, value)
        run_stat, run_over = _fleet_keys(where, "[run]", run_raw, fleet)
        blocks_raw = data.get("block", [])
        if not isinstance(blocks_raw, list):
            raise GateError(f'{where}: block must be an array of tables: [[block]] name = "ve" ...')
        blocks = [_block_limit(where, i, b, fleet) for i, b in enumerate(blocks_raw)]
        if not blocks and not run_limits:
            raise GateError(f"{where} sets no limit; add a [[block]] table or a [run] table (docs/gate.md)")
        tol_rel = DEFAULT_TOLERANCE_REL
        tol_abs = dict(DEFAULT_TOLERANCE_ABS)
        base = data.get("baseline", {})
        if not isinstance(base, dict):
            raise GateError(f"{where}: [baseline] must be a table such as [baseline] tolerance_rel = 0.1")
        for key, value in base.items():
            if key == "tolerance_rel":
                tol_rel = _nonneg(where, "[baseline] tolerance_rel", value)
            elif key == "tolerance_abs":
                if not isinstance(value, dict):
                    raise GateError(f"{where}: [baseline.tolerance_abs] must be a table of figure = number")
                for fig, tol in value.items():
                    if fig not in FIGURES:
                        raise GateError(
                            f"{where}: unknown figure {fig!r} in [baseline.tolerance_abs]{_near(fig, FIGURES)}"
                        )
                    tol_abs[fig] = _nonneg(where, f"[baseline.tolerance_abs] {fig}", tol)
            else:
                raise GateError(f"{where}: unknown key {key!r} in [baseline]; known: tolerance_rel, tolerance_abs")
        return cls(
            source, str(aggregate), blocks, run_limits, tol_rel, tol_abs, statistic, run_stat, run_over, failed_max
        )


def _near(name: str, options: Any) -> str:
    from difflib import get_close_matches

    close = get_close_matches(name, list(options), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _number(where: str, what: str, value: Any) -> float:
    return finite_number(value, f"{where}: {what}", GateError)


def _nonneg(where: str, what: str, value: Any) -> float:
    return finite_number(value, f"{where}: {what}", GateError, minimum=0)


def _limit(where: str, what: str, figure: str, value: Any) -> float:
    x = _number(where, what, value)
    if figure == "active_fraction" and not 0.0 <= x <= 1.0:
        raise GateError(f"{where}: {what} is a fraction of the run's duration and must be in [0, 1], not {value!r}")
    if figure in ("generated_max_J", "pc_force_peak_N", "tellegen_residual_rel") and x < 0:
        raise GateError(f"{where}: {what} must be >= 0 (the figure never is negative), not {value!r}")
    return x


_QUANTILE = re.compile(r"p(\d{1,3}(?:\.\d+)?)")


def quantile_fraction(statistic: str) -> Fraction:
    """The quantile of a ``"pNN"`` statistic as an exact fraction (``"p95"`` -> 19/20; ``"max"`` -> 1)."""
    from fractions import Fraction  # (with decimal, 1.3 ms of a gate's start: only a fleet statistic needs it)

    if statistic == "max":
        return Fraction(1)
    m = _QUANTILE.fullmatch(statistic)
    if m is None:
        raise GateError(f'the gate has no statistic {statistic!r}; use "max" or "pNN" such as "p95"')
    return Fraction(m.group(1)) / 100


def _statistic(where: str, what: str, value: Any, fleet: bool) -> str:
    ok = isinstance(value, str) and (value == "max" or _QUANTILE.fullmatch(value) is not None)
    if not ok or (value != "max" and not 0 < quantile_fraction(value) <= 1):
        raise GateError(
            f'{where}: {what} = {value!r}; use "max" (the worst run) or a quantile "pNN" with 0 < NN <= 100, '
            'such as "p95" (docs/gate.md)'
        )
    if not fleet and value != "max":
        raise GateError(f'{where}: {what} = {value!r} aggregates over the fleet; set aggregate = "fleet" too')
    return str(value)


def _count(where: str, what: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise GateError(f"{where}: {what} must be a whole number of runs >= 0, not {value!r}")
    return value


def _fleet_keys(where: str, ctx: str, raw: Mapping[str, Any], fleet: bool) -> tuple[str | None, int | None]:
    """A rule's ``statistic`` and ``max_runs_over`` (fleet aggregation only; one of the two)."""
    given = [k for k in FLEET_KEYS if k in raw]
    if given and not fleet:
        raise GateError(
            f'{where}: {ctx} sets {given[0]}, which aggregates over the fleet; set aggregate = "fleet" at the top '
            "level (or remove it to check each run on its own)"
        )
    if len(given) == 2:
        raise GateError(
            f"{where}: {ctx} sets both statistic and max_runs_over; give one: statistic (a value over the fleet "
            "must hold the limit) or max_runs_over (at most N runs may break it)"
        )
    stat = _statistic(where, f"{ctx} statistic", raw["statistic"], fleet) if "statistic" in raw else None
    over = _count(where, f"{ctx} max_runs_over", raw["max_runs_over"]) if "max_runs_over" in raw else None
    return stat, over


def _block_limit(where: str, i: int, raw: Any, fleet: bool = False) -> BlockLimit:
    ctx = f"{where}: [[block]] #{i + 1}"
    if not isinstance(raw, dict):
        raise GateError(f"{ctx} must be a table")
    name = raw.get("name")
    kind = raw.get("kind")
    for key, value in (("name", name), ("kind", kind)):
        if value is not None and (not isinstance(value, str) or not value):
            raise GateError(f'{ctx}: {key} must be a non-empty string (globs allowed: "fc*")')
    if name is None and kind is None:
        raise GateError(f'{ctx} needs name = "..." or kind = "..." (globs allowed) to say which blocks it limits')
    variant = raw.get("variant")
    if variant is not None and (not isinstance(variant, str) or not variant):
        raise GateError(f"{ctx}: variant must be the name of a replay variant")
    limits: dict[str, float] = {}
    for key, value in raw.items():
        if key in ("name", "kind", "variant", *FLEET_KEYS):
            continue
        if key not in BLOCK_FIGURES:
            hint = " (it is a per-run figure: put it in [run])" if key in RUN_FIGURES else _near(key, BLOCK_FIGURES)
            raise GateError(
                f"{ctx}: unknown key {key!r}{hint}; known: name, kind, variant, {', '.join(BLOCK_FIGURES + FLEET_KEYS)}"
            )
        limits[key] = _limit(where, f"[[block]] #{i + 1} {key}", key, value)
    if not limits:
        raise GateError(f"{ctx} sets no limit; give one of {', '.join(BLOCK_FIGURES)}")
    if "pc_force_peak_N" in limits and variant is None:
        raise GateError(f'{ctx}: pc_force_peak_N needs variant = "..." (the replay variant it applies to)')
    if variant is not None and "pc_force_peak_N" not in limits:
        raise GateError(f"{ctx}: variant is only used with pc_force_peak_N")
    stat, over = _fleet_keys(where, f"[[block]] #{i + 1}", raw, fleet)
    return BlockLimit(i, name, kind, limits, variant, stat, over)


def load_budget(path: str | Path) -> Budget:
    """Read and check a budget file (docs/gate.md); :class:`GateError` names the file and the key."""
    data = read_toml(path, "budget file", GateError)
    return Budget.from_dict(data, source=str(Path(path)))


# ---------------------------------------------------------------- results


@dataclass
class _Run:
    """One run as the gate sees it: its audit, and the replayed variants joined to it.

    ``replays`` holds ``(blocks of the replayed sub-network, variant)`` pairs.
    Everything here came through :mod:`pocli.results`, so every figure is a
    finite number: the gate has no default to fall back on.
    """

    audit: AuditDoc
    replays: list[tuple[tuple[str, ...], VariantDoc]] = field(default_factory=list)

    @property
    def source(self) -> str:
        return self.audit.source


def _docs(item: Any, where: str, keep_failed: bool = False) -> list[Document]:
    """Documents from an AuditResult, a ReplayResult, their JSON, a ``{"runs": [...]}`` document, or loaded ones.

    Everything goes through :func:`pocli.results.load_documents` (the schema
    version and every figure checked). A ReplayResult object brings the audit of
    its run along, for when that audit is not given apart; a failed run of a
    multi-run document is bad input unless ``keep_failed`` (then it is returned
    for :func:`evaluate` to judge against the budget's ``failed_runs_max``).
    """
    if isinstance(item, AuditDoc | ReplayDoc | FailedRun):
        docs: list[Document] = [item]
    elif hasattr(item, "to_dict"):
        docs = load_documents(item.to_dict(), where, GateError)
        audit = getattr(item, "audit", None)
        if audit is not None and hasattr(audit, "to_dict"):
            inner = load_documents(audit.to_dict(), f"{where} (its audit)", GateError)[0]
            if isinstance(inner, AuditDoc):
                docs = [replace(d, audit=inner) if isinstance(d, ReplayDoc) else d for d in docs]
    else:
        docs = load_documents(item, where, GateError)
    for d in docs:
        if isinstance(d, FailedRun) and not keep_failed:
            raise _failed_run_error(d)
    return docs


def _failed_run_error(d: FailedRun) -> GateError:
    return GateError(
        f"{d.where}: the run {d.source!r} could not be audited ({d.error}); a run that failed cannot pass "
        "the gate: fix it or leave it out (or allow it with failed_runs_max in the budget)"
    )


def load_results(
    paths: Sequence[str | Path],
    network: str | Path | None = None,
    ports: list[str] | None = None,
    *,
    joint_ports: list[str] | None = None,
    urdf: str | Path | None = None,
    time_source: str | None = None,
    time_column: str | None = None,
    time_unit: str | None = None,
    keep_failed: bool = False,
    jobs: int | None = None,
    scheduler: object = None,
    progress: Progress | None = None,
) -> list[Document]:
    """Audit documents for the gate: ``.json`` files are read (single runs or ``{"runs": [...]}``), others audited.

    A run file is audited with :func:`pocli.auditing.audit_file` and the same
    input options as ``pocli audit`` (``network``, else ``ports``/``joint_ports``,
    else its sidecar; ``time_*``); with ``jobs`` (other than 1) or a
    ``scheduler``, or for an fsspec URL, on :func:`pocli.fleet.audit_runs`'s
    executor (the same documents, in the order given). JSON files are read
    through :func:`pocli.results.read_documents`: an unknown ``schema_version``
    or a figure that is missing, null, a string, a boolean or not finite raises
    :class:`GateError`. A run that cannot be audited raises its error, or with
    ``keep_failed`` is returned as a :class:`~pocli.results.FailedRun` (as is a
    failed run of a multi-run JSON document).
    """
    from pocli.fleet import local_path

    runs = [str(p) for p in paths if not _is_json(p)]
    fleet = jobs not in (None, 1) or scheduler is not None or any(local_path(r) is None for r in runs)
    audited: dict[str, list[Document]] = {}
    if fleet and runs:
        from pocli.fleet import audit_runs

        options: dict[str, Any] = {"network": network, "ports": ports, "joint_ports": joint_ports, "urdf": urdf}
        options |= {"time_source": time_source, "time_column": time_column, "time_unit": time_unit}
        outcomes = audit_runs(runs, **options, jobs=jobs, scheduler=scheduler, progress=progress)
        for name, outcome in zip(runs, outcomes, strict=True):
            where = f"the audit of {name!r}"
            if outcome.doc is not None:
                audited[name] = _docs(outcome.doc, where)
            elif keep_failed:
                audited[name] = [FailedRun(where, outcome.source, str(outcome.error))]
            else:
                raise GateError(str(outcome.error))
    docs: list[Document] = []
    for i, path in enumerate(paths):
        if progress is not None and not fleet and i:
            progress(i, len(paths), Path(paths[i - 1]).name)
        if _is_json(path):
            docs.extend(_read_json(Path(path), "audit result", keep_failed))
            continue
        if fleet:
            docs.extend(audited[str(path)])
            continue
        from pocli.auditing import audit_file

        p = Path(path)
        try:
            result = audit_file(
                p,
                network,
                ports,
                joint_ports=joint_ports,
                urdf=urdf,
                time_source=time_source,
                time_column=time_column,
                time_unit=time_unit,
            )
        except PocliError as err:
            if not keep_failed:
                raise
            docs.append(FailedRun(f"the audit of {str(p)!r}", str(p), str(err)))
            continue
        docs.extend(_docs(result, f"the audit of {str(p)!r}"))
    if progress is not None and not fleet and paths:
        progress(len(paths), len(paths), Path(paths[-1]).name)
    return docs


def _is_json(path: str | Path) -> bool:
    return str(path).lower().endswith(".json")


def _read_json(p: Path, what: str, keep_failed: bool = False) -> list[Document]:
    where = f"{what} {str(p)!r}"
    return [d for doc in read_documents(p, what, GateError) for d in _docs(doc, where, keep_failed)]


@dataclass(frozen=True)
class TableRunDoc(AuditDoc):
    """A run read back from a results table (``pocli audit --table``): its figures, as the table holds them.

    A table holds ``active_fraction`` per row rather than the intervals, and
    may lack a figure's column altogether (``lacks``): a budget on a figure
    the table does not hold is bad input, never a pass.
    """

    table: str = ""
    active_fractions: Mapping[str, float] = field(default_factory=dict)
    lacks: tuple[str, ...] = ()


# The columns of a results table the gate needs; the optional ones are figures only some budgets use.
TABLE_COLUMNS = ("source", "role", "block", "kind", "duration_s", "energy_min_J", "generated_max_J", "error")
TABLE_OPTIONAL = ("tellegen_residual_rel", "active_fraction")


def load_table(path: str | Path) -> list[Document]:
    """The runs of a results table written by ``pocli audit --table`` (``.parquet`` or ``.csv``), for the gate.

    One :class:`TableRunDoc` per audited run (its ``block`` and ``link`` rows;
    ``port`` rows are not budgeted), one :class:`~pocli.results.FailedRun` per
    error row. Every figure is checked as the JSON loader checks it (a finite
    number; ``generated_max_J`` and ``duration_s`` never negative), so a table
    edited by hand cannot pass on a missing or broken figure.
    """
    from pocli.fleet import read_table

    p = Path(path)
    where = f"results table {str(p)!r}"
    try:
        frame = read_table(p)
    except PocliError as err:
        raise GateError(str(err)) from err
    absent = [c for c in TABLE_COLUMNS if c not in frame.columns]
    if absent:
        raise GateError(
            f"{where} has no column {absent[0]!r}; give a table written by pocli audit --table "
            f"(columns {', '.join(TABLE_COLUMNS)})"
        )
    lacks = tuple(c for c in TABLE_OPTIONAL if c not in frame.columns)
    rows: dict[str, list[dict[str, Any]]] = {}
    for i, rec in enumerate(frame.to_dict("records")):
        rec = {k: (None if _is_na(v) else v) for k, v in rec.items()}
        source = rec["source"]
        if not isinstance(source, str) or not source:
            raise GateError(f"{where}, row {i + 1}: source must be the run's name, not {source!r}")
        rec["_row"] = i + 1
        rows.setdefault(source, []).append(rec)
    docs: list[Document] = []
    for source, recs in rows.items():
        ctx = f"{where}, run {source!r}"
        errors = [r["error"] for r in recs if r["error"] is not None]
        if errors:
            docs.append(FailedRun(ctx, source, str(errors[0])))
            continue
        docs.append(_table_run(ctx, str(p), source, recs, lacks))
    return docs


def _is_na(value: Any) -> bool:
    """pandas' missing values (``NA``, ``NaN`` in an object column, ``None``) as None."""
    if value is None:
        return True
    try:
        import pandas as pd

        return bool(pd.isna(value)) if not isinstance(value, (list, tuple, dict)) else False
    except (TypeError, ValueError):
        return False


def _table_run(ctx: str, table: str, source: str, recs: Sequence[dict[str, Any]], lacks: tuple[str, ...]) -> Document:
    def num(rec: dict[str, Any], key: str, minimum: float | None = None) -> float:
        what = f"{ctx}, row {rec['_row']}: {key}"
        return finite_number(rec[key], what, GateError, minimum=minimum)

    first = recs[0]
    duration = num(first, "duration_s", 0.0)
    residual = 0.0 if "tellegen_residual_rel" in lacks else num(first, "tellegen_residual_rel", 0.0)
    blocks: list[SubjectFigures] = []
    links: list[SubjectFigures] = []
    fractions: dict[str, float] = {}
    seen: set[str] = set()
    for rec in recs:
        role = rec["role"]
        if rec["block"] is None or role == "port":
            continue  # the run's row of a run without blocks; a port row is not budgeted
        if role not in ("block", "link"):
            raise GateError(f"{ctx}, row {rec['_row']}: role must be block, link or port, not {role!r}")
        name, kind = rec["block"], rec["kind"]
        if not isinstance(name, str) or not isinstance(kind, str):
            raise GateError(f"{ctx}, row {rec['_row']}: block and kind must be strings")
        if name in seen:
            raise GateError(f"{ctx}: two rows are the block or link {name!r}; each must be unique in a run")
        seen.add(name)
        fig = SubjectFigures(name, kind, num(rec, "energy_min_J"), num(rec, "generated_max_J", 0.0), (), role)
        (links if role == "link" else blocks).append(fig)
        if "active_fraction" not in lacks:
            fractions[name] = num(rec, "active_fraction", 0.0)
    return TableRunDoc(ctx, source, duration, residual, tuple(blocks), tuple(links), (), table, fractions, lacks)


def active_fraction(intervals: Iterable[tuple[float, float]], duration_s: float) -> float:
    """The fraction of the run's duration inside the block's active intervals (overlaps counted once).

    ``sum(end_s - start_s) / duration_s`` over the ``(start_s, end_s)``
    intervals merged where they overlap; 0 for a run of zero duration.
    """
    if duration_s <= 0:
        return 0.0
    spans = sorted((float(a), float(b)) for a, b in intervals)
    total = 0.0
    cur: tuple[float, float] | None = None
    for a, b in spans:
        if cur is not None and a <= cur[1]:
            cur = (cur[0], max(cur[1], b))
            continue
        if cur is not None:
            total += cur[1] - cur[0]
        cur = (a, b)
    if cur is not None:
        total += cur[1] - cur[0]
    return min(1.0, total / duration_s)


def _attach_replays(docs: Sequence[AuditDoc | ReplayDoc], where: str) -> list[_Run]:
    """The runs, each with the variants of the replays of its run (matched by source)."""
    runs: list[_Run] = []
    by_source: dict[str, _Run] = {}
    for d in docs:
        if isinstance(d, AuditDoc):
            run = _Run(d)
            runs.append(run)
            by_source.setdefault(d.source, run)
    for rep in (d for d in docs if isinstance(d, ReplayDoc)):
        target = by_source.get(rep.source)
        if target is None:
            if rep.audit is None:
                raise GateError(
                    f"the replay of {rep.source!r}{where} comes without its audit; give the run (or its audit JSON) too"
                )
            target = _Run(rep.audit)
            runs.append(target)
            by_source[rep.source] = target
        for v in rep.variants:
            for blocks, old in target.replays:
                shared = sorted(set(blocks) & set(rep.blocks))
                if old.name == v.name and shared:
                    raise GateError(
                        f"{rep.where}: the variant {v.name!r} is replayed twice on {', '.join(shared)}{where}; "
                        "give each replay once (or name the variants apart)"
                    )
            target.replays.append((rep.blocks, v))
    return runs


def _pc_force_peak(run: _Run, block: str, variant: str) -> float | None:
    """The PC force peak of ``variant`` replayed on a sub-network that holds ``block``; None without such a replay."""
    for blocks, v in run.replays:
        if v.name == variant and block in blocks:
            return v.pc_force_peak_N
    return None


def _figure(run: _Run, subject: SubjectFigures, figure: str, variant: str | None) -> float | None:
    """A block figure of a run, as the loader checked it; None only for a replay figure without its replay."""
    if figure == "generated_max_J":
        return subject.generated_max_J
    if figure == "energy_min_J":
        return subject.energy_min_J
    if figure == "active_fraction":
        if isinstance(run.audit, TableRunDoc):
            return run.audit.active_fractions[subject.name]
        return active_fraction(subject.active_intervals, run.audit.duration_s)
    if figure == "pc_force_peak_N":
        return _pc_force_peak(run, subject.name, variant or "")
    raise GateError(f"the gate has no block figure {figure!r}; known: {', '.join(BLOCK_FIGURES)}")


# ---------------------------------------------------------------- checks


@dataclass(frozen=True)
class Check:
    """One budget (or baseline) check of one figure of one block (or run).

    ``run`` is the run's source (``"fleet"`` for fleet aggregation, with
    ``worst_run`` the run that gave the value); ``subject`` the block or link,
    ``""`` for a per-run figure. ``status`` is ``pass``, ``fail`` or ``skip``.

    Over a fleet, ``statistic`` is ``"max"`` (the worst run), ``"pNN"`` (a
    quantile) or ``"count"`` (``value`` is the number of runs that break
    ``figure_limit``, ``limit`` how many may); ``deciding_runs`` are the runs
    that decide the value (the worst run, the run at the quantile, the runs
    over the limit), ``runs_over`` every run that breaks the figure's limit
    (worst first) and ``n_runs`` how many runs have the figure. A check of kind
    ``failed_runs`` counts the runs that could not be audited
    (``failed_runs_max``).
    """

    kind: str
    run: str
    subject: str
    figure: str
    value: float | None
    limit: float | None
    status: str
    rule: str
    message: str
    worst_run: str = ""
    baseline: float | None = None
    statistic: str = ""
    deciding_runs: tuple[str, ...] = ()
    runs_over: tuple[str, ...] = ()
    n_runs: int = 0
    figure_limit: float | None = None

    @property
    def counts_runs(self) -> bool:
        """Whether ``value`` and ``limit`` are numbers of runs (a count rule, the failed runs)."""
        return self.statistic == "count" or self.kind == "failed_runs"

    @property
    def figure_op(self) -> str:
        """How the figure must compare with its limit: ``>=`` for a floor, ``<=`` for a ceiling."""
        return ">=" if self.figure in FIGURES and FIGURES[self.figure][0] == "lower" else "<="

    @property
    def op(self) -> str:
        """How ``value`` must compare with ``limit`` (a count of runs: ``<=``)."""
        return "<=" if self.counts_runs else self.figure_op

    @property
    def limit_text(self) -> str:
        """The limit as a report shows it: ``<= 1``, ``p95 <= 1``, ``<= 2 runs over <= 1``."""
        if self.kind == "failed_runs":
            return f"<= {format_value(self.limit)} failed runs"
        if self.statistic == "count":
            return f"<= {format_value(self.limit)} runs over {self.figure_op} {format_value(self.figure_limit)}"
        stat = f"{self.statistic} " if self.statistic.startswith("p") else ""
        return f"{stat}{self.op} {format_value(self.limit)}"

    @property
    def decided_by(self) -> str:
        """Which runs decide a fleet check, in words (``worst: r7``, ``p95: r19``, ``over: r19, r20``)."""
        if self.counts_runs:
            return f"over: {_names(self.deciding_runs)}" if self.deciding_runs else "none over"
        if self.statistic.startswith("p"):
            return f"{self.statistic}: {self.worst_run}"
        return f"worst: {self.worst_run}"

    @property
    def name(self) -> str:
        what = f"{self.subject} {self.figure}" if self.subject else self.figure
        if self.kind == "baseline":
            return f"{what} vs baseline"
        if self.kind == "failed_runs":
            return f"failed runs <= {format_value(self.limit)}"
        if self.statistic == "count":
            return f"{what} {self.figure_op} {format_value(self.figure_limit)}: runs over <= {format_value(self.limit)}"
        return f"{what} {self.limit_text}"

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "run": self.run,
            "subject": self.subject,
            "figure": self.figure,
            "value": self.value,
            "limit": self.limit,
            "baseline": self.baseline,
            "status": self.status,
            "rule": self.rule,
            "message": self.message,
            "worst_run": self.worst_run,
            "statistic": self.statistic,
            "figure_limit": self.figure_limit,
            "deciding_runs": list(self.deciding_runs),
            "runs_over": list(self.runs_over),
            "n_runs": self.n_runs,
        }


def _names(runs: Sequence[str]) -> str:
    """Run names for a message: the first :data:`MAX_NAMED_RUNS`, then how many in all."""
    shown = ", ".join(runs[:MAX_NAMED_RUNS])
    return shown + (f", … ({len(runs)} in all)" if len(runs) > MAX_NAMED_RUNS else "")


def format_value(x: float | None) -> str:
    """A figure or limit as the gate prints it: 6 significant digits, ``—`` for none."""
    return "—" if x is None else f"{x + 0.0:.6g}"  # + 0.0: -0.0 prints as 0


def _holds(figure: str, value: float, limit: float) -> bool:
    return value >= limit if FIGURES[figure][0] == "lower" else value <= limit


def _unit(figure: str) -> str:
    u = FIGURES[figure][1]
    return f" {u}" if u else ""


# (rule label, subject, figure, variant, limit) -> {run source: value}
Table = dict[tuple[str, str, str, str | None, float], dict[str, float]]


def _refuse_lacking(budget: Budget, runs: Sequence[_Run]) -> None:
    """A budget on a figure that a results table does not hold is bad input (the table lacks its column)."""
    wanted = set(budget.run_limits) | {f for bl in budget.blocks for f in bl.limits}
    for run in runs:
        if isinstance(run.audit, TableRunDoc):
            lacking = sorted(wanted & set(run.audit.lacks))
            if lacking:
                raise GateError(
                    f"results table {run.audit.table!r} has no column {lacking[0]!r}, which the budget "
                    f"{budget.source!r} limits; write the table again with this pocli (pocli audit --table) or "
                    "gate the runs themselves"
                )


def _collect(budget: Budget, runs: Sequence[_Run], where: str, strict: bool) -> Table:
    """Every budgeted figure of every run: (rule, subject, figure, variant, limit) -> {run: value}.

    ``strict`` (the runs under test, not the baseline): a rule that matches no
    block of any run, or a ``pc_force_peak_N`` limit on a block whose run has no
    replay of the variant on it, is bad input.
    """
    table: Table = {}
    _refuse_lacking(budget, runs)
    for bl in budget.blocks:
        hit = False
        missing: list[tuple[str, str]] = []
        for run in runs:
            for subject in run.audit.subjects:
                if not bl.matches(subject):
                    continue
                hit = True
                for figure, limit in bl.limits.items():
                    value = _figure(run, subject, figure, bl.variant)
                    key = (bl.label, subject.name, figure, bl.variant, limit)
                    row = table.setdefault(key, {})
                    if value is None:
                        missing.append((run.source, subject.name))
                    else:
                        row[run.source] = value
        if strict and not hit:
            names = sorted({s.name for r in runs for s in r.audit.subjects})
            kinds = sorted({s.kind for r in runs for s in r.audit.subjects})
            raise GateError(
                f"budget file {budget.source!r}: {bl.label} matches no block of any run{where}; "
                f"blocks: {', '.join(names) or 'none'}; kinds: {', '.join(kinds) or 'none'}"
            )
        if strict and missing:
            found = any(v for k, v in table.items() if k[0] == bl.label and k[2] == "pc_force_peak_N")
            if not found:
                raise GateError(
                    f"budget file {budget.source!r}: {bl.label} limits pc_force_peak_N after the replay variant "
                    f"{bl.variant!r}, but no run has a replay of it; give the replay JSON (pocli replay --json) of the "
                    "runs too"
                )
            run_name, block = missing[0]
            raise GateError(
                f"budget file {budget.source!r}: {bl.label} limits pc_force_peak_N after the replay variant "
                f"{bl.variant!r}, but the run {run_name!r} has no replay of it on the block {block!r}; give that "
                "run's replay JSON (pocli replay --json) too: a figure that is not there cannot pass"
            )
    for figure, limit in budget.run_limits.items():
        row = table.setdefault(("[run]", "", figure, None, limit), {})
        for run in runs:
            if figure == "tellegen_residual_rel":
                row[run.source] = run.audit.tellegen_residual_rel
            else:
                raise GateError(f"the gate has no per-run figure {figure!r}; known: {', '.join(RUN_FIGURES)}")
    return table


def _budget_checks(budget: Budget, table: Table, runs: Sequence[str]) -> list[Check]:
    checks: list[Check] = []
    for key, values in table.items():
        rule, subject, figure, variant, limit = key
        if budget.aggregate == "fleet":
            if values:
                checks.append(_fleet_check(budget, key, values))
            continue
        after = f" after replay variant {variant!r}" if variant else ""
        label = f"{subject} {figure}" if subject else figure
        op = ">=" if FIGURES[figure][0] == "lower" else "<="
        for run in runs:
            if run not in values:
                continue
            value = values[run]
            ok = _holds(figure, value, limit)
            msg = (
                f"{label}{after} = {format_value(value)}{_unit(figure)}, "
                f"limit {op} {format_value(limit)}{_unit(figure)}"
            )
            if not ok:
                msg += f" (exceeded by {format_value(abs(value - limit))}{_unit(figure)})"
            status = "pass" if ok else "fail"
            over = () if ok else (run,)
            checks.append(
                Check("budget", run, subject, figure, value, limit, status, rule, msg, run, None, "", (run,), over, 1)
            )
    return checks


def _fleet_check(budget: Budget, key: tuple[str, str, str, str | None, float], values: Mapping[str, float]) -> Check:
    """One check of a rule's limit over the fleet: the worst run, a quantile, or the count of runs over it."""
    rule, subject, figure, variant, limit = key
    stat, allowed = budget.aggregation(rule)
    after = f" after replay variant {variant!r}" if variant else ""
    label = f"{subject} {figure}" if subject else figure
    op = ">=" if FIGURES[figure][0] == "lower" else "<="
    u = _unit(figure)
    lower = FIGURES[figure][0] == "lower"
    worst_first = sorted(values.items(), key=lambda kv: kv[1], reverse=not lower)
    over = tuple(run for run, v in worst_first if not _holds(figure, v, limit))
    n = len(values)
    if stat == "count" and allowed is not None:
        named = f" ({_names(over)})" if over else ""
        msg = (
            f"{label}{after} breaks {op} {format_value(limit)}{u} in {len(over)} of {n} run(s){named}; "
            f"at most {allowed} may (max_runs_over)"
        )
        return _count_check("budget", subject, figure, rule, msg, over, allowed, n, limit)
    run, value, rank = fleet_value(figure, values, stat)
    ok = _holds(figure, value, limit)
    if stat == "max":
        head, who = "", f"worst: {run}"
    else:
        head, who = f" {stat}", f"decided by {run}, rank {rank} of {n} from the best"
    msg = (
        f"{label}{after}{head} = {format_value(value)}{u} over {n} run(s) ({who}), limit {op} {format_value(limit)}{u}"
    )
    if over:
        msg += f"; {len(over)} run(s) break the limit: {_names(over)}"
    status = "pass" if ok else "fail"
    return Check("budget", "fleet", subject, figure, value, limit, status, rule, msg, run, None, stat, (run,), over, n)


def fleet_value(figure: str, values: Mapping[str, float], statistic: str = "max") -> tuple[str, float, int]:
    """A figure over the fleet: ``(run, value, rank)`` of the ``statistic`` (``"max"`` or ``"pNN"``).

    The runs are ranked from the best to the worst value (the worst is the
    largest, the smallest for a floor such as ``energy_min_J``); ``pNN`` is the
    value at rank ``ceil(NN/100 * n)`` (the nearest-rank quantile: at least NN %
    of the runs are no worse), ``max`` the value at rank ``n``. ``run`` is the
    first run, in the order given, with that value: the run that decides it.
    """
    lower = FIGURES[figure][0] == "lower"
    ranked = sorted(values.values(), reverse=lower)
    n = len(ranked)
    rank = max(1, math.ceil(quantile_fraction(statistic) * n))
    value = ranked[rank - 1]
    run = next(r for r, v in values.items() if v == value)
    return run, value, rank


def _failed_check(budget: Budget, failed: Sequence[FailedRun], n_audited: int) -> Check:
    """``failed_runs_max``: the runs that could not be audited, against how many may fail."""
    allowed = budget.failed_runs_max or 0
    names = tuple(f.source for f in failed)
    detail = "; ".join(f"{f.source}: {f.error}" for f in failed[:MAX_NAMED_RUNS])
    more = f"; … ({len(failed)} in all)" if len(failed) > MAX_NAMED_RUNS else ""
    msg = (
        f"{len(failed)} of {len(failed) + n_audited} run(s) could not be audited; at most {allowed} may "
        f"(failed_runs_max){': ' + detail + more if failed else ''}"
    )
    return _count_check(
        "failed_runs", "", "failed_runs", "failed_runs_max", msg, names, allowed, len(names) + n_audited
    )


def _count_check(
    kind: str,
    subject: str,
    figure: str,
    rule: str,
    message: str,
    over: tuple[str, ...],
    allowed: int,
    n_runs: int,
    figure_limit: float | None = None,
) -> Check:
    """A check over a fleet that counts runs: ``over`` (worst first) against the ``allowed`` count."""
    status = "pass" if len(over) <= allowed else "fail"
    first = over[0] if over else ""
    return Check(
        kind, "fleet", subject, figure, float(len(over)), float(allowed), status, rule, message, first,
        None, "count", over, over, n_runs, figure_limit,
    )  # fmt: skip


def _match_baseline(run: str, baseline_runs: Sequence[str]) -> str | None:
    if run in baseline_runs:
        return run
    base = Path(run).name
    same = [b for b in baseline_runs if Path(b).name == base]
    return same[0] if len(same) == 1 else None


def _compare(
    budget: Budget, key: tuple[str, str, str, str | None, float], run: str, new: float, old: float | None, worst: str
) -> Check:
    """A baseline check: ``new`` against ``old`` with ``max(tolerance_abs, tolerance_rel * |old|)``."""
    rule, subject, figure, _variant, _limit = key
    label = f"{subject} {figure}" if subject else figure
    if old is None:
        return Check("baseline", run, subject, figure, new, None, "skip", rule, f"{label}: no baseline value", worst)
    tol_abs = budget.tolerance_abs.get(figure, 0.0)
    allowed = max(tol_abs, budget.tolerance_rel * abs(old))
    change = new - old
    regressed = (change < -allowed) if FIGURES[figure][0] == "lower" else (change > allowed)
    msg = (
        f"{label} = {format_value(new)}{_unit(figure)}, baseline {format_value(old)}{_unit(figure)} "
        f"(change {change:+.4g}{_unit(figure)}, tolerance {format_value(allowed)}{_unit(figure)} = "
        f"max({format_value(tol_abs)}, {budget.tolerance_rel:g} x |baseline|))"
    )
    if regressed:
        msg = "regressed: " + msg
    return Check("baseline", run, subject, figure, new, None, "fail" if regressed else "pass", rule, msg, worst, old)


def _baseline_checks(
    budget: Budget, table: Table, base_table: Table, runs: Sequence[str], base_runs: Sequence[str]
) -> list[Check]:
    checks: list[Check] = []
    for key, values in table.items():
        figure = key[2]
        old_values = base_table.get(key, {})
        if budget.aggregate == "fleet":
            if not values:
                continue
            stat = budget.aggregation(key[0])[0]
            stat = "max" if stat == "count" else stat  # a count rule is compared on its worst run
            worst_run, new, _ = fleet_value(figure, values, stat)
            old = fleet_value(figure, old_values, stat)[1] if old_values else None
            checks.append(replace(_compare(budget, key, "fleet", new, old, worst_run), statistic=stat))
            continue
        for run in runs:
            if run not in values:
                continue
            match = _match_baseline(run, base_runs)
            old = old_values.get(match) if match is not None else None
            checks.append(_compare(budget, key, run, values[run], old, run))
    return checks


@dataclass
class GateResult:
    """What the gate decided: every check, and the files CI reads."""

    budget: Budget
    runs: list[str]
    checks: list[Check]
    baseline_source: str = ""
    failed_runs: list[tuple[str, str]] = field(default_factory=list)
    """``(source, error)`` of each run that could not be audited (allowed by ``failed_runs_max``)."""

    @property
    def failures(self) -> list[Check]:
        return [c for c in self.checks if c.status == "fail"]

    @property
    def passed(self) -> bool:
        """True when every budget holds and no figure regressed against the baseline."""
        return not self.failures

    @property
    def exit_code(self) -> int:
        """0 when every check holds, 1 when any fails (bad input raised :class:`GateError` before: exit 2)."""
        return 0 if self.passed else 1

    def to_dict(self) -> dict[str, Any]:
        return {
            "passed": self.passed,
            "budget": self.budget.source,
            "aggregate": self.budget.aggregate,
            "baseline": self.baseline_source,
            "statistic": self.budget.statistic,
            "runs": list(self.runs),
            "failed_runs": [{"source": src, "error": err} for src, err in self.failed_runs],
            "checks": [c.to_dict() for c in self.checks],
        }

    def summary(self) -> str:
        """Plain text for the terminal: one line per failed check and a verdict line.

        Over a fleet every aggregated check gets a line (``ok`` or ``FAIL``): its
        message names the runs that decide it.
        """
        fleet = self.budget.aggregate == "fleet" or self.budget.failed_runs_max is not None
        lines = [
            f"{'FAIL' if c.status == 'fail' else 'ok  '} {c.run}: {c.message}"
            for c in self.checks
            if c.status == "fail" or (fleet and c.run == "fleet" and c.kind != "baseline")
        ]
        n, f = len(self.checks), len(self.failures)
        skipped = sum(c.status == "skip" for c in self.checks)
        verdict = "PASSED" if self.passed else "FAILED"
        failed = f", {len(self.failed_runs)} failed to audit" if self.failed_runs else ""
        lines.append(
            f"pocli gate {verdict}: {n - f - skipped} of {n} checks hold, {f} failed, {skipped} skipped "
            f"({len(self.runs)} run(s){failed}, budget {self.budget.source}, "
            f"{self.budget.aggregate.replace('_', ' ')})"
        )
        return "\n".join(lines)

    def to_junit(self) -> str:
        """JUnit XML for CI test reporters: :func:`pocli.report.junit.gate_junit`."""
        from pocli.report.junit import gate_junit

        return gate_junit(self)

    def to_markdown(self) -> str:
        """A Markdown summary for CI step summaries: :func:`pocli.report.markdown.gate_markdown`."""
        from pocli.report.markdown import gate_markdown

        return gate_markdown(self)


# what evaluate() takes: result objects, their to_dict() documents, or documents loaded by pocli.results
Result: TypeAlias = "AuditResult | ReplayResult | Mapping[str, Any] | Document"


def evaluate(
    results: Sequence[Result],
    budget: Budget,
    baseline: Sequence[Result] | None = None,
    *,
    baseline_source: str = "",
) -> GateResult:
    """Check audits against a budget (and a baseline).

    Parameters
    ----------
    results
        Audits: :class:`~pocli.auditing.AuditResult` objects or their JSON
        documents (``to_dict()``; a ``{"runs": [...]}`` document counts as its
        runs), and replays (:class:`~pocli.replay.ReplayResult` or ``pocli
        replay --json`` documents) for ``pc_force_peak_N``: a replay joins the
        audit of the same run (a ReplayResult brings its own audit). Every
        document is read through :func:`pocli.results.load_documents`.
    budget
        From :func:`load_budget`.
    baseline
        Previous audits of the same runs (matched by source path, else by file
        name). A figure worse than its baseline by more than ``max(tolerance_abs,
        tolerance_rel * |baseline|)`` fails.

    Raises
    ------
    GateError
        No runs; a document with an unknown ``schema_version`` or a figure that
        is missing, null, a string, a boolean or not finite; a failed run; a
        ``[[block]]`` that matches no block of any run; a ``pc_force_peak_N``
        limit on a run without a replay of its variant.
    """
    raw: list[AuditDoc | ReplayDoc] = []
    failed: list[FailedRun] = []
    for i, r in enumerate(results):
        for d in _docs(r, f"result #{i + 1}", keep_failed=True):
            if not isinstance(d, FailedRun):
                raw.append(d)
            elif budget.failed_runs_max is None:
                raise _failed_run_error(d)
            else:
                failed.append(d)
    docs = _attach_replays(raw, "")
    if failed and not docs:
        raise GateError(
            f"none of the {len(failed)} run(s) could be audited (the first, {failed[0].source!r}: {failed[0].error}); "
            "the gate has no figure to check"
        )
    if not docs:
        raise GateError(f"budget file {budget.source!r}: no runs to check; give at least one run or audit JSON")
    runs = [d.source for d in docs]
    seen: set[str] = set()
    for run in runs + [f.source for f in failed]:
        if run in seen:
            raise GateError(f"the run {run!r} is given twice; each run is checked once")
        seen.add(run)
    checks = [] if budget.failed_runs_max is None else [_failed_check(budget, failed, len(runs))]
    table = _collect(budget, docs, "", strict=True)
    checks += _budget_checks(budget, table, runs)
    if baseline is not None:
        base_raw: list[AuditDoc | ReplayDoc] = []
        for i, r in enumerate(baseline):
            base_raw.extend(d for d in _docs(r, f"baseline #{i + 1}") if not isinstance(d, FailedRun))
        base_docs = _attach_replays(base_raw, " in the baseline")
        base_table = _collect(budget, base_docs, " in the baseline", strict=False)
        checks += _baseline_checks(budget, table, base_table, runs, [d.source for d in base_docs])
    return GateResult(budget, runs, checks, baseline_source, [(f.source, f.error) for f in failed])


def gate_files(
    files: Sequence[str | Path],
    budget: str | Path,
    baseline: str | Path | None = None,
    *,
    network: str | Path | None = None,
    ports: list[str] | None = None,
    joint_ports: list[str] | None = None,
    urdf: str | Path | None = None,
    time_source: str | None = None,
    time_column: str | None = None,
    time_unit: str | None = None,
    table: str | Path | None = None,
    jobs: int | None = None,
    scheduler: object = None,
    progress: Progress | None = None,
) -> GateResult:
    """What ``pocli gate FILES... --budget B [--baseline prev.json] [--table T] [--jobs N]`` does.

    ``files`` are runs (audited as ``pocli audit`` does: with ``network``, else
    the ``ports``/``joint_ports`` specs, else the sidecar network; ``time_*``
    as for :func:`pocli.auditing.audit_file`; in ``jobs`` processes or on a
    Dask ``scheduler``, :func:`pocli.fleet.map_runs`), audit JSON files or replay JSON
    files (``pocli replay --json``, for ``pc_force_peak_N``); ``table`` a
    results table written by ``pocli audit --table`` (:func:`load_table`);
    ``baseline`` is an audit JSON file (with replays: a ``{"runs": [...]}``
    document may hold both).
    """
    spec = load_budget(budget)
    keep = spec.failed_runs_max is not None
    from_table: list[Document] = []
    if table is not None:
        from_table = load_table(table)
        if not keep:
            for d in from_table:
                if isinstance(d, FailedRun):
                    raise _failed_run_error(d)
    docs = from_table + load_results(
        files,
        network,
        ports,
        joint_ports=joint_ports,
        urdf=urdf,
        time_source=time_source,
        time_column=time_column,
        time_unit=time_unit,
        keep_failed=keep,
        jobs=jobs,
        scheduler=scheduler,
        progress=progress,
    )
    base = _read_json(Path(baseline), "baseline") if baseline is not None else None
    return evaluate(docs, spec, base, baseline_source=str(baseline) if baseline is not None else "")
