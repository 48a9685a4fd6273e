"""Bounded decompression: a chunk never yields more than it claims, nor a claim over the limit."""

from __future__ import annotations

import bz2
import tracemalloc

import lz4.frame
import numpy as np
import pytest
import zstandard

from pocli.io.compression import ChunkError, decompress

DATA = np.random.default_rng(7).integers(0, 4, 300_000, dtype=np.uint8).tobytes()
N = len(DATA)
CODECS = {
    "zstd": zstandard.ZstdCompressor().compress,
    "lz4": lz4.frame.compress,
    "bz2": bz2.compress,
    "none": bytes,
}


@pytest.mark.parametrize("codec", sorted(CODECS))
def test_a_true_claim_gives_the_data_back(codec: str) -> None:
    assert decompress(codec, CODECS[codec](DATA), N) == DATA


@pytest.mark.parametrize("codec", sorted(CODECS))
@pytest.mark.parametrize("claim", [N - 1, N + 1])
def test_a_false_claim_is_a_chunk_error(codec: str, claim: int) -> None:
    with pytest.raises(ChunkError, match="claims"):
        decompress(codec, CODECS[codec](DATA), claim, where="run.mcap")


@pytest.mark.parametrize("codec", sorted(CODECS))
def test_a_claim_over_the_limit_is_refused_before_decompressing(codec: str) -> None:
    with pytest.raises(ChunkError, match=r"over the limit of 1000 bytes; raise --max-chunk-bytes"):
        decompress(codec, CODECS[codec](DATA), N, limit=1000, where="run.mcap")


@pytest.mark.parametrize("codec", ["zstd", "lz4", "bz2"])
def test_a_bomb_is_stopped_at_its_claim_without_allocating_its_output(codec: str) -> None:
    bomb = CODECS[codec](b"\0" * 200_000_000)  # 200 MB of zeros in a few kB
    assert len(bomb) < 1_000_000
    tracemalloc.start()
    with pytest.raises(ChunkError, match="more than the 1000 bytes it claims"):
        decompress(codec, bomb, 1000)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 20_000_000


def test_a_zstd_frame_without_a_size_is_bounded_too() -> None:
    frame = zstandard.ZstdCompressor(write_content_size=False).compress(b"\0" * 50_000_000)
    with pytest.raises(ChunkError, match="more than the 10 bytes"):
        decompress("zstd", frame, 10)


@pytest.mark.parametrize("codec", ["zstd", "lz4", "bz2", "none"])
def test_a_cut_off_chunk_gives_a_prefix_when_partial_and_an_error_otherwise(codec: str) -> None:
    packed = CODECS[codec](DATA)
    cut = packed[: len(packed) // 2]
    got = decompress(codec, cut, N, partial=True)
    assert DATA.startswith(got)
    assert len(got) < N
    with pytest.raises(ChunkError):
        decompress(codec, cut, N)


def test_garbage_is_a_chunk_error_naming_the_file() -> None:
    with pytest.raises(ChunkError, match=r"'run.mcap' has a zstd chunk that does not decompress"):
        decompress("zstd", b"\x28\xb5\x2f\xfd" + b"\xff" * 64, 100, where="run.mcap")


def test_an_unknown_codec_is_named() -> None:
    with pytest.raises(Exception, match="'brotli'"):
        decompress("brotli", b"", 0, where="run.mcap")


@pytest.mark.parametrize("codec", ["zstd", "bz2"])
def test_an_honest_claim_at_a_bombs_ratio_is_refused_before_allocating(codec: str) -> None:
    """100 MB of zeros compress to kilobytes: no recorded chunk reaches that ratio, so it is refused."""
    bomb = CODECS[codec](b"\0" * 100_000_000)
    tracemalloc.start()
    with pytest.raises(ChunkError, match=r"a ratio over 1000:1"):
        decompress(codec, bomb, 100_000_000)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 5_000_000


def test_a_large_chunk_at_a_plausible_ratio_passes_the_claim_check() -> None:
    from pocli.io.compression import BOMB_BYTES, check_claim

    check_claim("zstd", BOMB_BYTES + 1, (BOMB_BYTES + 1) // 100, limit=1 << 30)
    check_claim("none", BOMB_BYTES * 4, 0, limit=1 << 30)
