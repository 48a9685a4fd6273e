"""Run fault cases through the CLI in a subprocess and classify every outcome.

Each case runs as ``python -m pocli ...`` in its own directory with a timeout,
an address-space cap (``RLIMIT_AS``) and its peak RSS measured by ``wait4``.
Outcome classes, worst first:

- ``data-loss``: an input file changed, or an output that existed before the run
  is neither intact nor a complete new file;
- ``memory``: killed, ``MemoryError``, or a peak RSS (VmHWM, polled) more than
  ``MEMORY_MARGIN`` above the clean run's, also when the timeout then passed;
- ``hang``: the timeout passed;
- ``traceback``: ``Traceback`` or ``internal error`` on stderr, exit 70, a signal,
  an exit status pocli never uses, or exit 2 without a ``pocli: error:`` line;
- ``silently-wrong``: exit 0 where an error is required, or verdicts/energies
  that differ from the clean run without the data issue that explains them;
- ``wrong-error``: a clean exit 2 where the input must be read;
- ``clean-error`` and ``right``: the good classes.

Command line: ``python -m tests.faults.runner [--full] [--klass K] [--table]``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import re
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .cases import Case, Fifo, Link

REPO = Path(__file__).resolve().parents[2]
MEMORY_CAP = 2 * 1024**3  # RLIMIT_AS of every run
MEMORY_MARGIN = 200 * 1024**2  # over the clean run's peak RSS, for inputs under 1 MB (issue 9)
# An input over 1 MB may take memory in proportion: this many bytes per input byte beyond 1 MB (a
# 1 M-column CSV header of 7 MB makes pyarrow hold per-column state: about 40 bytes per header byte).
MEMORY_PER_INPUT_BYTE = 64


def memory_limit(ref_rss: int, input_bytes: int) -> int:
    """The peak RSS a case may reach: the clean run's, plus the margin, plus its share for a large input."""
    return ref_rss + MEMORY_MARGIN + MEMORY_PER_INPUT_BYTE * max(0, input_bytes - 1024**2)
BAD = ("data-loss", "hang", "memory", "traceback", "silently-wrong", "wrong-error")
GOOD = ("clean-error", "right")
CLASSES = ("clean-error", "right", "silently-wrong", "wrong-error", "traceback", "hang", "memory", "data-loss")

# Finding codes that are results of the passivity analysis, not data issues.
ANALYSIS_CODES = frozenset(
    {
        "active_block",
        "marginal_block",
        "friction_compensation_signature",
        "constant_force_signature",
        "likely_flipped_sign",
        "negative_damping",
        "delayed_environment",
        "link_active",
        "connection_sign",
        "tellegen_residual",
        "no_connections",
        "pc_generates",
        "deployed_pc_violation",
    }
)


@dataclass
class Outcome:
    case: Case
    klass: str
    why: str
    rc: int | None
    seconds: float
    rss_bytes: int
    stderr: str
    codes: tuple[str, ...] = ()
    changed: tuple[str, ...] = ()
    signature: Any = None

    def describe(self) -> str:
        tail = " | ".join(self.stderr.strip().splitlines()[-3:])[:400]
        argv = " ".join(self.case.argv)
        return (
            f"{self.case.name} [{self.case.klass}, seed {self.case.seed}]: {self.klass} ({self.why}); "
            f"expected {self.case.expected}; rc={self.rc}; {self.seconds:.1f} s; "
            f"{self.rss_bytes / 2**20:.0f} MB; pocli {argv}; stderr: {tail or '-'}"
        )


def _hash(path: Path) -> str:
    if path.is_symlink() and not path.exists():
        return "dangling:" + os.readlink(path)
    if path.is_dir():
        return "dir"
    if not path.is_file():  # a FIFO or a device: never read it
        return f"special:{os.readlink(path) if path.is_symlink() else ''}:{stat.S_IFMT(path.stat().st_mode)}"
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    kind = "link:" + os.readlink(path) + ":" if path.is_symlink() else ""
    return kind + h.hexdigest()


def _write(root: Path, files: dict[str, bytes | Link | Fifo]) -> None:
    for rel, content in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, Link):
            p.symlink_to(content.target)
        elif isinstance(content, Fifo):
            os.mkfifo(p)
        else:
            p.write_bytes(content)


