"""The clutter detector on synthetic scenes: the object touching its neighbours, 30-60 % hidden behind an occluder,
beside a distractor of its own size in another colour; the footprint matching on its own."""

from __future__ import annotations

import numpy as np
import pytest

from twinspect.cad.model import Part, TwinModel

CAM_DIST = 700.0


def _box(size, centre, colour):
    import trimesh

    m = trimesh.creation.box(extents=size)
    return np.asarray(m.vertices) + np.asarray(centre, float), np.asarray(m.faces), colour


def _model(boxes, name, colour=None) -> TwinModel:
    """One part made of boxes (an L-shaped bracket: its footprint tells its yaw)."""
    vs, fs, n = [], [], 0
    for v, f, _ in boxes:
        vs.append(v)
        fs.append(f + n)
        n += len(v)
    v = np.concatenate(vs)
    col = colour or boxes[0][2]
    return TwinModel(v, np.concatenate(fs), np.tile(np.array(col, np.uint8), (len(v), 1)),
                     np.zeros(sum(len(f) for f in fs), np.int16), (Part(0, name, name, tuple(col)),), name=name)


def _bracket(colour=(40, 90, 200)) -> TwinModel:
    return _model([_box((90, 40, 30), (0, 0, 15), colour), _box((30, 40, 70), (30, 0, 35), colour)], "bracket")


def _scene(occluder_y: float, seed: int = 0):
    """Table, the bracket (yaw 35 deg at (0, 0)), a tall box touching it, a same-size distractor in red, and a
    wall in front; rendered as one model (part 1 is the bracket). Returns frame, bracket pose, visible fraction."""
    from twinspect.core import RGBDFrame
    from twinspect.core.camera import CameraIntrinsics
    from twinspect.core.pose import Pose
    from twinspect.pose.scores import rot_z
    from twinspect.render import create_renderer
    from twinspect.synth.camera import look_at

    intr = CameraIntrinsics(572.4, 573.6, 325.3, 242.0, 640, 480)
    target = _bracket()
    R = rot_z(35.0)
    world = Pose(R, np.array([0.0, 0.0, 0.0]))
    table = _model([_box((900, 900, 10), (0, 0, -5), (170, 165, 160))], "table")
    others = [_box((60, 60, 110), (0, 74, 55), (60, 160, 60)),            # touching the bracket's side
              _box((90, 40, 70), (-170, -60, 35), (200, 40, 40)),          # a distractor of its size
              _box((20, 100, 90), (110, occluder_y, 45), (230, 220, 90))]  # a wall in front
    parts = [(Part(0, "table", "table", (170, 165, 160)), table.vertices_mm, table.faces, table.vertex_colors),
             (Part(1, "bracket", "bracket", (40, 90, 200)), target.vertices_mm @ R.T, target.faces,
              target.vertex_colors)]
    for i, (v, f, c) in enumerate(others):
        parts.append((Part(2 + i, f"o{i}", f"o{i}", c), v, f, np.tile(np.array(c, np.uint8), (len(v), 1))))
    scene = TwinModel.merge(parts, "scene")
    cam = look_at((CAM_DIST * 0.9, -CAM_DIST * 0.05, CAM_DIST * 0.55), (0, 0, 30))
    rng = np.random.default_rng(seed)
    with create_renderer(scene) as r:
        s = r.render(cam, intr)
    with create_renderer(target) as r:
        alone = r.render(cam.compose(world), intr)
    depth = s.depth_mm + rng.normal(0, 0.5, s.depth_mm.shape).astype(np.float32) * (s.depth_mm > 0)
    rgb = np.clip(s.rgb.astype(np.float32) * 0.8 + rng.normal(0, 3, s.rgb.shape), 0, 255).astype(np.uint8)
    visible = s.part_id == 1
    frac = visible.sum() / max(alone.mask.sum(), 1)
    vs, us = np.nonzero(visible)
    vbox = (us.min(), vs.min(), us.max() + 1, vs.max() + 1)
    return RGBDFrame(rgb, depth.astype(np.float32), intr), target, cam.compose(world), frac, vbox


def _iou(a, b):
    ix = max(0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0, min(a[3], b[3]) - max(a[1], b[1]))
    u = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - ix * iy
    return ix * iy / u


def _add(model, a, b):
    p = model.sample_surface(2000, 0)[0]
    return float(np.linalg.norm(a.apply(p) - b.apply(p), axis=1).mean())


