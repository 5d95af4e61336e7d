"""The one JSON loader: size, nesting and integer limits; every failure a TwinspectError naming the file."""

import json

import pytest

from twinspect.core import DataFormatError, ModelError
from twinspect.io.jsonio import MAX_JSON_DEPTH, load_json, parse_json


def _write(tmp_path, text, name="f.json", mode="w"):
    p = tmp_path / name
    if mode == "wb":
        p.write_bytes(text)
    else:
        p.write_text(text, encoding="utf-8")
    return p


@pytest.mark.parametrize("opener, closer", [("[", "]"), ('{"a":', "}")])
def test_5000_deep_is_an_error_not_a_recursion_error(tmp_path, opener, closer):
    p = _write(tmp_path, opener * 5000 + "1" + closer * 5000)
    with pytest.raises(DataFormatError, match=r"f\.json.*nested too deep"):
        load_json(p)


def test_depth_limit_is_exact_and_names_the_field(tmp_path):
    ok = "[" * MAX_JSON_DEPTH + "]" * MAX_JSON_DEPTH
    assert parse_json(ok, "x") is not None
    deep = {"images": [{"a": "[" * 0}]}
    node = deep["images"][0]
    for _ in range(MAX_JSON_DEPTH):
        node["a"] = {}
        node = node["a"]
    with pytest.raises(DataFormatError, match=r"f\.json: images\[0\]\.a\.a\.a\.a\.\.\.: JSON nested too deep"):
        load_json(_write(tmp_path, json.dumps(deep)))


@pytest.mark.parametrize("content, message", [
    (b"", "file is empty"),
    (b"  \n", "file is empty"),
    (b"{bad", "not valid JSON: Expecting property name"),
    (b'{"a": "\xff"}', r"not UTF-8 text \(byte 7"),
    (b"[" + b"1" * 25 + b"]", "integer of 25 digits"),
    (b"[" + b"9" * 5000 + b"]", "integer of 5000 digits"),
])
def test_broken_files_name_the_file(tmp_path, content, message):
    with pytest.raises(DataFormatError, match=message) as info:
        load_json(_write(tmp_path, content, mode="wb"))
    assert str(info.value).startswith(str(tmp_path / "f.json"))


def test_missing_folder_and_oversized(tmp_path):
    with pytest.raises(DataFormatError, match="camera file not found"):
        load_json(tmp_path / "nope.json", what="camera file")
    with pytest.raises(DataFormatError, match="is a folder"):
        load_json(tmp_path)
    p = _write(tmp_path, json.dumps(list(range(100))))
    with pytest.raises(DataFormatError, match="expected a JSON file of at most 10 bytes"):
        load_json(p, max_bytes=10)


def test_error_class_bom_nan_and_64_bit_ints(tmp_path):
    with pytest.raises(ModelError):
        load_json(_write(tmp_path, "[1,"), error=ModelError)
    assert load_json(_write(tmp_path, "\ufeff[1]")) == [1]
    v = load_json(_write(tmp_path, f"[NaN, Infinity, {2**64 - 1}, -{2**63}]"))
    assert v[0] != v[0] and v[1] == float("inf") and v[2] == 2**64 - 1 and v[3] == -(2**63)
