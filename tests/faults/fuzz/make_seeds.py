"""Write the small seed inputs of the fuzz harness (a few messages per topic, each codec)."""

from __future__ import annotations

import sys
from pathlib import Path

from tests.faults import base


def main() -> None:
    out = Path(__file__).resolve().parent / "seeds"
    (out / "mcap").mkdir(parents=True, exist_ok=True)
    (out / "rosbag").mkdir(parents=True, exist_ok=True)
    for comp in base.MCAP_COMPRESSIONS:
        (out / "mcap" / f"small-{comp}.mcap").write_bytes(base.small_mcap(comp))
    for comp in ("none", "bz2", "lz4"):
        (out / "rosbag" / f"small-{comp}.bag").write_bytes(base.small_bag(comp))
    print(f"wrote seeds under {out}", file=sys.stderr)


if __name__ == "__main__":
    main()
