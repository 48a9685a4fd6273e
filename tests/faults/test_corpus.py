"""Regression files kept by the atheris harness (tests/faults/fuzz/harness.py): each must end cleanly.

Every file under ``corpus/mcap`` and ``corpus/rosbag`` is read by
:func:`pocli.io.read` (the reader its suffix selects) in one subprocess under
the suite's address-space cap; each must give a Recording or a ``PocliError``,
never another exception (the file name says which exception and where the fuzzer first met it).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from .runner import _LAUNCH, MEMORY_CAP, REPO, _env

CORPUS = Path(__file__).resolve().parent / "corpus"
FILES = sorted(p for p in CORPUS.glob("*/*") if p.suffix in (".mcap", ".bag"))

_READ_ALL = """
import json, sys
from pocli.errors import PocliError
from pocli.io import read
from pathlib import Path
out = {}
for name in sys.argv[1:]:
    p = Path(name)
    try:
        read(p)
        out[name] = "ok"
    except PocliError as err:
        out[name] = "error: " + str(err)[:200]
    except BaseException as err:
        out[name] = "CRASH " + type(err).__name__ + ": " + str(err)[:200]
print(json.dumps(out))
"""


@pytest.mark.skipif(not FILES, reason="no corpus files kept yet")
def test_corpus_files_end_cleanly(tmp_path: Path) -> None:
    argv = [sys.executable, "-c", _LAUNCH, str(MEMORY_CAP), "0", sys.executable, "-c", _READ_ALL, *map(str, FILES)]
    proc = subprocess.run(argv, cwd=REPO, env=_env(tmp_path), capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    results = json.loads(proc.stdout.strip().splitlines()[-1])
    bad = {Path(k).relative_to(CORPUS).as_posix(): v for k, v in results.items() if v.startswith("CRASH")}
    assert not bad, "corpus files that crash the reader:\n" + "\n".join(f"- {k}: {v}" for k, v in bad.items())
