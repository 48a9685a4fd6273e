"""pocli._crc.crc32: ISA-L's CRC-32 for large inputs gives zlib's value for every input, and zlib's is the fallback."""

from __future__ import annotations

import mmap
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pocli import _crc


@pytest.fixture(autouse=True)
def loaded(monkeypatch: pytest.MonkeyPatch) -> None:
    """ISA-L's CRC loaded, as for a large file (and unloaded after)."""
    monkeypatch.setattr(_crc, "_loaded", [])
    _crc.load(_crc.LOAD_BYTES)


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=5000), value=st.integers(0, 2**32 - 1), cut=st.integers(0, 64))
def test_the_fast_crc_is_zlibs_for_any_bytes_and_start_value(data: bytes, value: int, cut: int) -> None:
    (fast,) = _crc._loaded
    assert fast is not zlib.crc32  # ISA-L is installed with the test extras (a core dependency here)
    assert fast(data, value) == zlib.crc32(data, value)
    view = memoryview(data)[min(cut, len(data)) :]  # an unaligned view, as the reader passes
    assert fast(view, value) == zlib.crc32(view, value)


def test_large_inputs_and_the_threshold(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    raw = rng.integers(0, 256, size=3 * _crc.FAST_BYTES + 13, dtype=np.uint8).tobytes()
    for size in (_crc.FAST_BYTES - 1, _crc.FAST_BYTES, len(raw)):
        assert _crc.crc32(raw[:size]) == zlib.crc32(raw[:size])
    # Chained over pieces of a mapped file, as the data-section check reads it.
    path = tmp_path / "f.bin"
    path.write_bytes(raw)
    with path.open("rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm, memoryview(mm) as whole:
        crc = 0
        for a in range(0, len(raw), _crc.FAST_BYTES + 5):
            with whole[a : a + _crc.FAST_BYTES + 5] as piece:
                crc = _crc.crc32(piece, crc)
        assert crc == zlib.crc32(raw)
    one_bit = bytearray(raw)
    one_bit[len(raw) // 2] ^= 0x10
    assert _crc.crc32(bytes(one_bit)) != _crc.crc32(raw)


def test_without_isal_the_crc_is_zlibs(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "isal", None)
    monkeypatch.setitem(sys.modules, "isal.isal_zlib", None)
    monkeypatch.setattr(_crc, "_loaded", [])
    _crc.load(10 * _crc.LOAD_BYTES)
    assert _crc._loaded == [zlib.crc32]
    raw = bytes(range(256)) * (_crc.FAST_BYTES // 256 + 1)
    assert _crc.crc32(raw, 99) == zlib.crc32(raw, 99)


def test_a_small_file_keeps_zlibs_crc(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(_crc, "_loaded", [])
    _crc.load(_crc.LOAD_BYTES - 1)
    assert _crc._loaded == []
