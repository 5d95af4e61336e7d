"""Every validation failure names the file, the annotation id and the field."""

from __future__ import annotations

import json

import pytest

from tests.annotations.synthetic import HEIGHT, WIDTH
from twinspect.annotations import CategoryTree, check_defects, mask_to_rle, read_defects, validate_dataset
from twinspect.core.errors import AnnotationError, TwinspectError


def _ann(data, ann_id):
    return next(a for a in data["annotations"] if a["id"] == ann_id)


def _empty_rle():
    import numpy as np

    return mask_to_rle(np.zeros((HEIGHT, WIDTH), bool))


def _wrong_size_rle():
    import numpy as np

    return mask_to_rle(np.ones((HEIGHT + 1, WIDTH), bool))


BAD_CASES = {
    "missing field": (lambda d: _ann(d, 3).pop("bbox"), 3, "bbox", "missing"),
    "missing part": (lambda d: _ann(d, 1).pop("part"), 1, "part", "missing"),
    "polygon with 2 points": (lambda d: _ann(d, 3).update(segmentation=[[1.0, 1.0, 10.0, 10.0]]), 3,
                              "segmentation[0]", "3 points"),
    "odd coordinates": (lambda d: _ann(d, 4).update(segmentation=[[1.0, 1.0, 10.0, 10.0, 5.0, 5.0, 7.0]]), 4,
                        "segmentation[0]", "even"),
    "RLE of the wrong size": (lambda d: _ann(d, 1).update(segmentation=_wrong_size_rle()), 1,
                              "segmentation.size", f"[{HEIGHT}, {WIDTH}]"),
    "RLE that does not decode": (lambda d: _ann(d, 2)["segmentation"].update(counts="0!"), 2,
                                 "segmentation.counts", "decode"),
    "unknown category id": (lambda d: _ann(d, 2).update(category_id=99), 2, "category_id", "99"),
    "duplicate id": (lambda d: _ann(d, 2).update(id=1), 1, "id", "duplicate"),
    "unknown image": (lambda d: _ann(d, 4).update(image_id=7), 4, "image_id", "7"),
    "structural as polygon": (lambda d: _ann(d, 1).update(segmentation=_ann(d, 3)["segmentation"]), 1,
                              "segmentation", "RLE"),
    "logical as RLE": (lambda d: _ann(d, 3).update(segmentation=_ann(d, 1)["segmentation"]), 3,
                       "segmentation", "polygons"),
    "outside the image": (lambda d: _ann(d, 5).update(segmentation=[[0.0, 0.0, 70.0, 0.0, 70.0, 10.0]]), 5,
                          "segmentation[0]", "x in [-1, 65]"),
    "empty mask": (lambda d: _ann(d, 2).update(segmentation=_empty_rle()), 2, "segmentation", "0 pixels"),
    "score out of range": (lambda d: _ann(d, 4).update(score=1.5), 4, "score", "1.5"),
    "stale area": (lambda d: _ann(d, 4).update(area=10.0), 4, "area", "160"),
    "stale bbox": (lambda d: _ann(d, 4).update(bbox=[0.0, 0.0, 5.0, 5.0]), 4, "bbox", "[x, y, w, h]"),
    "string id": (lambda d: _ann(d, 5).update(image_id="1"), 5, "image_id", "integer"),
    "unknown field": (lambda d: _ann(d, 5).update(colour="red"), 5, "colour", "unknown field"),
    "bad segmentation type": (lambda d: _ann(d, 5).update(segmentation="x"), 5, "segmentation", "RLE object"),
    "bad color": (lambda d: _ann(d, 5)["attributes"].update(observed_color_rgb=[1, 2, 300]), 5,
                  "attributes.observed_color_rgb[2]", "255"),
}


@pytest.mark.parametrize("case", list(BAD_CASES))
def test_bad_annotation_is_named(dataset, edit_json, case):
    mutate, ann_id, field, word = BAD_CASES[case]
    edit_json(dataset.scene0, mutate)
    with pytest.raises(AnnotationError) as info:
        read_defects(dataset.scene0)
    assert isinstance(info.value, TwinspectError)
    lines = [line for line in str(info.value).splitlines() if f"annotation {ann_id}: {field}:" in line]
    assert lines, str(info.value)
    assert "000000" in lines[0] and "defects.json" in lines[0]
    assert word in lines[0], lines[0]
    assert "expected" in lines[0] and "got" in lines[0], lines[0]


def test_all_problems_are_collected(dataset, edit_json):
    def mutate(d):
        _ann(d, 1).pop("bbox")
        _ann(d, 2).update(category_id=99)
        _ann(d, 3).update(segmentation=[[1.0, 1.0, 2.0, 2.0]])

    edit_json(dataset.scene0, mutate)
    defect_file, issues = check_defects(dataset.scene0)
    assert defect_file is None
    assert {(i.annotation_id, i.field) for i in issues} == {(1, "bbox"), (2, "category_id"), (3, "segmentation[0]")}


def test_annotation_without_id_names_its_index(dataset, edit_json):
    edit_json(dataset.scene0, lambda d: _ann(d, 2).pop("id"))
    with pytest.raises(AnnotationError, match=r"defects.json: annotations\[1\].id: missing"):
        read_defects(dataset.scene0)


def test_file_level_problems(dataset, edit_json, tmp_path):
    edit_json(dataset.scene0, lambda d: d["images"][1].update(id=0))
    with pytest.raises(AnnotationError, match=r"images\[1\].id: duplicate image id"):
        read_defects(dataset.scene0)
    edit_json(dataset.scene1, lambda d: d.pop("categories"))
    with pytest.raises(AnnotationError, match="000001.*categories: missing"):
        read_defects(dataset.scene1)
    bad = tmp_path / "defects.json"
    bad.write_text("{not json")
    with pytest.raises(AnnotationError, match="valid JSON"):
        read_defects(bad)
    with pytest.raises(AnnotationError, match="no such file"):
        read_defects(tmp_path / "missing.json")


def test_file_categories_must_agree_with_the_tree(dataset, edit_json):
    edit_json(dataset.scene0, lambda d: d["categories"][3].update(geometry="polygon"))
    with pytest.raises(AnnotationError, match=r"categories\[3\].geometry.*expected 'mask', got 'polygon'"):
        read_defects(dataset.scene0)


def test_category_cycle_in_dataset(dataset):
    (dataset.root / "defect_categories.json").write_text(json.dumps([
        {"id": 9, "name": "scratch", "parent": "groove"},
        {"id": 10, "name": "groove", "parent": "scratch"},
    ]))
    report = validate_dataset(dataset.root)
    assert not report.ok
    (issue,) = report.issues
    text = str(issue)
    assert "defect_categories.json" in text and "scratch" in text and "groove" in text and "cycle" in text
    assert "[0].parent" in text
    with pytest.raises(AnnotationError, match="cycle"):
        CategoryTree.for_dataset(dataset.root)
