"""A pure white colour image (overexposed, or a sensor that lost colour) must never produce defects: colour cannot
tell the motor's twelve symmetric poses apart, so the pose is not "ok" or every part is unknown."""

import numpy as np
import pytest

from twinspect.core import RGBDFrame
from twinspect.inspect import Inspector
from twinspect.synth.scenes import MotorSceneSimulator


@pytest.mark.slow
def test_white_rgb_gives_no_defect():
    sim = MotorSceneSimulator()
    scene = sim.scene(1, distractors=2)
    white = RGBDFrame(np.full_like(scene.frame.rgb, 255), scene.frame.depth_mm, scene.frame.intrinsics)
    with Inspector(sim.model) as ins:
        res = ins.inspect(white)
    assert res.pose_status != "ok" or {v.verdict for v in res.verdicts} == {"unknown"}, res.pose_status
    assert not res.defects, [(v.part_name, v.verdict) for v in res.defects]
