"""pocli: which part of my system generated energy, when, how much, and what
passivity controller would have stopped it (Hannaford & Ryu, 2002).

>>> import pocli
>>> net = pocli.Network.from_toml("run.pocli.toml")                                       # doctest: +SKIP
>>> result = pocli.audit(net.read("run.csv"), net)                                       # doctest: +SKIP
>>> result.to_frame()                                                                    # doctest: +SKIP

The names below are loaded on first use, so that ``pocli --help`` does not pay
for numpy, pandas or the readers.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

_LAZY = {
    "AuditResult": "pocli.auditing",
    "audit": "pocli.auditing",
    "audit_file": "pocli.auditing",
    "NetworkFileError": "pocli.errors",
    "PocliError": "pocli.errors",
    "RecordingError": "pocli.errors",
    "UsageError": "pocli.errors",
    "ReadOptions": "pocli.io",
    "read": "pocli.io",
    "Network": "pocli.network",
    "Tolerances": "pocli.observer",
    "DataIssue": "pocli.recording",
    "Recording": "pocli.recording",
    "Signal": "pocli.recording",
}

__all__ = [
    "AuditResult",
    "DataIssue",
    "Network",
    "NetworkFileError",
    "PocliError",
    "ReadOptions",
    "Recording",
    "RecordingError",
    "Signal",
    "Tolerances",
    "UsageError",
    "__version__",
    "audit",
    "audit_file",
    "read",
]

if TYPE_CHECKING:
    from pocli.auditing import AuditResult, audit, audit_file
    from pocli.errors import NetworkFileError, PocliError, RecordingError, UsageError
    from pocli.io import ReadOptions, read
    from pocli.network import Network
    from pocli.observer import Tolerances
    from pocli.recording import DataIssue, Recording, Signal


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'pocli' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value
