"""Fixtures shared by the reader tests."""

from __future__ import annotations

import pytest


@pytest.fixture(params=["worker threads", "calling thread"])
def mcap_read_threads(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    """A test twice: MCAP chunks decompressed and checked on worker threads (as a large file is), and on the
    calling thread (as a file under pocli.io.mcap._THREADED_BYTES is). Modules opt in with
    ``pytestmark = pytest.mark.usefixtures("mcap_read_threads")``."""
    from pocli.io import mcap

    monkeypatch.setattr(mcap, "_THREADED_BYTES", 0 if request.param == "worker threads" else 1 << 62)
