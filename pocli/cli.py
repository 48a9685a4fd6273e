"""The ``pocli`` command: argument parsing, one library call per subcommand, output.

No numerics here. Library errors (:class:`~pocli.errors.PocliError`) become one
line on stderr and exit code 2, in :func:`main` only.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar, cast

from pocli.errors import PocliError, UsageError
from pocli.outputs import (
    Input,
    StdoutError,
    atomic_write,
    guarded_stdout,
    refuse_overwriting,
    run_inputs,
    silence_stream,
)

__all__ = ["EXIT_INPUT", "EXIT_OK", "build_parser", "main"]

EXIT_OK = 0
EXIT_INPUT = 2
EXIT_INTERNAL = 70

Handler = Callable[[argparse.Namespace], int]
_Main = TypeVar("_Main", bound=Callable[..., int])


class _Parser(argparse.ArgumentParser):
    """argparse with pocli's one-line errors (exit 2, like every bad input)."""

    def error(self, message: str) -> Any:
        self.print_usage(sys.stderr)
        self.exit(EXIT_INPUT, f"pocli: error: {message}\n")


def _whole(text: str, minimum: int = 1, note: str = "") -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= {minimum}{note}")
    return value


def _at_least_one(text: str) -> int:
    return _whole(text)


def _jobs(text: str) -> int:
    return _whole(text, 0, " (0 = every core)")


def _positive(text: str) -> float:
    from pocli._values import finite_number

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    return finite_number(value, repr(text), argparse.ArgumentTypeError, minimum=0)


AUDIT_EPILOG = """\
examples:
  pocli audit sample_logs/excalibur-contact-nopc.csv
  pocli audit sample_logs/wall-sine-nopc.csv --network sample_logs/wall-sine-nopc.pocli.toml --json wall.audit.json
  pocli audit sample_logs/wall-sine-nopc.csv --port ve:out=f_ve_N,v_m_s --port pc:out=f_pc_N,v_m_s
  pocli audit sample_logs/excalibur-contact-nopc.mcap --emit-mcap contact.energy.mcap   (energies as ROS 2 CDR channels)
  pocli audit sample_logs/            (every run in the directory, each with its sidecar)
  pocli audit sample_logs/teleop-delay-nopc.pocli.toml   (a network file naming two logs: delayed teleoperation)
  pocli audit sample_logs/ --jobs 2 --table runs.parquet      (2 worker processes; runs.findings.parquet beside it)
  pocli audit sample_logs/ --scheduler local --jobs 2 --table runs.csv --ports     (on a Dask LocalCluster)
  pocli audit sample_logs/excalibur-contact-pc.csv sample_logs/excalibur-contact-nopc.csv --html fleet.html

The network comes from --network, else from --port specs (one single-port block
each, direction "into" unless NAME:out=...; axes joined by ';'), else from the
sidecar RUN.pocli.toml beside the run. --html with several runs writes a fleet
report, each run's own report beside it in REPORT.runs/. --jobs, --scheduler and --table audit a
fleet of runs (also fsspec URLs such as file:///data/runs/) with the figures of
the sequential run, bit for bit; a run that fails is reported and is a row with
its error. Exit status: 0 when the audit ran (whatever it found), 2 on bad input
or usage (also when one run of several failed).
"""


def _add_verify(p: Any) -> None:
    """--strict and --max-chunk-bytes: container checks for every file the command reads."""
    p.add_argument(
        "--strict",
        action="store_true",
        help="a log that fails a container check (chunk CRC, index against records) is an error, not a reported gap",
    )
    p.add_argument(
        "--max-chunk-bytes",
        type=_at_least_one,
        metavar="N",
        help="largest decompressed chunk a log may claim (default 1073741824 = 1 GiB)",
    )


# pocli.report.emit_mcap.ENCODINGS, spelled out so that building the parser imports no numpy (a test compares).
EMIT_MCAP_ENCODINGS = ("cdr", "json")


def _add_emit_encoding(p: Any) -> None:
    p.add_argument(
        "--emit-mcap-encoding",
        choices=EMIT_MCAP_ENCODINGS,
        default=EMIT_MCAP_ENCODINGS[0],
        help="with --emit-mcap, the per-sample channels as ROS 2 CDR messages (default) or JSON",
    )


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
    p.add_argument(
        "--joint-ports",
        action="append",
        metavar="TOPIC[:out]",
        help="one robot block per JointState topic: the joints are the axes of one port (effort, velocity), "
        "the verdict on their sum; direction into the driven side",
    )
    p.add_argument(
        "--urdf",
        metavar="FILE",
        help="with --joint-ports: the arm's URDF model; its kinetic + potential energy is the block's storage",
    )
    p.add_argument("--json", metavar="OUT.json", help="write the audit as JSON (docs/schema.md); '-' for stdout")
    p.add_argument("--time-source", choices=("header", "log"), help="message logs: header.stamp or log time")
    p.add_argument("--time-column", metavar="COL", help="the CSV column holding time (default: inferred)")
    p.add_argument("--time-unit", choices=("s", "ms", "us", "ns"), help="unit of the time column")
    p.add_argument(
        "--rate-hz", type=_positive, metavar="HZ", help="a file without a time column: its sampling rate (assumed)"
    )
    p.add_argument("--tol-abs", type=_positive, metavar="J", help="absolute energy tolerance (default 1e-6 J)")
    p.add_argument(
        "--tol-rel", type=_positive, metavar="FRAC", help="tolerance as a fraction of a block's flow (default 1e-3)"
    )
    p.add_argument(
        "--html",
        metavar="REPORT.html",
        help="write a self-contained HTML report; with several runs a fleet report, each run's own beside it "
        "in REPORT.runs/",
    )
    p.add_argument("--emit-mcap", metavar="OUT.mcap", help="write energies and findings as MCAP channels (one FILE)")
    _add_emit_encoding(p)
    p.add_argument(
        "--emit-mcap-every",
        type=_at_least_one,
        default=1,
        metavar="N",
        help="with --emit-mcap, write every Nth sample (default 1), for a file N times smaller",
    )
    _add_fleet(p)
    p.add_argument(
        "--table",
        metavar="OUT.parquet",
        help="write one row per run x block (.parquet or .csv), and the findings beside it as OUT.findings.parquet",
    )
    p.add_argument("--ports", action="store_true", help="with --table, add one row per port of each block")
    p.add_argument("--quiet", "-q", action="store_true", help="print nothing but errors (and no progress bar)")
    _add_verify(p)
    p.set_defaults(handler=_cmd_audit)


