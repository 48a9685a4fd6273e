"""pocli gate: budget files, per-run and fleet checks, baselines, JUnit XML and Markdown."""

from __future__ import annotations

import copy
import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pocli.auditing import audit_file
from pocli.errors import PocliError
from pocli.gate import (
    Budget,
    GateError,
    active_fraction,
    evaluate,
    gate_files,
    load_budget,
)
from pocli.report.junit import gate_junit
from pocli.report.markdown import gate_markdown

WALL_NET = """
[recording]
time_column = "t"
time_unit = "s"

[[block]]
name = "wall"
kind = "virtual_environment"
[[block.port]]
force = "f"
velocity = "v"
position = "x"
direction = "into"

[[block]]
name = "fc"
kind = "friction_compensation"
[[block.port]]
force = "f_fc"
velocity = "v"
direction = "into"
"""


def _wall_columns(b: float, fc: float = 0.0, n: int = 3000) -> dict[str, np.ndarray]:
    """Fig. 6-7 of the paper: wall f = k x + b v for x > 0 (k = 710 N/m) probed by a sinusoidal velocity."""
    t = np.arange(n) * 1e-3
    v = 0.2 * np.sin(2 * np.pi * 1.0 * t)
    x = np.cumsum(v) * 1e-3 - 0.01
    f = np.where(x > 0, 710.0 * x + b * v, 0.0)
    return {"t": t, "x": x, "v": v, "f": f, "f_fc": -fc * np.sign(v)}


@pytest.fixture
def runs(write_run: Any) -> dict[str, Path]:
    """A passive run (b = +50) and an active one (b = -50, plus Coulomb friction compensation)."""
    return {
        "passive": write_run(_wall_columns(50.0), WALL_NET, name="wall-passive"),
        "active": write_run(_wall_columns(-50.0, fc=0.3), WALL_NET, name="wall-active"),
    }


