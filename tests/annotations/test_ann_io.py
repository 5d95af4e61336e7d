"""Reading, writing and building defects.json; compatibility with pycocotools."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pycocotools.coco import COCO

from tests.annotations.synthetic import HEIGHT, WIDTH, rect_mask
from twinspect.annotations import (
    DefectFile,
    ImageEntry,
    PartRef,
    RleSegmentation,
    build_annotation,
    json_schema,
    new_defect_file,
    read_defects,
    write_defects,
)
from twinspect.core.errors import AnnotationError

# pycocotools decode with numpy 2 warns about __array__(copy=...); not ours to fix
pytestmark = pytest.mark.filterwarnings("ignore:__array__ implementation:DeprecationWarning")


def test_round_trip(dataset, tmp_path):
    first = read_defects(dataset.scene0)
    assert isinstance(first, DefectFile)
    assert [a.id for a in first.annotations] == [1, 2, 3, 4, 5]
    copy = write_defects(tmp_path / "copy" / "defects.json", first)
    again = read_defects(copy)
    assert again == first
    assert copy.read_text() == dataset.scene0.read_text()
    assert not [p for p in copy.parent.iterdir() if p.name != "defects.json"]  # no temp file left
    raw = json.loads(copy.read_text())
    crack = raw["annotations"][0]
    assert "score" not in crack  # ground truth has no score
    assert crack["part"] == {"index": 3, "name": "coil_03"}
    assert crack["attributes"] == {"depth_mm": 3.0}
    assert raw["images"][0] == {
        "id": 0, "file_name": "rgb/000000.png", "width": WIDTH, "height": HEIGHT, "scene_id": 0, "im_id": 0
    }


def test_pycocotools_loads_every_file(dataset):
    for path in (dataset.scene0, dataset.scene1):
        coco = COCO(str(path))
        assert len(coco.getImgIds()) >= 1
    coco = COCO(str(dataset.scene0))
    assert sorted(coco.getCatIds()) == list(range(1, 9))
    for ann_id, source in dataset.masks.items():
        ann = coco.loadAnns([ann_id])[0]
        decoded = coco.annToMask(ann).astype(bool)
        if ann["category_id"] in (3, 4):  # structural: RLE, exact
            np.testing.assert_array_equal(decoded, source)
            assert isinstance(ann["segmentation"]["counts"], str)
        else:  # logical: polygons
            assert isinstance(ann["segmentation"], list)
            iou = (decoded & source).sum() / (decoded | source).sum()
            assert iou > 0.95
        assert ann["area"] == decoded.sum()


def test_build_annotation_geometry_by_category():
    mask = rect_mask(10, 20, 5, 25)
    crack = build_annotation(mask, "crack", annotation_id=7, image_id=0, part=PartRef(index=2, name="coil_02"))
    assert isinstance(crack.segmentation, RleSegmentation) and crack.segmentation.size == [HEIGHT, WIDTH]
    assert crack.area == 200.0 and crack.bbox == [5.0, 10.0, 20.0, 10.0] and crack.category_id == 4
    assert crack.score is None and crack.iscrowd == 0
    pred = build_annotation(mask, 5, annotation_id=8, image_id=0, score=0.75, attributes={"offset_mm": -1.5})
    assert pred.segmentation == [[5.0, 10.0, 5.0, 20.0, 25.0, 20.0, 25.0, 10.0]]
    assert pred.part == PartRef(index=-1, name=None)
    assert pred.score == 0.75 and pred.attributes.offset_mm == -1.5
    dumped = pred.model_dump(mode="json")
    assert dumped["part"] == {"index": -1, "name": None} and dumped["attributes"] == {"offset_mm": -1.5}
    extra = build_annotation(mask, "color", annotation_id=9, image_id=0, attributes={
        "expected_color_rgb": [200, 40, 40], "observed_color_rgb": [40, 40, 200], "note": "operator"})
    assert extra.model_dump(mode="json")["attributes"]["note"] == "operator"


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"category": "scratch"}, "scratch"),
        ({"mask": np.zeros((HEIGHT, WIDTH), bool)}, "non-empty"),
        ({"score": 1.5}, "score"),
        ({"attributes": {"depth_mm": -1.0}}, "depth_mm"),
        ({"attributes": {"observed_color_rgb": [1, 2]}}, "observed_color_rgb"),
    ],
)
def test_build_annotation_rejects(kwargs, word):
    args = {"mask": rect_mask(1, 5, 1, 5), "category": "crack", **kwargs}
    with pytest.raises((AnnotationError, ValueError), match=word):
        build_annotation(args.pop("mask"), args.pop("category"), annotation_id=1, image_id=0, **args)


def test_write_refuses_invalid_content(tmp_path):
    ann = build_annotation(rect_mask(1, 5, 1, 5), "crack", annotation_id=1, image_id=3)
    image = ImageEntry(id=0, file_name="rgb/000000.png", width=WIDTH, height=HEIGHT, scene_id=0, im_id=0)
    target = tmp_path / "defects.json"
    with pytest.raises(AnnotationError, match="annotation 1: image_id"):
        write_defects(target, new_defect_file([image], [ann]))
    assert not target.exists() and not list(tmp_path.iterdir())


def test_json_schema_accepts_written_files(dataset):
    jsonschema = pytest.importorskip("jsonschema")
    schema = json_schema()
    assert schema["$schema"].endswith("2020-12/schema")
    assert set(schema["required"]) == {"images", "annotations", "categories"}
    for path in (dataset.scene0, dataset.scene1):
        jsonschema.validate(json.loads(path.read_text()), schema)
    bad = json.loads(dataset.scene0.read_text())
    del bad["annotations"][0]["bbox"]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, schema)


def test_golden_file(tmp_path):
    """The exact bytes of a small file: one RLE crack (ground truth) and one polygon existence (prediction)."""
    golden = Path(__file__).with_name("golden_defects.json")
    mask = rect_mask(10, 20, 5, 25)
    image = ImageEntry(id=0, file_name="rgb/000000.png", width=WIDTH, height=HEIGHT, scene_id=0, im_id=0)
    crack = build_annotation(mask, "crack", annotation_id=1, image_id=0, part=(3, "coil_03"),
                             attributes={"depth_mm": 10.0})
    missing = build_annotation(mask, "existence", annotation_id=2, image_id=0, part=(7, "coil_07"), score=0.9)
    out = write_defects(tmp_path / "defects.json", new_defect_file([image], [crack, missing]))
    assert out.read_text() == golden.read_text()
    assert read_defects(golden).annotations == [crack, missing]