@pytest.mark.parametrize("occluder_y", [-50.0, -30.0])  # 31 and 55 % of the bracket hidden
def test_touching_and_occluded_object_is_found_with_its_pose(occluder_y):
    from twinspect.detect.clutter import ClutterDetector

    frame, model, gt, frac, vbox = _scene(occluder_y)
    assert 0.4 <= frac <= 0.7, frac  # 30-60 % hidden
    with ClutterDetector(model) as det:
        dets = det.detect(frame)
    assert dets, "nothing found"
    best = dets[0]
    assert _iou(best.bbox_xyxy, vbox) >= 0.7, (best.bbox_xyxy, vbox)
    assert _add(model, best.pose_hint, gt) < 0.1 * model.diameter_mm
    assert best.label == "bracket" and 0 < best.score <= 1


def test_clutter_detector_finds_nothing_where_the_object_is_not():
    from twinspect.detect.clutter import ClutterDetector

    frame, model, _, _, _ = _scene(-30.0)
    other = _model([_box((150, 150, 150), (0, 0, 75), (250, 0, 250))], "big magenta cube")
    with ClutterDetector(other) as det:
        dets = det.detect(frame)
    assert all(d.score < 0.5 for d in dets), [d.score for d in dets]


def test_inspector_finds_the_object_in_clutter_from_scratch():
    """``detector="clutter"`` (and ``"auto"``, which falls back to it) gives the pose of a hidden, touching part."""
    from twinspect.inspect import InspectConfig, Inspector

    frame, model, gt, _, _ = _scene(-30.0)
    with Inspector(model, InspectConfig(detector="clutter")) as ins:
        res = ins.inspect(frame)
    assert res.pose_status == "ok", res.reason
    assert _add(model, res.pose, gt) < 2.0
    assert [v.verdict for v in res.verdicts] == ["ok"]


def test_footprint_match_peaks_at_the_object():
    """A bare height map with one box on the table: the best cell and yaw of the match are the box's."""
    from twinspect.core.geometry import Plane
    from twinspect.detect.topview import footprints, grid_peaks, height_map, match_footprint

    rng = np.random.default_rng(0)
    plane = Plane(np.array([0.0, 0.0, 1.0]), 0.0, 40000, 1.0)
    table = np.c_[rng.uniform(-300, 300, (40000, 2)), rng.normal(0, 0.3, 40000)]
    top = np.c_[rng.uniform(-30, 30, (4000, 1)) + 100, rng.uniform(-10, 10, (4000, 1)) - 50, np.full((4000, 1), 40.0)]
    pts = np.concatenate([table[~((np.abs(table[:, 0] - 100) < 30) & (np.abs(table[:, 1] + 50) < 10))], top])
    hm = height_map(pts, plane, 5.0, 200.0)
    local = np.c_[rng.uniform(-30, 30, (3000, 1)), rng.uniform(-10, 10, (3000, 1)), np.full((3000, 1), 40.0)]
    scores = [match_footprint(hm, fp, 40.0)[0] for fp in footprints(local, 5.0, 15.0, 180.0)]
    stack = np.stack(scores)
    (r, c), = grid_peaks(stack.max(0), 4, 0.1, 1)
    p = hm.cell_point(r, c)
    # the plane axes may run either way: the box centre is where the peak is, and the yaw is 0 or 180 (period 180)
    assert np.hypot(p[0] - 100, p[1] + 50) < 7.5, p
    assert stack[:, r, c].argmax() == 0


def _table_scene(extra=()):
    """The bracket (yaw 35 deg at the origin) on a table, with ``extra`` (vertices, faces, colour) boxes; the frame,
    the bracket model and its pose."""
    from twinspect.core import RGBDFrame
    from twinspect.core.camera import CameraIntrinsics
    from twinspect.core.pose import Pose
    from twinspect.pose.scores import rot_z
    from twinspect.render import create_renderer
    from twinspect.synth.camera import look_at

    model = _bracket()
    R = rot_z(35.0)
    parts = [(Part(0, "table", "table", (170, 165, 160)), *_box((900, 900, 10), (0, 0, -5), (170, 165, 160))[:2],
              np.tile(np.array((170, 165, 160), np.uint8), (8, 1))),
             (Part(1, "bracket", "bracket", (40, 90, 200)), model.vertices_mm @ R.T, model.faces, model.vertex_colors)]
    for i, (v, f, c) in enumerate(extra):
        parts.append((Part(2 + i, f"o{i}", f"o{i}", c), v, f, np.tile(np.array(c, np.uint8), (len(v), 1))))
    intr = CameraIntrinsics(572.4, 573.6, 325.3, 242.0, 640, 480)
    cam = look_at((CAM_DIST * 0.9, -CAM_DIST * 0.05, CAM_DIST * 0.55), (0, 0, 30))
    with create_renderer(TwinModel.merge(parts, "scene")) as r:
        s = r.render(cam, intr)
    return RGBDFrame(s.rgb, s.depth_mm, intr), model, cam.compose(Pose(R, np.zeros(3)))