def _add_fleet(p: Any) -> None:
    """--jobs and --scheduler: where the runs of a fleet are audited (pocli.fleet.map_runs)."""
    p.add_argument(
        "--jobs",
        "-j",
        type=_jobs,
        metavar="N",
        help="audit the runs in N worker processes (default 1; 0 = every core); with --scheduler local, its workers",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS|local",
        help="audit the runs on Dask: 'local' starts a LocalCluster, tcp://HOST:PORT uses a running scheduler "
        "(needs pocli[fleet])",
    )


def _expand(files: Sequence[str]) -> list[Path]:
    """The runs of FILE... arguments (a directory stands for its runs): pocli.fleet.expand_inputs, as paths."""
    from pocli.fleet import expand_inputs

    return [Path(name) for name in expand_inputs(files)]


def _option_files(**options: str | None) -> list[Input]:
    """``(path, what)`` of the input files given by options: ``network="x.toml"`` is "the --network file"."""
    return [(Path(v), f"the --{k.replace('_', '-')} file") for k, v in options.items() if v]


def _runs_inputs(paths: Sequence[Path], *, sidecars: bool = True) -> list[Input]:
    out = [item for path in paths for item in run_inputs(path, sidecars=sidecars)]
    for path in paths:  # a network file that names its logs: they are inputs too
        if path.suffix == ".toml":
            from pocli.multilog import logs_of

            out.extend((log, "a log of the run") for log in logs_of(path) or [])
    return out


def _run_inputs_of(args: argparse.Namespace) -> dict[str, Any]:
    """The audit's input options (network, ports, time column ...): the same keywords for audit and gate."""
    return {
        "network": args.network,
        "ports": args.port,
        "joint_ports": args.joint_ports,
        "urdf": args.urdf,
        "time_source": args.time_source,
        "time_column": args.time_column,
        "time_unit": args.time_unit,
    }


def _cmd_audit(args: argparse.Namespace) -> int:
    from pocli.auditing import audit_file
    from pocli.fleet import expand_inputs, findings_path, local_path, progress_wanted, slow_step
    from pocli.report.terminal import audit_summary

    sources = expand_inputs(args.files)
    outputs = {"--json": args.json, "--html": args.html, "--emit-mcap": args.emit_mcap, "--table": args.table}
    if args.table:
        outputs["the findings table of --table"] = str(findings_path(args.table))
    fleet_html = bool(args.html) and len(sources) > 1
    if fleet_html:
        from pocli.report.fleet import report_paths

        outputs |= {f"the report of {src!r}": str(p) for src, p in report_paths(args.html, sources).items()}
    local = [Path(p) for p in map(local_path, sources) if p is not None]
    refuse_overwriting(outputs, _runs_inputs(local) + _option_files(network=args.network, urdf=args.urdf))
    if fleet_html or args.table or args.jobs not in (None, 1) or args.scheduler or len(local) < len(sources):
        return _audit_fleet(args, sources)
    paths = [Path(p) for p in sources]
    for option, value in (("--html", args.html), ("--emit-mcap", args.emit_mcap)):
        if value and len(paths) > 1:
            raise UsageError(f"{option} writes one run's output; give one FILE (got {len(paths)} runs)")
    status = EXIT_OK
    docs: list[dict[str, Any]] = []
    warned: set[str] = set()
    show = progress_wanted(args.quiet)
    for path in paths:
        try:
            with slow_step(f"reading {path.name}", enabled=show):  # a long read (> 2 s) shows its elapsed time
                result = audit_file(
                    path, **_run_inputs_of(args), rate_hz=args.rate_hz, tol_abs_J=args.tol_abs, tol_rel=args.tol_rel
                )
        except PocliError as err:
            if len(paths) == 1:
                raise
            _error(str(err))
            status = EXIT_INPUT
            # Recorded, not dropped: a reader of the JSON sees which runs were not audited and why.
            docs.append({"source": str(path), "error": str(err)})
            continue
        docs.append(result.to_dict())
        _warn_unchecked(result.network, args.quiet, warned)
        if args.html:
            from pocli.report.html import write_audit_html

            write_audit_html(result, args.html)
        if args.emit_mcap:
            from pocli.report.emit_mcap import emit_mcap

            emit_mcap(result, args.emit_mcap, every=args.emit_mcap_every, encoding=args.emit_mcap_encoding)
        if not args.quiet and args.json != "-":
            if len(paths) > 1:
                print()
            print(audit_summary(result))
    if args.json:
        from pocli.auditing import SCHEMA_VERSION

        doc: dict[str, Any] = docs[0] if len(paths) == 1 else {"schema_version": SCHEMA_VERSION, "runs": docs}
        import json

        _write_text(args.json, json.dumps(doc, indent=2, allow_nan=False), "--json")
    return status


