import numpy as np
import pytest

from tests.conftest import box_model
from twinspect.cad.model import Part, TwinModel
from twinspect.core import CameraIntrinsics, Pose
from twinspect.render import BACKENDS, available_backends, create_renderer

ENGINES = available_backends()


def quad_model(half=400.0) -> TwinModel:
    v = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]], np.float32)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    return TwinModel(v, f, np.full((4, 3), 128, np.uint8), np.zeros(2, np.int16), (Part(0, "quad", "q", (128,) * 3),))


def test_moderngl_is_available():
    assert "moderngl" in ENGINES, "the default backend must work headless here"


@pytest.mark.parametrize("engine", ENGINES)
def test_plane_at_known_distance(engine, vga_camera):
    r = create_renderer(quad_model(), engine).render(Pose(np.eye(3), [0, 0, 500.0]), vga_camera)
    assert r.mask.all()
    assert np.abs(r.depth_mm - 500.0).max() < 0.01


@pytest.mark.parametrize("engine", ENGINES)
def test_tilted_plane(engine, vga_camera):
    pose = Pose.from_rotvec([0.5, 0.3, 0.0], [10.0, -5.0, 600.0])
    r = create_renderer(quad_model(600.0), engine).render(pose, vga_camera)
    n = pose.R[:, 2]
    rays = vga_camera.pixel_rays().astype(np.float64)
    z = (n @ pose.t_mm) / (rays @ n)
    assert r.mask.mean() > 0.9
    err = np.abs(r.depth_mm - z)[r.mask]
    assert err.max() < 0.01, err.max()


def _convex_hull_mask(uv: np.ndarray, shape) -> np.ndarray:
    import cv2

    hull = cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    h, w = shape
    vv, uu = np.mgrid[0:h, 0:w]
    inside = np.ones(shape, bool)
    for a, b in zip(hull, np.roll(hull, -1, axis=0), strict=True):
        cross = (b[0] - a[0]) * (vv - a[1]) - (b[1] - a[1]) * (uu - a[0])
        inside &= cross <= 0
    if not inside.any():  # hull came out with the other orientation
        inside = np.ones(shape, bool)
        for a, b in zip(hull, np.roll(hull, -1, axis=0), strict=True):
            inside &= (b[0] - a[0]) * (vv - a[1]) - (b[1] - a[1]) * (uu - a[0]) >= 0
    return inside


def _distance_to_hull(uv: np.ndarray, shape) -> np.ndarray:
    import cv2

    hull = cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    h, w = shape
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    best = np.full(shape, np.inf)
    for a, b in zip(hull, np.roll(hull, -1, axis=0), strict=True):
        ab = b - a
        t = np.clip(((uu - a[0]) * ab[0] + (vv - a[1]) * ab[1]) / (ab @ ab), 0, 1)
        best = np.minimum(best, np.hypot(a[0] + t * ab[0] - uu, a[1] + t * ab[1] - vv))
    return best


@pytest.mark.parametrize("engine", ENGINES)
def test_box_silhouette_matches_projection(engine, vga_camera):
    size = (61.3, 43.7, 52.9)
    model = box_model(size)
    pose = Pose.from_rotvec([0.4, -0.7, 0.2], [13.1, -7.3, 431.7])
    r = create_renderer(model, engine).render(pose, vga_camera)
    hx, hy, hz = np.array(size) / 2
    corners = np.array([[x, y, z] for x in (-hx, hx) for y in (-hy, hy) for z in (-hz, hz)])
    uv = vga_camera.project(pose.apply(corners))
    expected = _convex_hull_mask(uv, vga_camera.shape)
    # GL rasterisers snap vertices to 1/256 px: pixel centres closer than that to an edge may go either way
    judged = _distance_to_hull(uv, vga_camera.shape) > 1 / 128
    assert judged.sum() > 0.99 * judged.size
    iou = (expected & r.mask & judged).sum() / ((expected | r.mask) & judged).sum()
    assert iou == 1.0, iou


def test_engines_agree(vga_camera, rng):
    if len(ENGINES) < 3:
        pytest.skip(f"only {ENGINES} available; install twinspect[pyrender] for the full comparison")
    model = box_model((40, 70, 30))
    renderers = {e: create_renderer(model, e) for e in ENGINES}
    for _ in range(3):
        pose = Pose.from_rotvec(rng.normal(size=3), [rng.uniform(-40, 40), rng.uniform(-30, 30), rng.uniform(300, 700)])
        out = {e: r.render(pose, vga_camera) for e, r in renderers.items()}
        ref = out["moderngl"]
        for e in ENGINES[1:]:
            o = out[e]
            iou = (ref.mask & o.mask).sum() / (ref.mask | o.mask).sum()
            assert iou >= 0.999, (e, iou)
            both = ref.mask & o.mask
            assert np.percentile(np.abs(ref.depth_mm[both] - o.depth_mm[both]), 99) <= 0.01
            assert (ref.part_id[both] == o.part_id[both]).all()
            assert np.abs(ref.rgb[both].astype(int) - o.rgb[both]).max() <= 2


