"""Reading the TOML files pocli takes (network, budget, variants, scenario) with one-sentence errors."""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["read_toml"]


def read_toml(path: str | Path, what: str, error: Callable[[str], Exception]) -> dict[str, Any]:
    """The tables of ``path``; a missing, unreadable or malformed file raises ``error`` naming ``what`` and the path."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        raise error(f"{what} {str(p)!r} does not exist") from err
    except OSError as err:
        raise error(f"{what} {str(p)!r} cannot be read: {err.strerror}") from err
    except UnicodeDecodeError as err:
        raise error(f"{what} {str(p)!r} is not UTF-8 text: {err.reason}") from err
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise error(f"{what} {str(p)!r} is not valid TOML: {err}") from err