def _audit_fleet(args: argparse.Namespace, sources: list[str]) -> int:
    """``pocli audit`` with --jobs, --scheduler, --table or URLs: pocli.fleet.audit_runs, then the outputs."""
    from pocli.fleet import (
        audit_runs,
        findings_path,
        findings_table,
        fleet_summary,
        progress_bar,
        progress_wanted,
        results_table,
        write_table,
    )

    # several runs with --html: the fleet report; one run's own report needs that run audited alone
    one_run = [("--html", args.html)] if len(sources) == 1 else []
    for option, value in [*one_run, ("--emit-mcap", args.emit_mcap)]:
        if value:
            raise UsageError(
                f"{option} writes one run's output; audit that run alone, without --jobs, --scheduler, --table or a URL"
            )
    if args.ports and not args.table:
        raise UsageError("--ports adds port rows to the --table; give --table OUT.parquet with it")
    options = {**_run_inputs_of(args), "rate_hz": args.rate_hz, "tol_abs_J": args.tol_abs, "tol_rel": args.tol_rel}
    with progress_bar(len(sources), enabled=progress_wanted(args.quiet)) as bar:
        outcomes = audit_runs(sources, **options, jobs=args.jobs, scheduler=args.scheduler, progress=bar)
    failed = [o for o in outcomes if not o.ok]
    for outcome in failed:
        _error(str(outcome.error))
    _warn_unchecked_docs([o.doc for o in outcomes if o.doc is not None], args.quiet)
    if args.html:  # the fleet report, with each run's own report beside it (pocli.report.fleet)
        from pocli.report.fleet import write_fleet_report

        with progress_bar(sum(o.ok for o in outcomes), enabled=progress_wanted(args.quiet)) as bar:
            write_fleet_report(outcomes, args.html, options, jobs=args.jobs, scheduler=args.scheduler, progress=bar)
    if args.table:
        write_table(results_table(outcomes, ports=args.ports), args.table)
        write_table(findings_table(outcomes), findings_path(args.table), what="the findings table of --table")
    if args.json:
        from pocli.auditing import SCHEMA_VERSION

        docs = [o.to_document() for o in outcomes]
        one = len(outcomes) == 1 and outcomes[0].ok
        doc: dict[str, Any] = docs[0] if one else {"schema_version": SCHEMA_VERSION, "runs": docs}
        import json

        _write_text(args.json, json.dumps(doc, indent=2, allow_nan=False), "--json")
    if not args.quiet and args.json != "-":
        print(fleet_summary(outcomes))
    return EXIT_INPUT if failed else EXIT_OK


REPLAY_EPILOG = """\
examples:
  pocli replay sample_logs/wall-sine-nopc.csv --block ve --variant series --variant series:f_max=5
  pocli replay sample_logs/wall-sine-nopc.csv --block ve --variant parallel --json replay.json --series
  pocli replay sample_logs/excalibur-contact-nopc.csv --block ve,pc,fc,gc,interface \\
      --variant series:beta=35,f_max=20,name=limited
  pocli replay sample_logs/excalibur-delay-nopc.csv --block ve,pc,fc,gc,interface \\
      --variant series:beta=35 --variant series:beta=10 --closed-loop
  pocli replay sample_logs/teleop-delay-nopc.pocli.toml --block channel --tdpa   (the TDPA at both ends)

The PC sits at the one open port of the chosen block (or of the sub-network of
several blocks, --block a,b). A variant is CAUSALITY[:key=value,...] with
causality series, parallel or hybrid and keys beta, f_max, f_max_mode, alpha_max,
v_min, v_max, g_max, f_min, z_ref, axes, reset, f_free, t_free, window_s, name
(docs/controller.md). Replay is open-loop: the recorded motion does not respond to
the PC force. --closed-loop identifies the loop from the run (device, operator,
wall), checks it reproduces the run, and re-simulates each variant in it
(docs/controller.md, "Closed-loop counterfactual"). Exit status: 0 when the replay
ran, 2 on bad input or usage.
"""


