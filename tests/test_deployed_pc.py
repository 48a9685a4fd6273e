"""Audit of a PC that ran on the device (issue 3, item 4)."""

from __future__ import annotations

import numpy as np
import pytest

import pocli
from pocli.controller import PCVariant, run
from pocli.findings import Finding

from .conftest import WriteRun, one_port

DT = 1e-3


def _log(pc_scale: float, beta: float = 0.0) -> dict[str, np.ndarray]:
    t = np.arange(0, 6, DT)
    v = 0.05 * 2 * np.pi * 0.5 * np.cos(2 * np.pi * 0.5 * t)
    x = np.cumsum(v) * DT
    f = np.where(x > 0, 710.0 * x - 50.0 * v, 0.0)
    fpc = run(PCVariant(causality="series", beta=beta), f, v, np.full(t.size, DT)).fpc
    return {"t": t, "v": v, "f_wall": f, "f_pc": pc_scale * fpc}


def _net(beta: float = 0.0) -> str:
    return one_port("wall", "f_wall", "v", kind="virtual_environment") + one_port(
        "pc", "f_pc", "v", kind="passivity_controller"
    ).replace('kind = "passivity_controller"\n', f'kind = "passivity_controller"\ncontrols = ["wall"]\nbeta = {beta}\n')


def _codes(result: pocli.AuditResult) -> dict[str, Finding]:
    return {f.code: f for f in result.findings}


def test_a_correct_deployed_pc_passes(write_run: WriteRun) -> None:
    result = pocli.audit_file(write_run(_log(1.0), _net()))
    codes = _codes(result)
    assert result.block("wall").verdict == "active"
    assert result.block("pc").verdict == "passive"
    assert "deployed_pc_violation" not in codes and "pc_generates" not in codes


def test_a_flipped_pc_sign_is_caught(write_run: WriteRun) -> None:
    codes = _codes(pocli.audit_file(write_run(_log(-1.0), _net())))
    assert "pc_generates" in codes
    v = codes["deployed_pc_violation"]
    assert v.evidence["force_ratio_to_reference"] == pytest.approx(-1.0, rel=1e-6)
    assert "wrong sign" in v.message


def test_a_dt_error_shows_as_a_scale(write_run: WriteRun) -> None:
    codes = _codes(pocli.audit_file(write_run(_log(0.5), _net())))
    v = codes["deployed_pc_violation"]
    assert v.evidence["force_ratio_to_reference"] == pytest.approx(0.5, rel=1e-6)
    assert "0.5 times the reference" in v.message
    assert "pc_generates" not in codes


def test_the_threshold_beta_is_honoured(write_run: WriteRun) -> None:
    # A PC deployed with beta = 20 lets the wall dip to -20 sum v^2 dt: fine against beta 20, not against 0.
    ok = _codes(pocli.audit_file(write_run(_log(1.0, beta=20.0), _net(beta=20.0), name="a")))
    assert "deployed_pc_violation" not in ok
    strict = _codes(pocli.audit_file(write_run(_log(1.0, beta=20.0), _net(beta=0.0), name="b")))
    assert "deployed_pc_violation" in strict
