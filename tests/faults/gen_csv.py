"""CSV and time: non-UTF-8 headers, a 5 MB cell, a 1M-column header, a 1000 s gap inside contact, float epochs.

- A valid CSV with an odd header or a huge cell is read, or refused with a
  message that says what is wrong: never called "empty" (``either``).
- A time gap much longer than the step is not integrated across: the run
  reports ``time_gap`` and the energies stay those of the data around it
  (within 5 % of the clean run's), not ``p * 1000 s``.
- Float epoch time columns (seconds since 1970, or ns written as floats) lose
  precision: ``time_precision_loss``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from . import base
from .cases import Case
from .common import audit

KLASS = "csv-time"


def _rows(time: list[str], extra_header: str = "", extra: list[str] | None = None) -> list[str]:
    a = base.arrays()
    rows = [f"t,v,fa,fb{extra_header}"]
    for i in range(base.N):
        tail = "," + extra[i] if extra is not None else ""
        rows.append(f"{time[i]},{a['v'][i]:.17g},{a['fa'][i]:.17g},{a['fb'][i]:.17g}{tail}")
    return rows


def _seconds() -> list[float]:
    a = base.arrays()
    return [float(x) for x in (a["t_ns"] - base.T0_NS) / 1e9]


def _files(text: bytes) -> dict[str, bytes]:
    return {"run.csv": text, "run.pocli.toml": base.CSV_NETWORK.encode()}


def _energy_close(workdir: Path, doc: Any) -> str | None:
    clean = {"damper": 0.03252301001485728, "pump": -0.02439296612212482}
    for b in doc.get("blocks", []):
        want = clean.get(b.get("name"))
        got = b.get("energy_final_J")
        if want is not None and (not isinstance(got, (int, float)) or abs(got - want) > 0.05 * abs(want)):
            return f"block {b.get('name')!r} energy {got} J after the gap; the data around it holds {want:.4g} J"
    return None


def cases() -> list[Case]:
    out: list[Case] = []
    ts = _seconds()
    secs = [f"{t:.3f}" for t in ts]

    # non-UTF-8 bytes in the header (latin-1 e-acute) and in a cell
    text = "\n".join(_rows(secs, ",temp\xe9rature", ["1.0"] * base.N)).encode("latin-1") + b"\n"
    out.append(audit("csv-header-latin1", KLASS, 8000, _files(text), "either", "csv", fast=True))
    rows = _rows(secs, ",note", ["ok"] * base.N)
    rows[10] = rows[10][:-2] + "\udcff\udcfe"
    text = "\n".join(rows).encode("utf-8", "surrogateescape") + b"\n"
    out.append(audit("csv-cell-invalid-utf8", KLASS, 8000, _files(text), "either", "csv"))

    # a 5 MB cell in an extra column
    notes = ["x"] * base.N
    notes[5] = "y" * (5 << 20)
    text = ("\n".join(_rows(secs, ",note", notes)) + "\n").encode()
    out.append(audit("csv-cell-5MB", KLASS, 8000, _files(text), "either", "csv", fast=True, error_must_not="empty"))
    # a 1M-column header (the data columns first; rows carry only those)
    header = "t,v,fa,fb," + ",".join(f"c{i}" for i in range(1_000_000))
    body = _rows(secs)[1:]
    text = (header + "\n" + "\n".join(r + "," * 3 for r in body) + "\n").encode()
    out.append(
        audit(
            "csv-header-1M-columns", KLASS, 8000, _files(text), "either", "csv", error_must_not="empty", timeout_s=120
        )
    )

    # a 1000 s gap inside contact (v != 0 on both sides)
    gapped = [t + (1000.0 if i >= base.N // 2 else 0.0) for i, t in enumerate(ts)]
    text = ("\n".join(_rows([f"{t:.3f}" for t in gapped])) + "\n").encode()
    out.append(
        audit("time-gap-1000s", KLASS, 8100, _files(text), "issue:time_gap", "csv", fast=True, check=_energy_close)
    )
    gapped = [t + (5.0 if i >= base.N // 3 else 0.0) + (5.0 if i >= 2 * base.N // 3 else 0.0) for i, t in enumerate(ts)]
    text = ("\n".join(_rows([f"{t:.3f}" for t in gapped])) + "\n").encode()
    out.append(audit("time-gap-two-5s", KLASS, 8100, _files(text), "issue:time_gap", "csv", check=_energy_close))

    # a time cell that is not a finite time (inf, 1e300 s: beyond int64 ns)
    for tag, cell in (("inf", "inf"), ("1e300", "1e300"), ("nan", "nan")):
        bad = list(secs)
        bad[base.N // 2] = cell
        text = ("\n".join(_rows(bad)) + "\n").encode()
        out.append(audit(f"time-cell-{tag}", KLASS, 8150, _files(text), "sound", "csv", fast=tag == "1e300"))

    # float epoch time columns
    epoch_s = [f"{base.T0_NS / 1e9 + t:.9f}" for t in ts]
    text = ("\n".join(_rows(epoch_s)) + "\n").encode()
    out.append(audit("time-float-epoch-s", KLASS, 8200, _files(text), "issue:time_precision_loss", "csv", fast=True))
    epoch_ns = [f"{float(base.T0_NS + round(t * 1e9)):.1f}" for t in ts]
    text = ("\n".join(_rows(epoch_ns)) + "\n").encode()
    out.append(
        audit(
            "time-float-epoch-ns",
            KLASS,
            8200,
            _files(text),
            "issue:time_precision_loss",
            "csv",
            extra=("--time-unit", "ns"),
        )
    )
    epoch_e = [f"{base.T0_NS + round(t * 1e9):.6e}" for t in ts]
    text = ("\n".join(_rows(epoch_e)) + "\n").encode()
    out.append(
        audit(
            "time-float-epoch-ns-exp",
            KLASS,
            8200,
            _files(text),
            "sound",
            "csv",
            extra=("--time-unit", "ns"),
            note="1.7e18 ns at 7 digits: the clock is quantised to 1 ms",
        )
    )
    return out
