"""The fault harness itself: expectations, classification, completeness checks, determinism."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

from .cases import Case, Expect, Link
from .registry import digest
from .runner import REPO, Reference, Runner, codes, complete, same, signature

AUDIT = {
    "verdict": "active",
    "samples": 3,
    "blocks": [{"name": "a", "verdict": "passive", "energy_final_J": 1.0, "energy_min_J": 0.0}],
    "findings": [{"code": "active_block"}, {"code": "truncated"}],
}


def _case(expected: str, **kw: object) -> Case:
    return Case("c", "k", 0, {}, ("audit", "x"), expected, **kw)  # type: ignore[arg-type]


def _classify(
    expected: str,
    rc: int | None,
    stderr: str = "",
    doc: object = None,
    ref_doc: object = None,
    rss: int = 0,
    **kw: object,
) -> str:
    ref = Reference(signature(ref_doc), codes(ref_doc), 50 << 20) if ref_doc is not None else None
    case = _case(expected, **kw)
    found = codes(doc) if doc is not None else ()
    sig = signature(doc) if doc is not None else None
    return Runner._classify(case, ref, rc, rss, stderr, (), (), doc, found, sig)[0]


def test_expect_parse() -> None:
    assert Expect.parse("same+issue:a|b") == Expect("same+issue", ("a", "b"))
    with pytest.raises(ValueError, match="needs codes"):
        Expect.parse("issue")
    with pytest.raises(ValueError, match="unknown expectation"):
        Expect.parse("fine")


def test_classification() -> None:
    clean = {**AUDIT, "findings": [{"code": "active_block"}]}
    moved = {**AUDIT, "blocks": [{**AUDIT["blocks"][0], "energy_final_J": 1.5}], "findings": [{"code": "active_block"}]}
    assert _classify("error", 2, "pocli: error: bad") == "clean-error"
    assert _classify("error", 0, doc=clean) == "silently-wrong"
    assert _classify("same", 2, "pocli: error: bad") == "wrong-error"
    assert _classify("same", 2, "usage") == "traceback"
    assert _classify("any", 70, "pocli: error: internal error (KeyError)") == "traceback"
    assert _classify("any", 0, "Traceback (most recent call last)") == "traceback"
    assert _classify("any", None) == "hang"
    assert _classify("any", -9) == "memory"
    assert _classify("any", 70, "internal error (MemoryError: )") == "memory"
    assert _classify("same", 0, doc=clean, ref_doc=clean, rss=300 << 20) == "memory"
    assert _classify("same", 0, doc=clean, ref_doc=clean) == "right"
    assert _classify("same", 0, doc=moved, ref_doc=clean) == "silently-wrong"
    assert _classify("sound", 0, doc=moved, ref_doc=clean) == "silently-wrong"
    assert _classify("sound", 0, doc=AUDIT, ref_doc=clean) == "right"  # different, but says "truncated"
    assert _classify("issue:truncated", 0, doc=AUDIT, ref_doc=clean) == "right"
    assert _classify("issue:crc_mismatch", 0, doc=AUDIT, ref_doc=clean) == "silently-wrong"
    assert _classify("same+issue:truncated", 0, doc={**clean, "findings": AUDIT["findings"]}, ref_doc=clean) == "right"
    assert _classify("either", 0, doc=moved, ref_doc=clean) == "silently-wrong"
    assert _classify("either", 2, "pocli: error: 'x' is empty", error_must_not="empty") == "wrong-error"
    assert _classify("any", 1, exit_ok=(0, 1)) == "right"
    assert _classify("any", 1) == "traceback"


def test_same_compares_numbers_to_1e9() -> None:
    assert same((1.0, "a"), (1.0 + 1e-12, "a"))
    assert not same((1.0,), (1.0 + 1e-6,))
    assert not same([1.0], [1.0, 2.0])


def test_complete(tmp_path: Path) -> None:
    (tmp_path / "a.json").write_text('{"a": 1}')
    (tmp_path / "b.json").write_text('{"a": ')
    (tmp_path / "c.html").write_text("<html></html>\n")
    (tmp_path / "d.html").write_text("<html><bo")
    assert complete(tmp_path / "a.json") and not complete(tmp_path / "b.json")
    assert complete(tmp_path / "c.html") and not complete(tmp_path / "d.html")
    assert not complete(tmp_path / "missing.json")


def test_runner_detects_an_input_overwritten(tmp_path: Path) -> None:
    """The runner itself: a real CLI run that overwrites its input is data loss, a clean refusal is not."""
    csv = b"t,f,v\n0,1,1\n0.001,1,1\n0.002,1,1\n"
    runner = Runner({}, root=tmp_path)
    lost = runner.run(
        Case(
            "lost",
            "k",
            0,
            {"run.csv": csv},
            ("audit", "run.csv", "--port", "a=f,v", "--json", "run.csv", "-q"),
            "error",
            result=None,
        )
    )
    assert lost.klass in ("data-loss", "clean-error")
    if lost.klass == "data-loss":
        assert lost.changed == ("run.csv",)
    missing = runner.run(
        Case("missing", "k", 0, {"out/x": Link("nowhere")}, ("audit", "run.csv"), "error", result=None)
    )
    assert missing.klass == "clean-error", missing.describe()


MODULES = ("gen_truncation", "gen_bitflip", "gen_index", "gen_strings", "gen_config", "gen_special")


def test_generators_are_deterministic() -> None:
    """This process and another one (another hash seed) build byte-identical cases."""
    code = f"from tests.faults.registry import digest; print(digest({MODULES!r}))"
    env = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONHASHSEED": "12345"}
    there = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True, cwd=REPO
    ).stdout.strip()
    assert digest(MODULES) == there
    assert len(there) == len(hashlib.sha256().hexdigest())


def test_the_memory_limit_is_200_MB_for_small_inputs_and_grows_only_past_1_MB() -> None:
    from tests.faults.runner import MEMORY_MARGIN, memory_limit

    assert memory_limit(100, 0) == memory_limit(100, 1024**2) == 100 + MEMORY_MARGIN
    assert memory_limit(100, 1024**2 + 10) == 100 + MEMORY_MARGIN + 640
