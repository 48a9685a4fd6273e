"""Outputs: never lost. Output onto input, full disk (RLIMIT_FSIZE), stdout on /dev/full.

- Every output flag of every subcommand pointed at an input of the same command
  (the log, a bag member, the sidecar, the network, budget or variants file, the
  scenario file, directly or through a symlink) is refused with exit 2 before
  anything is read, and the input is untouched.
- Under a file-size limit smaller than the new output, writing over an existing
  good output leaves the old file intact (or a complete new one), and exits 2.
- An output on /dev/full exits 2 with a message, never a traceback.
"""

from __future__ import annotations

from importlib import resources

from . import base
from .cases import Case, Link
from .common import DB3, FAST, META

KLASS_ONTO = "output-onto-input"
KLASS_DISK = "full-disk"

VARIANTS = b'[[variant]]\ncausality = "series"\nbeta = 1.0\nname = "s1"\n'
BUDGET = b'[[block]]\nname = "damper"\ngenerated_max_J = 1.0\n'


def _scenario() -> bytes:
    return resources.files("pocli.simulate").joinpath("scenarios/wall-sine.toml").read_bytes()


def _audit_json() -> bytes:
    """A genuine audit JSON of the clean CSV run (pocli's own writer, run in-process)."""
    import json
    import tempfile
    from pathlib import Path

    from pocli.auditing import audit_file

    with tempfile.TemporaryDirectory() as tmp:
        for rel, data in base.clean("csv").items():
            (Path(tmp) / rel).write_bytes(data)
        doc = audit_file(Path(tmp) / "run.csv", None, None).to_dict()
    text = json.dumps(doc, indent=1).replace(tmp + "/", "")  # the temporary directory must not make it differ
    return text.encode()


