"""Inputs that are not regular files, and decoding failures.

A FIFO, a device or a directory given as a log is refused (exit 2) rather than
blocking or reading forever. A log whose message definition lies about its
messages (a schema of another type) is refused or reported, never decoded into
wrong numbers.
"""

from __future__ import annotations

from . import base, records
from .cases import Fifo, Link
from .common import audit, inspect

KLASS = "special-input"


def _schema_lie() -> bytes:
    """The clean MCAP with the Wrench schema text replaced by a Twist's definition of the same length or not."""
    data = base.mcap_bytes("none")
    a = b"geometry_msgs/msg/WrenchStamped"
    b = b"geometry_msgs/msg/TwistStamped\x00"
    # only the schema record's name and text: the bytes that say what a message is
    return data.replace(b"Wrench wrench", b"Twist  twist ").replace(a, b[: len(a)])


def cases() -> list:  # type: ignore[type-arg]
    out = []
    for fmt in ("mcap", "bag", "csv"):
        log = base.LOG[fmt]
        side = {k: v for k, v in base.clean(fmt).items() if k != log}
        out.append(
            audit(
                f"special-fifo-{fmt}",
                KLASS,
                9000,
                {**side, log: Fifo()},
                "error",
                fmt,
                fast=fmt == "mcap",
                timeout_s=15,
            )
        )
        out.append(
            audit(
                f"special-dev-zero-{fmt}",
                KLASS,
                9000,
                {**side, log: Link("/dev/zero")},
                "error",
                fmt,
                fast=fmt == "csv",
                timeout_s=15,
            )
        )
        out.append(
            audit(f"special-dev-null-{fmt}", KLASS, 9000, {**side, log: Link("/dev/null")}, "error", fmt, timeout_s=15)
        )
    out.append(inspect("special-fifo-inspect", KLASS, 9000, {"run.mcap": Fifo()}, "error", "mcap", timeout_s=15))
    out.append(
        audit(
            "special-dangling-link",
            KLASS,
            9000,
            {**base.clean("mcap"), "run.mcap": Link("nowhere.mcap")},
            "error",
            "mcap",
        )
    )
    lie = _schema_lie()
    out.append(audit("decode-schema-lie", KLASS, 9100, {**base.clean("mcap"), "run.mcap": lie}, "sound", "mcap"))
    out.append(
        inspect("decode-schema-lie-inspect", KLASS, 9100, {**base.clean("mcap"), "run.mcap": lie}, "sound", "mcap")
    )
    # an MCAP whose only chunk holds a message for a channel that was never declared
    data = bytearray(base.mcap_bytes("none"))
    recs = records.mcap_records(bytes(data))
    ch = next(r for r in recs if r.op == records.CHUNK)
    c = records.chunk(bytes(data), ch)
    inner = records.mcap_records(bytes(data), c.records_at, c.records_at + c.records_len)
    msg = next(r for r in inner if r.op == records.MESSAGE)
    data[msg.body : msg.body + 2] = (999).to_bytes(2, "little")
    out.append(
        audit(
            "decode-unknown-channel",
            KLASS,
            9100,
            {**base.clean("mcap"), "run.mcap": bytes(data)},
            "issue-or-error:unknown_channel|crc_mismatch",
            "mcap",
            fast=True,
        )
    )
    return out
