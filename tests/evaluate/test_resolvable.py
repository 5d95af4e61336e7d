"""Ground-truth defects below a frame's detection limits: sizes from scene_info, the comparison, the split."""

import math

import pytest

from twinspect.evaluate.resolvable import defect_part, defect_size, resolvable

LIMITS = {"crack_width_mm": 4.0, "crack_depth_mm": 2.5, "blob_volume_cm3": 0.07, "offset_mm": 4.0}


def test_part_index_from_either_layout():
    assert defect_part({"coil": 4}) == 5
    assert defect_part({"part": 4, "coil": 9}) == 4


def test_sizes_from_the_recorded_measurements():
    crack = {"category": "crack", "depth_mm": 10.0, "measured": {"depth_mm": 9.5, "width_mm": 2.0}}
    assert defect_size(crack, 10.0) == {"width_mm": 2.0, "depth_mm": 9.5}
    blob = {"category": "deformation", "volume_cm3": 1.0, "measured": {"volume_cm3": 1.04}}
    assert defect_size(blob, 10.0) == {"volume_cm3": 1.04}
    turn = {"category": "position", "offset_mm": [3.0, 4.0], "rotation_deg": -60.0, "measured": {}}
    assert defect_size(turn, 10.0)["rim_mm"] == pytest.approx(5.0 + 2 * 10.0 * math.sin(math.radians(30)))
    assert defect_size({"category": "type", "swapped_with": 3}, 10.0) == {}


@pytest.mark.parametrize(("category", "size", "expected"), [
    ("crack", {"width_mm": 2.0, "depth_mm": 10.0}, False),   # narrower than the frame resolves
    ("crack", {"width_mm": 6.0, "depth_mm": 2.0}, False),    # shallower
    ("crack", {"width_mm": 6.0, "depth_mm": 10.0}, True),
    ("crack", {"depth_mm": 10.0}, True),                     # width not recorded: counted
    ("deformation", {"volume_cm3": 0.05}, False),
    ("deformation", {"volume_cm3": 1.0}, True),
    ("position", {"rim_mm": 3.5}, False),
    ("position", {"rim_mm": 6.0}, True),
    ("existence", {}, True),
])
def test_resolvable_against_the_limits(category, size, expected):
    assert resolvable(category, size, LIMITS) is expected


def test_unknown_limits_count_the_defect():
    assert resolvable("crack", {"width_mm": 0.1, "depth_mm": 0.1}, None)
    assert resolvable("crack", {"width_mm": 0.1, "depth_mm": 0.1}, {})


def test_a_frame_result_marks_the_parts_below_its_limits():
    from twinspect.evaluate.defects import _below_limits

    res = {"verdicts": [{"part_index": 1, "verdict": "ok", "evidence": {"limits": LIMITS}},
                        {"part_index": 2, "verdict": "ok", "evidence": {"limits": LIMITS}},
                        {"part_index": 3, "verdict": "unknown", "evidence": {}}]}
    sizes = {1: ("crack", {"width_mm": 2.0, "depth_mm": 10.0}), 2: ("crack", {"width_mm": 5.0, "depth_mm": 10.0}),
             3: ("crack", {"width_mm": 1.0, "depth_mm": 1.0})}
    assert _below_limits(res, sizes) == {1}
