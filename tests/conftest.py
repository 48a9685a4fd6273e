"""Shared fixtures: real CSV files and network files written into tmp_path."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

WriteRun = Callable[..., Path]


@pytest.fixture
def write_run(tmp_path: Path) -> WriteRun:
    """Write ``columns`` as ``NAME.csv`` (and ``network`` as its sidecar) in tmp_path."""

    def write(columns: dict[str, np.ndarray], network: str | None = None, name: str = "run") -> Path:
        path = tmp_path / f"{name}.csv"
        pd.DataFrame(columns).to_csv(path, index=False, float_format="%.17g")
        if network is not None:
            (tmp_path / f"{name}.pocli.toml").write_text(network, encoding="utf-8")
        return path

    return write


def one_port(
    name: str, force: str, velocity: str, direction: str = "into", kind: str = "other", extra: str = ""
) -> str:
    """TOML text of a one-port block."""
    return (
        f'[[block]]\nname = "{name}"\nkind = "{kind}"\n[[block.port]]\n'
        f'force = "{force}"\nvelocity = "{velocity}"\ndirection = "{direction}"\n{extra}\n'
    )
