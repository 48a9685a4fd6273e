"""Offline replay of PC variants (open-loop) on recorded runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import pocli
from pocli.cli import main
from pocli.controller import PCVariant
from pocli.errors import UsageError
from pocli.replay import load_variants, replay

from .conftest import WriteRun, one_port

DT = 1e-3


def _wall(b: float, seconds: float = 6.0) -> dict[str, np.ndarray]:
    """The paper's simulation 1 (Figs. 6-7): wall f = kx + bv for x > 0 probed by a sinusoidal velocity."""
    t = np.arange(0, seconds, DT)
    v = 0.05 * 2 * np.pi * 0.5 * np.cos(2 * np.pi * 0.5 * t)
    x = np.cumsum(v) * DT
    f = np.where(x > 0, 710.0 * x + b * v, 0.0)
    return {"t": t, "x": x, "v": v, "f_wall": f}


WALL = one_port("wall", "f_wall", "v", kind="virtual_environment", extra='position = "x"')


def _audit(write_run: WriteRun, cols: dict[str, np.ndarray], net: str = WALL) -> pocli.AuditResult:
    return pocli.audit_file(write_run(cols, net))


def test_series_pc_keeps_the_active_wall_passive_and_dissipates_what_it_generated(write_run: WriteRun) -> None:
    result = _audit(write_run, _wall(-50.0))
    assert result.block("wall").verdict == "active"
    rep = replay(result, ["wall"], [PCVariant.from_spec("series")])
    v = rep.variants[0]
    wall_e = result.observation.block_energy["wall"]
    controlled = v.trace.controlled_energy_J
    assert controlled.min() >= -1e-12  # eqs. 18-19: the PO of wall + PC never below 0
    # Energy balance: what the PC dissipated is the controlled energy minus the wall's own.
    assert v.pc_energy_dissipated_J == pytest.approx(controlled[-1] - wall_e[-1], rel=1e-9)
    # Each time the wall's PO reaches a new minimum, the PC has absorbed exactly that much in total.
    assert v.pc_energy_dissipated_J >= -wall_e.min() - 1e-9
    assert v.verdict_after == "passive"
    assert rep.best is not None and rep.best.name == "series"


def test_passive_wall_never_triggers_the_pc(write_run: WriteRun) -> None:
    result = _audit(write_run, _wall(+50.0))
    rep = replay(result, ["wall"], [PCVariant.from_spec("series"), PCVariant.from_spec("parallel")])
    for v in rep.variants:
        assert v.active_fraction == 0.0
        assert v.pc_energy_dissipated_J == 0.0
        assert np.all(v.trace.alpha == 0.0)


def test_force_limit_is_respected_and_leaves_energy_undissipated(write_run: WriteRun) -> None:
    result = _audit(write_run, _wall(-50.0))
    rep = replay(result, ["wall"], [PCVariant.from_spec("series"), PCVariant.from_spec("series:f_max=2")])
    free, limited = rep.variants
    assert limited.pc_force_peak_N <= 2.0 + 1e-12
    assert free.pc_force_peak_N > 2.0
    assert limited.saturation_time_s > 0 and limited.undissipated_J > 0
    assert limited.active_fraction > free.active_fraction  # it works over more samples
    assert limited.verdict_after == "active"
    assert rep.best is not None and rep.best.name == "series"


def test_out_port_sign_is_applied_and_pc_force_is_in_the_logs_convention(write_run: WriteRun) -> None:
    cols = _wall(-50.0)
    cols["f_cmd"] = -cols["f_wall"]  # the same wall, logged as the force it commands onto the device
    net = one_port("wall", "f_cmd", "v", direction="out", kind="virtual_environment")
    flipped = replay(pocli.audit_file(write_run(cols, net)), ["wall"], [PCVariant.from_spec("series")])
    plain = replay(_audit(write_run, _wall(-50.0), WALL), ["wall"], [PCVariant.from_spec("series")])
    np.testing.assert_allclose(flipped.variants[0].pc_force(), -plain.variants[0].pc_force())
    assert flipped.variants[0].pc_energy_dissipated_J == pytest.approx(plain.variants[0].pc_energy_dissipated_J)