def _budget(tmp_path: Path, text: str, name: str = "budget.toml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


BUDGET = """
aggregate = "per_run"

[run]
tellegen_residual_rel = 1e-6

[[block]]
name = "wall"
generated_max_J = 1.0
energy_min_J = -0.001

[[block]]
kind = "friction_*"
active_fraction = 0.5
"""


def test_passing_and_failing_runs(runs: dict[str, Path], tmp_path: Path) -> None:
    budget = _budget(tmp_path, BUDGET)
    ok = gate_files([runs["passive"]], budget)
    assert ok.passed and ok.exit_code == 0
    assert {(c.subject, c.figure) for c in ok.checks} == {
        ("wall", "generated_max_J"),
        ("wall", "energy_min_J"),
        ("fc", "active_fraction"),
        ("", "tellegen_residual_rel"),
    }
    bad = gate_files([runs["passive"], runs["active"]], budget)
    assert not bad.passed and bad.exit_code == 1
    failed = {(Path(c.run).name, c.subject, c.figure) for c in bad.failures}
    assert failed == {
        ("wall-active.csv", "wall", "generated_max_J"),
        ("wall-active.csv", "wall", "energy_min_J"),
        ("wall-active.csv", "fc", "active_fraction"),
    }
    assert "exceeded by" in bad.failures[0].message
    assert "FAILED" in bad.summary()


def test_a_limit_flips_when_nudged_across_the_value(runs: dict[str, Path], tmp_path: Path) -> None:
    doc = audit_file(runs["active"]).to_dict()
    wall = next(b for b in doc["blocks"] if b["name"] == "wall")
    g, e = wall["generated_max_J"], wall["energy_min_J"]
    assert g > 0 and e < 0
    for factor, holds in ((1.0001, True), (0.9999, False)):
        budget = Budget.from_dict({"block": [{"name": "wall", "generated_max_J": g * factor}]}, "b.toml")
        assert evaluate([doc], budget).passed is holds
        # energy_min_J is a floor: it holds when the PO stays above it
        floor = Budget.from_dict({"block": [{"name": "wall", "energy_min_J": e * factor}]}, "b.toml")
        assert evaluate([doc], floor).passed is holds


def test_fleet_aggregation_takes_the_worst_run(runs: dict[str, Path], tmp_path: Path) -> None:
    docs = [audit_file(p).to_dict() for p in runs.values()]
    per_run = Budget.from_dict({"block": [{"name": "wall", "generated_max_J": 100.0}]})
    assert len(evaluate(docs, per_run).checks) == 2
    fleet = Budget.from_dict({"aggregate": "fleet", "block": [{"name": "wall", "generated_max_J": 100.0}]})
    res = evaluate(docs, fleet)
    assert len(res.checks) == 1
    (check,) = res.checks
    worst = max(docs, key=lambda d: d["blocks"][0]["generated_max_J"])
    assert check.run == "fleet" and check.worst_run == worst["source"]
    assert check.value == worst["blocks"][0]["generated_max_J"]
    floor = Budget.from_dict({"aggregate": "fleet", "block": [{"name": "wall", "energy_min_J": -100.0}]})
    (c2,) = evaluate(docs, floor).checks
    assert c2.value == min(d["blocks"][0]["energy_min_J"] for d in docs)  # worst for a floor is the minimum


def test_active_fraction_definition() -> None:
    intervals = [(1.0, 2.0), (1.5, 3.0), (8.0, 9.0)]
    assert active_fraction(intervals, 10.0) == pytest.approx(0.3)  # [1, 3] and [8, 9]: overlaps counted once
    assert active_fraction([], 10.0) == 0.0
    assert active_fraction(intervals, 0.0) == 0.0


def test_budget_naming_a_missing_block_is_bad_input(runs: dict[str, Path], tmp_path: Path) -> None:
    budget = _budget(tmp_path, '[[block]]\nname = "walll"\ngenerated_max_J = 1.0\n')
    with pytest.raises(
        GateError,
        match=r"budget\.toml.*\[\[block\]\] #1 \(name = 'walll'\) matches no block of any run.*blocks: fc, wall",
    ):
        gate_files([runs["passive"]], budget)
    assert issubclass(GateError, PocliError)  # the CLI maps it to exit 2


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("aggregate = 'max'\n[run]\ntellegen_residual_rel = 1.0\n", r"aggregate = 'max'; use \"per_run\" or \"fleet\""),
        ("[[block]]\ngenerated_max_J = 1.0\n", r"\[\[block\]\] #1 needs name = \"...\" or kind = \"...\""),
        (
            "[[block]]\nname = 'a'\ngenerated_max = 1.0\n",
            r"unknown key 'generated_max' \(did you mean 'generated_max_J'\?\)",
        ),
        ("[[block]]\nname = 'a'\nactive_fraction = 1.5\n", r"active_fraction is a fraction .* in \[0, 1\]"),
        ("[[block]]\nname = 'a'\ngenerated_max_J = 'big'\n", r"generated_max_J must be a finite number, not 'big'"),
        ("[[block]]\nname = 'a'\npc_force_peak_N = 40.0\n", r"pc_force_peak_N needs variant = "),
        ("[[block]]\nname = 'a'\n", r"\[\[block\]\] #1 sets no limit"),
        ("[[block]]\nname = 'a'\ntellegen_residual_rel = 1e-6\n", r"it is a per-run figure: put it in \[run\]"),
        ("[budget]\nx = 1\n", r"unknown key 'budget'"),
        ("", r"sets no limit"),
        ("[baseline]\ntolerance_rel = -1\n[run]\ntellegen_residual_rel = 1.0\n", r"tolerance_rel must be >= 0"),
        ("[run]\ntellegen_residual_rel = \n", r"is not valid TOML"),
    ],
)
def test_budget_file_errors(tmp_path: Path, text: str, match: str) -> None:
    p = _budget(tmp_path, text)
    with pytest.raises(GateError, match=rf"^budget file {re.escape(repr(str(p)))}.*{match}"):
        load_budget(p)