def complete(path: Path) -> bool:
    """Whether ``path`` is a whole file of its kind (JSON, XML, HTML, TOML, MCAP, text)."""
    if not path.is_file():
        return False
    data = path.read_bytes()
    suffix = path.suffix.lower()
    try:
        if suffix == ".json":
            json.loads(data)
        elif suffix == ".xml":
            ET.fromstring(data)
        elif suffix == ".html":
            return data.rstrip().endswith(b"</html>")
        elif suffix == ".toml":
            import tomllib

            tomllib.loads(data.decode())
        elif suffix == ".mcap":
            return data.startswith(b"\x89MCAP0\r\n") and data.endswith(b"\x89MCAP0\r\n")
        else:
            return data.endswith(b"\n")
    except (ValueError, ET.ParseError, UnicodeDecodeError):
        return False
    return True


def _env(workdir: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("POCLI_")}
    env.update(
        PYTHONPATH=str(REPO),
        PYTHONDONTWRITEBYTECODE="1",
        PYTHONHASHSEED="0",
        OMP_NUM_THREADS="1",
        OPENBLAS_NUM_THREADS="1",
        MKL_NUM_THREADS="1",
        NUMBA_NUM_THREADS="1",
        MPLBACKEND="Agg",
        TMPDIR=str(workdir),
    )
    return env


# Set the limits in the child and exec pocli: no preexec_fn, so runs may start from several threads.
_LAUNCH = """
import os, resource, signal, sys
cap, fsize = int(sys.argv[1]), int(sys.argv[2])
resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
if fsize:
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))
os.execv(sys.argv[3], sys.argv[3:])
"""


def _peak_rss(pid: int) -> int:
    """The child's peak RSS so far (VmHWM of its current image), 0 once it has exited.

    Not wait4's ru_maxrss: that also counts the pages of this (large) process that
    the child held between fork and exec.
    """
    try:
        with open(f"/proc/{pid}/status", "rb") as fh:
            for line in fh:
                if line.startswith(b"VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def run_argv(
    argv: Sequence[str], cwd: Path, timeout_s: float, fsize: int | None = None, stdout: str | None = None
) -> tuple[int | None, float, int, str, str]:
    """Run ``python -m pocli *argv``; returns (rc or None on timeout, seconds, peak RSS bytes, stdout, stderr)."""

    out_path, err_path = cwd / ".stdout", cwd / ".stderr"
    out_target = Path("/dev/full") if stdout == "full" else out_path
    with out_target.open("wb") as out, err_path.open("wb") as err:
        start = time.monotonic()
        proc = subprocess.Popen(
            [sys.executable, "-c", _LAUNCH, str(MEMORY_CAP), str(fsize or 0), sys.executable, "-m", "pocli", *argv],
            cwd=cwd,
            env=_env(cwd),
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=err,
            start_new_session=True,
        )
        rc: int | None = None
        rss = 0
        while True:
            rss = max(rss, _peak_rss(proc.pid))
            pid, status, _ = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                rc = os.waitstatus_to_exitcode(status)
                break
            if time.monotonic() - start > timeout_s:
                os.killpg(proc.pid, signal.SIGKILL)
                os.wait4(proc.pid, 0)
                break
            time.sleep(0.01)
        proc.returncode = rc if rc is not None else -9
        seconds = time.monotonic() - start
    text = out_path.read_bytes().decode("utf-8", "replace") if out_path.exists() else ""
    stderr = err_path.read_bytes().decode("utf-8", "replace")
    out_path.unlink(missing_ok=True)
    err_path.unlink()
    return rc, seconds, rss, text, stderr


def _figures(block: dict[str, Any]) -> tuple[Any, ...]:
    return (block.get("name"), block.get("verdict"), block.get("energy_final_J"), block.get("energy_min_J"))


