"""pocli gate fails closed: a figure it cannot trust is bad input (exit 2), never a pass."""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pocli.auditing import audit_file
from pocli.cli import main
from pocli.controller import PCVariant
from pocli.gate import gate_files
from pocli.io.writers import joint_state_series, write_mcap
from pocli.replay import replay

from .conftest import WriteRun, one_port

NET = '[recording]\ntime_column = "t"\ntime_unit = "s"\n' + one_port("wall", "f", "v") + one_port("fc", "f_fc", "v")


def _columns(n: int = 3000) -> dict[str, np.ndarray]:
    """The active wall of Figs. 6-7 (k = 710 N/m, b = -50 Ns/m) with Coulomb friction compensation."""
    t = np.arange(n) * 1e-3
    v = 0.2 * np.sin(2 * np.pi * t)
    x = np.cumsum(v) * 1e-3 - 0.01
    f = np.where(x > 0, 710.0 * x - 50.0 * v, 0.0)
    return {"t": t, "x": x, "v": v, "f": f, "f_fc": -0.3 * np.sign(v)}


# Loose enough that the clean documents pass every check: a bad value must not pass it either.
BUDGET = """
[run]
tellegen_residual_rel = 1.0

[[block]]
name = "wall"
generated_max_J = 1000.0
energy_min_J = -1000.0
active_fraction = 1.0

[[block]]
name = "wall"
variant = "series"
pc_force_peak_N = 1e6
"""


@pytest.fixture
def clean(write_run: WriteRun, tmp_path: Path) -> dict[str, Any]:
    """The audit and replay documents of one run, and a budget they pass."""
    result = audit_file(write_run(_columns(), NET, name="wall"))
    rep = replay(result, ["wall"], [PCVariant.from_spec("series")])
    budget = tmp_path / "budget.toml"
    budget.write_text(BUDGET, encoding="utf-8")
    audit = result.to_dict()
    assert any(b["name"] == "wall" and b["active_intervals"] for b in audit["blocks"])
    return {"audit": audit, "replay": rep.to_dict(), "budget": budget, "dir": tmp_path}


def _gate(clean: dict[str, Any], audit: dict[str, Any], rep: dict[str, Any], *extra: str) -> list[str]:
    a, r = clean["dir"] / "audit.json", clean["dir"] / "replay.json"
    # allow_nan: NaN and Infinity are written as the bare tokens json.loads accepts
    a.write_text(json.dumps(audit, allow_nan=True), encoding="utf-8")
    r.write_text(json.dumps(rep, allow_nan=True), encoding="utf-8")
    return ["gate", str(a), str(r), "--budget", str(clean["budget"]), "-q", *extra]


def _wall(doc: dict[str, Any]) -> dict[str, Any]:
    return next(b for b in doc["blocks"] if b["name"] == "wall")


def _interval(doc: dict[str, Any]) -> dict[str, Any]:
    return _wall(doc)["active_intervals"][0]


def _variant(doc: dict[str, Any]) -> dict[str, Any]:
    return next(v for v in doc["variants"] if v["name"] == "series")


# figure -> (the document it is in, the object holding it, what the message names as its block)
FIGURES: dict[str, tuple[str, Callable[[dict[str, Any]], dict[str, Any]], str]] = {
    "generated_max_J": ("audit", _wall, "block 'wall'"),
    "energy_min_J": ("audit", _wall, "block 'wall'"),
    "active_intervals": ("audit", _wall, "block 'wall'"),
    "start_s": ("audit", _interval, "block 'wall', active_intervals[0]"),
    "end_s": ("audit", _interval, "block 'wall', active_intervals[0]"),
    "duration_s": ("audit", lambda d: d, "run '"),
    "tellegen_residual_rel": ("audit", lambda d: d, "run '"),
    "pc_force_peak_N": ("replay", _variant, "variant 'series'"),
}
MISSING = object()
BAD = {
    "missing": MISSING,
    "null": None,
    "string": "1.0",
    "true": True,
    "false": False,
    "nan": math.nan,
    "inf": math.inf,
    "-inf": -math.inf,
}


def test_the_clean_documents_pass_and_a_tight_budget_fails(clean: dict[str, Any]) -> None:
    args = _gate(clean, clean["audit"], clean["replay"])
    assert main(args) == 0
    tight = clean["dir"] / "tight.toml"
    tight.write_text(BUDGET.replace("generated_max_J = 1000.0", "generated_max_J = 1e-9"), encoding="utf-8")
    assert main([*args[:3], "--budget", str(tight), "-q"]) == 1