def test_auto_puts_the_clutter_detector_first_among_rivals():
    """Two things of the bracket's size beside it (a red bracket-sized block, a green box): the plane detector's
    candidates are rivals, so ``auto`` starts from the clutter detector (its detections carry a pose)."""
    from twinspect.inspect import InspectConfig, Inspector

    frame, model, gt = _table_scene([_box((90, 40, 70), (-170, -60, 35), (200, 40, 40)),
                                     _box((70, 50, 60), (60, 170, 30), (60, 160, 60))])
    with Inspector(model, InspectConfig(detector="auto")) as ins:
        plane = ins.detector.detect(frame)
        from twinspect.detect.base import rivals

        assert rivals(plane, ins.config.auto_rival), [(d.bbox_xyxy, d.score) for d in plane]
        dets = ins.detect(frame)
        assert dets and dets[0].pose_hint is not None
        res = ins.inspect(frame)
    assert res.pose_status == "ok" and _add(model, res.pose, gt) < 2.0, res.reason


def test_rivals_are_elsewhere():
    """A candidate that is a piece of the best box (a part a dropout cut off, the best with a piece more) is the
    same thing; one at another place scoring at least the share is a rival."""
    from twinspect.detect.base import Detection, rivals

    best = Detection((100, 100, 200, 200), 0.9)
    piece, more = Detection((100, 150, 200, 200), 0.95), Detection((90, 100, 200, 210), 0.8)
    other, weak = Detection((300, 100, 380, 190), 0.75), Detection((400, 300, 480, 390), 0.5)
    assert rivals([best, piece, more, weak], 0.8) == []
    assert rivals([best, piece, other, weak], 0.8) == [other]
    assert rivals([best, other], 0.9) == [] and rivals([best], 0.1) == []


def test_auto_keeps_the_plane_box_for_an_object_standing_alone():
    from twinspect.inspect import InspectConfig, Inspector

    frame, model, gt = _table_scene()
    with Inspector(model, InspectConfig(detector="auto")) as ins:
        dets = ins.detect(frame)
        res = ins.inspect(frame)
    assert len(dets) == 1 and dets[0].pose_hint is None
    assert res.pose_status == "ok" and _add(model, res.pose, gt) < 2.0, res.reason


def test_region_limits_the_places_searched():
    """Searched only in a box around the object, the clutter detector finds it; in a box on the distractor, the
    bracket is not reported there with a fitting score."""
    from twinspect.detect.clutter import ClutterDetector

    frame, model, gt, _, vbox = _scene(-30.0)
    x0, y0, x1, y1 = vbox
    g = int(0.1 * max(x1 - x0, y1 - y0))
    with ClutterDetector(model) as det:
        inside = det.detect(frame, region=(x0 - g, y0 - g, x1 + g, y1 + g))
        assert inside and _add(model, inside[0].pose_hint, gt) < 0.1 * model.diameter_mm
        u, v = (int(x) for x in _project_world(frame, gt, (-170.0, -60.0, 35.0)))  # the red distractor
        elsewhere = det.detect(frame, region=(u - 30, v - 30, u + 30, v + 30))
    for d in elsewhere:
        cu, cv = _project_world(frame, d.pose_hint, (0.0, 0.0, 0.0), model_frame=True)
        assert abs(cu - u) < 60 and abs(cv - v) < 60
        assert d.score < inside[0].score


def _project_world(frame, pose, point, model_frame=False):
    """Pixel of a world point of the scene (world = the bracket's frame rotated back by its yaw), or of a model
    point at ``pose`` with ``model_frame``."""
    from twinspect.pose.scores import rot_z

    p = np.asarray(point, float)
    if not model_frame:
        p = rot_z(35.0).T @ p  # world -> bracket frame
    return frame.intrinsics.project(pose.apply(p[None]))[0]


def test_a_trained_box_is_made_into_a_pose_by_the_clutter_detector():
    """A box from another detector (here a fixed one, as a trained detector gives) holding the bracket and its
    touching neighbour: the pose comes from the clutter detector's search within the box."""
    from twinspect.core.geometry import box_mask
    from twinspect.detect.base import Detection
    from twinspect.inspect import InspectConfig, Inspector

    frame, model, gt, _, vbox = _scene(-30.0)

    class Fixed:
        def detect(self, f):
            return [Detection(vbox, 0.9, box_mask(vbox, f.depth_mm.shape), "bracket")]

    with Inspector(model, InspectConfig(), detector=Fixed()) as ins:
        res = ins.inspect(frame)
    assert res.pose_status == "ok" and _add(model, res.pose, gt) < 2.0, res.reason
    assert res.detection is not None and res.detection.pose_hint is not None