def signature(doc: Any) -> Any:
    """What must not change between a clean run and a faulted one it claims to have read fully."""
    if not isinstance(doc, dict):
        return doc
    if "runs" in doc and isinstance(doc["runs"], list):
        return [signature(r) for r in doc["runs"]]
    if doc.get("kind") == "replay":
        return (
            "replay",
            tuple(
                (v.get("name"), v.get("pc_force_peak_N"), v.get("pc_energy_dissipated_J"))
                for v in doc.get("variants", [])
            ),
        )
    if "blocks" in doc and isinstance(doc["blocks"], list):
        return (
            "audit",
            doc.get("verdict"),
            doc.get("samples"),
            tuple(_figures(b) for b in doc["blocks"] if isinstance(b, dict)),
        )
    if "topics" in doc:
        topics = doc["topics"]
        items = topics if isinstance(topics, list) else list(topics.values()) if isinstance(topics, dict) else []
        return (
            "inspect",
            tuple(
                sorted(
                    (str(t.get("topic", t.get("name"))), str(t.get("type")), t.get("count"))
                    for t in items
                    if isinstance(t, dict)
                )
            ),
        )
    return doc


def same(a: Any, b: Any) -> bool:
    """Equal structure; floats equal to 1e-9 relative (a re-read must reproduce the numbers)."""
    if isinstance(a, float) or isinstance(b, float):
        if not isinstance(a, (int, float)) or not isinstance(b, (int, float)):
            return False
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        return abs(a - b) <= 1e-9 * max(abs(a), abs(b)) + 1e-15
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


def codes(doc: Any) -> tuple[str, ...]:
    """Every finding and data-issue code in an audit, replay or inspect JSON."""
    found: list[str] = []

    def walk(d: Any) -> None:
        if isinstance(d, dict):
            for key in ("findings", "issues"):
                for f in d.get(key, []) or []:
                    if isinstance(f, dict) and isinstance(f.get("code"), str):
                        found.append(f["code"])
            for key in ("runs", "audit", "before"):
                if key in d:
                    walk(d[key])
        elif isinstance(d, list):
            for x in d:
                walk(x)

    walk(doc)
    return tuple(sorted(set(found)))


@dataclass
class Reference:
    signature: Any
    codes: tuple[str, ...]
    rss_bytes: int