def test_missing_budget_and_baseline_files(runs: dict[str, Path], tmp_path: Path) -> None:
    with pytest.raises(GateError, match=r"budget file '.*nope\.toml' does not exist"):
        load_budget(tmp_path / "nope.toml")
    budget = _budget(tmp_path, BUDGET)
    with pytest.raises(GateError, match=r"baseline '.*prev\.json' does not exist"):
        gate_files([runs["passive"]], budget, tmp_path / "prev.json")
    junk = tmp_path / "junk.json"
    junk.write_text("{not json", encoding="utf-8")
    with pytest.raises(GateError, match=r"audit result '.*junk\.json' is not valid JSON"):
        gate_files([junk], budget)
    other = tmp_path / "other.json"
    other.write_text('{"hello": 1}', encoding="utf-8")
    with pytest.raises(GateError, match=r"other\.json' has no schema_version; this pocli reads schema_version 1"):
        gate_files([other], budget)
    other.write_text('{"schema_version": 1, "hello": 1}', encoding="utf-8")
    with pytest.raises(GateError, match=r"other\.json' is not an audit result: it has no 'blocks' or 'source'"):
        gate_files([other], budget)
    other.write_text("[1, 2]", encoding="utf-8")
    with pytest.raises(GateError, match=r"other\.json' is not an audit result"):
        gate_files([other], budget)


def test_baseline_regression(runs: dict[str, Path], tmp_path: Path) -> None:
    prev = audit_file(runs["active"]).to_dict()
    worse = copy.deepcopy(prev)
    wall = next(b for b in worse["blocks"] if b["name"] == "wall")
    base_value = wall["generated_max_J"]
    budget = Budget.from_dict(
        {"block": [{"name": "wall", "generated_max_J": 1e3}], "baseline": {"tolerance_rel": 0.05}}, "b.toml"
    )
    # within the tolerance: holds; 10 % worse: regressed
    wall["generated_max_J"] = base_value * 1.04
    assert evaluate([worse], budget, [prev]).passed
    wall["generated_max_J"] = base_value * 1.10
    res = evaluate([worse], budget, [prev], baseline_source="prev.json")
    assert not res.passed and res.exit_code == 1
    (reg,) = res.failures
    assert reg.kind == "baseline" and reg.baseline == base_value
    assert reg.message.startswith("regressed: wall generated_max_J")
    assert "tolerance" in reg.message
    # a better figure is no regression; runs are matched by file name when the directory differs
    wall["generated_max_J"] = base_value * 0.5
    worse["source"] = "/elsewhere/" + Path(prev["source"]).name
    ok = evaluate([worse], budget, [prev])
    assert ok.passed and [c.status for c in ok.checks if c.kind == "baseline"] == ["pass"]
    # a run with no baseline counterpart is skipped, not failed
    worse["source"] = "/elsewhere/new-run.csv"
    skip = evaluate([worse], budget, [prev])
    assert [c.status for c in skip.checks if c.kind == "baseline"] == ["skip"]


def test_baseline_file_end_to_end(runs: dict[str, Path], tmp_path: Path) -> None:
    prev = tmp_path / "prev.json"
    prev.write_text(audit_file(runs["passive"]).to_json(), encoding="utf-8")
    budget = _budget(tmp_path, '[[block]]\nname = "wall"\ngenerated_max_J = 100.0\n[baseline]\ntolerance_rel = 0.1\n')
    # the "new" run is the active wall under the passive one's name: its generated energy regressed
    renamed = tmp_path / "new"
    renamed.mkdir()
    (renamed / "wall-passive.csv").write_bytes(runs["active"].read_bytes())
    (renamed / "wall-passive.pocli.toml").write_text(WALL_NET, encoding="utf-8")
    res = gate_files([renamed / "wall-passive.csv"], budget, prev)
    assert [c.kind for c in res.failures] == ["baseline"]


