import numpy as np
import pytest

from tests.conftest import LMO, requires_lmo
from twinspect.core import CameraIntrinsics, DataFormatError, FrameError, Pose
from twinspect.io import (
    GTInstance,
    SceneCamera,
    load_bop_frame,
    read_camera_json,
    read_depth,
    read_models_info,
    read_rgb,
    read_scene_camera,
    read_scene_gt,
    write_camera_json,
    write_depth,
    write_models_info,
    write_rgb,
    write_scene_camera,
    write_scene_gt,
)


def test_bop_round_trip_exact(tmp_path, vga_camera, rng):
    write_camera_json(tmp_path / "camera.json", vga_camera, 0.1)
    cam, scale = read_camera_json(tmp_path / "camera.json")
    assert cam == vga_camera and scale == 0.1

    w2c = Pose.from_rotvec(rng.normal(size=3), rng.normal(size=3) * 300)
    cams = {0: SceneCamera(vga_camera, 0.1, w2c), 3: SceneCamera(vga_camera, 1.0)}
    write_scene_camera(tmp_path / "scene_camera.json", cams)
    back = read_scene_camera(tmp_path / "scene_camera.json", 640, 480)
    assert back.keys() == cams.keys()
    assert back[0].intrinsics == vga_camera and back[0].depth_scale == 0.1
    np.testing.assert_array_equal(back[0].world_to_camera.matrix, w2c.matrix)
    assert back[3].world_to_camera is None

    gt = {0: [GTInstance(5, Pose.from_rotvec(rng.normal(size=3), [1.5, -2.25, 800.125]))]}
    write_scene_gt(tmp_path / "scene_gt.json", gt)
    gt2 = read_scene_gt(tmp_path / "scene_gt.json")
    assert gt2[0][0].obj_id == 5
    np.testing.assert_array_equal(gt2[0][0].pose.matrix, gt[0][0].pose.matrix)

    info = {1: {"diameter": 102.099, "min_x": -37.9, "size_x": 75.8}}
    write_models_info(tmp_path / "models_info.json", info)
    assert read_models_info(tmp_path / "models_info.json") == info

    rgb = rng.integers(0, 256, size=(480, 640, 3), dtype=np.uint8)
    write_rgb(tmp_path / "rgb" / "000000.png", rgb)
    np.testing.assert_array_equal(read_rgb(tmp_path / "rgb" / "000000.png", vga_camera), rgb)

    depth = (rng.integers(0, 60000, size=(480, 640)) * 0.1).astype(np.float32)
    write_depth(tmp_path / "depth" / "000000.png", depth, 0.1)
    np.testing.assert_array_equal(read_depth(tmp_path / "depth" / "000000.png", 0.1, vga_camera), depth)


def test_depth_bad_input(tmp_path, vga_camera):
    write_depth(tmp_path / "d.png", np.full((100, 120), 500.0), 1.0)
    with pytest.raises(FrameError, match=r"d.png.*120x100 px but the camera is 640x480"):
        read_depth(tmp_path / "d.png", 1.0, vga_camera)
    with pytest.raises(DataFormatError, match="depth_scale"):
        read_depth(tmp_path / "d.png", None, vga_camera)
    with pytest.raises(DataFormatError, match="not found"):
        read_depth(tmp_path / "missing.png", 1.0)
    with pytest.raises(FrameError, match="16 bits"):
        write_depth(tmp_path / "e.png", np.full((4, 4), 70000.0), 1.0)


def test_bad_scene_camera_names_field(tmp_path):
    (tmp_path / "scene_camera.json").write_text('{"0": {"cam_K": [1, 0, 0, 0, 1, 0, 0, 0], "depth_scale": 1}}')
    with pytest.raises(DataFormatError, match=r"scene_camera.json: image 0 cam_K.*3x3"):
        read_scene_camera(tmp_path / "scene_camera.json", 640, 480)
    (tmp_path / "scene_camera.json").write_text('{"0": {"cam_K": [-5, 0, 0, 0, 1, 0, 0, 0, 1], "depth_scale": 1}}')
    with pytest.raises(DataFormatError, match="focal lengths must be > 0"):
        read_scene_camera(tmp_path / "scene_camera.json", 640, 480)
    bad_r = '{"0": [{"cam_R_m2c": [1,0,0,0,1,0,0,0,2], "cam_t_m2c": [0,0,1], "obj_id": 1}]}'
    (tmp_path / "scene_gt.json").write_text(bad_r)
    with pytest.raises(DataFormatError, match="scene_gt.json: image 0 instance 0 cam_R_m2c.*not a rotation"):
        read_scene_gt(tmp_path / "scene_gt.json")


@requires_lmo()
def test_lmo_gt_can_projects_onto_real_depth():
    """The GT-posed can (obj 5) rendered into LM-O image 3 lies a few mm from the Kinect depth."""
    from twinspect.cad import load_mesh
    from twinspect.render import create_renderer

    frame, gt, cam = load_bop_frame(LMO / "test" / "000002", 3, LMO / "camera.json")
    assert cam.depth_scale == 1.0 and frame.depth_mm.dtype == np.float32
    assert isinstance(frame.intrinsics, CameraIntrinsics) and frame.intrinsics.fx == pytest.approx(572.4114)
    zbuf = np.full(frame.intrinsics.shape, np.inf, np.float32)
    can_depth = None
    for inst in gt:
        model = load_mesh(LMO / "models" / f"obj_{inst.obj_id:06d}.ply", unit="mm")
        r = create_renderer(model, "moderngl").render(inst.pose, frame.intrinsics)
        d = np.where(r.mask, r.depth_mm, np.inf)
        if inst.obj_id == 5:
            can_depth = d
        zbuf = np.minimum(zbuf, d)
    visible = np.isfinite(can_depth) & (can_depth <= zbuf) & frame.valid
    assert visible.sum() > 3000
    dz = np.abs(can_depth[visible] - frame.depth_mm[visible])
    assert 0.5 < np.median(dz) < 10.0, np.median(dz)
