"""defects.json values that used to be accepted or stopped a run without naming the file: part references the
assembly does not have, a string ``iscrowd``, ids beyond 64 bits, an image 1e9 px high, 5000-deep nesting."""

from __future__ import annotations

import json

import pytest

from twinspect.annotations import check_defects, read_defects, validate_dataset
from twinspect.core.errors import AnnotationError

PARTS = [f"coil_{i:02d}" for i in range(12)]  # the synthetic annotation dataset names part i "coil_0i"


def _ann(data, ann_id):
    return next(a for a in data["annotations"] if a["id"] == ann_id)


CASES = {
    "index -1 with an unknown name": (lambda d: _ann(d, 1).update(part={"index": -1, "name": "nope"}),
                                      "annotation 1: part.name: expected no name for index -1"),
    "index 99 with an unknown name": (lambda d: _ann(d, 1).update(part={"index": 99, "name": "nope"}),
                                      "annotation 1: part.index: expected a part index of the assembly (0..11"),
    "name of another part": (lambda d: _ann(d, 1).update(part={"index": 3, "name": "coil_05"}),
                             "annotation 1: part.name: expected the name of part 3, 'coil_03', got 'coil_05'"),
    "swapped with no part": (lambda d: _ann(d, 4)["attributes"].update(swapped_with="coil_99"),
                             "annotation 4: attributes.swapped_with: expected the name or index of a part"),
    "iscrowd as a string": (lambda d: _ann(d, 2).update(iscrowd="0"), "annotation 2: iscrowd: expected 0 or 1"),
    "image_id 2^63": (lambda d: _ann(d, 3).update(image_id=2**63),
                      "annotation 3: image_id: expected less than or equal to 9223372036854775807"),
    "annotation id 2^63": (lambda d: _ann(d, 3).update(id=2**63), "id: expected less than or equal"),
    "image 1e9 px high": (lambda d: d["images"][0].update(height=10**9),
                          "images[0].height: expected less than or equal to 65535, got 1000000000"),
    "image of 2^30 px": (lambda d: d["images"][0].update(height=32768, width=32768),
                         "images[0]: expected an image of at most 268435456 px"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_values_name_file_and_field(dataset, edit_json, case):
    change, message = CASES[case]
    edit_json(dataset.scene0, change)
    _, issues = check_defects(dataset.scene0, parts=PARTS)
    assert issues and all(i.file == str(dataset.scene0) for i in issues)
    text = "\n".join(str(i) for i in issues)
    assert message in text, text
    with pytest.raises(AnnotationError, match=str(dataset.scene0)):
        read_defects(dataset.scene0, parts=PARTS)


def test_valid_file_with_parts(dataset):
    assert read_defects(dataset.scene0, parts=PARTS).annotations
    without_parts = check_defects(dataset.scene0)  # no assembly: part references are not checked
    assert without_parts[1] == ()


def test_polygons_on_a_huge_image_do_not_stop_validation(dataset, edit_json):
    """The RLE of a rasterised polygon overflowed on an image 1e9 px high: now the size is refused first."""
    edit_json(dataset.scene0, lambda d: [im.update(height=60000, width=60000) for im in d["images"]])
    _, issues = check_defects(dataset.scene0)
    assert any("images[0]" in str(i) for i in issues)


def test_deep_defects_file(dataset):
    dataset.scene0.write_text('{"images": ' + "[" * 5000 + "]" * 5000 + "}")
    _, issues = check_defects(dataset.scene0)
    assert [i.field for i in issues] == ["(file)"] and "nested too deep" in issues[0].message
    dataset.scene0.write_text("")
    assert "file is empty" in check_defects(dataset.scene0)[1][0].message


def test_validate_dataset_checks_parts_against_the_assembly(dataset, edit_json):
    (dataset.root / "models").mkdir()
    (dataset.root / "models" / "assembly.json").write_text(json.dumps({"parts": [{"name": n} for n in PARTS]}))
    assert validate_dataset(dataset.root).ok
    edit_json(dataset.scene0, CASES["index 99 with an unknown name"][0])
    report = validate_dataset(dataset.root)
    assert [i.field for i in report.issues] == ["part.index"]