def test_sub_network_needs_exactly_one_open_port(write_run: WriteRun) -> None:
    cols = _wall(-50.0)
    net = (
        WALL
        + one_port("dev", "f_wall", "v", direction="out", kind="device")
        + '[[connection]]\nbetween = ["wall.p1", "dev.p1"]\n'
    )
    result = pocli.audit_file(write_run(cols, net))
    with pytest.raises(UsageError, match=r"exactly one open port .* found 0"):
        replay(result, ["wall", "dev"], [PCVariant.from_spec("series")])
    with pytest.raises(UsageError, match=r"no such block .* \(did you mean 'wall'"):
        replay(result, ["wal"], [PCVariant.from_spec("series")])
    with pytest.raises(UsageError, match="no PC variant"):
        replay(result, ["wall"], [])


def test_variants_file(tmp_path: Path) -> None:
    p = tmp_path / "v.toml"
    p.write_text(
        '[[variant]]\nname = "limited"\ncausality = "series"\nf_max = 20\nbeta = 35\n'
        '[[variant]]\ncausality = "parallel"\n'
    )
    vs = load_variants(p)
    assert [v.name for v in vs] == ["limited", "parallel"]
    assert vs[0].f_max == 20.0 and vs[0].beta == 35.0
    p.write_text('[[variant]]\ncausality = "series"\nf_maks = 3\n')
    with pytest.raises(UsageError, match=r"v.toml', \[\[variant\]\] #1: .*unknown key 'f_maks'"):
        load_variants(p)
    p.write_text("x = 1\n")
    with pytest.raises(UsageError, match="has no \\[\\[variant\\]\\] tables"):
        load_variants(p)


def test_replay_cli_json_and_errors(write_run: WriteRun, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_run(_wall(-50.0), WALL)
    out = tmp_path / "r.json"
    rc = main(
        [
            "replay",
            str(path),
            "--block",
            "wall",
            "--variant",
            "series",
            "--variant",
            "series:f_max=2",
            "--json",
            str(out),
            "--series",
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "open-loop" in text and "best (*): series" in text
    doc = json.loads(out.read_text())
    assert doc["open_loop"] is True and doc["best"] == "series" and doc["port"] == "wall.p1"
    assert len(doc["variants"][0]["series"]["pc_force_N"]) == doc["samples"]
    schema = (Path(__file__).parent.parent / "docs" / "schema.md").read_text()
    keys = set(doc) | set(doc["variants"][0]) | set(doc["variants"][0]["series"])
    for key in keys:
        assert f"`{key}`" in schema, f"{key} is not in docs/schema.md"
    assert main(["replay", str(path), "--block", "wall", "--variant", "serial"]) == 2
    assert "must start with one of series, parallel, hybrid" in capsys.readouterr().err
    assert main(["replay", str(path), "--block", "nope", "--variant", "series"]) == 2
    assert "no such block" in capsys.readouterr().err


def test_toml_inputs_that_cannot_be_read_are_one_line_errors(tmp_path: Path) -> None:
    from pocli.errors import NetworkFileError
    from pocli.gate import GateError, load_budget
    from pocli.network import Network

    (tmp_path / "bad.toml").write_bytes(b"\xff\xfe[[variant]]\n")
    for fn, err in ((load_variants, UsageError), (load_budget, GateError), (Network.from_toml, NetworkFileError)):
        with pytest.raises(err, match=r"'.*' cannot be read"):
            fn(tmp_path)  # a directory
        with pytest.raises(err, match="is not UTF-8 text"):
            fn(tmp_path / "bad.toml")
        with pytest.raises(err, match="does not exist"):
            fn(tmp_path / "missing.toml")