def onto_input() -> list[Case]:
    mcap = dict(base.clean("mcap"))
    csv = dict(base.clean("csv"))
    ros2 = dict(base.clean("ros2"))
    net = {"net.toml": base.MSG_NETWORK}
    specs: list[tuple[str, dict[str, bytes | Link], tuple[str, ...]]] = []
    for flag in ("--json", "--html", "--emit-mcap"):
        f = flag.lstrip("-")
        specs.append((f"audit-{f}-log", mcap, ("audit", "run.mcap", flag, "run.mcap")))
        specs.append((f"audit-{f}-sidecar", mcap, ("audit", "run.mcap", flag, "run.mcap.pocli.toml")))
        specs.append(
            (f"audit-{f}-link", {**mcap, "out/link": Link("../run.mcap")}, ("audit", "run.mcap", flag, "out/link"))
        )
    specs += [
        (
            "audit-json-network",
            {**mcap, "net.toml": net["net.toml"].encode()},
            ("audit", "run.mcap", "--network", "net.toml", "--json", "net.toml"),
        ),
        ("audit-json-csv", csv, ("audit", "run.csv", "--json", "run.csv")),
        ("audit-html-csv-sidecar", csv, ("audit", "run.csv", "--html", "run.pocli.toml")),
        ("audit-json-db3-member", ros2, ("audit", "run.ros2", "--json", DB3)),
        ("audit-json-ros2-metadata", ros2, ("audit", "run.ros2", "--json", META)),
        ("audit-json-ros2-sidecar", ros2, ("audit", "run.ros2", "--json", "run.ros2.pocli.toml")),
        (
            "audit-json-second-run",
            {**csv, "b.csv": csv["run.csv"], "b.pocli.toml": csv["run.pocli.toml"]},
            ("audit", "run.csv", "b.csv", "--json", "b.csv"),
        ),
        (
            "audit-json-dir-member",
            {"logs/run.csv": csv["run.csv"], "logs/run.pocli.toml": csv["run.pocli.toml"]},
            ("audit", "logs", "--json", "logs/run.csv"),
        ),
    ]
    rep = ("replay", "run.csv", "--block", "damper", "--variant", "series")
    for flag in ("--json", "--html", "--emit-mcap"):
        f = flag.lstrip("-")
        specs.append((f"replay-{f}-log", csv, (*rep, flag, "run.csv")))
        specs.append((f"replay-{f}-sidecar", csv, (*rep, flag, "run.pocli.toml")))
    specs += [
        (
            "replay-json-variants",
            {**csv, "v.toml": VARIANTS},
            ("replay", "run.csv", "--block", "damper", "--variants", "v.toml", "--json", "v.toml"),
        ),
        (
            "replay-json-variants-link",
            {**csv, "v.toml": VARIANTS, "out/v.json": Link("../v.toml")},
            ("replay", "run.csv", "--block", "damper", "--variants", "v.toml", "--json", "out/v.json"),
        ),
    ]
    gate = {**csv, "budget.toml": BUDGET}
    for flag in ("--junit", "--markdown"):
        f = flag.lstrip("-")
        specs.append((f"gate-{f}-log", gate, ("gate", "run.csv", "--budget", "budget.toml", flag, "run.csv")))
        specs.append((f"gate-{f}-budget", gate, ("gate", "run.csv", "--budget", "budget.toml", flag, "budget.toml")))
        specs.append(
            (f"gate-{f}-sidecar", gate, ("gate", "run.csv", "--budget", "budget.toml", flag, "run.pocli.toml"))
        )
    audit_json = _audit_json()
    specs += [
        (
            "gate-junit-audit-json",
            {"run.audit.json": audit_json, "budget.toml": BUDGET},
            ("gate", "run.audit.json", "--budget", "budget.toml", "--junit", "run.audit.json"),
        ),
        (
            "gate-markdown-baseline",
            {**gate, "prev.json": audit_json},
            ("gate", "run.csv", "--budget", "budget.toml", "--baseline", "prev.json", "--markdown", "prev.json"),
        ),
        (
            "gate-junit-link-budget",
            {**gate, "out/g.xml": Link("../budget.toml")},
            ("gate", "run.csv", "--budget", "budget.toml", "--junit", "out/g.xml"),
        ),
    ]
    specs += [
        ("inspect-json-log", mcap, ("inspect", "run.mcap", "--json", "run.mcap")),
        (
            "inspect-json-link",
            {**mcap, "out/i.json": Link("../run.mcap")},
            ("inspect", "run.mcap", "--json", "out/i.json"),
        ),
        ("inspect-json-db3-member", ros2, ("inspect", "run.ros2", "--json", DB3)),
        ("inspect-emit-network-log", mcap, ("inspect", "run.mcap", "--emit-network", "run.mcap")),
    ]
    scen = {"x.pocli.toml": _scenario()}
    sim = ("simulate", "x.pocli.toml", "--no-pc", "--duration", "0.05")
    specs += [
        ("simulate-json-scenario", scen, (*sim, "--json", "x.pocli.toml")),
        ("simulate-out-scenario", scen, (*sim, "--out", "x.pocli.toml")),
        ("simulate-out-sidecar-is-scenario", scen, (*sim, "--out", "x.csv")),
        ("simulate-plot-scenario", scen, (*sim, "--plot", "x.pocli.toml")),
        ("simulate-out-link", {**scen, "out/run.csv": Link("../x.pocli.toml")}, (*sim, "--out", "out/run.csv")),
    ]
    fast = {
        "audit-json-log",
        "audit-json-sidecar",
        "audit-html-link",
        "audit-emit-mcap-log",
        "audit-json-db3-member",
        "replay-json-variants",
        "gate-junit-budget",
        "inspect-json-link",
        "simulate-out-sidecar-is-scenario",
    }
    out = []
    for name, files, argv in specs:
        files = {k: (v.encode() if isinstance(v, str) else v) for k, v in files.items()}
        exit_ok = (0, 1) if argv[0] == "gate" else (0,)
        out.append(
            Case(
                f"onto-{name}",
                KLASS_ONTO,
                6000,
                files,
                argv,
                "error",
                result=None,
                exit_ok=exit_ok,
                tags=FAST if name in fast else frozenset(),
                timeout_s=60,
            )
        )
    return out


