"""Hypothesis strategies for the fuzz tests: any JSON, valid documents mutated a few edits away, and their bytes
cut or flipped."""

from __future__ import annotations

import copy
import json
import math
from typing import Any

from hypothesis import strategies as st

ODD_STRINGS = ["", " ", "0", "01", "-1", "1e400", "NaN", "mm", "box", "cylinder", "coil_00", "base_plate", "rle",
               "\x00", "\u202e", "structural", "polygon", "mask", "R", "t_mm", "cam_K", "id", "name"]
ODD_KEYS = ["0", "00", "1", " 1", "-1", "\u0661", "x", "", "R", "t_mm", "cam_R_m2c", "cam_t_m2c", "obj_id", "parts",
            "name", "id", "parent", "images", "annotations", "categories", "segmentation", "verdicts", "defects"]
ODD_NUMBERS = [0, 1, -1, 2**31, 2**63, -(2**63) - 1, 2**64, 10**19, 10**20, 1e308, -1e-320, 0.5, float("nan"),
               float("inf"), float("-inf"), True, False]

scalars = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-(10**20), max_value=10**20),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12), st.sampled_from(ODD_STRINGS),
    st.sampled_from(ODD_NUMBERS),
)
keys = st.one_of(st.text(max_size=8), st.sampled_from(ODD_KEYS))
json_values = st.recursive(
    scalars, lambda inner: st.one_of(st.lists(inner, max_size=6), st.dictionaries(keys, inner, max_size=6)),
    max_leaves=24,
)


def _paths(doc: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path (keys and indices) to a node of ``doc``, the root included."""
    out = [prefix]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, (*prefix, i))
    return out


def _get(doc: Any, path: tuple) -> Any:
    for k in path:
        doc = doc[k]
    return doc


def _set(doc: Any, path: tuple, value: Any) -> Any:
    if not path:
        return value
    _get(doc, path[:-1])[path[-1]] = value
    return doc


def _delete(doc: Any, path: tuple) -> Any:
    if not path:
        return doc
    del _get(doc, path[:-1])[path[-1]]
    return doc


@st.composite
def mutated(draw, seed: Any, max_edits: int = 4) -> Any:
    """``seed`` (a valid document) after 1..max_edits random edits: a node replaced by any JSON or an odd value,
    deleted, duplicated into a list, its type changed, or a key added."""
    doc = copy.deepcopy(seed)
    for _ in range(draw(st.integers(1, max_edits))):
        path = draw(st.sampled_from(_paths(doc)))
        node = _get(doc, path)
        op = draw(st.sampled_from(["replace", "odd", "delete", "wrap", "stringify", "add_key", "grow"]))
        if op == "replace":
            doc = _set(doc, path, draw(json_values))
        elif op == "odd":
            doc = _set(doc, path, draw(st.sampled_from(ODD_NUMBERS + ODD_STRINGS + [None, [], {}])))
        elif op == "delete":
            doc = _delete(doc, path)
        elif op == "wrap":
            doc = _set(doc, path, [node] * draw(st.integers(0, 3)))
        elif op == "stringify":
            doc = _set(doc, path, json.dumps(node) if not isinstance(node, float) or math.isfinite(node) else "1")
        elif op == "add_key" and isinstance(node, dict):
            node[draw(keys)] = draw(json_values)
        elif op == "grow" and isinstance(node, list) and node:
            node.extend(copy.deepcopy(node) * draw(st.integers(1, 3)))
    return doc


@st.composite
def damaged_bytes(draw, seed: Any) -> bytes:
    """The bytes of ``seed`` cut short, or with a few bytes replaced (possibly not UTF-8)."""
    data = bytearray(json.dumps(seed).encode())
    if draw(st.booleans()):
        return bytes(data[: draw(st.integers(0, len(data)))])
    for _ in range(draw(st.integers(1, 3))):
        data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
    return bytes(data)


def documents(seed: Any) -> st.SearchStrategy[bytes]:
    """File contents for a format whose valid example is ``seed``: mostly near-valid documents."""
    as_text = st.one_of(mutated(seed), mutated(seed, max_edits=1), json_values).map(
        lambda d: json.dumps(d).encode())
    return st.one_of(as_text, as_text, as_text, damaged_bytes(seed), st.just(json.dumps(seed).encode()))