def test_pc_force_peak_after_a_replay_variant(runs: dict[str, Path], tmp_path: Path) -> None:
    from pocli.controller import PCVariant
    from pocli.replay import replay

    result = audit_file(runs["active"])
    rep = replay(result, ["wall"], [PCVariant.from_spec("series"), PCVariant.from_spec("series:f_max=1,name=soft")])
    peak = rep.variants[0].pc_force_peak_N
    assert peak > 0

    def budget(limit: float, variant: str = "series", name: str = "wall") -> Budget:
        return Budget.from_dict({"block": [{"name": name, "variant": variant, "pc_force_peak_N": limit}]}, "b.toml")

    with pytest.raises(GateError, match=r"pc_force_peak_N after the replay variant 'series', but no run has a replay"):
        evaluate([result], budget(1e3))
    (check,) = evaluate([rep], budget(peak * 1.001)).checks  # a ReplayResult brings its audit
    assert check.status == "pass" and check.value == peak
    res = evaluate([rep], budget(peak * 0.999))
    assert not res.passed and "after replay variant 'series'" in res.failures[0].message
    (soft,) = evaluate([rep], budget(1.0, "soft")).checks
    assert soft.value == pytest.approx(1.0) and soft.status == "pass"  # its force limit holds
    with pytest.raises(GateError, match=r"no run has a replay"):
        evaluate([rep], budget(1e3, name="fc"))  # fc was not in the replayed sub-network
    # the same through files: the audit JSON and the replay JSON of one run
    audit_json = tmp_path / "audit.json"
    audit_json.write_text(result.to_json(), encoding="utf-8")
    replay_json = tmp_path / "replay.json"
    replay_json.write_text(rep.to_json(), encoding="utf-8")
    text = f'[[block]]\nname = "wall"\nvariant = "series"\npc_force_peak_N = {peak * 0.999!r}\n'
    res = gate_files([audit_json, replay_json], _budget(tmp_path, text))
    assert [c.figure for c in res.failures] == ["pc_force_peak_N"]
    with pytest.raises(GateError, match=r"the replay of .* comes without its audit"):
        gate_files([replay_json], _budget(tmp_path, text))


# The JUnit XML shape CI systems read (Jenkins/GitLab/GitHub test reporters), after the
# common junit-10.xsd: element -> (required attributes, allowed attributes, allowed children).
JUNIT_SHAPE: dict[str, tuple[set[str], set[str], set[str]]] = {
    "testsuites": (set(), {"name", "tests", "failures", "errors", "skipped", "disabled", "time"}, {"testsuite"}),
    "testsuite": (
        {"name", "tests"},
        {
            "name",
            "tests",
            "failures",
            "errors",
            "skipped",
            "disabled",
            "time",
            "timestamp",
            "hostname",
            "id",
            "package",
        },
        {"testcase", "properties", "system-out", "system-err"},
    ),
    "testcase": (
        {"name", "classname"},
        {"name", "classname", "time", "assertions", "status"},
        {"failure", "error", "skipped", "system-out", "system-err"},
    ),
    "failure": ({"message", "type"}, {"message", "type"}, set()),
    "skipped": (set(), {"message"}, set()),
}


def _check_shape(el: ET.Element) -> None:
    required, allowed, children = JUNIT_SHAPE[el.tag]
    assert required <= set(el.attrib), (el.tag, el.attrib)
    assert set(el.attrib) <= allowed, (el.tag, el.attrib)
    for key in ("tests", "failures", "errors", "skipped"):
        if key in el.attrib:
            assert int(el.attrib[key]) >= 0
    if "time" in el.attrib:
        assert float(el.attrib["time"]) >= 0
    for child in el:
        assert child.tag in children, (el.tag, child.tag)
        _check_shape(child)


def test_junit_xml_has_the_schema_shape(runs: dict[str, Path], tmp_path: Path) -> None:
    res = gate_files(list(runs.values()), _budget(tmp_path, BUDGET))
    text = gate_junit(res)
    assert text == res.to_junit()  # the method is the report writer's
    root = ET.fromstring(text)
    assert root.tag == "testsuites"
    _check_shape(root)
    suites = root.findall("testsuite")
    assert len(suites) == 2  # one per run
    assert sum(int(s.get("tests", "0")) for s in suites) == int(root.get("tests", "-1")) == len(res.checks)
    for s in suites:
        cases = s.findall("testcase")
        assert int(s.get("tests", "-1")) == len(cases)
        assert int(s.get("failures", "-1")) == sum(1 for c in cases if c.find("failure") is not None)
    failures = root.findall("testsuite/testcase/failure")
    assert len(failures) == int(root.get("failures", "-1")) == 3
    assert {f.get("type") for f in failures} == {"BudgetExceeded"}
    names = {c.get("name") for c in root.iter("testcase")}
    assert "wall generated_max_J <= 1" in names and "wall energy_min_J >= -0.001" in names


