"""metadata.yaml without PyYAML: the subset parser gives what PyYAML's safe loader gives, or hands the text to it."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from pocli.io.bagmeta import _Lines, _NotPlainError, is_yaml_error, load_metadata

HERE = Path(__file__).resolve()
# The shared test data (rosbag2's own bags) beside the checkout (../shared), or beside its worktrees folder.
SHARED = next((p / "shared" / "data" for p in HERE.parents[3:5] if (p / "shared" / "data").is_dir()), HERE)
LOGS = HERE.parents[2] / "sample_logs"
REAL = [*sorted((SHARED / "rosbag2").rglob("metadata.yaml")), LOGS / "excalibur-delay-nopc-ros2" / "metadata.yaml"]


def _typed(x: Any) -> Any:
    """``x`` with each scalar's type beside it (``True == 1`` and ``1 == 1.0`` in Python, not here)."""
    if isinstance(x, dict):
        return ("dict", [(_typed(k), _typed(v)) for k, v in x.items()])
    if isinstance(x, list):
        return ("list", [_typed(v) for v in x])
    return (type(x).__name__, x)


def _pyyaml(text: str | bytes) -> Any:
    return yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))


def _same_as_pyyaml(text: str) -> bool:
    """load_metadata(text) is PyYAML's result (types and key order included) or raises PyYAML's error; True if the
    subset parser took the text itself."""
    try:
        want = _typed(_pyyaml(text))
    except yaml.YAMLError:
        with pytest.raises(yaml.YAMLError):
            load_metadata(text)
        return False
    assert _typed(load_metadata(text)) == want
    assert _typed(load_metadata(text.encode())) == want
    try:
        _Lines(text).document()
    except _NotPlainError:
        return False
    return True


@pytest.mark.parametrize("path", REAL, ids=lambda p: str(p.parent.name))
def test_real_metadata_files_parse_as_pyyaml_parses_them_without_it(path: Path) -> None:
    # rosbag2's own test bags (C++ yaml-cpp: indented sequences, quoted QoS strings, ~) and the sample (rosbags).
    assert _same_as_pyyaml(path.read_text())


@pytest.mark.parametrize("version", [8, 9])
def test_metadata_rosbags_writes_parses_without_pyyaml(tmp_path: Path, version: int) -> None:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    msg = store.types["std_msgs/msg/Float64"](data=1.5)
    with Writer(tmp_path / "bag", version=version) as w:
        for k, topic in enumerate(["/a/very/long/topic/name/that/the/writer/may/wrap/" + "x" * 60, "/b"]):
            c = w.add_connection(topic, "std_msgs/msg/Float64", typestore=store)
            for i in range(3 + k):
                w.write(c, 1_700_000_000_000_000_000 + i, store.serialize_cdr(msg, "std_msgs/msg/Float64"))
    assert _same_as_pyyaml((tmp_path / "bag" / "metadata.yaml").read_text())


_KEYS = st.sampled_from(["name", "type", "a_b", "x1", "path", "on", "yes", "null", "y", "True", "k"])
_SCALARS = (
    st.integers(-(10**20), 10**20)
    | st.booleans()
    | st.none()
    | st.sampled_from(["", "/pocli/x", "cdr", "sqlite3", "a.b-c_d", "true", "No", "~", "0o7", "1_000", "1e3"])
    | st.sampled_from(["2001-12-14", "-", "/", "_x", "x" * 90, "a b", "a  b", "0", "-0", "+1", "007", ".inf"])
    | st.sampled_from(["- history: 3\n  depth: 0", "it's", 'say "hi"', "a\\b", "tab\there", "x: y", " lead", "é"])
    | st.text(alphabet="ab/_.-:'\" 0123456789\n\\#[]{}", max_size=12)
    | st.floats(allow_nan=False, width=64)
)
_DOCS = st.recursive(
    _SCALARS,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(_KEYS, inner, max_size=4),
    max_leaves=25,
)


