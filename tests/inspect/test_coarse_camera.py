"""A coarse camera (a Kinect-class sensor at QVGA, 2.2 mm per pixel at 0.6 m): the crack rule's least area in
mm^2 is under one pixel there, and flying pixels at the coils' depth edges must not become cracks."""

import numpy as np
import pytest

from twinspect.core.frame import RGBDFrame
from twinspect.inspect import Inspector
from twinspect.inspect.window import decimate_frame
from twinspect.synth import SynthConfig, sensor_profile
from twinspect.synth.dataset import simulate_view
from twinspect.synth.motor import assemble, motor_parts


@pytest.mark.parametrize("seed", [2, 6])  # views that gave false cracks with a least area of 4 mm^2 alone
def test_defect_free_qvga_kinect_view_has_no_crack(seed):
    frame, pose, _, _ = simulate_view(seed, SynthConfig(sensor=sensor_profile("kinect_v1")), defects=[])
    small = decimate_frame(frame, 2)  # the camera's grid: 320 x 240
    small = RGBDFrame(np.ascontiguousarray(small.rgb), np.ascontiguousarray(small.depth_mm), small.intrinsics)
    with Inspector(assemble(motor_parts())) as ins:
        res = ins.inspect(small, pose, pose_source="carried")
    assert res.pose_status == "ok"
    assert small.intrinsics.shape == (240, 320)
    assert not [v for v in res.verdicts if v.is_defect], [(v.part_name, v.verdict, v.evidence.get("reason"))
                                                         for v in res.verdicts if v.is_defect]
    lim = next(v.evidence["limits"] for v in res.verdicts if "limits" in v.evidence)
    assert lim["footprint_mm"] > 2.0  # the grid is as coarse as meant
