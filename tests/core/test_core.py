import numpy as np
import pytest

from twinspect.core import CameraError, CameraIntrinsics, FrameError, Pose, PoseError, RGBDFrame


def test_K_and_round_trip(vga_camera):
    K = vga_camera.K
    assert K.shape == (3, 3) and K[0, 0] == vga_camera.fx and K[1, 2] == vga_camera.cy
    again = CameraIntrinsics.from_K(K, 640, 480)
    assert again == vga_camera


def test_backproject_then_project(vga_camera, rng):
    depth = rng.uniform(300, 900, size=vga_camera.shape).astype(np.float32)
    depth[::7, ::5] = 0
    pts = vga_camera.backproject(depth)
    assert pts.shape == ((depth > 0).sum(), 3)
    uv = vga_camera.project(pts)
    vs, us = np.nonzero(depth > 0)
    np.testing.assert_allclose(uv[:, 0], us, atol=1e-3)
    np.testing.assert_allclose(uv[:, 1], vs, atol=1e-3)
    np.testing.assert_allclose(pts[:, 2], depth[depth > 0])


def test_camera_bad_input():
    with pytest.raises(CameraError, match="3x3"):
        CameraIntrinsics.from_K(np.eye(4), 640, 480)
    with pytest.raises(CameraError, match="focal"):
        CameraIntrinsics(-500, 500, 320, 240, 640, 480)
    with pytest.raises(CameraError, match="size"):
        CameraIntrinsics(500, 500, 320, 240, 0, 480)


def test_pose_compose_inverse(rng):
    a = Pose.from_rotvec(rng.normal(size=3), rng.normal(size=3) * 100)
    b = Pose.from_rotvec(rng.normal(size=3), rng.normal(size=3) * 100)
    ident = a @ a.inverse()
    np.testing.assert_allclose(ident.matrix, np.eye(4), atol=1e-9)
    np.testing.assert_allclose((a @ b).matrix, a.matrix @ b.matrix, atol=1e-9)
    np.testing.assert_allclose(Pose.from_matrix(a.matrix).matrix, a.matrix)
    p = rng.normal(size=(5, 3))
    np.testing.assert_allclose(a.apply(p), (a.matrix @ np.c_[p, np.ones(5)].T).T[:, :3])


def test_pose_rejects_non_rotation():
    with pytest.raises(PoseError, match="not a rotation"):
        Pose(np.diag([1.0, 1.0, 2.0]), [0, 0, 0])
    with pytest.raises(PoseError, match="not a rotation"):
        Pose(np.diag([1.0, 1.0, -1.0]), [0, 0, 0])
    with pytest.raises(PoseError, match="3x3"):
        Pose(np.eye(2), [0, 0, 0])
    with pytest.raises(PoseError, match="4x4"):
        Pose.from_matrix(np.eye(3))


def test_frame_checks(small_camera):
    rgb = np.zeros((48, 64, 3), np.uint8)
    depth = np.ones((48, 64), np.float32)
    f = RGBDFrame(rgb, depth, small_camera)
    assert f.valid.all()
    with pytest.raises(FrameError, match="NaN"):
        RGBDFrame(rgb, np.full((48, 64), np.nan, np.float32), small_camera)
    with pytest.raises(FrameError, match="camera is 64x48"):
        RGBDFrame(np.zeros((40, 64, 3), np.uint8), np.ones((40, 64), np.float32), small_camera)
    with pytest.raises(FrameError, match="float32 in mm"):
        RGBDFrame(rgb, np.ones((48, 64), np.uint16), small_camera)


def test_fit_plane_finds_the_table_under_clutter():
    from twinspect.core import fit_plane

    rng = np.random.default_rng(3)
    xy = rng.uniform(-300, 300, (9000, 2))
    n_true = np.array([0.1, -0.2, -1.0]) / np.linalg.norm([0.1, -0.2, -1.0])
    z = (700.0 + n_true[0] * xy[:, 0] + n_true[1] * xy[:, 1]) / -n_true[2]  # n . p = -700 on the plane
    pts = np.c_[xy, z + rng.normal(0, 0.4, len(z))]
    pts[:3000, 2] -= rng.uniform(5, 120, 3000)  # objects standing on it, nearer to the camera
    plane = fit_plane(pts, 2.0, 300, 6000, seed=1)
    assert plane is not None and abs(abs(plane.normal @ n_true) - 1) < 1e-4
    assert plane.normal[2] < 0 and plane.d_mm == pytest.approx(700.0 / 1.0, rel=2e-3)
    assert 0.6 < plane.inlier_fraction < 0.72
    again = fit_plane(pts, 2.0, 300, 6000, seed=1)
    assert np.array_equal(again.normal, plane.normal)  # seeded
    assert fit_plane(np.zeros((5, 3))) is None


