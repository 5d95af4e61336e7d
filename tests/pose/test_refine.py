import types

import numpy as np
import pytest

from tests.conftest import requires_lmo
from twinspect.bench.pose import perturb_pose
from twinspect.core import CameraIntrinsics, ConfigError, FrameError, Pose, RegistrationError, RGBDFrame
from twinspect.evaluate import add
from twinspect.pose import ICPConfig, ICPScale, prepare_target, refine_pose
from twinspect.render import create_renderer
from twinspect.synth.real import lmo_scene


@pytest.fixture(scope="module")
def points(motor):
    return motor.sample_points(2000, seed=0)


@pytest.mark.parametrize("seed", [0, 1])
def test_converges_on_noiseless_scene(motor, motor_renderer, motor_scene, points, seed):
    sc = motor_scene(seed, noise=0.0)
    rng = np.random.default_rng(seed)
    for _ in range(3):
        init = perturb_pose(sc.pose_gt, 10.0, 10.0, rng)
        res = refine_pose(sc.frame, motor, motor_renderer, init, box=sc.box)
        assert not res.failed, res.reason
        assert add(res.pose, sc.pose_gt, points) < 0.5
        assert res.fitness > 0.8 and res.inlier_rmse_mm < 0.2 and res.support > 0.95
        assert res.iterations > 0 and res.time_ms > 0 and res.n_source > 100 and res.n_target > 1000


def test_converges_with_noise_and_without_box(motor, motor_renderer, motor_scene, points):
    sc = motor_scene(3, noise=0.3)
    init = perturb_pose(sc.pose_gt, 8.0, 8.0, np.random.default_rng(7))
    for box in (sc.box, None):
        res = refine_pose(sc.frame, motor, motor_renderer, init, box=box)
        assert not res.failed, res.reason
        assert add(res.pose, sc.pose_gt, points) < 0.25


def test_scattered_dropouts_keep_the_fit(motor, motor_renderer, motor_scene, points):
    """A sensor that loses a quarter of its pixels at random (speckle on dark or shiny surfaces): the frame's
    normals are taken across the speckles (``fill_speckles``), so the fit keeps most of its matches and
    converges as on the full frame (on the old code only 0.75**5 of the pixels kept a normal: the real LM-O duck
    with 20 % dropped fitted 0.25 of its points, a failed pose)."""
    sc = motor_scene(3, noise=0.3)
    rng = np.random.default_rng(5)
    depth = np.where(rng.random(sc.frame.depth_mm.shape) < 0.25, 0.0, sc.frame.depth_mm).astype(np.float32)
    frame = RGBDFrame(sc.frame.rgb, depth, sc.frame.intrinsics)
    init = perturb_pose(sc.pose_gt, 8.0, 8.0, np.random.default_rng(7))
    full = refine_pose(sc.frame, motor, motor_renderer, init, box=sc.box)
    res = refine_pose(frame, motor, motor_renderer, init, box=sc.box)
    assert not res.failed, res.reason
    assert res.fitness > 0.55 * full.fitness  # the dropped third alone: 0.67
    assert add(res.pose, sc.pose_gt, points) < 0.3


def test_open3d_solver(motor, motor_renderer, motor_scene, points):
    sc = motor_scene(0, noise=0.2)
    init = perturb_pose(sc.pose_gt, 5.0, 5.0, np.random.default_rng(3))
    res = refine_pose(sc.frame, motor, motor_renderer, init, box=sc.box, config=ICPConfig(solver="open3d"))
    assert not res.failed, res.reason
    assert add(res.estimate, sc.pose_gt, points) < 1.0


def test_no_object_fails_instead_of_returning_a_pose(motor, motor_renderer, motor_scene):
    sc = motor_scene(0, noise=0.2)
    empty = motor_scene(0, noise=0.2, with_object=False)  # same camera and table, no motor
    for init in (sc.pose_gt, perturb_pose(sc.pose_gt, 5.0, 5.0, np.random.default_rng(1))):
        res = refine_pose(empty.frame, motor, motor_renderer, init, box=sc.box)
        assert res.failed and res.pose is None and res.reason
        assert isinstance(res.estimate, Pose)


def test_shared_target(motor, motor_renderer, motor_scene, points):
    sc = motor_scene(1, noise=0.2)
    target = prepare_target(sc.frame, sc.box)
    rng = np.random.default_rng(0)
    for _ in range(2):
        res = refine_pose(sc.frame, motor, motor_renderer, perturb_pose(sc.pose_gt, 5, 5, rng), target=target)
        assert not res.failed and add(res.pose, sc.pose_gt, points) < 0.25


def _frame_like(depth, intrinsics):
    """A frame object that skipped RGBDFrame's own checks (as a duck-typed caller could pass)."""
    return types.SimpleNamespace(depth_mm=depth, rgb=np.zeros(depth.shape + (3,), np.uint8), intrinsics=intrinsics)


