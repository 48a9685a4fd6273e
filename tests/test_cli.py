"""The pocli command: exit codes, one-line errors, JSON output, help with examples."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pocli.cli import build_parser, main

from .conftest import WriteRun, one_port

DT = 1e-3


def _wall_columns() -> dict[str, np.ndarray]:
    t = np.arange(0, 2.0, DT)
    v = 0.1 * np.cos(2 * np.pi * t)
    return {"t": t, "v": v, "f_ve": -50.0 * v, "f_damp": 20.0 * v}


NET = one_port("ve", "f_ve", "v", kind="virtual_environment") + one_port("damp", "f_damp", "v")


def test_audit_with_sidecar_prints_the_table_and_exits_0(
    write_run: WriteRun, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write_run(_wall_columns(), NET)
    before = path.read_bytes()
    assert main(["audit", str(path)]) == 0
    out = capsys.readouterr().out
    assert "ve" in out and "ACTIVE" in out and "passive" in out
    assert "Tellegen residual" in out
    assert path.read_bytes() == before


def test_audit_json_has_the_documented_fields(write_run: WriteRun, tmp_path: Path) -> None:
    path = write_run(_wall_columns(), NET)
    out = tmp_path / "a.json"
    assert main(["audit", str(path), "--json", str(out), "-q"]) == 0
    doc = json.loads(out.read_text())
    for key in (
        "schema_version",
        "source",
        "duration_s",
        "samples",
        "tellegen_residual_J",
        "findings",
        "blocks",
        "ports",
    ):
        assert key in doc
    ve = next(b for b in doc["blocks"] if b["name"] == "ve")
    for key in ("name", "kind", "verdict", "energy_final_J", "energy_min_J", "generated_max_J", "active_intervals"):
        assert key in ve
    assert ve["verdict"] == "active" and ve["kind"] == "virtual_environment"
    v = _wall_columns()["v"]
    assert ve["generated_max_J"] == pytest.approx(50.0 * float(np.sum(v**2)) * DT, rel=1e-9)
    assert doc["samples"] == 2000
    assert {"code", "block", "message", "evidence"} <= set(doc["findings"][0])


def test_audit_quick_port_form(write_run: WriteRun, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_run(_wall_columns())
    assert main(["audit", str(path), "--port", "ve=f_ve,v", "--port", "d:out=f_damp,v", "--json", "-"]) == 0
    doc = json.loads(capsys.readouterr().out)
    verdicts = {b["name"]: b["verdict"] for b in doc["blocks"]}
    assert verdicts == {"ve": "active", "d": "active"}  # d is declared out: its +20 v is power out of it


def _err(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize(
    ("content", "network", "match"),
    [
        ("t,f_ve,v\n0,1,1\n0.001,1,1\n", one_port("ve", "f_vee", "v"), "the signal 'f_vee' is not in"),
        ("", NET, "is empty"),
        ("t,f_ve,v,f_damp\n0,1,1,1\n0.001,1,zz,1\n", NET, r"line 3, column 3 \('v'\): 'zz' is not a number"),
        ("t,f_ve,f_damp\n0,1,1\n0.001,1,1\n", NET, "the signal 'v' is not in"),
        ("t,f_ve,v\n0,1,1\n", NET.replace('direction = "into"', 'direction = "inward"', 1), "direction = 'inward'"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str, network: str, match: str
) -> None:
    path = tmp_path / "run.csv"
    path.write_text(content)
    (tmp_path / "run.pocli.toml").write_text(network)
    assert main(["audit", str(path)]) == 2
    err = _err(capsys)
    assert len(err.splitlines()) == 1
    assert err.startswith("pocli: error: ")
    import re

    assert re.search(match, err), err


def test_a_missing_run_is_named_before_its_network(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["audit", str(tmp_path / "nope.csv")]) == 2
    assert "nope.csv' does not exist" in _err(capsys)


def test_no_network_says_how_to_give_one(write_run: WriteRun, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_run(_wall_columns())
    assert main(["audit", str(path)]) == 2
    assert "run.pocli.toml beside it" in _err(capsys)


def test_network_and_port_together_is_a_usage_error(
    write_run: WriteRun, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    path = write_run(_wall_columns(), NET)
    assert main(["audit", str(path), "--network", str(tmp_path / "run.pocli.toml"), "--port", "a=f_ve,v"]) == 2
    assert "either --network or --port" in _err(capsys)


def test_unknown_option_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["audit", "x.csv", "--frobnicate"])
    assert exc.value.code == 2
    assert "unrecognized arguments: --frobnicate" in _err(capsys)


def test_directory_audits_each_run_and_reports_bad_ones(
    write_run: WriteRun, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    write_run(_wall_columns(), NET, name="a")
    write_run(_wall_columns(), NET, name="b")
    (tmp_path / "c.csv").write_text("t,f\n0,1\n")  # no network: an error, but a and b are still audited
    out = tmp_path / "all.json"
    assert main(["audit", str(tmp_path), "--json", str(out), "-q"]) == 2
    doc = json.loads(out.read_text())
    assert [Path(r["source"]).name for r in doc["runs"]] == ["a.csv", "b.csv", "c.csv"]
    # The failed run is recorded with exactly its source and the error, not dropped (docs/schema.md).
    failed = doc["runs"][2]
    assert set(failed) == {"source", "error"}
    assert "has no network description" in failed["error"]
    assert all("blocks" in r for r in doc["runs"][:2])
    assert "c.csv" in _err(capsys)


def test_every_command_has_help_with_an_example() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    assert sub.choices
    for name, cmd in sub.choices.items():
        text = cmd.format_help()
        assert f"pocli {name} " in text.split("examples:")[-1], name
        assert cmd.description, name


def test_every_option_is_documented() -> None:
    guide = (Path(__file__).parent.parent / "docs" / "guide.md").read_text()
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, cmd in sub.choices.items():
        assert f"pocli {name}" in guide, name
        for action in cmd._actions:
            for opt in action.option_strings:
                if opt.startswith("--") and opt != "--help":
                    assert opt in guide, f"{name} {opt} is not in docs/guide.md"


def test_a_parser_built_for_one_command_parses_and_lists_as_the_full_one() -> None:
    # main() builds only the options of the command it runs; the others are listed, empty.
    full = build_parser()
    sub = next(a for a in full._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, cmd in sub.choices.items():
        one = build_parser(only=name)
        assert one.format_help() == full.format_help()
        one_sub = next(a for a in one._actions if a.__class__.__name__ == "_SubParsersAction")
        assert list(one_sub.choices) == list(sub.choices)
        assert one_sub.choices[name].format_help() == cmd.format_help()
        others = [c for other, c in one_sub.choices.items() if other != name]
        assert all(len(c._actions) == 1 for c in others)  # just -h: not built
    argv = ["audit", "run.csv", "--port", "a=f,v", "--json", "-", "-q", "--tol-abs", "1e-3"]
    assert vars(build_parser(only="audit").parse_args(argv)) == vars(full.parse_args(argv))


@pytest.mark.parametrize(
    ("argv", "command"),
    [
        (["audit", "x.csv"], "audit"),
        (["-q", "gate", "x"], "gate"),
        (["--", "replay"], "replay"),
        (["-h"], None),
        ([], None),
    ],
)
def test_the_command_is_the_first_word_that_is_no_option(argv: list[str], command: str | None) -> None:
    from pocli.cli import _command_in

    assert _command_in(argv) == command


def test_python_dash_m_and_version() -> None:
    done = subprocess.run([sys.executable, "-m", "pocli", "--version"], capture_output=True, text=True, check=False)
    assert done.returncode == 0 and done.stdout.startswith("pocli ")


def test_every_json_field_and_finding_code_is_documented(write_run: WriteRun, tmp_path: Path) -> None:
    schema = (Path(__file__).parent.parent / "docs" / "schema.md").read_text()
    cols = _wall_columns()
    cols["f_fc"] = 2.0 * np.sign(cols["v"])
    cols["fx"], cols["fy"] = cols["f_ve"], cols["f_damp"]
    net = NET + one_port("fc", "f_fc", "v", direction="out") + one_port("xy", "fx;fy", "v;v")
    path = write_run(
        cols,
        net.replace('force = "fx;fy"', 'force = ["fx", "fy"]').replace('velocity = "v;v"', 'velocity = ["v", "v"]'),
    )
    out = tmp_path / "a.json"
    assert main(["audit", str(path), "--json", str(out), "-q"]) == 0
    doc = json.loads(out.read_text())
    keys: set[str] = set(doc)
    for group in ("blocks", "ports", "links"):
        for fig in doc[group]:
            keys |= set(fig)
            for axis in fig.get("axes", []):
                keys |= set(axis)
    for finding in doc["findings"]:
        keys |= set(finding) | set(finding["evidence"])
        assert f"`{finding['code']}`" in schema, finding["code"]
    assert any(f["code"] == "friction_compensation_signature" for f in doc["findings"])
    for key in keys:
        assert f"`{key}`" in schema, f"{key} is not in docs/schema.md"


LOGS = Path(__file__).parent.parent / "sample_logs"


def test_gate_exit_codes_on_sample_logs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    budget = tmp_path / "budget.toml"
    # The friction compensator of the paper's Excalibur runs generates about 2.7 J without a PC.
    budget.write_text('[[block]]\nname = "fc"\ngenerated_max_J = 1.0\n')
    junit = tmp_path / "gate.xml"
    assert main(["gate", str(LOGS / "excalibur-contact-pc.csv"), "--budget", str(budget), "-q"]) == 0
    assert main(["gate", str(LOGS / "excalibur-contact-nopc.csv"), "--budget", str(budget), "--junit", str(junit)]) == 1
    assert "<failure" in junit.read_text()
    budget.write_text('[[block]]\nname = "friction"\ngenerated_max_J = 1.0\n')
    assert main(["gate", str(LOGS / "excalibur-contact-pc.csv"), "--budget", str(budget)]) == 2
    assert "friction" in _err(capsys)


def test_audit_html_report_is_written_and_emit_mcap_one_run_only(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "r.html"
    assert main(["audit", str(LOGS / "wall-sine-nopc.csv"), "--html", str(out), "-q"]) == 0
    text = out.read_text()
    assert text.startswith("<!DOCTYPE html>") or text.lower().startswith("<!doctype html>")
    assert "wall-sine-nopc.csv" in text
    # several runs with --html write the fleet report (tests/report/test_fleet_report.py); --emit-mcap stays one run's
    assert main(["audit", str(LOGS), "--emit-mcap", str(tmp_path / "e.mcap")]) == 2
    assert "--emit-mcap writes one run's output" in _err(capsys)


def test_help_does_not_import_numpy() -> None:
    # `pocli --help` stays fast: the heavy libraries load only when a command runs.
    code = "import sys, pocli.cli; pocli.cli.build_parser(); print('numpy' in sys.modules, 'pandas' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.split() == ["False", "False"]


def test_lazy_names_of_the_package() -> None:
    import pocli

    for name in pocli.__all__:
        assert getattr(pocli, name) is not None
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = pocli.nope  # type: ignore[attr-defined]


def test_package_functions_survive_submodule_imports() -> None:
    # A submodule import binds its name on the package; no public function may share a submodule's name.
    code = (
        "import importlib, pkgutil, pocli\n"
        "mods = {m.name for m in pkgutil.iter_modules(pocli.__path__)}\n"
        "print(sorted(set(pocli.__all__) & mods))\n"
        "import pocli.auditing, pocli.cli, pocli.replay\n"
        "print(callable(pocli.audit), callable(pocli.read), callable(pocli.audit_file))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.split("\n")[:2] == ["[]", "True True True"]