@dataclass
class Runner:
    """Runs cases in ``root`` (a fresh temporary directory by default), caching the clean references."""

    references: dict[str, Case]
    root: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="pocli-faults-")))
    keep: bool = False
    _ref: dict[str, Reference] = field(default_factory=dict)

    def reference(self, name: str) -> Reference:
        if name not in self._ref:
            case = self.references[name]
            workdir = self._prepare(case)
            rc, _, rss, _, stderr = run_argv(case.argv, workdir, case.timeout_s)
            doc = self._result(case, workdir)
            if rc not in case.exit_ok or doc is None:
                raise RuntimeError(f"the clean reference {name!r} failed (rc {rc}): {stderr.strip()[-500:]}")
            self._ref[name] = Reference(signature(doc), codes(doc), rss)
            self._cleanup(workdir)
        return self._ref[name]

    def _prepare(self, case: Case) -> Path:
        safe = re.sub(r"[^A-Za-z0-9_.-]", "_", case.name)[:120]
        workdir = self.root / safe
        if workdir.exists():
            shutil.rmtree(workdir)
        workdir.mkdir(parents=True)
        (workdir / "out").mkdir()
        _write(workdir, case.files)
        return workdir

    def _cleanup(self, workdir: Path) -> None:
        if not self.keep:
            shutil.rmtree(workdir, ignore_errors=True)

    @staticmethod
    def _result(case: Case, workdir: Path) -> Any:
        if case.result is None:
            return None
        p = workdir / case.result
        if not p.is_file():
            return None
        try:
            return json.loads(p.read_bytes())
        except ValueError:
            return None

    def run(self, case: Case) -> Outcome:
        ref = self.reference(case.reference) if case.reference else None
        workdir = self._prepare(case)
        inputs = [rel for rel in case.files if rel not in case.outputs]
        before = {rel: _hash(workdir / rel) for rel in case.files}
        rc, seconds, rss, _, stderr = run_argv(case.argv, workdir, case.timeout_s, case.fsize, case.stdout)
        changed = tuple(
            rel
            for rel in inputs
            if (not (workdir / rel).exists() and not (workdir / rel).is_symlink())
            or _hash(workdir / rel) != before[rel]
        )
        broken = tuple(
            rel
            for rel in case.outputs
            if (not (workdir / rel).exists() or _hash(workdir / rel) != before[rel]) and not complete(workdir / rel)
        )
        doc = self._result(case, workdir)
        if case.result and (workdir / case.result).exists() and doc is None and case.result not in case.files:
            broken = (*broken, case.result)
        found = codes(doc) if doc is not None else ()
        sig = signature(doc) if doc is not None else None
        klass, why = self._classify(case, ref, rc, rss, stderr, changed, broken, doc, found, sig)
        if klass == "right" and case.check is not None:
            wrong = case.check(workdir, doc if doc is not None else {})
            if wrong:
                klass, why = "silently-wrong", wrong
        self._cleanup(workdir)
        return Outcome(case, klass, why, rc, seconds, rss, stderr, found, changed + broken, sig)

    @staticmethod
    def _classify(
        case: Case,
        ref: Reference | None,
        rc: int | None,
        rss: int,
        stderr: str,
        changed: tuple[str, ...],
        broken: tuple[str, ...],
        doc: Any,
        found: tuple[str, ...],
        sig: Any,
    ) -> tuple[str, str]:
        exp = case.expect
        if changed:
            return "data-loss", f"input changed: {', '.join(changed)}"
        if broken:
            return "data-loss", f"output left incomplete: {', '.join(broken)}"
        size = sum(len(v) for v in case.files.values() if isinstance(v, bytes))
        limit = memory_limit(ref.rss_bytes if ref else 0, size)
        if (rc is not None and rc == -signal.SIGKILL) or "MemoryError" in stderr or (ref and rss > limit):
            late = f", then no exit after {case.timeout_s:.0f} s" if rc is None else ""
            return "memory", f"peak RSS {rss / 2**20:.0f} MB, limit {limit / 2**20:.0f} MB{late}"
        if rc is None:
            return "hang", f"no exit after {case.timeout_s:.0f} s"
        if "Traceback" in stderr or "internal error" in stderr or rc == 70 or rc < 0:
            return "traceback", f"exit {rc}"
        if rc == 2:
            if "pocli: error:" not in stderr:
                return "traceback", "exit 2 without a 'pocli: error:' line"
            if case.error_must_not and re.search(case.error_must_not, stderr, re.IGNORECASE):
                return "wrong-error", f"the message says {case.error_must_not!r} of a valid input"
            if exp.allows_error:
                return "clean-error", "exit 2"
            return "wrong-error", "refused an input it must read"
        if rc not in case.exit_ok:
            return "traceback", f"exit {rc} is not a status this command uses"
        if not exp.allows_run:
            return "silently-wrong", f"exit {rc} where an error (exit 2) is required"
        if exp.kind == "any":
            return "right", "ran"
        if doc is None:
            return "silently-wrong", f"exit {rc} but no readable {case.result}"
        matches = ref is not None and same(sig, ref.signature)
        new = tuple(c for c in found if c not in ANALYSIS_CODES and (ref is None or c not in ref.codes))
        wanted = tuple(c for c in found if c in exp.codes)
        if exp.kind in ("same", "either", "same+issue") and not matches:
            return "silently-wrong", f"verdicts differ from the clean run (codes {', '.join(found) or '-'})"
        if exp.kind in ("issue", "same+issue", "issue-or-error") and not wanted:
            return "silently-wrong", f"ran without reporting {'|'.join(exp.codes)} (codes {', '.join(found) or '-'})"
        if exp.kind == "sound" and not matches and not new:
            return "silently-wrong", "verdicts differ from the clean run and no data issue says why"
        return "right", "ran" + (f", reported {', '.join(wanted or new)}" if (wanted or new) else "")


