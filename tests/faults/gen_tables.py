"""Tables: the clean run as npz, npy, Parquet, Feather and HDF5, and what a hostile or broken one does.

- The clean run in each table format gives the clean CSV run's figures
  (``same``); without a time column, with ``[recording] rate_hz`` in the
  sidecar, the same figures and ``clock_assumed``.
- Pickles (object arrays), declared shapes of a TiB, arrays the file does not
  hold, deflate bombs (128 MiB of zeros in a 130 KB ``.npz``; a 534 MiB HDF5
  dataset never written), HDF5 external links and virtual datasets, ragged
  columns and lists: a clean error, within the memory margin.
- Truncations and seeded bit flips of each file: a clean error or a run
  (Parquet and HDF5 without checksums cannot see a flipped value: ``any``,
  which still catches tracebacks, hangs and memory).
"""

from __future__ import annotations

import functools
import io
import random
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from . import base
from .cases import Case
from .common import FAST

KLASS = "table"
SIDE = base.CSV_NETWORK


def _columns() -> dict[str, np.ndarray]:
    a = base.arrays()
    return {"t_ns": a["t_ns"] - base.T0_NS, "v": a["v"], "fa": a["fa"], "fb": a["fb"]}


def _bytes_of(write: object, suffix: str) -> bytes:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / f"run{suffix}"
        write(p)  # type: ignore[operator]
        return p.read_bytes()


@functools.cache
def clean(fmt: str, with_time: bool = True) -> bytes:
    """The clean run in ``fmt`` (npz, npy, parquet, feather, h5), with or without its time column."""
    cols = _columns()
    if not with_time:
        del cols["t_ns"]

    def npz(p: Path) -> None:
        np.savez(p, **cols)

    def npy(p: Path) -> None:
        arr = np.zeros(base.N, dtype=[(k, v.dtype) for k, v in cols.items()])
        for k, v in cols.items():
            arr[k] = v
        np.save(p, arr)

    def parquet(p: Path) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        pq.write_table(pa.table(cols), p, row_group_size=128)

    def feather(p: Path) -> None:
        import pyarrow as pa
        import pyarrow.feather as pf

        pf.write_feather(pa.table(cols), p, chunksize=128)

    def h5(p: Path) -> None:
        import h5py

        with h5py.File(p, "w") as h:
            for k, v in cols.items():
                h.create_dataset(k, data=v, chunks=(64,), compression="gzip")

    writers = {"npz": npz, "npy": npy, "parquet": parquet, "feather": feather, "h5": h5}
    return _bytes_of(writers[fmt], f".{fmt}")


def _npy_header(shape: tuple[int, ...], descr: str = "<f8") -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": descr, "fortran_order": False, "shape": shape})
    return buf.getvalue()


def _case(
    name: str,
    seed: int,
    log: str,
    data: bytes,
    expected: str,
    side: str = SIDE,
    fast: bool = False,
    extra: tuple[str, ...] = (),
) -> Case:
    files: dict[str, bytes] = {log: data, "run.pocli.toml": side.encode()}
    argv = ("audit", log, "--json", "out/result.json", "-q", *extra)
    return Case(name, KLASS, seed, files, argv, expected, reference="audit-csv", tags=FAST if fast else frozenset())  # type: ignore[arg-type]


class _Exploit:
    """Unpickling this would create the file ``pwned``: pocli must never unpickle."""

    def __reduce__(self) -> tuple[object, tuple[str, str]]:
        return (open, ("pwned", "w"))


def _pickled_npy() -> bytes:
    arr = np.empty(2, dtype=object)
    arr[0], arr[1] = _Exploit(), 1.0
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=True)
    assert b"pwned" in buf.getvalue()
    return buf.getvalue()


def _npz_of(members: dict[str, bytes], compression: int = zipfile.ZIP_STORED) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=compression) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return buf.getvalue()


