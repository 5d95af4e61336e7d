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


def _with_line(frame: RGBDFrame, levels: np.ndarray, start=(200, 300)) -> tuple[RGBDFrame, np.ndarray]:
    """``frame`` with a line one pixel wide, stepping down and left as an edge-on groove does, farther by
    ``levels`` (mm, one per pixel); returns the frame and the line's pixels."""
    depth = frame.depth_mm.copy()
    line = np.zeros(depth.shape, bool)
    y, x = start
    for i, dz in enumerate(levels):
        yy, xx = y + i, x - i // 4  # four rows down, one column left
        depth[yy, xx] += dz
        line[yy, xx] = True
    return RGBDFrame(frame.rgb, depth, frame.intrinsics), line


@pytest.mark.parametrize("seed", [2, 3])
def test_a_groove_seen_edge_on_as_a_line_one_pixel_wide_is_a_crack(seed):
    """A groove seen edge-on: 14 pixels in a line one pixel wide, farther than the twin by 2.4 mm (over the noise
    threshold and a crack's depth) but every third pixel by 0.7 times the threshold only (as on the shaft line's
    pulley). The pixels over the threshold are specks of one or two (each under a crack's area); joined through
    the dips between them they are one crack. The same line at 0.7 times the threshold alone is noise's."""
    model = _model(0.0)
    view = _view(60.0, 30.0)
    with create_renderer(model) as r:
        twin = r.render(view, CAMERA)
    frame = _frame(model, view, seed)
    sound = judge_parts(twin, frame, model)
    assert [v.verdict for v in sound] == ["ok", "ok"]
    thr = float(sound[0].evidence["depth_threshold_mm"])
    assert 2.4 > max(thr, 1.5)  # over the threshold and the configured crack depth
    levels = np.where(np.arange(14) % 3 == 1, 0.7 * thr, 2.4)
    cracked, line = _with_line(frame, levels)
    assert twin.part_id[line].tolist() == [0] * 14  # the line lies on the plate
    vs = judge_parts(twin, cracked, model)
    assert [v.verdict for v in vs] == ["crack", "ok"], dict(vs[0].evidence)
    assert (vs[0].mask & line).sum() >= 0.6 * line.sum()  # the noise may cut a speck off at an end
    assert vs[0].mask.sum() <= 3 * line.sum()
    faint, _ = _with_line(frame, np.full(14, 0.7 * thr))
    assert [v.verdict for v in judge_parts(twin, faint, model)] == ["ok", "ok"]


def test_a_step_of_a_part_seen_a_pixel_off_is_not_a_crack():
    """A housing-like part (a block on its own flange): where the pose's slack shows the flange, 60 mm below, on
    the pixels along the block's top edge, the frame is that neighbour's depth: a line one pixel wide and 60 mm
    deep inside the part, which the part's judged interior does not exclude (the step is its own). It is the step
    seen a pixel off, not missing material; a groove a few pixels inside the edge is still a crack."""
    import cv2

    tower = [_box((90, 90, 8), (20, 0, 9)), _box((40, 40, 60), (20, 0, 43))]
    model = TwinModel.merge([_item(Part(0, "plate", "plate", (90, 90, 95)), [_box(PLATE, (0, 0, 0))], (90, 90, 95)),
                             _item(Part(1, "housing", "housing", (200, 120, 60)), tower, (200, 120, 60))],
                            name="flanged")
    view = _view(45.0, 200.0)
    with create_renderer(model) as r:
        twin = r.render(view, CAMERA)
    frame = _frame(model, view, 1)
    d = twin.depth_mm
    beside = cv2.dilate(np.where(twin.part_id == 1, d, 0).astype(np.float32), np.ones((3, 3), np.uint8))
    ys, xs = np.nonzero((twin.part_id == 1) & (beside - d > 10.0))  # the block's edge over its flange
    first = np.argsort(ys)[:30]
    ys, xs = ys[first], xs[first]
    assert len(ys) >= 20
    depth = frame.depth_mm.copy()
    depth[ys, xs] = beside[ys, xs] + np.random.default_rng(0).normal(0.0, 0.25, len(ys))
    vs = judge_parts(twin, RGBDFrame(frame.rgb, depth, CAMERA), model)
    assert [v.verdict for v in vs] == ["ok", "ok"], [v.evidence.get("reason") for v in vs]
    # a line five pixels inside the block's edge, 12 mm deep (a groove, no surface of the twin there): a crack
    edge = np.zeros(d.shape, np.uint8)
    edge[ys, xs] = 1
    away = cv2.distanceTransform(1 - edge, cv2.DIST_L2, 3)
    steps = cv2.dilate((beside - d > 10.0).astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    gy, gx = np.nonzero((twin.part_id == 1) & (np.abs(away - 5.0) < 0.5) & ~steps)
    inner = np.argsort(gy)[:30]
    gy, gx = gy[inner], gx[inner]
    depth = frame.depth_mm.copy()
    depth[gy, gx] = d[gy, gx] + 12.0
    vs = judge_parts(twin, RGBDFrame(frame.rgb, depth, CAMERA), model)
    assert [v.verdict for v in vs] == ["ok", "crack"], [v.evidence.get("reason") for v in vs]