def table(outcomes: Iterable[Outcome]) -> str:
    """A Markdown table of outcome counts per generator class."""
    rows: dict[str, dict[str, int]] = {}
    for o in outcomes:
        row = rows.setdefault(o.case.klass, dict.fromkeys(CLASSES, 0))
        row[o.klass] += 1
    total = dict.fromkeys(CLASSES, 0)
    lines = ["| class | cases | " + " | ".join(CLASSES) + " |", "|---" * (len(CLASSES) + 2) + "|"]
    for klass in sorted(rows):
        row = rows[klass]
        for k, v in row.items():
            total[k] += v
        lines.append(f"| {klass} | {sum(row.values())} | " + " | ".join(str(row[c]) for c in CLASSES) + " |")
    lines.append(f"| **all** | {sum(total.values())} | " + " | ".join(str(total[c]) for c in CLASSES) + " |")
    return "\n".join(lines)


def findings(outcomes: Sequence[Outcome]) -> str:
    """The bad outcomes as Markdown, grouped by generator class, then by outcome class."""
    out = ["# Fault-suite findings", "", table(outcomes), ""]
    by_class: dict[str, list[Outcome]] = {}
    for o in outcomes:
        if o.klass in BAD:
            by_class.setdefault(o.case.klass, []).append(o)
    for klass in sorted(by_class):
        out.append(f"## {klass} ({len(by_class[klass])} bad)")
        for kind in BAD:
            group = [o for o in by_class[klass] if o.klass == kind]
            if group:
                out.append(f"### {kind} ({len(group)})")
                out.extend(f"- {o.describe()}" for o in group)
        out.append("")
    return "\n".join(out) + "\n"


def run_all(
    cases: Sequence[Case], references: dict[str, Case], progress: bool = False, workers: int = 2
) -> list[Outcome]:
    """Run ``cases`` (``workers`` at a time), the clean references first; outcomes in the order of ``cases``."""
    from concurrent.futures import ThreadPoolExecutor

    runner = Runner(references)
    try:
        for name in sorted({c.reference for c in cases if c.reference}):
            runner.reference(name)
        done = 0

        def one(case: Case) -> Outcome:
            nonlocal done
            o = runner.run(case)
            done += 1
            if progress:
                mark = "" if o.klass in GOOD else "   <-- " + o.why
                print(f"[{done}/{len(cases)}] {case.name}: {o.klass} ({o.seconds:.1f} s){mark}", flush=True)
            return o

        with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
            return list(pool.map(one, cases))
    finally:
        shutil.rmtree(runner.root, ignore_errors=True)


def main(argv: Sequence[str] | None = None) -> int:
    from .registry import all_cases, references

    ap = argparse.ArgumentParser(description="pocli's fault suite")
    ap.add_argument("--full", action="store_true", help="the full sweep (default: the fast subset)")
    ap.add_argument("--klass", action="append", help="only these generator classes")
    ap.add_argument("--name", help="only cases whose name contains this")
    ap.add_argument("--findings", metavar="FILE.md", help="write the bad outcomes as a Markdown list")
    ap.add_argument("--json", metavar="FILE.json", help="write every outcome as JSON")
    ap.add_argument("--workers", type=int, default=2, help="cases run at a time (default 2)")
    args = ap.parse_args(argv)
    cases = all_cases(full=args.full)
    if args.klass:
        cases = [c for c in cases if c.klass in args.klass]
    if args.name:
        cases = [c for c in cases if args.name in c.name]
    start = time.monotonic()
    outcomes = run_all(cases, references(), progress=True, workers=args.workers)
    print(f"\n{len(outcomes)} cases in {time.monotonic() - start:.0f} s\n")
    print(table(outcomes))
    bad = [o for o in outcomes if o.klass in BAD]
    if args.findings:
        Path(args.findings).write_text(findings(outcomes), encoding="utf-8")
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                [
                    {
                        "name": o.case.name,
                        "klass": o.case.klass,
                        "seed": o.case.seed,
                        "argv": list(o.case.argv),
                        "expected": o.case.expected,
                        "outcome": o.klass,
                        "why": o.why,
                        "rc": o.rc,
                        "seconds": round(o.seconds, 2),
                        "rss_MB": round(o.rss_bytes / 2**20),
                        "codes": list(o.codes),
                        "stderr_tail": o.stderr.strip()[-300:],
                    }
                    for o in outcomes
                ],
                indent=1,
            ),
            encoding="utf-8",
        )
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