def test_bad_input(motor, motor_renderer, motor_scene, cube):
    sc = motor_scene(0, noise=0.2)
    intr, gt = sc.frame.intrinsics, sc.pose_gt
    h, w = intr.shape
    zero = RGBDFrame(sc.frame.rgb, np.zeros((h, w), np.float32), intr)
    with pytest.raises(FrameError, match="no valid pixel"):
        refine_pose(zero, motor, motor_renderer, gt)
    nan = sc.frame.depth_mm.copy()
    nan[10, 10] = np.nan
    with pytest.raises(FrameError, match="NaN"):
        refine_pose(_frame_like(nan, intr), motor, motor_renderer, gt)
    other = CameraIntrinsics(intr.fx, intr.fy, intr.cx, intr.cy, 320, 240)
    with pytest.raises(FrameError, match="camera is 320x240"):
        refine_pose(_frame_like(sc.frame.depth_mm, other), motor, motor_renderer, gt)
    # empty cloud after cropping: the box holds no valid depth
    holed = sc.frame.depth_mm.copy()
    x0, y0, x1, y1 = sc.box
    holed[y0 - 10:y1 + 10, x0 - 10:x1 + 10] = 0
    with pytest.raises(RegistrationError, match="target point cloud is empty"):
        refine_pose(RGBDFrame(sc.frame.rgb, holed, intr), motor, motor_renderer, gt, box=sc.box)
    with pytest.raises(RegistrationError, match="no pixel inside"):
        refine_pose(sc.frame, motor, motor_renderer, gt, box=(700, 500, 800, 600))
    with pytest.raises(RegistrationError, match="not visible"):
        refine_pose(sc.frame, motor, motor_renderer, Pose(gt.R, gt.t_mm + [2000.0, 0, 0]))
    with pytest.raises(RegistrationError, match="another model"):
        refine_pose(sc.frame, cube, motor_renderer, gt)
    with pytest.raises(RegistrationError, match="Pose"):
        refine_pose(sc.frame, motor, motor_renderer, gt.matrix)
    with pytest.raises(ConfigError, match="ICPConfig.scales"):
        ICPConfig(scales=(ICPScale(0.0, 2.0, 3),))
    with pytest.raises(ConfigError, match="solver"):
        ICPConfig(solver="magic")


@requires_lmo()
def test_lmo_can_refinement():
    """The LM-O can from 5 deg / 5 mm: consistent convergence close to the BOP ground truth.

    The bound is 5 % of the diameter (10 mm), not 5 mm: the Kinect depth of this frame lies ~5-7 mm behind the
    ground-truth surface of the can (median depth residual +6.5 mm at the GT pose), so ICP on the depth ends
    ~6.5 mm (ADD) from the GT, with a spread well under 1 mm between starts.
    """
    frame, model, gt, box = lmo_scene()
    pts = model.sample_points(2000, seed=0)
    rng = np.random.default_rng(0)
    ends = []
    with create_renderer(model) as renderer:
        for _ in range(3):
            res = refine_pose(frame, model, renderer, perturb_pose(gt, 5.0, 5.0, rng), box=box)
            assert not res.failed, res.reason
            ends.append(add(res.pose, gt, pts))
            assert ends[-1] < 0.05 * model.diameter_mm
    assert max(ends) - min(ends) < 1.0


def test_behind_the_camera_is_bad_input(motor, motor_renderer, motor_scene):
    sc = motor_scene(0, noise=0.2)
    with pytest.raises(RegistrationError, match="initial pose"):
        refine_pose(sc.frame, motor, motor_renderer, Pose(sc.pose_gt.R, [0.0, 0.0, -500.0]))


def test_symmetric_twin_resolved_by_colour(motor, motor_renderer, motor_scene, points):
    """Started half a coil pitch off in yaw, plain ICP may settle on the neighbouring coil; the colour check not."""
    from twinspect.pose.scores import rot_z

    sc = motor_scene(2, noise=0.2)
    twin = Pose(sc.pose_gt.R @ rot_z(28.0), sc.pose_gt.t_mm)  # close to the neighbouring coil (30 deg)
    plain = refine_pose(sc.frame, motor, motor_renderer, twin, box=sc.box)
    assert add(plain.estimate, sc.pose_gt, points) > 10.0  # geometry alone: the wrong coil
    res = refine_pose(sc.frame, motor, motor_renderer, twin, box=sc.box, config=ICPConfig(resolve_symmetry=True))
    assert not res.failed, res.reason
    assert add(res.pose, sc.pose_gt, points) < 0.25