@pytest.mark.parametrize("bad", list(BAD), ids=list(BAD))
@pytest.mark.parametrize("figure", list(FIGURES))
def test_a_bad_figure_is_exit_2_naming_file_block_and_figure(
    clean: dict[str, Any], figure: str, bad: str, capsys: pytest.CaptureFixture[str]
) -> None:
    which, holder, block = FIGURES[figure]
    docs = {"audit": copy.deepcopy(clean["audit"]), "replay": copy.deepcopy(clean["replay"])}
    target = holder(docs[which])
    assert figure in target
    if BAD[bad] is MISSING:
        del target[figure]
    else:
        target[figure] = BAD[bad]
    args = _gate(clean, docs["audit"], docs["replay"])
    if bad in ("nan", "inf"):
        assert ("NaN" if bad == "nan" else "Infinity") in Path(args[1 if which == "audit" else 2]).read_text()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"{which}.json" in err and block in err and figure in err, err


def test_a_bad_figure_in_the_baseline_is_exit_2(clean: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    # A NaN baseline makes every "got worse by more than the tolerance" comparison false: it must not pass.
    base = copy.deepcopy(clean["audit"])
    _wall(base)["generated_max_J"] = math.nan
    prev = clean["dir"] / "prev.json"
    prev.write_text(json.dumps(base, allow_nan=True), encoding="utf-8")
    args = _gate(clean, clean["audit"], clean["replay"])
    assert main([*args, "--baseline", str(prev)]) == 2
    err = capsys.readouterr().err
    assert "baseline" in err and "prev.json" in err and "block 'wall': generated_max_J" in err
    prev.write_text(json.dumps(clean["audit"]), encoding="utf-8")
    assert main([*args, "--baseline", str(prev)]) == 0


@pytest.mark.parametrize("where", ["audit", "replay", "runs", "run in runs", "baseline"])
@pytest.mark.parametrize("version", [2, None, "1", True, MISSING])
def test_an_unknown_schema_version_is_exit_2(
    clean: dict[str, Any], where: str, version: Any, capsys: pytest.CaptureFixture[str]
) -> None:
    audit, rep = copy.deepcopy(clean["audit"]), copy.deepcopy(clean["replay"])
    target = {"audit": audit, "replay": rep, "baseline": audit}.get(where)
    runs = {"schema_version": 1, "runs": [audit]}
    if where == "runs":
        target = runs
    elif where == "run in runs":
        target = audit
    assert target is not None
    if version is MISSING:
        del target["schema_version"]
    else:
        target["schema_version"] = version
    if where == "baseline":
        prev = clean["dir"] / "prev.json"
        prev.write_text(json.dumps(audit), encoding="utf-8")
        args = [*_gate(clean, clean["audit"], rep), "--baseline", str(prev)]
    elif where in ("runs", "run in runs"):
        args = _gate(clean, runs, rep)
    else:
        args = _gate(clean, audit, rep)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "schema_version" in err and "this pocli reads schema_version 1" in err
    assert {"replay": "replay.json", "baseline": "prev.json"}.get(where, "audit.json") in err


def test_a_failed_run_is_exit_2_naming_the_run_and_its_error(
    clean: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    failed = {"source": "logs/broken.csv", "error": "'logs/broken.csv' is truncated at byte 812"}
    runs = {"schema_version": 1, "runs": [clean["audit"], failed]}
    assert main(_gate(clean, runs, clean["replay"])) == 2
    err = capsys.readouterr().err
    assert "audit.json" in err and "'logs/broken.csv' could not be audited" in err and "truncated at byte 812" in err
    runs["runs"] = [clean["audit"]]
    assert main(_gate(clean, runs, clean["replay"])) == 0


def test_a_pc_force_peak_limit_on_a_run_without_its_replay_is_exit_2(
    clean: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    # two runs, a replay of one: the other's pc_force_peak_N is not there, so it cannot pass
    other = copy.deepcopy(clean["audit"])
    other["source"] = "elsewhere/other.csv"
    runs = {"schema_version": 1, "runs": [clean["audit"], other]}
    assert main(_gate(clean, runs, clean["replay"])) == 2
    err = capsys.readouterr().err
    assert "the run 'elsewhere/other.csv' has no replay of it on the block 'wall'" in err


def test_a_replay_given_twice_is_exit_2(clean: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    runs = {"schema_version": 1, "runs": [clean["audit"], clean["replay"]]}
    assert main(_gate(clean, runs, clean["replay"])) == 2
    assert "the variant 'series' is replayed twice on wall" in capsys.readouterr().err


# ---- the audit's input options ----------------------------------------------------------------


PORT_BUDGET = """
[run]
tellegen_residual_rel = 1.0

[[block]]
name = "wall"
generated_max_J = 1000.0
energy_min_J = -1000.0
active_fraction = 1.0

[[block]]
name = "fc"
generated_max_J = 1000.0
"""


def test_gate_with_ports_and_no_sidecar_equals_gate_with_the_sidecar(
    write_run: WriteRun, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = write_run(_columns(), None, name="bare")
    budget = tmp_path / "b.toml"
    budget.write_text(PORT_BUDGET, encoding="utf-8")
    ports = ["--port", "wall=f,v", "--port", "fc=f_fc,v", "--time-column", "t", "--time-unit", "s"]
    assert main(["gate", str(run), "--budget", str(budget), "-q"]) == 2  # no network: as pocli audit says
    assert "has no network description" in capsys.readouterr().err
    junit_ports, junit_side = tmp_path / "ports.xml", tmp_path / "side.xml"
    assert main(["gate", str(run), "--budget", str(budget), *ports, "--junit", str(junit_ports), "-q"]) == 0
    by_ports = gate_files([run], budget, ports=["wall=f,v", "fc=f_fc,v"], time_column="t", time_unit="s").to_dict()
    (tmp_path / "bare.pocli.toml").write_text(NET, encoding="utf-8")
    assert main(["gate", str(run), "--budget", str(budget), "--junit", str(junit_side), "-q"]) == 0
    by_sidecar = gate_files([run], budget).to_dict()
    assert by_ports == by_sidecar
    assert len(by_ports["checks"]) == 5 and all(c["status"] == "pass" for c in by_ports["checks"])
    assert junit_ports.read_text() == junit_side.read_text()
    # --network and --port together are a usage error, as for pocli audit
    assert (
        main(
            [
                "gate",
                str(run),
                "--budget",
                str(budget),
                "--network",
                str(tmp_path / "bare.pocli.toml"),
                "--port",
                "wall=f,v",
                "-q",
            ]
        )
        == 2
    )
    assert "give either --network or --port" in capsys.readouterr().err


def test_gate_time_options_reach_the_audit(write_run: WriteRun, tmp_path: Path) -> None:
    # time in ms under a name pocli does not infer: --time-column and --time-unit make the energies right
    cols = _columns()
    cols["clock"] = cols.pop("t") * 1e3
    run = write_run(cols, None, name="ms")
    ports = ["wall=f,v", "fc=f_fc,v"]
    truth = audit_file(run, None, ports, time_column="clock", time_unit="ms").block("wall").generated_max_J
    assert truth > 0
    seconds = audit_file(run, None, ports, time_column="clock", time_unit="s").block("wall").generated_max_J
    assert seconds == pytest.approx(truth * 1e3, rel=1e-9)  # a wrong unit scales dt, and the energy with it
    budget = tmp_path / "b.toml"
    budget.write_text(f'[[block]]\nname = "wall"\ngenerated_max_J = {truth * 1.01!r}\n', encoding="utf-8")
    base = ["gate", str(run), "--budget", str(budget), "--port", ports[0], "--port", ports[1], "-q"]
    assert main([*base, "--time-column", "clock", "--time-unit", "ms"]) == 0
    assert main([*base, "--time-column", "clock", "--time-unit", "s"]) == 1


def test_gate_joint_ports_on_a_message_log(tmp_path: Path) -> None:
    t = np.arange(0, 2.0, 1e-3)
    t_ns = 1_700_000_000_000_000_000 + np.rint(t * 1e9).astype(np.int64)
    vel = np.column_stack((0.5 * np.cos(2 * np.pi * t), 0.8 * np.sin(2 * np.pi * t)))
    effort = np.column_stack((2.0 * vel[:, 0], -3.0 * vel[:, 1]))  # the elbow's load pushes back
    path = tmp_path / "arm.mcap"
    write_mcap(path, [joint_state_series("/joint_states", t_ns, ["shoulder", "elbow"], np.cumsum(vel, 0), vel, effort)])
    # One arm block (named after the topic): the budget is on the sum of the joints' energies.
    e = np.cumsum(2.0 * vel[:, 0] ** 2 - 3.0 * vel[:, 1] ** 2) * 1e-3
    generated = float(np.max(np.maximum.accumulate(np.maximum(e, 0.0)) - e))
    budget = tmp_path / "b.toml"
    budget.write_text(f'[[block]]\nname = "joint_states"\ngenerated_max_J = {generated * 1.01!r}\n', encoding="utf-8")
    base = ["gate", str(path), "--budget", str(budget), "--joint-ports", "/joint_states", "-q"]
    assert main([*base, "--time-source", "log"]) == 0
    budget.write_text(f'[[block]]\nname = "joint_states"\ngenerated_max_J = {generated * 0.99!r}\n', encoding="utf-8")
    assert main([*base, "--time-source", "log"]) == 1
    assert main(["gate", str(path), "--budget", str(budget), "-q"]) == 2  # no network, no --joint-ports