def _add_replay(sub: Any) -> None:
    p = sub.add_parser(
        "replay",
        help="replay passivity-controller variants on a recorded run, side by side",
        description="Replay candidate passivity controllers (series/parallel/hybrid, thresholds, limits, "
        "resetting, windows) at the open port of a block and compare what each would have done.",
        epilog=REPLAY_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", metavar="FILE", help="the run")
    p.add_argument(
        "--block",
        "-b",
        action="append",
        required=True,
        metavar="NAME[,NAME]",
        help="the block (or blocks of a sub-network) whose open port gets the PC",
    )
    p.add_argument("--variant", action="append", default=[], metavar="SPEC", help="a PC variant (repeatable)")
    p.add_argument("--variants", metavar="V.toml", help="[[variant]] tables")
    p.add_argument("--network", "-n", metavar="NET.toml", help="network description (default: the sidecar)")
    p.add_argument("--port", action="append", metavar="NAME=FORCE,VELOCITY", help="quick one-port block")
    p.add_argument("--json", metavar="OUT.json", help="write the replay as JSON (docs/schema.md); '-' for stdout")
    p.add_argument("--series", action="store_true", help="include per-variant time series in the JSON")
    p.add_argument(
        "--tdpa",
        action="store_true",
        help="--block names a channel block: replay the TDPA, a series PC at its master end and a parallel PC at "
        "its slave end (docs/teleoperation.md)",
    )
    p.add_argument("--html", metavar="REPORT.html", help="write a self-contained HTML report of the replay")
    p.add_argument(
        "--emit-mcap", metavar="OUT.mcap", help="write energies and each variant's PC force as MCAP channels"
    )
    _add_emit_encoding(p)
    p.add_argument(
        "--closed-loop",
        action="store_true",
        help="also identify the loop from the run and re-simulate each variant in it (one-port, series PCs)",
    )
    p.add_argument("--quiet", "-q", action="store_true", help="print nothing but errors")
    _add_verify(p)
    p.set_defaults(handler=_cmd_replay)


def _replay_tdpa(args: argparse.Namespace, blocks: list[str], variants: list[Any]) -> int:
    from pocli.auditing import audit_file
    from pocli.teleop import replay_tdpa

    if variants or len(blocks) != 1 or args.html or args.emit_mcap or args.series or args.closed_loop:
        raise UsageError(
            "--tdpa replays the TDPA on one channel block: give --block CHANNEL and no --variant/--variants, "
            "--html, --emit-mcap, --series or --closed-loop (it writes --json and the terminal summary)"
        )
    result = replay_tdpa(audit_file(args.file, args.network, args.port), blocks[0])
    if args.json:
        _write_text(args.json, result.to_json(), "--json")
    if not args.quiet and args.json != "-":
        print(result.summary())
    return EXIT_OK


def _cmd_replay(args: argparse.Namespace) -> int:
    from pocli.controller import PCVariant
    from pocli.replay import TwoPortReplayResult, load_variants, replay_file
    from pocli.report.terminal import replay_summary

    refuse_overwriting(
        {"--json": args.json, "--html": args.html, "--emit-mcap": args.emit_mcap},
        _runs_inputs([Path(args.file)]) + _option_files(network=args.network, variants=args.variants),
    )
    variants = [PCVariant.from_spec(s) for s in args.variant]
    if args.variants:
        variants.extend(load_variants(args.variants))
    blocks = [b.strip() for item in args.block for b in item.split(",") if b.strip()]
    if args.tdpa:
        return _replay_tdpa(args, blocks, variants)
    result = replay_file(args.file, blocks, variants, args.network, args.port)
    _warn_unchecked(result.audit.network, args.quiet, set())
    if isinstance(result, TwoPortReplayResult):
        if args.closed_loop:
            raise UsageError(
                "--closed-loop takes a one-port replay (the PC in series at the wall's port); --block "
                f"{','.join(blocks)} has two open ports"
            )
        if args.html or args.emit_mcap:
            raise UsageError(
                "--html and --emit-mcap take a one-port replay; a two-port replay (--block with two open ports) "
                "writes --json and the terminal summary only"
            )
        if args.json:
            _write_text(args.json, result.to_json(series=args.series), "--json")
        if not args.quiet and args.json != "-":
            print(result.summary())
        return EXIT_OK
    if args.closed_loop:
        from pocli.counterfactual import closed_loop

        result.closed_loop = closed_loop(result)
        for w in result.closed_loop.warnings:
            print(f"pocli: warning: {w}", file=sys.stderr)
    if args.json:
        _write_text(args.json, result.to_json(series=args.series), "--json")
    if args.html:
        from pocli.report.html import write_replay_html

        write_replay_html(result, args.html)
    if args.emit_mcap:
        from pocli.report.emit_mcap import emit_mcap

        emit_mcap(
            result.audit,
            args.emit_mcap,
            pc_forces={v.name: v.pc_force() for v in result.variants},
            encoding=args.emit_mcap_encoding,
        )
    if not args.quiet and args.json != "-":
        print(replay_summary(result))
        if result.closed_loop is not None:
            print(result.closed_loop.summary())
    return EXIT_OK


TUNE_EPILOG = """\
examples:
  pocli tune sample_logs/wall-sine-nopc.csv --block ve --causality series --param f_max
  pocli tune sample_logs/wall-sine-nopc.csv sample_logs/haptic-delay-nopc.csv sample_logs/excalibur-delay-nopc.csv \\
      --block ve --causality series --param f_max --jobs 2 --json tune.json
  pocli tune sample_logs/haptic-delay-nopc.csv --block ve --causality series --param beta --base f_max=20
  pocli tune sample_logs/wall-sine-nopc.csv --block ve --causality parallel --param v_max \\
      --base f_min=30   (exits 1: no v_max fixes a 30 N deadband)

For each run, tune bisects on --param for the least PC authority under which
the replayed port stays passive (verdict after the PC passive or marginal, the
rule of the best variant of a replay): the smallest limit (f_max, alpha_max, v_max,
g_max), the smallest beta of a series PC, the largest beta of a parallel PC
(threshold -(1/beta) sum |f2|^2 dt). The bracket runs from no PC authority to
the unlimited PC's own peak (beta: doubling from 1), checked for monotonicity
on --probes evenly spaced values, then bisected to --rtol. The fleet needs the
largest answer; the run that gives it decides. --base holds the variant's other
settings (key=value,... as in pocli replay --variant). Tuning is open-loop: the
recorded motion does not respond to the PC force (docs/controller.md "Tuning").
Exit status: 0 an answer, 1 a run that no value makes passive or whose
passivity is not monotone in the parameter, 2 bad input or a run that failed.
"""


def _add_tune(sub: Any) -> None:
    p = sub.add_parser(
        "tune",
        help="the smallest PC limit (or least trusted beta) that keeps every run's port passive in replay",
        description="Tune one passivity-controller parameter over recorded runs by bisection in open-loop "
        "replay: per run, and the fleet's answer with the run that decides it.",
        epilog=TUNE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("files", nargs="+", metavar="FILE", help="runs or directories of runs")
    p.add_argument(
        "--block",
        "-b",
        action="append",
        required=True,
        metavar="NAME[,NAME]",
        help="the block (or blocks of a sub-network) whose open port gets the PC",
    )
    p.add_argument("--causality", required=True, choices=TUNE_CAUSALITIES, help="the PC's causality")
    p.add_argument("--param", required=True, choices=TUNE_PARAMS, help="the parameter to tune")
    p.add_argument("--base", default="", metavar="KEY=VALUE,...", help="the variant's other settings (default: none)")
    p.add_argument("--rtol", type=float, default=1e-3, metavar="FRAC", help="bisection tolerance (default 1e-3)")
    p.add_argument(
        "--probes", type=_at_least_one, default=8, metavar="N", help="values probed for monotonicity (default 8)"
    )
    p.add_argument("--network", "-n", metavar="NET.toml", help="network description (default: each run's sidecar)")
    p.add_argument("--port", action="append", metavar="NAME=FORCE,VELOCITY", help="quick one-port block")
    p.add_argument("--json", metavar="OUT.json", help="write the answers as JSON (docs/schema.md); '-' for stdout")
    _add_fleet(p)
    p.add_argument("--quiet", "-q", action="store_true", help="print nothing but errors (and no progress bar)")
    p.set_defaults(handler=_cmd_tune)


# pocli.tune.PARAMS and pocli.controller.CAUSALITIES, spelled out so that building the parser imports no numpy
# (a test compares).
TUNE_PARAMS = ("f_max", "alpha_max", "v_max", "g_max", "beta")
TUNE_CAUSALITIES = ("series", "parallel", "hybrid")


def _cmd_tune(args: argparse.Namespace) -> int:
    from pocli.fleet import expand_inputs, local_path, progress_bar, progress_wanted
    from pocli.tune import make_spec, tune

    sources = expand_inputs(args.files)
    paths = [local_path(s) for s in sources]
    remote = [s for s, p in zip(sources, paths, strict=True) if p is None]
    if remote:
        raise UsageError(f"tune reads local runs only; copy {remote[0]!r} to a local file first")
    local = [Path(p) for p in paths if p is not None]
    refuse_overwriting({"--json": args.json}, _runs_inputs(local) + _option_files(network=args.network))
    blocks = [b.strip() for item in args.block for b in item.split(",") if b.strip()]
    spec = make_spec(
        blocks, args.causality, args.param, args.base, rtol=args.rtol, probes=args.probes,
        network=args.network, ports=args.port,
    )  # fmt: skip
    with progress_bar(len(local), enabled=progress_wanted(args.quiet) and len(local) > 1) as bar:
        result = tune(local, spec, jobs=args.jobs, scheduler=args.scheduler, progress=bar)
    for run in result.runs:
        if run.error:
            _error(f"{run.source}: {run.error}")
    if args.json:
        _write_text(args.json, result.to_json(), "--json")
    if not args.quiet and args.json != "-":
        print(result.summary())
    return result.exit_code


def _data_on_stdout(**targets: str | None) -> bool:
    """Whether one of the output options is ``-``; two of them on stdout would interleave, so that is an error."""
    on = [f"--{name.replace('_', '-')}" for name, value in targets.items() if value == "-"]
    if len(on) > 1:
        raise UsageError(f"{' and '.join(on)} cannot both write to stdout ('-'); send one of them to a file")
    return bool(on)


def _note(text: str, data_on_stdout: bool) -> None:
    """A message for the user: on stdout, or on stderr when stdout carries data (JSON, Markdown, ...)."""
    print(text, file=sys.stderr if data_on_stdout else sys.stdout)


def _warn_unchecked(network: Any, quiet: bool, seen: set[str]) -> None:
    """Warn once per network file (on stderr) that its directions still carry ``# CHECK``."""
    _warn_once(network.source, network.unchecked_directions, quiet, seen)


def _warn_unchecked_docs(docs: Sequence[dict[str, Any]], quiet: bool) -> None:
    """:func:`_warn_unchecked` for audit documents (a fleet's runs)."""
    seen: set[str] = set()
    for doc in docs:
        ports = doc.get("network_origin", {}).get("unchecked_directions", [])
        _warn_once(str(doc.get("network_source", "")), ports, quiet, seen)


def _warn_once(source: str, ports: Sequence[str], quiet: bool, seen: set[str]) -> None:
    from pocli.auditing import unchecked_text

    text = unchecked_text(source, list(ports))
    if text and not quiet and source not in seen:
        seen.add(source)
        print(f"pocli: warning: {text}", file=sys.stderr, flush=True)


def _write_text(target: str, text: str, option: str) -> None:
    """``text`` and a newline to ``target`` atomically (pocli.outputs), or to stdout for ``-``."""
    if target == "-":
        print(text)
        return
    atomic_write(target, text + "\n", what=option)


SIMULATE_EPILOG = """\
examples:
  pocli simulate excalibur-contact --no-pc --out contact.csv     (then: pocli audit contact.csv)
  pocli simulate haptic-delay --plot haptic-delay.png
  pocli simulate excalibur-contact --pc series:beta=35,f_max=20 --duration 2 --out limited.csv
  pocli simulate wall-sine --duration 1 --out wall.csv --json -      (the summary as JSON on stdout, messages on stderr)
  pocli simulate teleop-delay --no-pc --out teleop.csv      (then: pocli audit teleop-master.csv)

Scenarios (docs/simulation.md): {scenarios}.
--out writes the log and its sidecar network file FILE-stem.pocli.toml, so that
`pocli audit FILE` needs no other argument. teleop-delay (delayed teleoperation
with or without the TDPA) writes two logs, one per machine: --out DIR/NAME.csv
writes DIR/NAME-master.csv and DIR/NAME-slave.csv (the slave's clock is 3.7 ms
ahead), each with its sidecar (NAME-master.pocli.toml, NAME-slave.pocli.toml:
that side's blocks), and DIR/NAME.pocli.toml, the two-log network with the
channel; its --json summary has the figures per side (master, slave, channel). Exit status: 0 when it ran, 2 on bad
input or usage.
"""


def _add_simulate(sub: Any) -> None:
    p = sub.add_parser(
        "simulate",
        help="closed-loop reproductions of the paper's experiments",
        description="Simulate one of the paper's experiments in closed loop (operator, device, controller, "
        "virtual environment, PC) and write the log, a figure, or both.",
        epilog=SIMULATE_EPILOG.format(
            scenarios="wall-sine, haptic-delay, excalibur-contact, excalibur-limit, excalibur-delay, teleop-delay"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("scenario", metavar="SCENARIO", help="a scenario name (or a scenario TOML file)")
    pc = p.add_mutually_exclusive_group()
    pc.add_argument("--pc", metavar="VARIANT", help="the PC variant, series only (default: the scenario's own)")
    pc.add_argument("--no-pc", action="store_true", help="run without a passivity controller")
    p.add_argument("--duration", type=_positive, metavar="S", help="simulated seconds (default: the scenario's)")
    p.add_argument("--seed", type=int, default=0, help="seed of the operator's tremor (default 0)")
    p.add_argument("--out", "-o", metavar="FILE", help="write the log here (with FILE-stem.pocli.toml beside it)")
    p.add_argument(
        "--format",
        choices=("csv", "mcap", "bag", "ros2"),
        default="csv",
        help="log format: csv, mcap (ROS 2 CDR), bag (ROS 1), ros2 (.db3 bag directory); default csv",
    )
    p.add_argument("--plot", metavar="OUT.png", help="draw the paper's four panels (position, force, energy, PC force)")
    p.add_argument("--json", metavar="OUT.json", help="write the run's summary figures as JSON; '-' for stdout")
    p.set_defaults(handler=_cmd_simulate)


def _cmd_simulate(args: argparse.Namespace) -> int:
    from pocli.simulate import SCENARIO_DEFAULT, log_sidecar_path, scenario_path, simulate
    from pocli.simulate.teleop import is_teleop_scenario

    if is_teleop_scenario(args.scenario):
        return _simulate_teleop(args)
    refuse_overwriting(
        {
            "--out": args.out,
            "the sidecar of --out": log_sidecar_path(args.out, args.format) if args.out else None,
            "--plot": args.plot,
            "--json": args.json,
        },
        [(scenario_path(args.scenario), "the scenario file")],
    )
    pc = None if args.no_pc else (args.pc or SCENARIO_DEFAULT)
    result = simulate(args.scenario, pc=pc, duration_s=args.duration, seed=args.seed)
    summary = result.summary()
    piped = _data_on_stdout(json=args.json)
    if args.out:
        path = result.to_log(args.out, args.format)
        _note(f"wrote {path} and {log_sidecar_path(path, args.format).name}", piped)
    return _simulate_figures(args, result, summary, piped)


def _simulate_figures(args: argparse.Namespace, result: Any, summary: dict[str, Any], piped: bool) -> int:
    """The end of ``pocli simulate``: --plot, --json, and the figures printed (``side.key`` for nested ones)."""
    if args.plot:
        _note(f"wrote {result.plot(args.plot)}", piped)
    if args.json:
        import json

        _write_text(args.json, json.dumps(summary, indent=2, allow_nan=False), "--json")
    if args.json != "-":
        for key, value in summary.items():
            for sub, val in value.items() if isinstance(value, dict) else [("", value)]:
                print(f"  {key}{'.' + sub if sub else ''}: {val}")
    return EXIT_OK


def _simulate_teleop(args: argparse.Namespace) -> int:
    """``pocli simulate teleop-delay``: two logs, their sidecars and the two-log network."""
    from pocli.simulate.teleop import load_teleop_scenario, simulate_teleop, teleop_paths

    if args.pc:
        raise UsageError(f"--pc: scenario {args.scenario!r} runs the TDPA's two PCs; drop --pc, or use --no-pc")
    if args.format != "csv":
        raise UsageError(f"--format {args.format}: scenario {args.scenario!r} writes CSV logs only; drop --format")
    paths = teleop_paths(args.out) if args.out else {}
    source = Path(load_teleop_scenario(args.scenario).source)
    refuse_overwriting(
        {**{f"--out ({key})": p for key, p in paths.items()}, "--plot": args.plot, "--json": args.json},
        [(source, "the scenario file")],
    )
    result = simulate_teleop(args.scenario, pc=not args.no_pc, duration_s=args.duration, seed=args.seed)
    summary = result.summary()
    piped = _data_on_stdout(json=args.json)
    if args.out:
        written = result.to_csv(args.out)
        _note("wrote " + ", ".join(str(p) for p in written.values()), piped)
    return _simulate_figures(args, result, summary, piped)


GATE_EPILOG = """\
examples:
  pocli gate sample_logs/excalibur-contact-pc.csv --budget sample_logs/budget.toml --junit gate.xml
  pocli audit sample_logs/excalibur-contact-pc.csv --json prev.json      (a baseline: last week's audit)
  pocli gate sample_logs/excalibur-contact-pc.csv --budget sample_logs/budget.toml \\
      --baseline prev.json --markdown summary.md
  pocli gate sample_logs/excalibur-contact-pc.csv --budget sample_logs/budget.toml --markdown -    (to stdout)
  pocli audit sample_logs/excalibur-contact-nopc.csv --json nopc.audit.json
  pocli replay sample_logs/excalibur-contact-nopc.csv --block ve --variant series --json nopc.replay.json
  pocli gate nopc.audit.json nopc.replay.json --budget sample_logs/budget.toml      (exits 1: fc generates 2.74 J)
  pocli gate sample_logs/excalibur-contact-nopc.csv --network sample_logs/excalibur-contact-nopc.pocli.toml \\
      --time-unit s --budget sample_logs/budget.toml      (exits 1)
  pocli gate sample_logs/excalibur-contact-pc.csv sample_logs/excalibur-contact-nopc.csv \\
      sample_logs/excalibur-delay-pc.csv --jobs 2 --budget sample_logs/fleet-budget.toml --json gate.json
  pocli audit sample_logs/excalibur-contact-nopc.csv sample_logs/excalibur-limit-nopc.csv --table fleet.csv -q
  pocli gate --table fleet.csv --budget sample_logs/fleet-budget.toml      (exits 1: fc over 1 J in 2 runs)

FILE... are runs (audited as pocli audit does: --network, else --port or
--joint-ports specs, else their sidecar networks), audit JSON from
`pocli audit --json`, or replay JSON from `pocli replay --json` (for
pc_force_peak_N); --table reads a results table of `pocli audit --table` instead
of auditing (with FILE... too, the runs of both). --jobs N audits in N processes,
--scheduler on Dask. The budget file is described in docs/gate.md (sample_logs/budget.toml
is its example; sample_logs/fleet-budget.toml aggregates over a fleet: the worst
run, a quantile "p95", or at most N runs over a limit). An output given as '-' goes to stdout (a CI step summary:
--markdown - >> "$GITHUB_STEP_SUMMARY") and the summary line then to stderr. Exit status: 0
every budget holds, 1 a budget is exceeded or a figure regressed against the
baseline, 2 bad input (a missing file, a budget naming a block no run has, a
JSON figure that is missing, null, not a number or not finite, an unknown
schema_version, a run that failed unless the budget's failed_runs_max allows
it): the gate fails closed.
"""


def _add_gate(sub: Any) -> None:
    p = sub.add_parser(
        "gate",
        help="fail a CI build when a block's energy budget is exceeded",
        description="Check audited runs against energy budgets per block (and against a baseline) for CI.",
        epilog=GATE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("files", nargs="*", metavar="FILE", help="runs, directories of runs, audit or replay JSON")
    p.add_argument("--budget", required=True, metavar="BUDGET.toml", help="the budget file (docs/gate.md)")
    p.add_argument(
        "--table",
        metavar="T.parquet",
        help="a results table written by pocli audit --table (.parquet or .csv): gate its runs without auditing",
    )
    _add_fleet(p)
    p.add_argument("--baseline", metavar="PREV.json", help="a previous audit JSON to compare against")
    p.add_argument("--network", "-n", metavar="NET.toml", help="network for runs without a sidecar")
    p.add_argument(
        "--port",
        action="append",
        metavar="NAME=FORCE,VELOCITY",
        help="quick one-port block without a network file (repeatable), as for pocli audit",
    )
    p.add_argument(
        "--joint-ports",
        action="append",
        metavar="TOPIC[:out]",
        help="one robot block per JointState topic (its joints the axes of one port), as for pocli audit",
    )
    p.add_argument("--urdf", metavar="FILE", help="with --joint-ports: the arm's URDF model (storage), as for audit")
    p.add_argument("--time-source", choices=("header", "log"), help="message logs: header.stamp or log time")
    p.add_argument("--time-column", metavar="COL", help="the CSV column holding time (default: inferred)")
    p.add_argument("--time-unit", choices=("s", "ms", "us", "ns"), help="unit of the time column")
    p.add_argument("--junit", metavar="OUT.xml", help="write a JUnit XML file (one test case per budget per run)")
    p.add_argument("--markdown", metavar="OUT.md", help="write a Markdown summary (for CI step summaries)")
    p.add_argument("--json", metavar="OUT.json", help="write every check as JSON (docs/schema.md); '-' for stdout")
    p.add_argument("--quiet", "-q", action="store_true", help="print nothing but errors (and no progress bar)")
    _add_verify(p)
    p.set_defaults(handler=_cmd_gate)


def _gate_sources(args: argparse.Namespace) -> list[str]:
    """The gate's FILE... arguments: JSON files as given, runs and directories of runs expanded (pocli.fleet)."""
    from pocli.fleet import expand_inputs

    out: list[str] = []
    for name in args.files:
        out.extend([name] if name.lower().endswith(".json") else expand_inputs([name]))
    return out


def _refuse_gate_outputs(args: argparse.Namespace, sources: Sequence[str]) -> None:
    from pocli.fleet import local_path

    inputs: list[Input] = []
    for name in sources:
        local = local_path(name)
        if local is None:
            continue
        if name.lower().endswith(".json"):
            inputs.append((Path(local), "the result JSON"))
        else:
            inputs.extend(_runs_inputs([Path(local)]))  # with the logs a network of several logs names
    refuse_overwriting(
        {"--junit": args.junit, "--markdown": args.markdown, "--json": args.json},
        inputs
        + _option_files(
            budget=args.budget, baseline=args.baseline, network=args.network, urdf=args.urdf, table=args.table
        ),
    )


def _cmd_gate(args: argparse.Namespace) -> int:
    from pocli.fleet import progress_bar, progress_wanted
    from pocli.gate import gate_files

    if not args.files and not args.table:
        raise UsageError("pocli gate needs the runs: FILE... (runs, directories, audit JSON) or --table T.parquet")
    sources = _gate_sources(args)
    _refuse_gate_outputs(args, sources)
    piped = _data_on_stdout(junit=args.junit, markdown=args.markdown, json=args.json)
    runs = sum(not s.lower().endswith(".json") for s in sources)
    with progress_bar(runs, enabled=runs > 1 and progress_wanted(args.quiet)) as bar:
        result = gate_files(
            sources,
            args.budget,
            args.baseline,
            **_run_inputs_of(args),
            table=args.table,
            jobs=args.jobs,
            scheduler=args.scheduler,
            progress=bar,
        )
    if args.junit:
        _write_text(args.junit, result.to_junit(), "--junit")
    if args.markdown:
        _write_text(args.markdown, result.to_markdown(), "--markdown")
    if args.json:
        import json

        _write_text(args.json, json.dumps(result.to_dict(), indent=2, allow_nan=False), "--json")
    if not args.quiet:
        _note(result.summary(), piped)
    return result.exit_code


INSPECT_EPILOG = """\
examples:
  pocli inspect sample_logs/excalibur-contact-nopc.mcap
  pocli inspect sample_logs/haptic-delay-pc.bag --emit-network haptic.pocli.toml    (then edit its directions)
  pocli inspect sample_logs/excalibur-delay-nopc-ros2/ --json inspect.json

Lists topics, types, message counts, rates (median and jitter), duration, which
time sources exist, and the candidate ports pocli sees (Wrench + Twist in the same
frame, JointState with effort and velocity). --emit-network writes them as a
network file whose directions are marked # CHECK: a log cannot say which way power
flows. Exit status: 0 when it ran, 2 on bad input.
"""


def _add_inspect(sub: Any) -> None:
    p = sub.add_parser(
        "inspect",
        help="topics, rates, time sources and candidate ports of a log",
        description="Inspect a recorded run: what is in it and which ports pocli could audit.",
        epilog=INSPECT_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "file", metavar="FILE", help="an MCAP, ROS 1 bag, ROS 2 bag, CSV, npy/npz, Parquet, Feather or HDF5 file"
    )
    p.add_argument("--emit-network", metavar="NET.toml", help="write the candidate ports as a network file")
    p.add_argument(
        "--rate-hz", type=_positive, metavar="HZ", help="a file without a time column: its sampling rate (assumed)"
    )
    p.add_argument("--json", metavar="OUT.json", help="write what was found as JSON; '-' for stdout")
    p.add_argument("--time-source", choices=("header", "log"), help="message logs: header.stamp or log time")
    _add_verify(p)
    p.set_defaults(handler=_cmd_inspect)


def _cmd_inspect(args: argparse.Namespace) -> int:
    from pocli.inspect import inspect

    # --emit-network's usual target is the run's sidecar, which inspect does not read.
    refuse_overwriting(
        {"--emit-network": args.emit_network, "--json": args.json}, run_inputs(Path(args.file), sidecars=False)
    )
    if args.emit_network and Path(args.emit_network).exists():
        raise UsageError(f"--emit-network {args.emit_network!r} exists; pocli does not overwrite it")
    piped = _data_on_stdout(emit_network=args.emit_network, json=args.json)
    result = inspect(args.file, time_source=args.time_source, rate_hz=args.rate_hz)
    if args.emit_network:
        _write_text(args.emit_network, result.network_snippet().rstrip("\n"), "--emit-network")
    if args.json:
        import json

        _write_text(args.json, json.dumps(result.to_dict(), indent=2, allow_nan=False), "--json")
    if args.json != "-":
        _note(result.to_text(), piped)
    return EXIT_OK


class _Listed:
    """Stands in for a subcommand's parser while its options are added: they are dropped.

    :func:`main` builds the options of the one command it runs; every other command is still
    listed (its name, help and description), so ``pocli --help``, an unknown command's error
    and the choices it names are those of the full parser.
    """

    def __init__(self, sub: Any) -> None:
        self._sub = sub

    def add_parser(self, name: str, **kwargs: Any) -> _Listed:
        self._sub.add_parser(name, **kwargs)
        return self

    def add_argument(self, *args: Any, **kwargs: Any) -> None:
        return None

    def add_mutually_exclusive_group(self, **kwargs: Any) -> _Listed:
        return self

    def set_defaults(self, **kwargs: Any) -> None:
        return None


def _command_in(argv: Sequence[str]) -> str | None:
    """The command ``argv`` runs: its first word that is no option (``pocli`` itself takes no option value)."""
    return next((a for a in argv if not a.startswith("-")), None)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """pocli's argument parser; with ``only``, just that command's options are built (a faster start)."""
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
    commands = {
        "audit": _add_audit,
        "replay": _add_replay,
        "tune": _add_tune,
        "simulate": _add_simulate,
        "gate": _add_gate,
        "inspect": _add_inspect,
    }
    for name, add in commands.items():
        add(sub if only is None or only == name else _Listed(sub))
    return parser


def _error(message: str) -> None:
    try:
        print(f"pocli: error: {message}", file=sys.stderr, flush=True)
    except OSError:
        # stderr itself cannot be written (redirected to a full disk): the exit status still tells.
        silence_stream(sys.stderr)


def _stdout_guarded(fn: _Main) -> _Main:
    """``fn`` with standard output guarded (pocli.outputs.guarded_stdout) from argument parsing to the last flush.

    A closed pipe ends output quietly and the command finishes; a full disk is
    exit 2 with one line (raised inside ``fn`` it is a PocliError like any other;
    this catches the one from the final flush).
    """

    @functools.wraps(fn)
    def guarded(argv: Sequence[str] | None = None) -> int:
        try:
            with guarded_stdout():
                return fn(argv)
        except StdoutError as err:
            _error(str(err))
            return EXIT_INPUT

    return cast(_Main, guarded)


def _tune_for_large_inputs(argv: Sequence[str]) -> None:
    """glibc malloc's thresholds raised, and numpy's huge pages off, for this process when an input file is large.

    Process-wide settings (pocli._memory), so the CLI, which owns its process,
    makes them; the library (audit_file in a notebook or service) leaves the
    host's allocator and numpy alone.
    """
    from pocli._jit import WARM_UP_BYTES

    for arg in argv:
        if arg.startswith("-"):
            continue
        try:
            large = os.stat(arg).st_size >= WARM_UP_BYTES
        except (OSError, ValueError):
            continue
        if large:
            from pocli._memory import small_pages, tune_malloc

            tune_malloc()
            small_pages()
            return


@_stdout_guarded
def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``pocli`` console script; returns the exit status."""
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(only=_command_in(argv))
    args = parser.parse_args(argv)
    handler: Handler | None = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return EXIT_INPUT
    _tune_for_large_inputs(argv)
    try:
        from pocli.io import verification

        with verification(getattr(args, "strict", False), getattr(args, "max_chunk_bytes", None)):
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
