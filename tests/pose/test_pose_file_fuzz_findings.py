"""What fuzzing found in ``pose/pose_file.py``: a scene_gt-style key that is an integer but not in canonical form,
and a non-integer ``obj_id`` under a filter, escaped as KeyError / ValueError; both are a DataFormatError now."""

import json

import pytest

from twinspect.core import DataFormatError
from twinspect.pose import read_pose_file

POSE = {"R": [1, 0, 0, 0, 1, 0, 0, 0, 1], "t_mm": [0, 0, 450]}


@pytest.mark.parametrize("key", ["01", " 1", "+1", "-1", "1.0"])
def test_non_canonical_image_key(tmp_path, key):
    (tmp_path / "pose.json").write_text(json.dumps({key: [POSE]}))
    with pytest.raises(DataFormatError, match="keyed by image id"):
        read_pose_file(tmp_path / "pose.json")


@pytest.mark.parametrize("oid", ["x", "1", 1.5, True, None])
def test_non_integer_obj_id(tmp_path, oid):
    (tmp_path / "pose.json").write_text(json.dumps([{**POSE, "obj_id": oid}]))
    with pytest.raises(DataFormatError, match="obj_id: expected an integer"):
        read_pose_file(tmp_path / "pose.json", obj_id=1)


def test_canonical_keys_and_ids_still_read(tmp_path):
    (tmp_path / "pose.json").write_text(json.dumps({"0": [{**POSE, "obj_id": 2}], "10": [{**POSE, "obj_id": 1}]}))
    assert len(read_pose_file(tmp_path / "pose.json", im_id=10, obj_id=1)) == 1
    assert read_pose_file(tmp_path / "pose.json", im_id=0, obj_id=1) == []