def full_disk() -> list[Case]:
    """Writing over an existing good output under RLIMIT_FSIZE smaller than the new one."""
    mcap = dict(base.clean("mcap"))
    csv = dict(base.clean("csv"))
    gate = {**csv, "budget.toml": BUDGET}
    old_json = b'{"old": "a complete earlier output"}\n'
    old = {
        ".json": old_json,
        ".html": b"<!doctype html><html><body>old</body></html>\n",
        ".mcap": base.mcap_bytes("none")[:0] + b"\x89MCAP0\r\nold\x89MCAP0\r\n",
        ".xml": b"<testsuites/>\n",
        ".md": b"old summary\n",
        ".csv": b"t,v\n0,0\n",
        ".png": b"old png\n",
    }
    rep = ("replay", "run.csv", "--block", "damper", "--variant", "series")
    specs: list[tuple[str, dict[str, bytes | Link], tuple[str, ...], str, int]] = [
        ("audit-json", mcap, ("audit", "run.mcap", "-q", "--json", "out/old.json"), "out/old.json", 2048),
        ("audit-html", mcap, ("audit", "run.mcap", "-q", "--html", "out/old.html"), "out/old.html", 4096),
        ("audit-emit-mcap", mcap, ("audit", "run.mcap", "-q", "--emit-mcap", "out/old.mcap"), "out/old.mcap", 4096),
        ("replay-json", csv, (*rep, "-q", "--json", "out/old.json"), "out/old.json", 1024),
        ("replay-html", csv, (*rep, "-q", "--html", "out/old.html"), "out/old.html", 4096),
        (
            "gate-junit",
            gate,
            ("gate", "run.csv", "--budget", "budget.toml", "-q", "--junit", "out/old.xml"),
            "out/old.xml",
            100,
        ),
        (
            "gate-markdown",
            gate,
            ("gate", "run.csv", "--budget", "budget.toml", "-q", "--markdown", "out/old.md"),
            "out/old.md",
            40,
        ),
        ("inspect-json", mcap, ("inspect", "run.mcap", "--json", "out/old.json"), "out/old.json", 512),
        (
            "simulate-out",
            {"out/old.pocli.toml": b"# old sidecar\n"},
            ("simulate", "wall-sine", "--no-pc", "--duration", "0.2", "--out", "out/old.csv"),
            "out/old.csv",
            1024,
        ),
        (
            "simulate-json",
            {},
            ("simulate", "wall-sine", "--no-pc", "--duration", "0.2", "--json", "out/old.json"),
            "out/old.json",
            64,
        ),
    ]
    out = []
    for name, files, argv, target, limit in specs:
        suffix = "." + target.rsplit(".", 1)[1]
        all_files = {**files, target: old[suffix]}
        outputs = tuple(k for k in all_files if k.startswith("out/"))
        exit_ok = (0, 1) if argv[0] == "gate" else (0,)
        out.append(
            Case(
                f"fulldisk-{name}",
                KLASS_DISK,
                6100,
                all_files,
                argv,
                "error",
                result=None,
                outputs=outputs,
                fsize=limit,
                exit_ok=exit_ok,
                tags=FAST if name in ("audit-json", "gate-junit") else frozenset(),
                timeout_s=60,
                note=f"RLIMIT_FSIZE {limit} bytes",
            )
        )
    # stdout on /dev/full
    for name, files, argv in (
        ("audit-json-stdout", mcap, ("audit", "run.mcap", "--json", "-")),
        ("audit-summary", mcap, ("audit", "run.mcap")),
        ("inspect-text", mcap, ("inspect", "run.mcap")),
    ):
        out.append(
            Case(
                f"devfull-{name}",
                KLASS_DISK,
                6200,
                dict(files),
                argv,
                "error",
                result=None,
                stdout="full",
                tags=FAST if name == "audit-json-stdout" else frozenset(),
            )
        )
    return out


def cases() -> list[Case]:
    return onto_input() + full_disk()
