"""Dataset validation, statistics and flattening to one COCO file."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pycocotools.coco import COCO

from tests.annotations.synthetic import rect_mask
from twinspect.annotations import (
    CategoryTree,
    ImageEntry,
    build_annotation,
    dataset_stats,
    new_defect_file,
    read_defects,
    to_flat_coco,
    validate_dataset,
    write_defects,
    write_json_atomic,
)
from twinspect.core.errors import AnnotationError

# pycocotools decode with numpy 2 warns about __array__(copy=...); not ours to fix
pytestmark = pytest.mark.filterwarnings("ignore:__array__ implementation:DeprecationWarning")


def test_valid_dataset(dataset):
    report = validate_dataset(dataset.root)
    assert report.ok, report.lines()
    assert report.files_checked == 2
    assert report.to_dict() == {"root": str(dataset.root), "ok": True, "files_checked": 2, "issues": []}


def test_errors_are_collected_across_files(dataset, edit_json):
    edit_json(dataset.scene0, lambda d: d["annotations"][0].update(category_id=99))
    edit_json(dataset.scene1, lambda d: d["images"][0].update(width=65))
    (dataset.root / "scenes" / "000000" / "rgb" / "000001.png").unlink()
    report = validate_dataset(dataset.root)
    found = {(i.file.split("scenes/")[-1], i.annotation_id, i.field) for i in report.issues}
    assert found == {
        ("000000/defects.json", 1, "category_id"),
        ("000001/defects.json", None, "images[0].width"),
    }
    edit_json(dataset.scene0, lambda d: d["annotations"][0].update(category_id=4))
    report = validate_dataset(dataset.root)
    assert [(i.field, "no such file" in i.message) for i in report.issues] == [
        ("images[1].file_name", True),
        ("images[0].width", False),
    ]
    assert "000001.png" in str(report.issues[0])
    assert "64x48" in report.issues[1].message and "65x48" in report.issues[1].message


def test_scene_id_and_format_version_are_checked(dataset, edit_json):
    edit_json(dataset.scene1, lambda d: d["images"][0].update(scene_id=4))
    (dataset.root / "dataset_info.json").write_text(json.dumps({"format_version": "2.0"}))
    report = validate_dataset(dataset.root)
    assert sorted(i.field for i in report.issues) == ["format_version", "images[0].scene_id"]


def test_missing_dataset_raises(tmp_path):
    with pytest.raises(AnnotationError, match="no such folder"):
        validate_dataset(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    report = validate_dataset(tmp_path / "empty")
    assert not report.ok and "scenes" in str(report.issues[0])


def test_user_category_scratch_is_a_mask(dataset):
    (dataset.root / "defect_categories.json").write_text(
        json.dumps([{"id": 9, "name": "scratch", "parent": "structural"}])
    )
    tree = CategoryTree.for_dataset(dataset.root)
    assert tree.geometry_of("scratch") == "mask" and tree.root_of("scratch").name == "structural"
    mask = rect_mask(2, 4, 10, 30)
    scratch = build_annotation(mask, "scratch", annotation_id=1, image_id=0, part=(4, "coil_04"), categories=tree)
    assert scratch.is_rle
    image = ImageEntry(id=0, file_name="rgb/000000.png", width=64, height=48, scene_id=1, im_id=0)
    write_defects(dataset.scene1, new_defect_file([image], [scratch], categories=tree), categories=tree)
    assert validate_dataset(dataset.root).ok
    assert read_defects(dataset.scene1, tree).annotations[0].category_id == 9
    with pytest.raises(AnnotationError, match=r"categories\[8\].id: category 'scratch' is not in the category tree"):
        read_defects(dataset.scene1)  # the default tree does not know 'scratch'
    stats = dataset_stats(dataset.root)
    assert stats["annotations_per_category"]["scratch"] == 1
    assert stats["annotations_per_supercategory"] == {"structural": 3, "logical": 3}
    # as a polygon it is rejected
    raw = json.loads(dataset.scene1.read_text())
    raw["annotations"][0]["segmentation"] = [[10.0, 2.0, 30.0, 2.0, 30.0, 4.0, 10.0, 4.0]]
    write_json_atomic(dataset.scene1, raw)
    report = validate_dataset(dataset.root)
    assert [(i.annotation_id, i.field) for i in report.issues] == [(1, "segmentation")]
    assert "scratch" in report.issues[0].message and "structural" in report.issues[0].message


def test_stats(dataset):
    stats = dataset_stats(dataset.root)
    assert stats["format_version"] == "1.0"
    assert (stats["scenes"], stats["images"], stats["annotations"], stats["predictions"]) == (2, 3, 5, 0)
    assert stats["annotations_per_category"] == {
        "structural": 0, "logical": 0, "deformation": 1, "crack": 1,
        "existence": 1, "position": 0, "type": 2, "color": 0,
    }
    assert stats["annotations_per_supercategory"] == {"structural": 2, "logical": 3}
    assert stats["annotations_per_scene"] == {"000000": 5, "000001": 0}
    assert stats["images_with_multiple_logical"] == 1  # image 1: two swapped coils
    assert stats["scenes_with_multiple_logical"] == 1
    assert stats["defect_free_images"] == 1 and stats["defect_free_scenes"] == 1
    means = stats["mean_area_px_per_category"]
    assert set(means) == {"deformation", "crack", "existence", "type"}
    assert means["existence"] == 12 * 15 and means["type"] == 160.0
    assert means["crack"] == float(dataset.masks[1].sum())
    json.dumps(stats)


def test_stats_refuse_invalid_dataset(dataset, edit_json):
    edit_json(dataset.scene0, lambda d: d["annotations"][0].pop("area"))
    with pytest.raises(AnnotationError, match="annotation 1: area"):
        dataset_stats(dataset.root)


def test_flatten_loads_with_pycocotools(dataset, tmp_path):
    flat = to_flat_coco(dataset.root)
    assert [im["id"] for im in flat["images"]] == [1, 2, 3]
    assert [a["id"] for a in flat["annotations"]] == [1, 2, 3, 4, 5]
    assert [im["file_name"] for im in flat["images"]] == [
        "scenes/000000/rgb/000000.png", "scenes/000000/rgb/000001.png", "scenes/000001/rgb/000000.png"
    ]
    assert all((dataset.root / im["file_name"]).is_file() for im in flat["images"])
    assert [a["image_id"] for a in flat["annotations"]] == [1, 1, 1, 2, 2]
    assert {c["name"]: c["supercategory"] for c in flat["categories"]}["crack"] == "structural"
    out = write_json_atomic(tmp_path / "flat.json", flat, coco_layout=True)
    coco = COCO(str(out))
    assert len(coco.getImgIds()) == 3 and len(coco.getAnnIds()) == 5
    assert coco.getAnnIds(imgIds=[2]) == [4, 5]
    crack = coco.loadAnns([1])[0]
    np.testing.assert_array_equal(coco.annToMask(crack).astype(bool), dataset.masks[1])
    assert coco.loadCats([4])[0]["supercategory"] == "structural"
