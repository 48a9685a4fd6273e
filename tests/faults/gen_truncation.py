"""Truncation at many offsets: MCAP (zstd, lz4, none), ROS 1 bag (plain, bz2), .db3, CSV.

A cut file must either be refused cleanly or read with a ``truncated`` (or
other data) issue: its verdicts may differ from the clean run's only if pocli
says the data ended early. A CSV cut at a line end is a shorter valid CSV, and
a CSV cut inside a number is a different number: no reader can tell (``any``).
"""

from __future__ import annotations

import random

from . import base
from .cases import Case
from .common import DB3, audit, offsets, with_log

KLASS = "truncation"


def cases() -> list[Case]:
    out: list[Case] = []
    sources = {
        "mcap-zstd": ("mcap", base.mcap_bytes("zstd"), None),
        "mcap-lz4": ("mcap", base.mcap_bytes("lz4"), None),
        "mcap-none": ("mcap", base.mcap_bytes("none"), None),
        "bag": ("bag", base.bag_bytes("none"), None),
        "bag-bz2": ("bag", base.bag_bytes("bz2"), None),
        "bag-lz4": ("bag", base.bag_bytes("lz4"), None),
        "db3": ("ros2", base.ros2_files()[DB3], DB3),
        "csv": ("csv", base.csv_text().encode(), None),
    }
    for seed, (label, (fmt, data, member)) in enumerate(sources.items()):
        rng = random.Random(1000 + seed)
        cuts = [len(data) // 2, *offsets(rng, len(data), 14), len(data) - 1, 8, 0]
        for i, cut in enumerate(dict.fromkeys(cuts)):
            expected = "any" if fmt == "csv" else "sound"
            out.append(
                audit(
                    f"trunc-{label}-{cut}",
                    KLASS,
                    1000 + seed,
                    with_log(fmt, data[:cut], member),
                    expected,
                    fmt,
                    fast=i == 0 and label in ("mcap-zstd", "bag-bz2", "db3"),
                    note=f"cut at byte {cut} of {len(data)}",
                )
            )
    return out
