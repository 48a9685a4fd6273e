"""The ``storage`` and ``initial_energy_J`` keys of a block (docs/network.md, docs/robots.md)."""

from __future__ import annotations

from pathlib import Path

import pytest

from pocli.errors import NetworkFileError
from pocli.network import Network, Storage

ARM_PORT = (
    '{ name = "joints", force = ["tau1", "tau2"], velocity = ["qd1", "qd2"], '
    'position = ["q1", "q2"], direction = "into" }'
)


def _net(tmp_path: Path, block_extra: str, port: str = ARM_PORT) -> Network:
    text = f'[[block]]\nname = "arm"\nkind = "device"\n{block_extra}\nport = [{port}]\n'
    path = tmp_path / "sub" / "run.pocli.toml"
    path.parent.mkdir(exist_ok=True)
    path.write_text(text)
    return Network.from_toml(path)


def test_urdf_path_is_relative_to_the_network_file(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "arm.urdf").write_text("<robot name='a'/>")
    net = _net(tmp_path, 'storage = { urdf = "arm.urdf", joints = ["shoulder", "elbow"] }')
    s = net.block("arm").storage
    assert s == Storage(urdf=tmp_path / "sub" / "arm.urdf", joints=("shoulder", "elbow"))
    assert s is not None and s.form == "urdf" and s.initial_energy_J == 0.0


def test_signal_and_initial_energy_forms(tmp_path: Path) -> None:
    s = _net(tmp_path, 'storage = "S_J"').block("arm").storage
    assert s == Storage(signal="S_J") and s.form == "signal"
    s = _net(tmp_path, "initial_energy_J = 2.5").block("arm").storage
    assert s == Storage(initial_energy_J=2.5) and s.form == "initial_energy"
    assert _net(tmp_path, "").block("arm").storage is None


def test_storage_signal_is_a_needed_signal(tmp_path: Path) -> None:
    net = _net(tmp_path, 'storage = "S_J"')
    assert "S_J" in net.signal_names()


@pytest.mark.parametrize(
    ("extra", "port", "match"),
    [
        ('storage = { urdf = "missing.urdf" }', ARM_PORT, r"storage urdf .*missing\.urdf' is not a file"),
        ("storage = 3", ARM_PORT, r"storage = 3; use storage = \{ urdf"),
        ('storage = ""', ARM_PORT, "storage is an empty string"),
        (
            'storage = { urdf = "arm.urdf", joint = ["a"] }',
            ARM_PORT,
            r"unknown key\(s\) 'joint'.*did you mean 'joints'",
        ),
        ("storage = { }", ARM_PORT, 'storage needs urdf = "arm.urdf"'),
        ("initial_energy_J = -1.0", ARM_PORT, "initial_energy_J must be >= 0"),
        ("initial_energy_J = true", ARM_PORT, "initial_energy_J must be a finite number"),
        ("initial_energy_J = nan", ARM_PORT, "initial_energy_J must be a finite number"),
        (
            'storage = { urdf = "arm.urdf" }',
            '{ force = ["tau1", "tau2"], velocity = ["qd1", "qd2"], direction = "into" }',
            r"needs the joint angles: give port 'p1' position",
        ),
        ('storage = { urdf = "arm.urdf", port = "jonts" }', ARM_PORT, r"storage port 'jonts' is not one of its ports"),
        ('storage = { urdf = "arm.urdf", joints = ["a"] }', ARM_PORT, "names 1 joints but port 'joints' has 2 axes"),
        ('storage = { urdf = "arm.urdf", joints = ["a", "a"] }', ARM_PORT, "names a URDF joint twice"),
    ],
)
def test_bad_storage_gets_one_sentence(tmp_path: Path, extra: str, port: str, match: str) -> None:
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "arm.urdf").write_text("<robot name='a'/>")
    with pytest.raises(NetworkFileError, match=match):
        _net(tmp_path, extra, port)


def test_two_ports_need_the_storage_port_named(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "arm.urdf").write_text("<robot name='a'/>")
    two = ARM_PORT + ', { name = "tool", force = "f", velocity = "v", position = "x", direction = "into" }'
    with pytest.raises(NetworkFileError, match=r'port = "joints"'):
        _net(tmp_path, 'storage = { urdf = "arm.urdf" }', two)
    net = _net(tmp_path, 'storage = { urdf = "arm.urdf", port = "joints" }', two)
    assert net.block("arm").storage == Storage(urdf=tmp_path / "sub" / "arm.urdf", port="joints")
