"""Bounded decompression of container chunks (MCAP and ROS 1 bags).

A chunk states the size of its records once decompressed. That claim is what
pocli allocates for, so it is checked twice: it may not exceed a limit
(``DEFAULT_MAX_CHUNK_BYTES``, ``ReadOptions.max_chunk_bytes``), and the real
output may not exceed the claim (a zstd frame header can promise any size; an
lz4 or bz2 stream has no size of its own). A chunk that breaks either rule, or
does not decompress, raises :class:`ChunkError`, which the reader turns into a
reported, skipped chunk or a one-line error.
"""

from __future__ import annotations

import contextlib
import importlib
import threading
from typing import Any

from pocli.errors import RecordingError

__all__ = [
    "BOMB_BYTES",
    "BOMB_RATIO",
    "CODECS",
    "DEFAULT_MAX_CHUNK_BYTES",
    "ChunkError",
    "ClaimError",
    "check_claim",
    "decompress",
]

DEFAULT_MAX_CHUNK_BYTES = 1 << 30
# Chunk compression names as the containers spell them -> pocli's codec name.
CODECS = {"": "none", "none": "none", "zstd": "zstd", "lz4": "lz4", "bz2": "bz2"}
_PACKAGES = {"zstd": "zstandard", "lz4": "lz4"}


# A chunk may claim more than BOMB_BYTES only at a compression ratio that recorded
# messages reach (lz4 cannot exceed about 255:1; zstd and bz2 of real messages stay far
# below 1000:1), so a file of 1 MB never makes pocli allocate more than about 200 MB.
BOMB_BYTES = 64 << 20
BOMB_RATIO = 1000


class ChunkError(RecordingError):
    """A chunk that claims too much, decompresses to other than its claim, or is corrupt."""


class ClaimError(ChunkError):
    """A chunk whose stated size is over the limit, or implausible for its compressed size."""


def check_claim(codec: str, claimed: int, compressed: int, *, limit: int, where: str = "") -> None:
    """Refuse a claimed decompressed size before anything is allocated for it.

    Raises
    ------
    ClaimError
        If ``claimed`` is negative or over ``limit``, or a compressed chunk claims
        more than ``BOMB_BYTES`` at a ratio over ``BOMB_RATIO``:1.
    """
    if claimed < 0 or claimed > limit:
        raise ClaimError(
            f"{where!r} has a chunk that claims {claimed} bytes once decompressed, over the limit of "
            f"{limit} bytes; raise --max-chunk-bytes if the file is genuine"
        )
    if codec not in ("", "none") and claimed > BOMB_BYTES and claimed > BOMB_RATIO * compressed:
        raise ClaimError(
            f"{where!r} has a {codec} chunk that claims {claimed} bytes from {compressed} compressed bytes, "
            f"a ratio over {BOMB_RATIO}:1 that recorded messages do not reach (a decompression bomb or a "
            "corrupt size); check the file's origin"
        )


def _module(name: str) -> Any:
    return importlib.import_module(name)


_local = threading.local()


def _zstd_decompressor(zstandard: Any) -> Any:
    """This thread's ``ZstdDecompressor`` (one a thread: it is not thread-safe; each call resets it).

    Making one costs about 40 us (its context), as much as a tenth of a 1 MiB chunk's decompression.
    """
    dctx = getattr(_local, "zstd", None)
    if dctx is None:
        dctx = _local.zstd = zstandard.ZstdDecompressor()
    return dctx


def decompress(
    compression: str,
    data: bytes | memoryview,
    claimed: int,
    *,
    limit: int = DEFAULT_MAX_CHUNK_BYTES,
    where: str = "",
    partial: bool = False,
) -> bytes:
    """The records of one chunk: ``data`` decompressed to at most ``claimed`` bytes.

    Parameters
    ----------
    compression
        ``""``/``"none"``, ``"zstd"``, ``"lz4"`` (frame format) or ``"bz2"``.
    claimed
        The uncompressed size the chunk header states.
    limit
        The largest claim accepted (default 1 GiB).
    partial
        The chunk is cut off (the file ends inside it): return what decompresses,
        still never more than ``claimed`` bytes, and no error for the missing end.

    Raises
    ------
    ChunkError
        If the claim exceeds ``limit``, the output would exceed the claim, a
        complete chunk gives fewer bytes than it claims, or the data is corrupt.
    RecordingError
        If the codec is unknown or its package is not installed.
    """
    codec = CODECS.get(compression)
    if codec is None:
        raise RecordingError(
            f"{where!r} uses the chunk compression {compression!r}, which pocli does not know; "
            "re-export the file with zstd, lz4, bz2 or no compression"
        )
    check_claim(codec, claimed, len(data), limit=limit, where=where)
    if codec == "none":
        out = bytes(data[: claimed + 1])
    else:
        try:
            out = _decompress(codec, data, claimed, partial)
        except ImportError as err:
            package = _PACKAGES.get(codec, codec)
            raise RecordingError(
                f"{where!r} has {codec}-compressed chunks, but the {package} package is not installed; "
                f"install it (pip install {package})"
            ) from err
        except _OverClaimError:
            raise ChunkError(
                f"{where!r} has a {codec} chunk that decompresses to more than the {claimed} bytes it claims; "
                "the file is corrupt or hostile"
            ) from None
        except Exception as err:  # each codec raises its own error type on corrupt data
            if partial:
                return b""
            raise ChunkError(f"{where!r} has a {codec} chunk that does not decompress ({err})") from err
    if len(out) > claimed:
        raise ChunkError(
            f"{where!r} has a {codec} chunk that decompresses to more than the {claimed} bytes it claims; "
            "the file is corrupt or hostile"
        )
    if len(out) < claimed and not partial:
        raise ChunkError(
            f"{where!r} has a {codec} chunk that decompresses to {len(out)} bytes but claims {claimed}; "
            "the file is corrupt"
        )
    return out


class _OverClaimError(Exception):
    """A zstd frame header states more than the chunk claims."""


def _decompress(codec: str, data: bytes | memoryview, claimed: int, partial: bool) -> bytes:
    """At most ``claimed + 1`` bytes of output, so a lie is seen without allocating it."""
    if codec == "zstd":
        zstandard = _module("zstandard")
        size = zstandard.frame_content_size(data)
        if size > claimed:
            raise _OverClaimError
        if size >= 0 and not partial:
            # The frame states its size and it is within the claim: one call, no copy.
            return bytes(_zstd_decompressor(zstandard).decompress(data, max_output_size=claimed))
        reader = zstandard.ZstdDecompressor().stream_reader(memoryview(data), read_across_frames=True)
        if not partial:
            return bytes(reader.read(claimed + 1))
        # A cut-off frame: keep every block that decompressed before the cut.
        pieces: list[bytes] = []
        got = 0
        with contextlib.suppress(zstandard.ZstdError):
            while got <= claimed:
                piece = reader.read(min(1 << 20, claimed + 1 - got))
                if not piece:
                    break
                pieces.append(piece)
                got += len(piece)
        return b"".join(pieces)
    if codec == "lz4":
        lz4_frame = _module("lz4.frame")
        dec = lz4_frame.LZ4FrameDecompressor()
        return bytes(dec.decompress(bytes(data), max_length=claimed + 1))
    bz2 = _module("bz2")
    dec = bz2.BZ2Decompressor()
    return bytes(dec.decompress(bytes(data), max_length=claimed + 1))
