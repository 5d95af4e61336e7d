"""What fuzzing found in ``pose/pose_file.py`` (owned elsewhere; the fix is described in the reliability notes):
a scene_gt-style key that is an integer but not in canonical form, and a non-integer ``obj_id`` under a filter,
escape as KeyError / ValueError instead of a DataFormatError. Strict xfails: they flag when the fix lands."""

import json

import pytest

from twinspect.core import DataFormatError
from twinspect.pose import read_pose_file

POSE = {"R": [1, 0, 0, 0, 1, 0, 0, 0, 1], "t_mm": [0, 0, 450]}


@pytest.mark.xfail(strict=True, raises=KeyError, reason="parse_poses looks up str(int(key)), not the key itself")
@pytest.mark.parametrize("key", ["01", " 1"])
def test_non_canonical_image_key(tmp_path, key):
    (tmp_path / "pose.json").write_text(json.dumps({key: [POSE]}))
    with pytest.raises(DataFormatError):
        read_pose_file(tmp_path / "pose.json")


@pytest.mark.xfail(strict=True, raises=ValueError, reason="parse_poses calls int() on obj_id unchecked")
def test_non_integer_obj_id(tmp_path):
    (tmp_path / "pose.json").write_text(json.dumps([{**POSE, "obj_id": "x"}]))
    with pytest.raises(DataFormatError):
        read_pose_file(tmp_path / "pose.json", obj_id=1)
