"""The JSON schema version, in a module of its own so that an audit need not import pocli.results to write it."""

from __future__ import annotations

SCHEMA_VERSION = 1
"""The ``schema_version`` pocli writes (docs/schema.md: no field is renamed, removed or changed without a new one)."""