@settings(max_examples=400, deadline=None)
@given(st.dictionaries(_KEYS, _DOCS, min_size=1, max_size=5), st.sampled_from([2, 4]), st.sampled_from([40, 80, 1000]))
def test_documents_dumped_by_pyyaml_and_ruamel_load_as_pyyaml_loads_them(
    doc: dict[str, Any], indent: int, width: int
) -> None:
    text = yaml.safe_dump(doc, default_flow_style=False, indent=indent, width=width, sort_keys=False)
    _same_as_pyyaml(text)
    from ruamel.yaml import YAML

    out = io.StringIO()
    dumper = YAML(typ="safe")
    dumper.default_flow_style = False
    dumper.width = width
    dumper.dump(doc, out)
    _same_as_pyyaml(out.getvalue())


@settings(max_examples=500, deadline=None)
@given(st.data())
def test_edited_metadata_loads_as_pyyaml_loads_it_or_fails_as_it_does(data: st.DataObject) -> None:
    # Lines and characters of a real file changed at random: whatever the subset takes, it takes as PyYAML does.
    lines = (LOGS / "excalibur-delay-nopc-ros2" / "metadata.yaml").read_text().split("\n")[:40]
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(lines) - 1))
        line = lines[i]
        j = data.draw(st.integers(0, len(line)))
        edit = data.draw(st.sampled_from(["insert", "delete", "indent", "dedent", "duplicate", "replace"]))
        bit = data.draw(st.sampled_from([" ", "-", ":", "'", '"', "#", "[", "]", "{", "}", "0", "7", "a", "~", "\\"]))
        if edit == "insert":
            lines[i] = line[:j] + bit + line[j:]
        elif edit == "delete":
            lines[i] = line[:j] + line[j + 1 :]
        elif edit == "indent":
            lines[i] = " " + line
        elif edit == "dedent":
            lines[i] = line[1:]
        elif edit == "duplicate":
            lines.insert(i, line)
        else:
            lines[i] = line[:j] + data.draw(st.sampled_from(["true", "yes", "null", "''", "[]", "012", "-5", "x y"]))
    _same_as_pyyaml("\n".join(lines) + "\n")


def test_metadata_outside_the_subset_is_read_by_pyyaml_with_its_error(tmp_path: Path) -> None:
    from pocli.errors import RecordingError
    from pocli.io import read

    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    with pytest.raises(RecordingError, match=r"metadata.yaml cannot be read \(while parsing a flow sequence"):
        read(bag)
    assert is_yaml_error(yaml.YAMLError("x")) and not is_yaml_error(ValueError("x"))
    # A comment, then the same document: PyYAML reads it, the same data as without the comment.
    text = (LOGS / "excalibur-delay-nopc-ros2" / "metadata.yaml").read_text()
    assert _typed(load_metadata("# written by hand\n" + text)) == _typed(load_metadata(text))


@pytest.mark.parametrize(
    "text",
    [
        # 700 levels: past the subset's depth (and past where a recursive parser would hit Python's limit).
        "a:\n" + "".join(" " * (2 * i + 2) + f"k{i}:\n" for i in range(700)) + " " * 1402 + "v: 1\n",
        # A double-quoted string wrapped over 8000 lines (re-matching it per line would be quadratic).
        'a: "' + "".join("x" * 40 + "\\\n  " for _ in range(8000)) + 'y"\n',
        # Longer than a writer's metadata.yaml could be.
        "a:\n" + "".join(f"  k{i}: {i}\n" for i in range(100_000)),
    ],
    ids=["deep", "long-wrapped-string", "large"],
)
def test_hostile_but_valid_metadata_goes_to_pyyaml_with_its_data(text: str) -> None:
    """A bag's metadata.yaml past the subset's bounds is PyYAML's to read: the same data, no RecursionError."""
    with pytest.raises(_NotPlainError):
        _Lines(text).document()
    assert load_metadata(text) == yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
