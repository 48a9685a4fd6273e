"""Coverage-guided fuzzing of pocli's MCAP and ROS 1 bag readers with atheris (not run by pytest).

    PYTHONPATH=. timeout 300 python tests/faults/fuzz/harness.py mcap -max_total_time=280
    PYTHONPATH=. timeout 300 python tests/faults/fuzz/harness.py rosbag -max_total_time=280

The target writes the fuzzed bytes to a ``.mcap`` or ``.bag`` file in /dev/shm
and reads it with :func:`pocli.io.read` (the MCAP or ROS 1 reader: record
parsing, decompression, CDR / ROS 1 decoding, the Recording). A ``PocliError`` is a clean outcome; any
other exception is a crash: the input is kept under ``tests/faults/corpus/
<parser>/`` (one file per exception type and place, inputs under 64 KiB) and
fuzzing goes on. ``test_corpus.py`` replays every kept file.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import os
import sys
import tempfile
import traceback
from pathlib import Path

import atheris

# pocli.io imports its readers lazily: import them here, inside the instrumented block, or the fuzzer sees
# no coverage of them.
READER_MODULES = (
    "pocli.io.mcap",
    "pocli.io.rosbag",
    "pocli.io.cdr",
    "pocli.io.msgdefs",
    "pocli.io.csv",
    "pocli.io.msgpath",
    "pocli.io.pipeline",
    "pocli.io.compression",
    "pocli.io.buffers",
    "pocli.recording",
)
with atheris.instrument_imports(include=["pocli"]):
    from pocli.errors import PocliError
    from pocli.io import read

    for _name in READER_MODULES:
        with contextlib.suppress(ModuleNotFoundError):
            importlib.import_module(_name)

HERE = Path(__file__).resolve().parent
CORPUS = HERE.parent / "corpus"
SUFFIX = {"mcap": ".mcap", "rosbag": ".bag"}
seen: set[str] = set()


def _place(err: BaseException) -> str:
    frames = traceback.extract_tb(err.__traceback__)
    inner = [f for f in frames if "/pocli/" in f.filename] or frames
    f = inner[-1]
    return f"{type(err).__name__}@{Path(f.filename).name}:{f.lineno}"


def main() -> None:
    parser = sys.argv.pop(1)
    suffix = SUFFIX[parser]
    keep = CORPUS / parser
    keep.mkdir(parents=True, exist_ok=True)
    seen.update(old.name.split("-", 1)[0] for old in keep.glob(f"*{suffix}"))
    tmp = Path(tempfile.mkdtemp(dir="/dev/shm" if os.path.isdir("/dev/shm") else None))
    path = tmp / f"fuzz{suffix}"

    def target(data: bytes) -> None:
        path.write_bytes(data)
        try:
            read(path)
        except PocliError:
            return
        except Exception as err:  # a crash: keep the input, go on
            place = _place(err)
            key = hashlib.sha1(place.encode()).hexdigest()[:10]
            if key not in seen and len(data) < 64 * 1024:
                seen.add(key)
                (keep / f"{key}-{place.replace(':', '_').replace('@', '-')}{suffix}").write_bytes(data)
                print(f"\nNEW CRASH {place} ({len(data)} bytes)", flush=True)

    seeds = HERE / "seeds" / parser
    work = Path(tempfile.mkdtemp(prefix=f"pocli-fuzz-{parser}-"))  # libFuzzer adds new inputs to the first dir
    argv = [sys.argv[0], *sys.argv[1:], str(work), str(seeds)]
    atheris.Setup(argv, target)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
