"""Colour that says nothing gives an ambiguous pose, never a confident one; the paper's method as a baseline."""

import numpy as np
import pytest

from twinspect.core import RGBDFrame
from twinspect.inspect import InspectConfig, Inspector
from twinspect.synth.dataset import SynthConfig, simulate_view
from twinspect.synth.motor import assemble, motor_parts


@pytest.fixture(scope="module")
def motor():
    return assemble(motor_parts())


@pytest.fixture(scope="module")
def view():
    frame, pose, _, _ = simulate_view(11, SynthConfig(), defects=[{"category": "existence", "coil": 3}])
    return frame, pose


@pytest.mark.parametrize("value", [255, 0, 128])
def test_uniform_colour_is_ambiguous(motor, view, value):
    """A white, black or grey image cannot choose among the motor's 12 symmetric poses: no pose is guessed and
    no part is judged (today's false crack / deformation on a white image, with the real defect missed)."""
    frame, _ = view
    blank = RGBDFrame(np.full_like(frame.rgb, value), frame.depth_mm, frame.intrinsics)
    with Inspector(motor) as ins:
        res = ins.inspect(blank)
    assert res.pose_status == "ambiguous" and res.pose is None, res.reason
    assert "cannot tell" in res.reason
    assert all(v.verdict == "unknown" for v in res.verdicts)


def test_the_same_frame_in_colour_is_judged(motor, view):
    frame, gt = view
    with Inspector(motor) as ins:
        res = ins.inspect(frame)
    assert res.pose_status == "ok"
    assert res.verdicts[4].verdict == "existence"  # coil 3 is part 4
    assert sum(v.is_defect for v in res.verdicts) == 1


def test_paper_method_baseline(motor, view):
    frame, _ = view
    with Inspector(motor, InspectConfig(method="paper")) as ins:
        res = ins.inspect(frame)
    assert res.pose_status == "ok"
    verdicts = [v.verdict for v in res.verdicts]
    assert verdicts[4] == "existence" and all(v.evidence["method"] == "paper" for v in res.verdicts)
    assert not {"position", "type"} & set(verdicts)  # the paper's pipeline does not classify these
