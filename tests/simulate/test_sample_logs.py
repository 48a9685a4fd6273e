"""The shipped sample logs: regenerating gives the same bytes; every log is small and audits."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import pocli
from pocli.simulate import SCENARIOS

ROOT = Path(__file__).resolve().parents[2]
SAMPLES = ROOT / "sample_logs"
SCRIPT = SAMPLES / "regenerate"
FILES = [f"{n}-{tag}{ext}" for n in SCENARIOS for tag in ("nopc", "pc") for ext in (".csv", ".pocli.toml")]


@pytest.fixture(scope="module")
def regenerated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("regenerated")
    subprocess.run([sys.executable, str(SCRIPT), str(out)], check=True, capture_output=True)
    return out


def test_regenerate_is_an_executable_script() -> None:
    assert SCRIPT.is_file()
    assert SCRIPT.stat().st_mode & 0o111
    assert SCRIPT.read_text().startswith("#!/usr/bin/env python3")


@pytest.mark.parametrize("name", FILES)
def test_regenerating_gives_the_shipped_file_bit_for_bit(regenerated: Path, name: str) -> None:
    shipped = SAMPLES / name
    assert shipped.is_file(), f"{name} is not shipped; run python sample_logs/regenerate"
    assert (regenerated / name).read_bytes() == shipped.read_bytes()


@pytest.mark.parametrize("name", [f for f in FILES if f.endswith(".csv")])
def test_sample_logs_are_small_and_audit_with_no_other_argument(name: str) -> None:
    path = SAMPLES / name
    assert path.stat().st_size < 2_000_000
    result = pocli.audit_file(path)
    assert result.samples > 1000


def test_excalibur_contact_sample_names_the_friction_compensator() -> None:
    result = pocli.audit_file(SAMPLES / "excalibur-contact-nopc.csv")
    assert any(f.code == "friction_compensation_signature" and f.block == "fc" for f in result.findings)