@pytest.fixture(scope="module")
def synth_motor_scene():
    """A view of the synthetic axial-flux motor (12 coils, 12-fold symmetric in geometry, not in colour)."""
    from twinspect.synth.scenes import MotorSceneSimulator

    with MotorSceneSimulator() as sim:
        return sim.model, sim.scene(8)


def _start(gt: Pose, yaw_deg: float, tilt_deg: float, shift_mm: float) -> Pose:
    from scipy.spatial.transform import Rotation

    from twinspect.pose.scores import rot_z

    tilt = Rotation.from_rotvec([np.deg2rad(tilt_deg), 0.0, 0.0]).as_matrix()
    return Pose(gt.R @ rot_z(yaw_deg) @ tilt, gt.t_mm + gt.R @ np.array([shift_mm, 0.0, 0.0]))


def test_rescue_widens_the_basin(synth_motor_scene):
    """12 deg yaw, 8 deg tilt, 20 mm shift: plain ICP stalls a slot off; the rescue (level on the support plane,
    re-centre on the observation, yaw scan, colour check) finds the right coil."""
    model, sc = synth_motor_scene
    pts = model.sample_points(2000, seed=0)
    init = _start(sc.pose_gt, 12.0, 8.0, 20.0)
    with create_renderer(model) as r:
        plain = refine_pose(sc.frame, model, r, init, box=sc.box,
                            config=ICPConfig(yaw_rescue_below_support=0.0, twin_check_yaw_fraction=0.0))
        assert plain.failed and add(plain.estimate, sc.pose_gt, pts) > 5.0
        res = refine_pose(sc.frame, model, r, init, box=sc.box)
    assert not res.failed, res.reason
    assert add(res.pose, sc.pose_gt, pts) < 0.1 and res.support > 0.95


def test_colour_check_picks_the_right_coil(synth_motor_scene):
    """A start 22 deg off in yaw (beyond half the 30 deg period) converges geometrically onto the neighbouring
    twin; the colour check, triggered by the 8 deg yaw correction, moves it to the right coil."""
    model, sc = synth_motor_scene
    pts = model.sample_points(2000, seed=0)
    init = _start(sc.pose_gt, 22.0, 0.0, 2.0)
    with create_renderer(model) as r:
        twin = refine_pose(sc.frame, model, r, init, box=sc.box, config=ICPConfig(twin_check_yaw_fraction=0.0))
        res = refine_pose(sc.frame, model, r, init, box=sc.box)
    assert not twin.failed and add(twin.pose, sc.pose_gt, pts) > 20.0  # geometry alone: the wrong coil
    assert not res.failed and add(res.pose, sc.pose_gt, pts) < 0.1


def test_subpixel_projective_association_on_a_decimated_frame(motor, motor_renderer, motor_scene, points):
    """On a slanted plane the interpolated target point is the plane's point at the exact projection (the nearest
    pixel's is up to half a pixel off); a pose refined on every second pixel with it is as close as every pixel's."""
    K = CameraIntrinsics(500.0, 500.0, 40.0, 30.0, 80, 60)
    u, v = np.meshgrid(np.arange(80.0), np.arange(60.0))
    depth = (400.0 + 0.8 * (u - 40.0) + 0.3 * (v - 30.0)).astype(np.float32)  # z = a plane in the image
    frame = RGBDFrame(np.zeros((60, 80, 3), np.uint8), depth, K)
    p = np.array([[((u0 - 40.0) * z) / 500.0, ((v0 - 30.0) * z) / 500.0, z]
                  for u0, v0 in [(20.3, 10.7), (50.6, 40.2), (33.5, 22.5)]
                  for z in [400.0 + 0.8 * (u0 - 40.0) + 0.3 * (v0 - 30.0)]])
    near = prepare_target(frame, (0, 0, 80, 60))
    exact = prepare_target(frame, (0, 0, 80, 60), subpixel=True)
    sel, q, _ = exact.associate(p, 5.0, projective=True)
    assert sel.tolist() == [0, 1, 2] and np.abs(q - p).max() < 0.01  # the smoothing leaves the plane a plane
    _, q_near, _ = near.associate(p, 5.0, projective=True)
    assert np.abs(q_near - p).max() > 0.2  # 0.4 mm
    sc = motor_scene(3, noise=0.2)
    small = RGBDFrame(sc.frame.rgb[::2, ::2].copy(), sc.frame.depth_mm[::2, ::2].copy(),
                      sc.frame.intrinsics.decimated(2))
    init = perturb_pose(sc.pose_gt, 3.0, 3.0, np.random.default_rng(3))
    every = refine_pose(sc.frame, motor, motor_renderer, init)
    second = refine_pose(small, motor, motor_renderer, init, config=ICPConfig(subpixel_association=True))
    assert not every.failed and not second.failed
    assert add(second.pose, sc.pose_gt, points) < 0.1  # measured 0.012 mm (every pixel: 0.032)
