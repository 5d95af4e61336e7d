"""A groove seen at a grazing angle: farther than the noise from the twin and from the surface around it, though
not farther than the slope allowance that the pose's slack adds on a slanted face."""

import numpy as np
import pytest

from tests.compare.scenes import _box, _item
from twinspect.cad import Part, TwinModel
from twinspect.core import CameraIntrinsics, Pose, RGBDFrame
from twinspect.inspect import judge_parts
from twinspect.render import create_renderer
from twinspect.synth.camera import look_at

CAMERA = CameraIntrinsics(fx=572.4, fy=573.6, cx=319.5, cy=239.5, width=640, height=480)
PLATE = (160.0, 120.0, 10.0)
GROOVE_X, GROOVE_MM = -30.0, 2.0


def _model(groove_depth_mm: float) -> TwinModel:
    """A plate (part 0) with a block on it (part 1), the plate's top cut by a groove along y."""
    sx, sy, sz = PLATE
    top = sz / 2
    if groove_depth_mm > 0:
        left = GROOVE_X - GROOVE_MM / 2 + sx / 2
        right = sx / 2 - GROOVE_X - GROOVE_MM / 2
        d = groove_depth_mm
        plate = [_box((sx, sy, sz - d), (0, 0, -d / 2)),
                 _box((left, sy, d), (-sx / 2 + left / 2, 0, top - d / 2)),
                 _box((right, sy, d), (sx / 2 - right / 2, 0, top - d / 2))]
    else:
        plate = [_box(PLATE, (0, 0, 0))]
    items = [_item(Part(0, "plate", "plate", (90, 90, 95)), plate, (90, 90, 95)),
             _item(Part(1, "block", "block", (200, 120, 60)), [_box((40, 40, 20), (40, 0, top + 10))],
                   (200, 120, 60))]
    return TwinModel.merge(items, name="grazing")


def _view(elevation_deg: float, azimuth_deg: float) -> Pose:
    el, az = np.deg2rad(elevation_deg), np.deg2rad(azimuth_deg)
    eye = 650.0 * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return look_at(eye, np.array([0.0, 0.0, 5.0]))


def _frame(model: TwinModel, pose: Pose, seed: int) -> RGBDFrame:
    with create_renderer(model) as r:
        out = r.render(pose, CAMERA)
    rng = np.random.default_rng(seed)
    depth = out.depth_mm.copy()
    have = depth > 0
    depth[have] += rng.normal(0.0, 0.25, int(have.sum())).astype(np.float32)
    return RGBDFrame(out.rgb, np.maximum(depth, 0), CAMERA)


def _judge(groove_mm: float, view: Pose, seed: int):
    twin_model = _model(0.0)
    slack = Pose.from_rotvec(np.deg2rad([0.02, 0.0, 0.02]), [0.15, -0.1, 0.1])  # the estimated pose's error
    with create_renderer(twin_model) as r:
        twin = r.render(slack @ view, CAMERA)
    return judge_parts(twin, _frame(_model(groove_mm), view, seed), twin_model)


@pytest.mark.parametrize("elevation, azimuth", [(25.0, 130.0), (30.0, 235.0)])
def test_a_groove_seen_at_a_grazing_angle_is_a_crack(elevation, azimuth):
    # views where the groove shows 2-4 mm against a 2 mm noise threshold and a 4 mm slope allowance (the
    # allowance alone missed these two; views straight across the groove see less than the noise into it)
    vs = _judge(3.0, _view(elevation, azimuth), seed=1)
    assert [v.verdict for v in vs] == ["crack", "ok"]
    crack = vs[0]
    assert crack.mask.sum() >= 8 and crack.evidence["depth_mm"] >= 2.0
    # the mask lies along the groove (x = -30 mm on the plate's top), not along the block's edges
    from twinspect.render import create_renderer as cr

    with cr(_model(3.0)) as r:
        truth = r.render(_view(elevation, azimuth), CAMERA)
    with cr(_model(0.0)) as r:
        sound = r.render(_view(elevation, azimuth), CAMERA)
    groove = (truth.depth_mm - sound.depth_mm) > 0.5
    assert (crack.mask & groove).sum() >= 0.5 * crack.mask.sum()


@pytest.mark.parametrize("elevation", [20.0, 30.0, 45.0])
def test_a_sound_plate_at_a_grazing_angle_with_steps_and_pose_slack_has_no_crack(elevation):
    for azimuth, seed in zip(range(0, 360, 45), range(8), strict=True):
        assert [v.verdict for v in _judge(0.0, _view(elevation, azimuth), seed)] == ["ok", "ok"]