def test_pending_color_frame_loads_once_and_keeps_crops_pending(small_camera):
    from twinspect.core.frame import PendingColorFrame
    from twinspect.inspect.window import crop_frame, decimate_frame

    rgb = np.arange(48 * 64 * 3, dtype=np.uint32).reshape(48, 64, 3).astype(np.uint8)
    calls = []

    def load():
        calls.append(1)
        return rgb

    f = PendingColorFrame(load, np.ones((48, 64), np.float32), small_camera)
    assert isinstance(f, RGBDFrame) and f.valid.all() and not calls  # the depth is there, the colour not asked
    crop = decimate_frame(crop_frame(f, (8, 4, 40, 36)), 2)
    assert isinstance(crop, PendingColorFrame) and crop.depth_mm.shape == (16, 16) and not calls
    np.testing.assert_array_equal(crop.rgb, rgb[4:36:2, 8:40:2])
    np.testing.assert_array_equal(f.rgb, rgb)
    assert calls == [1]
    assert type(crop_frame(f, (0, 0, 8, 8))) is RGBDFrame  # a frame whose colour came is cropped as any frame


def test_pending_color_frame_checks_the_colour_when_it_comes(small_camera):
    from twinspect.core.frame import PendingColorFrame

    with pytest.raises(FrameError, match="depth_mm contains NaN"):  # the depth is checked at once
        PendingColorFrame(lambda: None, np.full((48, 64), np.nan, np.float32), small_camera)
    f = PendingColorFrame(lambda: np.zeros((40, 64, 3), np.uint8), np.ones((48, 64), np.float32), small_camera)
    for _ in range(2):  # every read says so
        with pytest.raises(FrameError, match="rgb is 64x40 but depth is 64x48"):
            _ = f.rgb

    def broken():
        raise FrameError("rgb: not a readable image")

    g = PendingColorFrame(broken, np.ones((48, 64), np.float32), small_camera)
    with pytest.raises(FrameError, match="not a readable image"):
        _ = g.rgb


def test_fill_speckles_bridges_dropouts_not_holes_or_steps():
    """Scattered dropouts are bridged for the normals (their neighbours keep theirs); a hole wider than the
    square and a pixel between two surfaces are not; a bridged pixel gets no point or normal itself."""
    from twinspect.core.geometry import depth_normals, fill_speckles

    k = CameraIntrinsics(500.0, 500.0, 32.0, 24.0, 64, 48)
    xs = np.mgrid[0:48, 0:64][1]
    plane = (600.0 + 0.5 * xs).astype(np.float32)
    drop = np.random.default_rng(0).random(plane.shape) < 0.2
    z = np.where(drop, 0.0, plane).astype(np.float32)
    z[20:30, 20:30] = 0.0  # a hole
    filled = fill_speckles(z, 1, 3.0)
    assert np.all(filled[21:29, 21:29] == 0)
    inner = np.zeros(z.shape, bool)
    inner[1:-1, 1:-1] = True
    inner[19:31, 19:31] = False
    bridged = drop & inner & (filled > 0)
    assert bridged.sum() > 0.9 * (drop & inner).sum()
    assert np.allclose(filled[bridged], plane[bridged], atol=0.6)
    box = (0, 0, 64, 48)
    _, _, ok0 = depth_normals(z, k, box, step=2)
    _, _, ok1 = depth_normals(z, k, box, step=2, fill_px=1)
    assert ok1.sum() > 2.0 * ok0.sum()
    assert not np.any(ok1 & (z == 0))  # a bridged pixel has no normal of its own
    step = np.where(xs < 32, 600.0, 700.0).astype(np.float32)
    step[:, 32] = 0.0  # lost between the two surfaces
    assert np.all(fill_speckles(step, 1, 3.0)[:, 32] == 0)
