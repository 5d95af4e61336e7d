import numpy as np
import pytest

from tests.pose.conftest import bracket_model
from twinspect.core import ConfigError, FrameError, Pose, RegistrationError, RGBDFrame
from twinspect.detect import PlaneDetector
from twinspect.evaluate import add
from twinspect.pose import InitialPoseConfig, colour_distance, estimate_initial_pose
from twinspect.pose.scores import rot_z as _rot_z
from twinspect.render import create_renderer
from twinspect.synth.scenes import SceneSimulator

PLANE_ONLY = InitialPoseConfig(methods=("plane",))


@pytest.mark.parametrize("seed", [11, 12])
def test_from_scratch_lands_on_the_right_coil(motor, motor_renderer, motor_scene, seed):
    sc = motor_scene(seed, noise=0.3, distractors=1)
    det = PlaneDetector(motor).detect(sc.frame)
    assert len(det) == 1
    res = estimate_initial_pose(sc.frame, motor, motor_renderer, det[0], PLANE_ONLY)
    assert not res.failed, res.reason
    pts = motor.sample_points(2000, seed=0)
    assert add(res.pose, sc.pose_gt, pts) < 0.1 * motor.diameter_mm  # plain ADD: the right coil, not a twin
    assert add(res.pose, sc.pose_gt, pts) < 1.0
    assert res.method == "plane+colour" and res.n_hypotheses >= motor.symmetry_order
    assert res.score > 0.8 and res.refine is not None and not res.refine.failed
    assert res.candidates[0].colour_distance < res.candidates[1].colour_distance


def test_colour_tells_the_symmetric_twins_apart(motor, motor_renderer, motor_scene):
    sc = motor_scene(11, noise=0.3)
    d = []
    for k in range(motor.symmetry_order):
        pose = Pose(sc.pose_gt.R @ _rot_z(30.0 * k), sc.pose_gt.t_mm)
        r = motor_renderer.render(pose, sc.frame.intrinsics)
        d.append(colour_distance(sc.frame, r.rgb, r.depth_mm))
    assert int(np.argmin(d)) == 0
    assert min(d[1:]) > 1.5 * d[0]


def test_no_object_fails(motor, motor_renderer, motor_scene):
    full = motor_scene(0, noise=0.2)
    empty = motor_scene(0, noise=0.2, with_object=False)
    res = estimate_initial_pose(empty.frame, motor, motor_renderer, full.box, PLANE_ONLY)
    assert res.failed and res.pose is None and "no object" in res.reason
    res = estimate_initial_pose(empty.frame, motor, motor_renderer, None, PLANE_ONLY)
    assert res.failed and res.pose is None


def test_asymmetric_bracket_from_scratch():
    model = bracket_model()
    pts = model.sample_points(2000, seed=0)
    with SceneSimulator(model) as sim, create_renderer(model) as renderer:
        sc = sim.scene(201, depth_noise_mm=0.3)
        det = PlaneDetector(model).detect(sc.frame)
        res = estimate_initial_pose(sc.frame, model, renderer, det[0], PLANE_ONLY)
    assert not res.failed, res.reason
    assert res.n_hypotheses == 36 and res.method == "plane"
    assert add(res.pose, sc.pose_gt, pts) < 0.1 * model.diameter_mm


def test_bad_input(motor, motor_renderer, motor_scene, cube):
    sc = motor_scene(0, noise=0.2)
    h, w = sc.frame.intrinsics.shape
    zero = RGBDFrame(sc.frame.rgb, np.zeros((h, w), np.float32), sc.frame.intrinsics)
    with pytest.raises(FrameError, match="no valid pixel"):
        estimate_initial_pose(zero, motor, motor_renderer, sc.box)
    with pytest.raises(RegistrationError, match="another model"):
        estimate_initial_pose(sc.frame, cube, motor_renderer, sc.box)
    with pytest.raises(RegistrationError, match="no pixel inside"):
        estimate_initial_pose(sc.frame, motor, motor_renderer, (-50, -50, -10, -10))
    with pytest.raises(ConfigError, match="unknown pose generator"):
        InitialPoseConfig(methods=("ppf",))


def test_search_on_a_lighter_copy(motor, motor_scene):
    """A dense model (64x the triangles) searched on its decimated copy lands where the model itself does."""
    from tests.cad.test_simplify import dense
    from twinspect.cad.simplify import simplified

    sc = motor_scene(11, noise=0.3, distractors=1)
    det = PlaneDetector(motor).detect(sc.frame)
    hi = dense(motor)
    light = simplified(hi, 3000)
    pts = motor.sample_points(2000, seed=0)
    with create_renderer(hi) as r_hi, create_renderer(light) as r_light:
        res = estimate_initial_pose(sc.frame, hi, r_hi, det[0], PLANE_ONLY, search=(light, r_light))
        assert not res.failed, res.reason
        assert add(res.pose, sc.pose_gt, pts) < 1.0 and res.refine is not None
        with pytest.raises(RegistrationError, match="search"):
            estimate_initial_pose(sc.frame, hi, r_hi, det[0], PLANE_ONLY, search=(light, r_hi))
