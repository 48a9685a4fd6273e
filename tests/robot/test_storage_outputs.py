"""A storage-aware audit in every output: JSON (documented, read back), terminal table, HTML energy panel."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest

import pocli
from pocli.cli import main
from pocli.report.terminal import audit_summary
from pocli.results import STORAGE_FIELDS, ResultFileError, load_documents

from .test_storage import _pendulum, _run

pytest.importorskip("pinocchio")

SCHEMA = (Path(__file__).parent.parent.parent / "docs" / "schema.md").read_text(encoding="utf-8")


@pytest.fixture
def storage_doc(tmp_path: Path) -> dict[str, Any]:
    path = _run(tmp_path, 'storage = { urdf = "pendulum.urdf" }', _pendulum(over=0.6))
    out = tmp_path / "a.json"
    assert main(["audit", str(path), "--json", str(out), "-q"]) == 0
    return json.loads(out.read_text())


def test_every_storage_field_and_code_is_documented(storage_doc: dict[str, Any], tmp_path: Path) -> None:
    arm = storage_doc["blocks"][0]
    for key in arm:
        assert f"`{key}`" in SCHEMA, f"{key} is not in docs/schema.md"
    raw = pocli.audit_file(_run(tmp_path, "", _pendulum(), "raw"))
    findings = [f.to_dict() for f in raw.findings] + storage_doc["findings"]
    assert {"stored_energy", "active_block"} <= {f["code"] for f in findings}
    for f in findings:
        assert f"`{f['code']}`" in SCHEMA
        for key in f["evidence"]:
            assert f"`{key}`" in SCHEMA, f"{key} of {f['code']} is not in docs/schema.md"
    for code in ("storage_joints_held", "storage_joints_by_order"):
        assert f"`{code}`" in SCHEMA


def test_the_loader_reads_the_storage_fields_back(storage_doc: dict[str, Any]) -> None:
    (doc,) = load_documents(storage_doc, "a.json")
    (arm,) = doc.blocks
    fig = storage_doc["blocks"][0]
    assert arm.storage == "urdf" and arm.raw_verdict == "active"
    assert arm.dissipated_min_J == fig["dissipated_min_J"] < 0
    # a budget's generated_max_J reads D's (docs/gate.md), as the verdict does
    assert arm.generated_max_J == fig["generated_max_J"]
    assert {f.key for f in STORAGE_FIELDS} <= set(fig)


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("raw_verdict", "sideways", r"raw_verdict = 'sideways' is not one of passive, marginal, active"),
        ("storage", "spring", r"storage = 'spring' is not one of urdf, signal, initial_energy"),
        ("dissipated_min_J", None, r"dissipated_min_J must be a finite number, not None"),
        ("initial_energy_J", -1.0, r"initial_energy_J must be >= 0"),
    ],
)
def test_bad_storage_fields_are_refused(storage_doc: dict[str, Any], key: str, value: Any, match: str) -> None:
    bad = copy.deepcopy(storage_doc)
    bad["blocks"][0][key] = value
    with pytest.raises(ResultFileError, match=match):
        load_documents(bad, "a.json")
    del bad["blocks"][0][key]
    if key != "storage":
        with pytest.raises(ResultFileError, match=rf"block 'arm' has no '{key}'"):
            load_documents(bad, "a.json")


def test_terminal_table_shows_raw_and_dissipated(tmp_path: Path) -> None:
    res = pocli.audit_file(_run(tmp_path, 'storage = { urdf = "pendulum.urdf" }', _pendulum(over=0.6)))
    text = audit_summary(res)
    assert "Stored energy: the verdict, generated_max and intervals above follow D = E - (S - S0) + E0" in text
    fig = res.block("arm")
    assert fig.storage is not None
    row = next(line for line in text.splitlines() if line.startswith("arm ") and " urdf " in line)
    assert f"{fig.storage.dissipated_min_J:.6g}" in row and "ACTIVE" in row  # raw verdict


def test_html_energy_panel_shows_e_s_and_d(tmp_path: Path) -> None:
    path = _run(tmp_path, 'storage = { urdf = "pendulum.urdf" }', _pendulum(over=0.6))
    out = tmp_path / "r.html"
    assert main(["audit", str(path), "--html", str(out), "-q"]) == 0
    page = out.read_text(encoding="utf-8")
    for label in ("D arm = E − (S − S0)", "E arm (raw PO)", "S − S0 (urdf)", "the verdict follows D"):
        assert label in page, label
    assert "raw PO: active; verdict of D" in page and "storage <code>urdf</code>" in page


@pytest.mark.parametrize("encoding", ["cdr", "json"])
def test_emit_mcap_writes_d_and_s_channels(tmp_path: Path, encoding: str) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = _run(tmp_path, 'storage = { urdf = "pendulum.urdf" }', _pendulum(over=0.6))
    out = tmp_path / "e.mcap"
    assert main(["audit", str(path), "--emit-mcap", str(out), "--emit-mcap-encoding", encoding, "-q"]) == 0
    res = pocli.audit_file(path)
    got: dict[str, list[float]] = {}
    with out.open("rb") as fh:
        reader = make_reader(fh, validate_crcs=True, decoder_factories=[DecoderFactory()])
        topics = ["/pocli/block/arm/dissipated", "/pocli/block/arm/storage"]
        if encoding == "cdr":
            for _, channel, _, msg in reader.iter_decoded_messages(topics=topics):
                got.setdefault(channel.topic, []).append(msg.energy_j)
        else:
            for _, channel, message in reader.iter_messages(topics=topics):
                got.setdefault(channel.topic, []).append(json.loads(message.data)["energy_J"])
    assert got["/pocli/block/arm/dissipated"] == res.observation.block_dissipated["arm"].tolist()
    assert got["/pocli/block/arm/storage"] == res.observation.block_storage["arm"].tolist()


def test_the_gate_budgets_an_arm_on_what_it_generated_beyond_its_storage(tmp_path: Path) -> None:
    budget = tmp_path / "budget.toml"
    budget.write_text('[[block]]\nname = "arm"\ngenerated_max_J = 0.05\n', encoding="utf-8")
    friction = _run(tmp_path, 'storage = { urdf = "pendulum.urdf" }', _pendulum(), "friction")
    assert main(["gate", str(friction), "--budget", str(budget), "-q"]) == 0  # gravity is not generation
    raw = _run(tmp_path, "", _pendulum(), "raw")
    assert main(["gate", str(raw), "--budget", str(budget), "-q"]) == 1  # without the storage: 3.6 J "generated"
    over = _run(tmp_path, 'storage = { urdf = "pendulum.urdf" }', _pendulum(over=0.6), "over")
    assert main(["gate", str(over), "--budget", str(budget), "-q"]) == 1  # the compensator generated 1.6 J
