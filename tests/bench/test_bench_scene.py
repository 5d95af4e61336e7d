"""``bench detect --scene`` / ``bench pose --initial global --scene``: a BOP scene of several objects, each scored
against its ``bbox_visib`` and ground-truth pose. A synthetic scene written in the BOP layout (an L bracket
touching a box, a red block beside it, a wall in front), and the real LM-O frame."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.conftest import LMO, requires_lmo
from tests.detect.test_clutter import _box, _model, _scene


@pytest.fixture(scope="module")
def bop_scene(tmp_path_factory):
    """DATASET/{camera.json, models/, test/000001/}: the bracket (obj 1, 55 % hidden) and the red block (obj 2)."""
    import trimesh

    from twinspect.core.pose import Pose
    from twinspect.io.bop import (
        GTInstance,
        SceneCamera,
        write_camera_json,
        write_models_info,
        write_scene_camera,
        write_scene_gt,
    )
    from twinspect.io.images import write_depth, write_rgb
    from twinspect.render import create_renderer

    root = tmp_path_factory.mktemp("bop")
    frame, bracket, pose, _, _ = _scene(occluder_y=-30.0)
    block = _model([_box((90, 40, 70), (0, 0, 35), (200, 40, 40))], "block")
    cam = Pose(pose.R @ _yaw35().T, pose.t_mm)  # world (the table) to camera: the bracket stands yawed 35 deg
    block_pose = cam.compose(Pose(np.eye(3), np.array([-170.0, -60.0, 0.0])))
    (root / "models").mkdir()
    infos = {}
    for oid, m in ((1, bracket), (2, block)):
        trimesh.Trimesh(m.vertices_mm, m.faces, vertex_colors=m.vertex_colors, process=False).export(
            root / "models" / f"obj_{oid:06d}.ply")
        infos[oid] = {"diameter": float(m.diameter_mm)}
    infos[2]["symmetries_discrete"] = [np.diag([-1.0, -1, 1, 1]).reshape(-1).tolist()]
    write_models_info(root / "models" / "models_info.json", infos)
    write_camera_json(root / "camera.json", frame.intrinsics, 1.0)
    sd = root / "test" / "000001"
    write_rgb(sd / "rgb" / "000000.png", frame.rgb)
    write_depth(sd / "depth" / "000000.png", frame.depth_mm, 1.0)
    write_scene_camera(sd / "scene_camera.json", {0: SceneCamera(frame.intrinsics, 1.0)})
    write_scene_gt(sd / "scene_gt.json", {0: [GTInstance(1, pose), GTInstance(2, block_pose)]})
    info = []
    for m, p in ((bracket, pose), (block, block_pose)):
        with create_renderer(m) as r:
            alone = r.render(p, frame.intrinsics)
        seen = alone.mask & (np.abs(alone.depth_mm - frame.depth_mm) < 5)
        vs, us = np.nonzero(seen)
        info.append({"bbox_visib": [int(us.min()), int(vs.min()), int(us.max() - us.min() + 1),
                                    int(vs.max() - vs.min() + 1)],
                     "visib_fract": float(seen.sum() / alone.mask.sum())})
    (sd / "scene_gt_info.json").write_text(json.dumps({"0": info}))
    return sd


def _yaw35():
    from twinspect.pose.scores import rot_z

    return rot_z(35.0)


def test_read_bop_scene(bop_scene):
    from twinspect.bench.scene import read_bop_scene

    (img,) = read_bop_scene(bop_scene)
    assert img.im_id == 0 and [o.obj_id for o in img.objects] == [1, 2]
    assert [o.symmetric for o in img.objects] == [False, True]
    assert 0.3 < img.objects[0].visible < 0.8 and img.objects[1].visible > 0.9
    (img,) = read_bop_scene(bop_scene, min_visible=0.9)
    assert [o.obj_id for o in img.objects] == [2]


def test_read_bop_scene_names_what_is_missing(tmp_path):
    from twinspect.bench.scene import read_bop_scene
    from twinspect.core import DataFormatError

    (tmp_path / "test" / "000001").mkdir(parents=True)
    with pytest.raises(DataFormatError, match="scene_gt.json not found"):
        read_bop_scene(tmp_path / "test" / "000001")


def test_detect_scene_scores_each_object(bop_scene):
    from twinspect.bench.scene import FOUND_IOU, bench_detect_scene

    rep = bench_detect_scene(bop_scene, "clutter", min_visible=0.0)
    rows = {r["obj_id"]: r for r in rep["objects"]}
    assert set(rows) == {1, 2} and rep["summary"]["objects"] == 2
    assert rows[1]["iou"] >= FOUND_IOU and rows[1]["found"], rows[1]
    assert rep["summary"]["found"] == sum(r["found"] for r in rows.values())
    assert all(r["seconds"] > 0 for r in rows.values())


@pytest.mark.parametrize("detector", ["clutter", "oracle"])
def test_initial_pose_scene_scores_each_object(bop_scene, detector):
    from twinspect.bench.scene import bench_initial_scene

    rep = bench_initial_scene(bop_scene, detector, min_visible=0.0)
    rows = {r["obj_id"]: r for r in rep["objects"]}
    assert rows[1]["metric"] == "ADD" and rows[2]["metric"] == "ADD-S"
    assert rows[1]["posed"] and rows[1]["error_mm"] < rows[1]["limit_mm"], rows[1]
    assert rows[1]["verdicts"] == ["ok"] and rows[1]["same_verdicts_as_gt_pose"]
    assert rep["summary"]["posed"] == sum(r["posed"] for r in rows.values())


@requires_lmo()
@pytest.mark.slow
def test_lmo_detect_scene_training_free():
    from twinspect.bench.scene import bench_detect_scene

    rep = bench_detect_scene(LMO / "test" / "000002", "clutter", min_visible=0.9)
    assert rep["summary"]["objects"] == 5 and rep["summary"]["found"] >= 4, rep["objects"]


def test_cli_bench_detect_scene(bop_scene, capsys):
    from twinspect.cli import main

    assert main(["bench", "detect", "--scene", str(bop_scene), "--detector", "clutter", "--min-visible", "0.9",
                 "--json", "-q"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["benchmark"] == "detect_scene" and [r["obj_id"] for r in rep["objects"]] == [2]


@pytest.mark.parametrize(("args", "expect"), [
    (["bench", "detect", "--scene", "{scene}", "--dataset", "{scene}"], "give one of --dataset"),
    (["bench", "detect", "--scene", "{scene}", "--detector", "yolo"], "--detector must be clutter, plane or auto"),
    (["bench", "pose", "--scene", "{scene}"], "--scene PATH needs --initial global"),
    (["bench", "pose", "--scene", "/nonexistent/scene", "--initial", "global"], "no such folder"),
    (["train-detector", "--model", "{ply}", "--model", "{ply}", "--mesh-unit", "mm", "--out", "{tmp}"],
     "distinct names"),
])
def test_cli_scene_and_training_errors_are_one_line(bop_scene, tmp_path, capsys, args, expect):
    from twinspect.cli import main

    ply = bop_scene.parent.parent / "models" / "obj_000001.ply"
    argv = [a.format(scene=bop_scene, ply=ply, tmp=tmp_path / "det") for a in args]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert expect in err and len(err.splitlines()) == 1, err


def test_detect_scene_with_a_trained_detector_counts_boxes_on_empty_board(bop_scene, tmp_path):
    pytest.importorskip("onnx", reason="building a test ONNX model needs the 'onnx' package (extra 'train')")
    from tests.detect.test_onnx import _constant_yolo, _detector_json, _head
    from twinspect.bench.scene import bench_detect_scene, read_bop_scene

    (img,) = read_bop_scene(bop_scene)
    x0, y0, x1, y1 = img.objects[1].box  # the block; 640 x 480 into 640 x 640: scale 1, 80 px padding on top
    boxes = [[(x0 + x1) / 2, (y0 + y1) / 2 + 80, x1 - x0, y1 - y0], [600, 560, 30, 30]]  # the block; empty board
    _constant_yolo(tmp_path / "detector.onnx", 640, _head(boxes, [[0.0, 0.9], [0.0, 0.6]]))
    _detector_json(tmp_path, 640, names=("obj_000001", "obj_000002"))
    rep = bench_detect_scene(bop_scene, f"onnx:{tmp_path / 'detector.onnx'}", min_visible=0.0)
    rows = {r["obj_id"]: r for r in rep["objects"]}
    assert rows[2]["found"] and rows[2]["iou"] > 0.95 and not rows[1]["found"] and rows[1]["score"] is None
    assert rep["summary"]["false_boxes"] == 1 and rep["false_boxes"][0]["box"] == [585, 465, 615, 480]