def _npz_bomb() -> bytes:
    n = 1 << 24  # 128 MiB of float64 zeros
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("t_ns.npy", _npy_header((base.N,), "<i8") + _columns()["t_ns"].astype("<i8").tobytes())
        with z.open("v.npy", "w", force_zip64=True) as f:
            f.write(_npy_header((n,)))
            block = bytes(1 << 20)
            for _ in range(n * 8 // len(block)):
                f.write(block)
    return buf.getvalue()


def _h5(build: object) -> bytes:
    import h5py

    def write(p: Path) -> None:
        with h5py.File(p, "w") as h:
            build(h, p.parent)  # type: ignore[operator]

    return _bytes_of(write, ".h5")


def _h5_external(h: object, _: Path) -> None:
    import h5py

    cols = _columns()
    for k in ("t_ns", "fa", "fb"):
        h[k] = cols[k]  # type: ignore[index]
    h["v"] = h5py.ExternalLink("/etc/hostname", "/v")  # type: ignore[index]


def _h5_virtual(h: object, _: Path) -> None:
    import h5py

    cols = _columns()
    for k in ("t_ns", "fa", "fb"):
        h[k] = cols[k]  # type: ignore[index]
    layout = h5py.VirtualLayout(shape=(base.N,), dtype="f8")
    layout[:] = h5py.VirtualSource("/etc/hostname", "v", shape=(base.N,))
    h.create_virtual_dataset("v", layout)  # type: ignore[attr-defined]


def _h5_unwritten(h: object, _: Path) -> None:
    cols = _columns()
    for k in ("t_ns", "fa", "fb"):
        h[k] = cols[k]  # type: ignore[index]
    h.create_dataset("v", shape=(5_000_000, 14), dtype="f8", chunks=(10_000, 14))  # type: ignore[attr-defined]


def _flips(data: bytes, rng: random.Random, k: int) -> bytes:
    out = bytearray(data)
    for _ in range(k):
        i = rng.randrange(len(out))
        out[i] ^= 1 << rng.randrange(8)
    return bytes(out)


def cases() -> list[Case]:
    out: list[Case] = []
    for fmt in ("npz", "npy", "parquet", "feather", "h5"):
        log = f"run.{fmt}"
        out.append(_case(f"table-clean-{fmt}", 9500, log, clean(fmt), "same", fast=fmt in ("npz", "h5")))
    rate = "[recording]\nrate_hz = 1000\n" + SIDE
    out.append(
        _case("table-h5-rate-hz", 9500, "run.h5", clean("h5", with_time=False), "same+issue:clock_assumed", rate)
    )
    out.append(
        _case(
            "table-npz-rate-hz-cli",
            9500,
            "run.npz",
            clean("npz", with_time=False),
            "same+issue:clock_assumed",
            extra=("--rate-hz", "1000"),
        )
    )
    a = base.arrays()
    headerless = "".join(f"{a['v'][i]:.17g},{a['fa'][i]:.17g},{a['fb'][i]:.17g}\n" for i in range(base.N))
    cols_side = '[recording]\ncolumns = ["v", "fa", "fb"]\nrate_hz = 1000\n' + SIDE
    out.append(
        _case("table-csv-headerless-rate", 9500, "run.csv", headerless.encode(), "same+issue:clock_assumed", cols_side)
    )
    out.append(_case("table-h5-no-rate", 9500, "run.h5", clean("h5", with_time=False), "error"))

    # pickles and declared shapes
    out.append(_case("table-npy-pickle", 9600, "run.npy", _pickled_npy(), "error", fast=True))
    exploit = _npz_of({"t_ns.npy": _pickled_npy(), "v.npy": _pickled_npy()})
    out.append(_case("table-npz-pickle", 9600, "run.npz", exploit, "error"))
    huge = _npy_header((10**12,), "[('t_ns', '<i8'), ('v', '<f8'), ('fa', '<f8'), ('fb', '<f8')]") + bytes(64)
    out.append(_case("table-npy-huge-shape", 9600, "run.npy", huge, "error", fast=True))
    member = _npy_header((10**11,)) + bytes(80)
    out.append(_case("table-npz-huge-shape", 9600, "run.npz", _npz_of({"t_ns.npy": member}), "error"))
    out.append(_case("table-npz-deflate-bomb", 9600, "run.npz", _npz_bomb(), "error", fast=True))
    out.append(_case("table-h5-unwritten-534MiB", 9600, "run.h5", _h5(_h5_unwritten), "error"))
    out.append(_case("table-h5-external-link", 9600, "run.h5", _h5(_h5_external), "error", fast=True))
    out.append(_case("table-h5-virtual", 9600, "run.h5", _h5(_h5_virtual), "error"))

    # ragged and non-finite columns
    cols = _columns()
    ragged = _npz_of({f"{k}.npy": _npy_bytes(v[: base.N - 7] if k == "v" else v) for k, v in cols.items()})
    out.append(_case("table-npz-ragged", 9700, "run.npz", ragged, "error"))
    nan_v = cols["v"].copy()
    nan_v[[10, 100, 200]] = np.nan
    nans = _npz_of({f"{k}.npy": _npy_bytes(nan_v if k == "v" else v) for k, v in cols.items()})
    out.append(_case("table-npz-nan", 9700, "run.npz", nans, "issue:non_finite_values"))
    t = cols["t_ns"].copy()
    t[[50, 51]] = t[[51, 50]]
    unsorted = _npz_of({f"{k}.npy": _npy_bytes(t if k == "t_ns" else v) for k, v in cols.items()})
    out.append(_case("table-npz-unsorted", 9700, "run.npz", unsorted, "issue:timestamps_unsorted"))

    # truncations and bit flips
    rng = random.Random(9800)
    for fmt in ("npz", "npy", "parquet", "feather", "h5"):
        data = clean(fmt)
        for cut in sorted({0, 1, 8, len(data) // 2, len(data) - 1, *rng.sample(range(1, len(data)), 3)}):
            out.append(_case(f"table-{fmt}-cut-{cut}", 9800, f"run.{fmt}", data[:cut], "error"))
        for k in range(6):
            seed = 9900 + k
            flipped = _flips(data, random.Random(f"{fmt}-{seed}"), 1 + k % 3)
            expected = "sound" if fmt in ("npz",) else "any"  # zip members carry a CRC; the others none
            out.append(_case(f"table-{fmt}-flip-{seed}", seed, f"run.{fmt}", flipped, expected, fast=k == 0))
    return out


def _npy_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()