def test_markdown_summary_escapes_and_lists_failures_first(tmp_path: Path, runs: dict[str, Path]) -> None:
    doc = audit_file(runs["active"]).to_dict()
    doc["source"] = "logs/<b>|run</b>.csv"
    res = evaluate([doc], Budget.from_dict({"block": [{"name": "wall", "generated_max_J": 0.01}]}, "b.toml"))
    md = gate_markdown(res)
    assert md == res.to_markdown()
    lines = md.splitlines()
    assert lines[0] == "## ❌ pocli gate FAILED: 0 of 1 checks hold, 1 failed, 0 skipped"
    row = next(line for line in lines if line.startswith("| ❌"))
    assert "logs/&lt;b&gt;\\|run&lt;/b&gt;.csv" in row and "<b>" not in md
    assert row.count(" | ") == 6  # seven cells: the pipe in the name did not split the row


def test_json_results_and_runs_documents(runs: dict[str, Path], tmp_path: Path) -> None:
    docs = [audit_file(p).to_dict() for p in runs.values()]
    multi = tmp_path / "all.json"
    multi.write_text(json.dumps({"schema_version": 1, "runs": docs}), encoding="utf-8")
    res = gate_files([multi], _budget(tmp_path, BUDGET))
    assert sorted(res.runs) == sorted(d["source"] for d in docs)
    with pytest.raises(GateError, match=r"is given twice"):
        gate_files([multi, multi], _budget(tmp_path, BUDGET))
    with pytest.raises(GateError, match=r"no runs to check"):
        evaluate([], load_budget(_budget(tmp_path, BUDGET)))


SAMPLE_LOGS = Path(__file__).resolve().parent.parent / "sample_logs"

SAMPLE_BUDGET = """
# the Excalibur contact experiment (Figs. 11-13): the friction compensator is the active block (Sec. VI)
[run]
tellegen_residual_rel = 1e-9

[[block]]
name = "fc"
generated_max_J = 1.0

[[block]]
kind = "virtual_*"
generated_max_J = 0.1
"""


def test_sample_logs_with_pc_pass_and_without_fail(tmp_path: Path) -> None:
    budget = _budget(tmp_path, SAMPLE_BUDGET)
    ok = gate_files([SAMPLE_LOGS / "excalibur-contact-pc.csv"], budget)
    assert ok.passed, ok.summary()
    bad = gate_files([SAMPLE_LOGS / "excalibur-contact-pc.csv", SAMPLE_LOGS / "excalibur-contact-nopc.csv"], budget)
    assert bad.exit_code == 1
    assert [(Path(c.run).name, c.subject, c.figure) for c in bad.failures] == [
        ("excalibur-contact-nopc.csv", "fc", "generated_max_J")
    ]
    junit = ET.fromstring(bad.to_junit())
    _check_shape(junit)
    assert junit.get("failures") == "1"


def test_fleet_junit_and_fleet_baseline(runs: dict[str, Path]) -> None:
    docs = [audit_file(p).to_dict() for p in runs.values()]
    budget = Budget.from_dict(
        {"aggregate": "fleet", "block": [{"name": "wall", "generated_max_J": 1.0}], "baseline": {"tolerance_rel": 0.0}},
        "fleet.toml",
    )
    prev = copy.deepcopy(docs)
    for d in prev:  # last time, every wall generated 1 % less
        d["blocks"][0]["generated_max_J"] *= 0.99
    res = evaluate(docs, budget, prev)
    assert [(c.kind, c.status) for c in res.checks] == [("budget", "fail"), ("baseline", "fail")]
    worst = max(d["blocks"][0]["generated_max_J"] for d in docs)
    assert res.checks[1].baseline == pytest.approx(worst * 0.99)
    root = ET.fromstring(res.to_junit())
    _check_shape(root)
    (suite,) = root.findall("testsuite")
    assert suite.get("name") == "pocli gate: fleet" and suite.get("failures") == "2"
    assert {f.get("type") for f in root.iter("failure")} == {"BudgetExceeded", "BaselineRegression"}
    assert "fleet (worst: " in res.to_markdown()
