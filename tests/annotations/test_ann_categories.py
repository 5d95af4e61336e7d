"""The defect category tree: default nodes, user extensions, and what validation rejects."""

from __future__ import annotations

import json

import pytest

from twinspect.annotations import CategoryTree, check_category_file
from twinspect.core.errors import AnnotationError


def test_default_tree_shape():
    tree = CategoryTree.default()
    assert tree.names == ("structural", "logical", "deformation", "crack", "existence", "position", "type", "color")
    assert [c.name for c in tree.roots] == ["structural", "logical"]
    assert tree.root_of("crack").name == "structural"
    assert tree.root_of(8).name == "logical"
    assert tree.root_of("logical").name == "logical"
    assert tree.geometry_of("deformation") == "mask"
    assert tree.geometry_of(5) == "polygon"
    assert tree.get("type").supercategory == "logical"
    assert tree.get("structural").parent_id is None and tree.get("crack").parent_id == 1
    assert [c.name for c in tree.descendants("structural")] == ["deformation", "crack"]
    assert tree.leaf_names == ("deformation", "crack", "existence", "position", "type", "color")
    assert tree.is_under("crack", "structural") and not tree.is_under("crack", "logical")
    assert "crack" in tree and 3 in tree and "scratch" not in tree and 99 not in tree
    coco = tree.to_coco()
    assert coco[3] == {"id": 4, "name": "crack", "supercategory": "structural", "parent_id": 1, "geometry": "mask"}


def test_unknown_lookup_names_the_key():
    with pytest.raises(AnnotationError, match="'scratch'"):
        CategoryTree.default().get("scratch")


def test_user_nodes_extend_the_tree(tmp_path):
    user = tmp_path / "defect_categories.json"
    nodes = [
        {"id": 9, "name": "scratch", "parent": "structural"},
        {"id": 10, "name": "deep_scratch", "parent": 9},
        {"id": 11, "name": "label", "parent": None, "geometry": "polygon"},
        {"id": 12, "name": "label_missing", "parent": "label"},
    ]
    user.write_text(json.dumps(nodes))
    tree = CategoryTree.load(user)
    assert tree.geometry_of("scratch") == "mask" and tree.geometry_of("deep_scratch") == "mask"
    assert tree.get("deep_scratch").supercategory == "structural"
    assert tree.get("deep_scratch").parent_id == 9
    assert [c.name for c in tree.descendants("structural")] == ["deformation", "crack", "scratch", "deep_scratch"]
    assert tree.geometry_of("label_missing") == "polygon"
    assert CategoryTree.for_dataset(tmp_path).names == tree.names
    assert tree.with_nodes([]).names == tree.names
    assert CategoryTree.default().with_nodes(nodes[:1]).get("scratch").geometry == "mask"


@pytest.mark.parametrize(
    ("nodes", "words"),
    [
        ([{"id": 3, "name": "scratch", "parent": "structural"}], ["[0].id", "duplicate id", "deformation"]),
        ([{"id": 9, "name": "crack", "parent": "structural"}], ["[0].name", "duplicate name", "'crack'"]),
        ([{"id": 9, "name": "scratch", "parent": "surface"}], ["[0].parent", "unknown parent", "'surface'"]),
        ([{"id": 9, "name": "scratch", "parent": 42}], ["[0].parent", "unknown parent", "42"]),
        ([{"id": 9, "name": "scratch"}], ["[0].parent", "missing"]),
        ([{"id": 9, "name": "scratch", "parent": None}], ["[0].geometry", "root needs a geometry"]),
        ([{"id": 9, "name": "scratch", "parent": "crack", "geometry": "polygon"}], ["[0].geometry", "'mask'"]),
        ([{"id": 9, "name": "scratch", "parent": "crack", "colour": 1}], ["[0].colour", "unknown key"]),
        ([{"id": "9", "name": "scratch", "parent": "crack"}], ["[0].id", "integer"]),
        ({"id": 9}, ["(root)", "JSON list"]),
    ],
)
def test_bad_user_nodes_are_named(tmp_path, nodes, words):
    user = tmp_path / "defect_categories.json"
    user.write_text(json.dumps(nodes))
    with pytest.raises(AnnotationError) as info:
        CategoryTree.load(user)
    message = str(info.value)
    assert "defect_categories.json" in message
    for word in words:
        assert word in message, message
    assert "expected" in message


def test_cycle_names_every_node(tmp_path):
    user = tmp_path / "defect_categories.json"
    user.write_text(json.dumps([
        {"id": 9, "name": "dent", "parent": "bump"},
        {"id": 10, "name": "bump", "parent": "ridge"},
        {"id": 11, "name": "ridge", "parent": "dent"},
        {"id": 12, "name": "self_loop", "parent": 12},
        {"id": 13, "name": "below_cycle", "parent": "dent"},
    ]))
    tree, issues = check_category_file(user)
    assert tree is None
    cycles = [str(i) for i in issues if "cycle" in i.message]
    assert len(cycles) == 2, issues
    assert all(name in cycles[0] for name in ("dent", "bump", "ridge")) and "below_cycle" not in cycles[0]
    assert "self_loop" in cycles[1]
    assert all("defect_categories.json" in c for c in cycles)


def test_missing_or_broken_file(tmp_path):
    with pytest.raises(AnnotationError, match="no such file"):
        CategoryTree.load(tmp_path / "nope.json")
    (tmp_path / "bad.json").write_text("[{")
    with pytest.raises(AnnotationError, match="bad.json.*valid JSON"):
        CategoryTree.load(tmp_path / "bad.json")
