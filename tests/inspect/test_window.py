"""The part's window: refining, comparing and judging a crop around the twin gives the full frame's answers."""

import dataclasses

import numpy as np
import pytest

from twinspect.core.camera import CameraIntrinsics
from twinspect.inspect import InspectConfig, Inspector
from twinspect.inspect.window import crop_frame, crop_intrinsics, decimate_frame, part_window, search_stride
from twinspect.synth.dataset import SynthConfig, simulate_view
from twinspect.synth.motor import assemble, motor_parts

CASES = [
    [],
    [{"category": "existence", "coil": 3}],
    [{"category": "position", "coil": 5, "offset_mm": [6.0, 0.0], "rotation_deg": 0.0}],
    [{"category": "color", "coil": 8, "color_rgb": [40, 160, 60]}],
    [{"category": "crack", "coil": 1, "depth_mm": 10.0}],
    [{"category": "deformation", "coil": 10, "volume_cm3": 4.0}],
]


@pytest.fixture(scope="module")
def motor():
    return assemble(motor_parts())


@pytest.fixture(scope="module")
def inspectors(motor):
    with Inspector(motor) as win, Inspector(motor, InspectConfig(window=False)) as full:
        yield win, full


def _same_array(a, b, name):
    assert a.shape == b.shape and a.dtype == b.dtype, name
    assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), name


@pytest.mark.parametrize("defects", CASES, ids=["ok", "existence", "position", "color", "crack", "deformation"])
def test_window_gives_the_full_frame_answer(motor, inspectors, defects):
    frame, pose, _, _ = simulate_view(17, SynthConfig(), defects=defects)
    win, full = inspectors
    a, b = win.inspect(frame, pose, pose_source="carried"), full.inspect(frame, pose, pose_source="carried")
    assert part_window(motor, pose, frame.intrinsics) is not None  # the crop is really taken
    x0, y0, x1, y1 = a.window  # the window's maps are kept, the full frame's made on demand
    assert a.window_render.depth_mm.shape == (y1 - y0, x1 - x0) and b.window is None
    assert a.to_dict()["thresholds"] == b.to_dict()["thresholds"] and a.to_dict()["ignored_px"] == 0
    assert np.allclose(a.pose.matrix, b.pose.matrix, atol=1e-9)
    assert [v.verdict for v in a.verdicts] == [v.verdict for v in b.verdicts]
    assert any(v.is_defect for v in b.verdicts) == bool(defects)  # the cases do exercise the verdicts
    for va, vb in zip(a.verdicts, b.verdicts, strict=True):
        assert va.score == pytest.approx(vb.score, abs=1e-12)
        _same_array(va.mask, vb.mask, f"{va.part_name} mask")
    for name in ("rgb", "depth_mm", "part_id"):
        _same_array(getattr(a.render, name), getattr(b.render, name), name)
    ca, cb = a.comparison, b.comparison
    for f in dataclasses.fields(ca):
        x, y = getattr(ca, f.name), getattr(cb, f.name)
        if isinstance(x, np.ndarray) and x.ndim == 2:
            twin = b.render.mask  # the maps are judged over the twin: equal there (and the fills are the full
            _same_array(x[twin], y[twin], f.name)  # frame's own values elsewhere)
    assert ca.depth_threshold_mm == cb.depth_threshold_mm and ca.delta_e_threshold == cb.delta_e_threshold
    _same_array(ca.depth.abs_mm, cb.depth.abs_mm, "abs_mm")
    assert [(r.kind, r.area_px, r.bbox) for r in ca.regions] == [(r.kind, r.area_px, r.bbox) for r in cb.regions]
    assert a.sensor == b.sensor


def test_crop_camera_sees_the_same_pixels():
    K = CameraIntrinsics(600.0, 610.0, 320.5, 240.25, 640, 480)
    box = (100, 50, 400, 300)
    sub = crop_intrinsics(K, box)
    pts = np.array([[10.0, -20.0, 500.0], [-80.0, 40.0, 700.0]])
    assert np.allclose(sub.project(pts), K.project(pts) - [100, 50])
    assert sub.shape == (250, 300)


def test_window_is_skipped_when_it_would_cover_the_frame(motor):
    frame, pose, _, _ = simulate_view(17, SynthConfig(), defects=[])
    near = pose  # the same pose seen through a 4x longer lens: the twin fills the frame
    K = frame.intrinsics
    tele = CameraIntrinsics(4 * K.fx, 4 * K.fy, K.cx, K.cy, K.width, K.height)
    assert part_window(motor, near, tele) is None
    box = part_window(motor, pose, K)
    cropped = crop_frame(frame, box)
    assert cropped.rgb.flags.c_contiguous and cropped.depth_mm.shape == (box[3] - box[1], box[2] - box[0])


