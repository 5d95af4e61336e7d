import json

import numpy as np
import pytest

from twinspect.core import DataFormatError, Pose
from twinspect.pose import read_pose_file

R90 = [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]


def write(tmp_path, obj, name="poses.json"):
    p = tmp_path / name
    p.write_text(json.dumps(obj))
    return p


def test_layouts(tmp_path):
    (p,) = read_pose_file(write(tmp_path, {"R": R90, "t_mm": [1, 2, 3]}))
    assert isinstance(p, Pose) and np.allclose(p.R @ [1, 0, 0], [0, 1, 0]) and np.allclose(p.t_mm, [1, 2, 3])
    (p,) = read_pose_file(write(tmp_path, {"R": np.reshape(R90, (3, 3)).tolist(), "t_mm": [0, 0, 500]}))
    assert np.allclose(p.t_mm, [0, 0, 500])
    many = read_pose_file(write(tmp_path, [{"R": R90, "t_mm": [0, 0, 1]}, {"R": R90, "t_mm": [0, 0, 2]}]))
    assert [q.t_mm[2] for q in many] == [1, 2]
    bop = {"3": [{"cam_R_m2c": R90, "cam_t_m2c": [0, 0, 10], "obj_id": 1},
                 {"cam_R_m2c": R90, "cam_t_m2c": [0, 0, 20], "obj_id": 5}],
           "4": [{"cam_R_m2c": R90, "cam_t_m2c": [0, 0, 30], "obj_id": 5}]}
    path = write(tmp_path, bop)
    assert [q.t_mm[2] for q in read_pose_file(path, im_id=3)] == [10, 20]
    assert [q.t_mm[2] for q in read_pose_file(path, im_id=3, obj_id=5)] == [20]
    with pytest.raises(DataFormatError, match="say which one"):
        read_pose_file(path)
    (p,) = read_pose_file(write(tmp_path, {"cam_R_m2c": R90, "cam_t_m2c": [0, 0, 7]}))
    assert p.t_mm[2] == 7


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ({"R": R90}, "missing the field 't_mm'"),
        ({"R": [1, 0, 0, 0, 1, 0, 0, 0, 2], "t_mm": [0, 0, 0]}, "not a rotation"),
        ({"R": R90[:6], "t_mm": [0, 0, 0]}, "9 values"),
        ({"R": R90, "t_mm": [0, 0]}, "3 values"),
        ({"R": R90, "t_mm": ["a", 0, 0]}, "t_mm"),
        ([1, 2], "expected an object"),
        ("pose", "expected a pose"),
    ],
)
def test_bad_files(tmp_path, content, message):
    with pytest.raises(DataFormatError, match=message):
        read_pose_file(write(tmp_path, content))


def test_missing_and_malformed(tmp_path):
    with pytest.raises(DataFormatError, match="not found"):
        read_pose_file(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(DataFormatError, match="bad.json"):
        read_pose_file(bad)
