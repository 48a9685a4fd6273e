"""pocli: which part of my system generated energy, when, how much, and what
passivity controller would have stopped it (Hannaford & Ryu, 2002).

>>> import pocli
>>> result = pocli.audit(pocli.read("run.csv"), pocli.Network.from_toml("run.pocli.toml"))  # doctest: +SKIP
>>> result.to_frame()                                                                    # doctest: +SKIP
"""

from __future__ import annotations

from pocli.audit import AuditResult, audit, audit_file
from pocli.errors import NetworkFileError, PocliError, RecordingError, UsageError
from pocli.io import ReadOptions, read
from pocli.network import Network
from pocli.observer import Tolerances
from pocli.recording import DataIssue, Recording, Signal

__version__ = "0.1.0"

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
