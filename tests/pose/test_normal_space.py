"""Normal-space sampling of the ICP source: the few faces across an assembly's long axis hold it along that axis."""

import numpy as np
import pytest

from twinspect.core import Pose
from twinspect.pose.cloud import _normal_space_sample


def test_normal_space_sample_draws_every_direction_up_to_an_equal_share():
    rng = np.random.default_rng(0)
    up = np.tile([0.0, 0.0, 1.0], (900, 1))
    side = np.tile([1.0, 0.0, 0.0], (60, 1))
    back = np.tile([0.0, -1.0, 0.0], (40, 1))
    normals = rng.permutation(np.concatenate([up, side, back]))
    idx = _normal_space_sample(normals, 300)
    assert len(idx) == 300 and len(np.unique(idx)) == 300
    picked = normals[idx]
    assert np.sum(picked[:, 0] > 0.5) == 60 and np.sum(picked[:, 1] < -0.5) == 40  # all of the rare ones
    assert np.sum(picked[:, 2] > 0.5) == 200


@pytest.fixture(scope="module")
def shaft_line_view(tmp_path_factory):
    """A view of the shaft line example (small preset, seed 3, scene 1: a blob on the bracket), its model and
    ground-truth pose."""
    from twinspect.cad import load_model
    from twinspect.core import RGBDFrame
    from twinspect.io.bop import image_path, read_camera_json, read_scene_camera, read_scene_gt
    from twinspect.io.images import read_depth, read_rgb
    from twinspect.synth import SynthConfig, generate_dataset
    from twinspect.synth.examples import write_example

    root = tmp_path_factory.mktemp("shaft")
    generate_dataset(root / "ds", SynthConfig(preset="small", seed=3, waypoints=2),
                     model=write_example("mechanical", root / "model"), scene_ids=[1])
    ds = root / "ds"
    base, _ = read_camera_json(ds / "camera.json")
    sd = ds / "scenes" / "000001"
    cam = read_scene_camera(sd / "scene_camera.json", base.width, base.height)[0]
    frame = RGBDFrame(read_rgb(image_path(sd, "rgb", 0), cam.intrinsics),
                      read_depth(image_path(sd, "depth", 0), cam.depth_scale, cam.intrinsics), cam.intrinsics)
    return load_model(ds / "models" / "assembly.json"), frame, read_scene_gt(sd / "scene_gt.json")[0][0].pose


@pytest.mark.slow
def test_a_pose_off_along_the_shaft_line_is_polished_back(shaft_line_view):
    """1.5 mm along the shaft line's length: the plain sample (tops of the plate and the housing) leaves the fit
    2 mm off, 1.5 % of its pixels seeing the frame behind the twin; the balanced polish brings it within 0.2 mm."""
    from twinspect.evaluate import add
    from twinspect.pose import ICPConfig, refine_pose
    from twinspect.render import create_renderer

    model, frame, gt = shaft_line_view
    pts = model.sample_points(2000, seed=0)
    start = gt @ Pose(np.eye(3), [1.5, 0.0, 0.0])  # model x: the shaft line's length
    with create_renderer(model) as ren:
        plain = refine_pose(frame, model, ren, start, config=ICPConfig(polish_above_violation=1.0))
        polished = refine_pose(frame, model, ren, start)
        from_truth = refine_pose(frame, model, ren, gt)
    assert add(plain.estimate, gt, pts) > 1.0 and plain.violation > 0.01
    assert not polished.failed and add(polished.pose, gt, pts) < 0.2 and polished.violation < plain.violation
    assert add(from_truth.pose, gt, pts) < 0.2