def test_iter_views_matches_inspect_views(motor, inspectors):
    win, _ = inspectors
    frame, pose, _, _ = simulate_view(5, SynthConfig(), defects=[])
    eye = type(pose)(np.eye(3), np.zeros(3))
    listed = win.inspect_views([frame, frame], [eye, eye], initial_pose=pose)
    streamed = list(win.iter_views([frame, frame], [eye, eye], initial_pose=pose))
    assert [r.pose_source for r in streamed] == ["external", "carried"]
    for r, s in zip(listed, streamed, strict=True):
        assert [v.verdict for v in r.verdicts] == [v.verdict for v in s.verdicts]
        assert np.allclose(r.pose.matrix, s.pose.matrix)
    loads = []

    def lazily(n):  # as inspect --dataset reads a scene: each view when it is its turn
        for k in range(n):
            loads.append(k)
            yield frame

    views = win.iter_views(lazily(2), [eye, eye], initial_pose=pose)
    first = next(views)
    assert loads == [0] and first.pose_source == "external"
    assert [r.pose_source for r in views] == ["carried"] and loads == [0, 1]
    from twinspect.core.errors import RegistrationError

    for n, poses in ((3, [eye, eye]), (1, [eye, eye])):
        with pytest.raises(RegistrationError, match="camera poses"):
            list(win.iter_views(lazily(n), poses, initial_pose=pose))


def test_pose_search_on_a_decimated_frame(motor):
    """A frame above ``search_max_pixels`` is searched on every second pixel, then refined at full resolution:
    the same verdicts and the same pose (to the ICP's convergence) as the search at full resolution."""
    frame, gt, _, _ = simulate_view(23, SynthConfig(), defects=[{"category": "existence", "coil": 6}])
    small = decimate_frame(frame, 2)
    k, s = frame.intrinsics, small.intrinsics
    assert s.shape == (240, 320) and (s.fx, s.cx) == (k.fx / 2, k.cx / 2)
    assert small.depth_mm[10, 20] == frame.depth_mm[20, 40]  # pixel (i, j) is the frame's (2i, 2j)
    assert search_stride(k, 100_000) == 2 and search_stride(k, 0) == 1 and search_stride(k, 10**6) == 1
    with Inspector(motor, InspectConfig(search_max_pixels=100_000, pose_search_min_px=0)) as ins:
        coarse = ins.inspect(frame)
    with Inspector(motor, InspectConfig(pose_search_min_px=0)) as ins:
        fine = ins.inspect(frame)
    with Inspector(motor) as ins:  # detection at full resolution, the pose searched on every second pixel
        boxed = ins.inspect(frame)
    for res in (coarse, boxed):
        assert res.pose_status == "ok" and fine.pose_status == "ok"
        assert np.abs(res.pose.t_mm - fine.pose.t_mm).max() < 0.05
        assert np.abs(res.pose.t_mm - gt.t_mm).max() < 1.0
        assert [v.verdict for v in res.verdicts] == [v.verdict for v in fine.verdicts]
    assert coarse.verdicts[7].verdict == "existence"  # coil 6 is part 7
    x0, y0, x1, y1 = coarse.detection.bbox_xyxy  # reported in the full frame's pixels
    assert x1 <= k.width and y1 <= k.height and coarse.refine is not None and not coarse.refine.failed


def test_pose_search_frame_keeps_the_box_at_least_min_px_across():
    from twinspect.detect.base import Detection
    from twinspect.inspect.search import pose_search_frame

    frame, _, _, _ = simulate_view(23, SynthConfig())
    det = Detection((101, 50, 260, 231), 0.9, np.ones((480, 640), bool), "motor")  # 159 x 181 px
    coarse, cdet, k = pose_search_frame(frame, frame, 1, det, 72)
    assert k == 2 and coarse.intrinsics.shape == (240, 320)
    assert cdet.bbox_xyxy == (50, 25, 130, 116) and cdet.mask is None and cdet.label == "motor"
    assert coarse.depth_mm[12, 40] == frame.depth_mm[24, 80]
    assert pose_search_frame(frame, frame, 1, det, 80)[2] == 1  # 159 // 80: the frame itself
    assert pose_search_frame(frame, frame, 1, det, 0)[1] is det
    # on a search frame decimated by 2 the stride counts the full frame's pixels, and is never below the search's
    small = decimate_frame(frame, 2)
    sdet = Detection((50, 25, 130, 116), 0.9)
    assert pose_search_frame(frame, small, 2, sdet, 72)[0] is small
    coarse, cdet, k = pose_search_frame(frame, small, 2, sdet, 50)
    assert k == 3 and cdet.bbox_xyxy == (33, 16, 87, 78) and coarse.intrinsics.shape == (160, 214)


def test_window_at_the_image_border(motor, inspectors):
    """A twin cut by the image border (the window clipped there) is judged as on the whole frame."""
    from twinspect.render.base import projected_box

    frame, pose, _, _ = simulate_view(29, SynthConfig(), defects=[{"category": "existence", "coil": 9}])
    x0, y0, x1, y1 = projected_box(motor, pose, frame.intrinsics)
    cut = crop_frame(frame, ((x0 + x1) // 2 - 40, 0, frame.intrinsics.width, frame.intrinsics.height))
    win, full = inspectors
    a, b = win.inspect(cut, pose, pose_source="external"), full.inspect(cut, pose, pose_source="external")
    assert a.window is not None and a.window[0] == 0  # clipped at the left border
    assert [v.verdict for v in a.verdicts] == [v.verdict for v in b.verdicts]
    for va, vb in zip(a.verdicts, b.verdicts, strict=True):
        _same_array(va.mask, vb.mask, va.part_name)
    _same_array(a.comparison.depth.signed_mm, b.comparison.depth.signed_mm, "signed_mm")
    _same_array(a.render.part_id, b.render.part_id, "part_id")