@pytest.mark.parametrize("engine", ENGINES)
def test_part_ids_two_part_assembly(engine, tmp_path, vga_camera):
    from twinspect.cad import load_assembly

    (tmp_path / "assembly.json").write_text("""{
      "name": "two", "parts": [
        {"name": "base", "type": "plate", "color": [10, 20, 30],
         "primitive": {"kind": "box", "size_mm": [100, 100, 10]}},
        {"name": "top", "type": "block", "color": [200, 0, 0],
         "primitive": {"kind": "box", "size_mm": [30, 30, 30]},
         "pose": {"t_mm": [20, 0, -20]}}
      ]}""")
    model = load_assembly(tmp_path / "assembly.json")
    assert [p.name for p in model.parts] == ["base", "top"]
    r = create_renderer(model, engine).render(Pose(np.eye(3), [0, 0, 400.0]), vga_camera)
    # top block (z from -35 to -5, nearer to the camera) covers a square right of centre
    u_c = vga_camera.fx * 20 / 365 + vga_camera.cx
    assert r.part_id[int(vga_camera.cy), int(round(u_c))] == 1
    assert r.part_id[int(vga_camera.cy), int(vga_camera.cx - 60)] == 0
    assert r.part_id[0, 0] == -1 and r.depth_mm[0, 0] == 0
    top = r.part_id == 1
    assert r.depth_mm[top].min() == pytest.approx(365.0, abs=0.01)  # front face; the sides lie behind it
    assert r.depth_mm[top].max() <= 395.0
    assert (r.rgb[top] == [200, 0, 0]).all() and (r.rgb[r.part_id == 0] == [10, 20, 30]).all()


def test_many_poses_and_sizes_reuse_one_context(cube):
    r = create_renderer(cube, "moderngl")
    for w, h in ((64, 48), (320, 240), (64, 48)):
        cam = CameraIntrinsics(w, w, (w - 1) / 2, (h - 1) / 2, w, h)
        out = r.render(Pose(np.eye(3), [0, 0, 200.0]), cam)
        assert out.depth_mm.shape == (h, w) and out.mask.any()
    r.close()


def test_one_grown_framebuffer_renders_as_a_fresh_renderer():
    """One framebuffer grown to the largest size asked: a small render after a large one (drawn in the buffer's
    corner) equals a fresh renderer's, bit for bit, and the renderer holds one buffer."""
    from twinspect.synth.scenes import motor_like_model

    model = motor_like_model()
    intr = CameraIntrinsics(600.0, 600.0, 320.0, 240.0, 640, 480)
    poses = [Pose.from_rotvec([2.6, 0.3, 0.1], [10.0, -5.0, z]) for z in (300.0, 900.0, 450.0, 1500.0)]
    with create_renderer(model, "moderngl") as r:
        outs = [r.render(p, intr) for p in poses]
        assert len(r._fbos) == 1
    for p, out in zip(poses, outs, strict=True):
        with create_renderer(model, "moderngl") as fresh:
            ref = fresh.render(p, intr)
        for a, b in ((out.rgb, ref.rgb), (out.depth_mm, ref.depth_mm), (out.part_id, ref.part_id)):
            np.testing.assert_array_equal(a, b)


def test_out_of_view_and_unknown_backend(cube, vga_camera):
    r = create_renderer(cube, "moderngl")
    out = r.render(Pose(np.eye(3), [5000.0, 0, 300.0]), vga_camera)
    assert not out.mask.any()
    with pytest.raises(ValueError, match="unknown render backend"):
        create_renderer(cube, "blender")
    assert set(ENGINES) <= set(BACKENDS)


@pytest.mark.parametrize("backend", ["moderngl", "open3d"])
def test_render_depth_matches_full_render(backend):
    """The depth-only path (moderngl) and the generic fallback (open3d) give the full render's depth exactly."""
    from twinspect.render import render_depth
    from twinspect.synth.scenes import motor_like_model

    model = motor_like_model()
    intr = CameraIntrinsics(600.0, 600.0, 320.0, 240.0, 640, 480)
    pose = Pose.from_rotvec([2.6, 0.3, 0.1], [10.0, -5.0, 450.0])
    with create_renderer(model, backend) as r:
        full = r.render(pose, intr).depth_mm
        fast = render_depth(r, pose, intr)
        off = render_depth(r, Pose(np.eye(3), [5000.0, 0.0, 450.0]), intr)  # outside the image
    assert fast.dtype == np.float32 and fast.shape == (480, 640)
    assert np.array_equal(fast, full) and np.count_nonzero(full) > 1000
    assert not off.any()
