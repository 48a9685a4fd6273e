"""Cold start: a small audit imports neither pandas, matplotlib nor numba (issue 10; benchmarks/bench_coldstart.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

LOGS = Path(__file__).resolve().parent.parent / "sample_logs"
HEAVY = ("pandas", "matplotlib", "numba", "pyarrow.compute")

# Runs the CLI in this interpreter, then prints its exit code and which heavy packages it imported.
CHILD = """
import json, sys
from pocli.cli import main
code = main(sys.argv[1:])
print(json.dumps({"code": code, "heavy": sorted(m for m in %r if m in sys.modules)}))
"""


def _cli(*args: str) -> dict[str, object]:
    done = subprocess.run([sys.executable, "-c", CHILD % (HEAVY,), *args], capture_output=True, text=True, check=True)
    return dict(json.loads(done.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize("name", ["excalibur-contact-nopc.csv", "excalibur-contact-nopc.mcap"])
def test_a_small_audit_imports_no_pandas_matplotlib_or_numba(name: str, tmp_path: Path) -> None:
    out = tmp_path / "audit.json"
    got = _cli("audit", str(LOGS / name), "--json", str(out), "-q")
    assert got["code"] in (0, 1)  # 1: the sample's friction compensator is active
    assert got["heavy"] == []
    doc = json.loads(out.read_text())
    assert doc["samples"] > 1000 and doc["blocks"], "the audit computed nothing"


def test_the_probe_sees_pandas_once_a_frame_is_asked_for() -> None:
    # The check above could pass by never seeing an import: the same probe, with to_frame(), must see pandas.
    code = (
        "import sys\n"
        "from pocli import audit_file\n"
        f"r = audit_file({str(LOGS / 'excalibur-contact-nopc.csv')!r})\n"
        "print('pandas' in sys.modules)\n"
        "r.to_frame()\n"
        "print('pandas' in sys.modules, 'matplotlib' in sys.modules, 'numba' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.split() == ["False", "True", "False", "False"]
