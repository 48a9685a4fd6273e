"""The ``pocli`` command: argument parsing, one library call per subcommand, output.

No numerics here. Library errors (:class:`~pocli.errors.PocliError`) become one
line on stderr and exit code 2, in :func:`main` only.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from pocli.errors import PocliError, UsageError

__all__ = ["EXIT_INPUT", "EXIT_OK", "build_parser", "main"]

EXIT_OK = 0
EXIT_INPUT = 2
EXIT_INTERNAL = 70

Handler = Callable[[argparse.Namespace], int]


class _Parser(argparse.ArgumentParser):
    """argparse with pocli's one-line errors (exit 2, like every bad input)."""

    def error(self, message: str) -> Any:
        self.print_usage(sys.stderr)
        self.exit(EXIT_INPUT, f"pocli: error: {message}\n")


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 0")
    return value


AUDIT_EPILOG = """\
examples:
  pocli audit sample_logs/excalibur-contact-nopc.csv
  pocli audit run.csv --network run.toml --json run.audit.json
  pocli audit run.csv --port ve=f_ve,v --port fc:out=f_fc,v
  pocli audit logs/            (every run in the directory, each with its sidecar)

The network comes from --network, else from --port specs (one single-port block
each, direction "into" unless NAME:out=...; axes joined by ';'), else from the
sidecar RUN.pocli.toml beside the run. Exit status: 0 when the audit ran
(whatever it found), 2 on bad input or usage.
"""


def _add_audit(sub: Any) -> None:
    p = sub.add_parser(
        "audit",
        help="passivity observers per port and block, Tellegen check, findings",
        description="Audit recorded runs: energy per port and block (PO, eq. 3-4), the Tellegen "
        "bookkeeping (eqs. 10-12), verdicts and findings that name the active blocks.",
        epilog=AUDIT_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("files", nargs="+", metavar="FILE", help="runs (CSV) or directories of runs")
    p.add_argument("--network", "-n", metavar="NET.toml", help="network description (docs/network.md)")
    p.add_argument(
        "--port",
        action="append",
        metavar="NAME=FORCE,VELOCITY",
        help="quick one-port block without a network file (repeatable)",
    )
    p.add_argument("--json", metavar="OUT.json", help="write the audit as JSON (docs/schema.md); '-' for stdout")
    p.add_argument("--time-column", metavar="COL", help="the CSV column holding time (default: inferred)")
    p.add_argument("--time-unit", choices=("s", "ms", "us", "ns"), help="unit of the time column")
    p.add_argument("--tol-abs", type=_positive, metavar="J", help="absolute energy tolerance (default 1e-6 J)")
    p.add_argument(
        "--tol-rel", type=_positive, metavar="FRAC", help="tolerance as a fraction of a block's flow (default 1e-3)"
    )
    p.add_argument("--quiet", "-q", action="store_true", help="print nothing but errors")
    p.set_defaults(handler=_cmd_audit)


def _expand(files: Sequence[str]) -> list[Path]:
    from pocli.io import is_recording

    out: list[Path] = []
    for name in files:
        path = Path(name)
        if path.is_dir() and not (path / "metadata.yaml").is_file():
            found = sorted(
                c for c in path.iterdir() if (c.is_file() or (c / "metadata.yaml").is_file()) and is_recording(c)
            )
            if not found:
                raise UsageError(f"the directory {name!r} holds no run pocli can read")
            out.extend(found)
        else:
            out.append(path)
    return out


def _cmd_audit(args: argparse.Namespace) -> int:
    from pocli.audit import audit_file
    from pocli.report.terminal import audit_summary

    paths = _expand(args.files)
    status = EXIT_OK
    docs: list[dict[str, Any]] = []
    for path in paths:
        try:
            result = audit_file(
                path,
                args.network,
                args.port,
                time_column=args.time_column,
                time_unit=args.time_unit,
                tol_abs_J=args.tol_abs,
                tol_rel=args.tol_rel,
            )
        except PocliError as err:
            if len(paths) == 1:
                raise
            _error(str(err))
            status = EXIT_INPUT
            continue
        docs.append(result.to_dict())
        if not args.quiet and args.json != "-":
            if len(paths) > 1:
                print()
            print(audit_summary(result))
    if args.json:
        from pocli.audit import SCHEMA_VERSION

        doc: dict[str, Any] = docs[0] if len(paths) == 1 else {"schema_version": SCHEMA_VERSION, "runs": docs}
        text = json.dumps(doc, indent=2, allow_nan=False)
        if args.json == "-":
            print(text)
        else:
            try:
                Path(args.json).write_text(text + "\n", encoding="utf-8")
            except OSError as err:
                raise UsageError(f"--json {args.json!r} cannot be written: {err.strerror}") from err
    return status


def build_parser() -> argparse.ArgumentParser:
    from pocli import __version__

    parser = _Parser(
        prog="pocli",
        description="Which part of my system generated energy, when, how much, and what passivity "
        "controller would have stopped it? (Hannaford & Ryu, 2002)",
        epilog="example: pocli audit sample_logs/excalibur-contact-nopc.csv\n"
        "Run 'pocli COMMAND --help' for a command's options and examples.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"pocli {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    _add_audit(sub)
    return parser


def _error(message: str) -> None:
    print(f"pocli: error: {message}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``pocli`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Handler | None = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return EXIT_INPUT
    try:
        return handler(args)
    except PocliError as err:
        _error(str(err))
        return EXIT_INPUT
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return EXIT_OK
    except Exception as err:  # never a traceback for a user; POCLI_DEBUG=1 shows it
        if os.environ.get("POCLI_DEBUG"):
            raise
        _error(f"internal error ({type(err).__name__}: {err}); rerun with POCLI_DEBUG=1 and report it")
        return EXIT_INTERNAL
