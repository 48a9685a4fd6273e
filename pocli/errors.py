"""Exceptions raised by pocli.

Every message is one sentence that names the file (or the option) and says how to
fix it. A passivity violation is a result, never an exception.
"""

from __future__ import annotations


class PocliError(Exception):
    """Base class of every error pocli raises on bad input or usage."""


class RecordingError(PocliError, ValueError):
    """A recorded run cannot be read (missing file, bad cell, unknown format)."""


class NetworkFileError(PocliError, ValueError):
    """A network description is malformed or names something the run lacks."""


class UsageError(PocliError, ValueError):
    """An option or argument has a wrong form."""
