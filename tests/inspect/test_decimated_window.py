"""A large window judged on every second pixel (``InspectConfig.window_max_pixels``): masks brought back to every
pixel by the guided upsampling, the same verdicts as every pixel gives, full-frame maps and images on demand."""

import numpy as np
import pytest

from twinspect.core.errors import FrameError
from twinspect.evaluate.defects import mask_iou
from twinspect.inspect import InspectConfig, Inspector
from twinspect.inspect.outputs import write_frame_images
from twinspect.inspect.upsample import aligned_box, guide_labels, upsample_mask, upsample_nearest
from twinspect.synth.dataset import SynthConfig, simulate_view
from twinspect.synth.motor import assemble, motor_parts


def _scene(h=121, w=163):
    """Part ids (two discs on a plate, a one-pixel sliver of the plate) and a signed depth deviation (a nearer
    blob on part 1, a farther groove on part 2), mm."""
    yy, xx = np.mgrid[:h, :w]
    pid = np.full((h, w), -1, np.int16)
    pid[10:111, 8:155] = 0
    pid[(yy - 50) ** 2 + (xx - 50) ** 2 < 33**2] = 1
    pid[(yy - 60) ** 2 + (xx - 118) ** 2 < 29**2] = 2
    pid[30:90, 84] = 0  # a sliver between the discs' grid points
    signed = np.zeros((h, w), np.float32)
    signed[(yy - 47) ** 2 + (xx - 45) ** 2 < 11.3**2] = -6.0
    signed[(np.abs(xx - 0.4 * yy - 96) < 1.6) & (pid == 2)] = 5.0
    signed[pid < 0] = np.nan
    return pid, signed


@pytest.mark.parametrize("stride", [2, 3])
def test_upsample_mask_follows_the_parts_and_the_depth(stride):
    pid, signed = _scene()
    labels = guide_labels(pid, signed, 1.0)
    truth = {"part 1": pid == 1, "part 2": pid == 2, "parts 0 and 2": (pid == 0) | (pid == 2),
             "nearer blob": signed < -1.0, "farther groove": signed > 1.0}
    for name, exact in truth.items():
        coarse = exact[::stride, ::stride]
        box = aligned_box([coarse], stride, pid.shape)
        x0, y0, x1, y1 = box
        assert y0 % stride == 0 and x0 % stride == 0
        assert (y1 - 1) % stride == 0 or y1 == pid.shape[0]
        up = np.zeros(pid.shape, bool)
        up[y0:y1, x0:x1] = upsample_mask(coarse, labels[y0:y1, x0:x1], stride, (y0, x0))
        near = upsample_nearest(coarse, stride, pid.shape)
        wrong, wrong_near = np.count_nonzero(up != exact), np.count_nonzero(near != exact)
        assert wrong <= 0.002 * exact.sum(), (name, wrong, wrong_near)  # every pixel but a handful
        assert wrong_near > 10 * max(wrong, 1)  # nearest-neighbour misses the boundaries
        if name == "part 1":
            assert wrong == 0


def test_aligned_box_and_nearest():
    m = np.zeros((10, 12), bool)
    assert aligned_box([m], 2, (20, 23)) is None
    m[3:5, 4] = True
    assert aligned_box([m], 2, (20, 23)) == (6, 4, 11, 11)  # grid points 3..5 x 2..5, in pixels
    m[9, 11] = True  # the grid's last point: the box reaches the crop's end
    assert aligned_box([m], 2, (20, 23), margin=0) == (8, 6, 23, 20)
    up = upsample_nearest(np.arange(6).reshape(2, 3), 2, (3, 5))
    assert up.tolist() == [[0, 0, 1, 1, 2], [0, 0, 1, 1, 2], [3, 3, 4, 4, 5]]
    with pytest.raises(FrameError, match="grid point"):
        upsample_mask(m, np.zeros((4, 4), np.int32), 2, (1, 0))


@pytest.fixture(scope="module")
def inspectors():
    motor = assemble(motor_parts())
    with Inspector(motor, InspectConfig(window_max_pixels=0)) as every, Inspector(motor) as second:
        yield every, second


CASES = [
    [{"category": "color", "coil": 8, "color_rgb": [40, 160, 60]}],
    [{"category": "crack", "coil": 1, "depth_mm": 10.0}],
    [{"category": "deformation", "coil": 10, "volume_cm3": 1.0}],
]


@pytest.mark.slow
@pytest.mark.parametrize("defects", CASES, ids=["color", "crack", "deformation"])
def test_2mp_window_judged_on_every_second_pixel(inspectors, defects, tmp_path):
    """A 2 MP view: the window (about 500,000 pixels) is refined and judged on every second pixel; the verdicts
    are every pixel's, the masks close to theirs (a thin crack's the least), and the full-frame maps and images full
    size."""
    frame, pose, _, _ = simulate_view(17, SynthConfig(resolution="2mp"), defects=defects)
    every, second = inspectors
    a = every.inspect(frame, pose, pose_source="carried")
    b = second.inspect(frame, pose, pose_source="carried")
    assert a.window_stride == 1 and b.window_stride == 2 and b.to_dict()["window_stride"] == 2
    x0, y0, x1, y1 = b.window
    assert b.window_render.depth_mm.shape == ((y1 - y0 + 1) // 2, (x1 - x0 + 1) // 2)
    assert b.render.depth_mm.shape == frame.depth_mm.shape and b.comparison.delta_e.shape == frame.depth_mm.shape
    assert np.abs(b.pose.t_mm - a.pose.t_mm).max() < 0.1
    assert [v.verdict for v in b.verdicts] == [v.verdict for v in a.verdicts]
    defect = [v for v in a.verdicts if v.is_defect]
    assert len(defect) == 1
    p = defect[0].part_index
    assert b.verdicts[p].mask.shape == frame.depth_mm.shape
    least = {"color": 0.99, "crack": 0.85, "deformation": 0.95}[defects[0]["category"]]  # measured .997 .901 .984
    assert mask_iou(b.verdicts[p].mask, a.verdicts[p].mask) > least
    import cv2

    for path in write_frame_images(b, frame, tmp_path, "f"):
        h, w = cv2.imread(str(path)).shape[:2]
        wide = path.stem.endswith("_dev")  # the heatmaps carry a colour bar on the right
        assert h == frame.depth_mm.shape[0] and (w > 1600 if wide else w == 1600), path.name


@pytest.mark.slow
def test_2mp_whole_frame_judged_on_every_third_pixel(inspectors):
    """Without the window (``window=False``) the whole 2 MP frame is the budget's: every third pixel, the same
    verdicts, the repainted coil's mask at full resolution."""
    frame, pose, _, _ = simulate_view(17, SynthConfig(resolution="2mp"), defects=CASES[0])
    every, _ = inspectors
    with Inspector(every.model, InspectConfig(window=False)) as whole:
        b = whole.inspect(frame, pose, pose_source="carried")
    a = every.inspect(frame, pose, pose_source="carried")
    assert b.window is None and b.window_stride == 3 and b.render.depth_mm.shape == frame.depth_mm.shape
    assert [v.verdict for v in b.verdicts] == [v.verdict for v in a.verdicts]
    p = next(v.part_index for v in a.verdicts if v.is_defect)
    assert mask_iou(b.verdicts[p].mask, a.verdicts[p].mask) > 0.98
