import cv2
import numpy as np
import pytest

from twinspect.compare import (
    color_deviation,
    delta_e,
    depth_deviation,
    deviation_volume_mm3,
    fit_channel_gain,
    linear_to_srgb,
    occlusion_mask,
    rgb_to_lab,
    srgb_to_linear,
)
from twinspect.core import CameraIntrinsics, FrameError


def test_depth_deviation_sign_and_validity():
    render = np.array([[500.0, 500.0, 0.0], [500.0, 500.0, 500.0]], np.float32)
    frame = np.array([[490.0, 503.0, 480.0], [0.0, 500.0, 500.5]], np.float32)
    dd = depth_deviation(render, frame)
    assert dd.valid.tolist() == [[True, True, False], [False, True, True]]
    assert dd.signed_mm[0, 0] == pytest.approx(-10.0)  # real surface nearer: negative
    assert dd.signed_mm[0, 1] == pytest.approx(3.0)  # farther: positive
    assert dd.abs_mm[1, 2] == pytest.approx(0.5)
    assert np.isnan(dd.signed_mm[0, 2]) and np.isnan(dd.abs_mm[1, 0])  # unknown where not valid
    assert dd.abs_mm.dtype == np.float32
    abs_mm, signed_mm, valid = dd  # unpacks as a tuple
    assert np.array_equal(valid, dd.valid)


def test_depth_deviation_bad_input():
    with pytest.raises(FrameError, match="frame depth"):
        depth_deviation(np.zeros((4, 4), np.float32), np.zeros((4, 5), np.float32))
    with pytest.raises(FrameError, match="float"):
        depth_deviation(np.zeros((4, 4), np.uint16), np.zeros((4, 4), np.float32))
    with pytest.raises(FrameError, match=r"\(H, W\)"):
        depth_deviation(np.zeros((4, 4, 1), np.float32), np.zeros((4, 4), np.float32))


def test_srgb_linear_round_trip():
    x = np.arange(256, dtype=np.uint8)
    back = np.round(255 * linear_to_srgb(srgb_to_linear(x)))
    assert np.array_equal(back, x)
    assert srgb_to_linear(np.uint8(255)) == pytest.approx(1.0)


def test_lab_known_values_and_linear_path():
    lab = rgb_to_lab(np.array([[255, 255, 255], [0, 0, 0]], np.uint8))
    assert lab[0] == pytest.approx([100.0, 0.0, 0.0], abs=0.05)
    assert lab[1] == pytest.approx([0.0, 0.0, 0.0], abs=0.05)
    rgb = np.random.default_rng(3).integers(0, 256, (50, 3)).astype(np.uint8)
    assert np.abs(rgb_to_lab(srgb_to_linear(rgb), linear=True) - rgb_to_lab(rgb)).max() < 0.5


def test_delta_e_lightness_weight():
    a = np.array([50.0, 10.0, 0.0], np.float32)
    b = np.array([60.0, 10.0, 0.0], np.float32)
    assert delta_e(a, b) == pytest.approx(10.0)
    assert delta_e(a, b, lightness_weight=0.5) == pytest.approx(5.0)


def test_fit_channel_gain_is_robust_to_outliers():
    rng = np.random.default_rng(0)
    render = rng.integers(40, 220, (40, 40, 3)).astype(np.uint8)
    gain = np.array([0.8, 1.0, 1.2])
    frame = np.round(255 * linear_to_srgb(srgb_to_linear(render) * gain.astype(np.float32))).astype(np.uint8)
    frame[:12] = rng.integers(0, 256, (12, 40, 3))  # 30 % garbage (a defect, a highlight)
    assert fit_channel_gain(render, frame) == pytest.approx(gain, abs=0.03)


def _lit(rgb: np.ndarray, gain) -> np.ndarray:
    lin = srgb_to_linear(rgb) * np.asarray(gain, np.float32)
    return np.round(255 * linear_to_srgb(lin)).astype(np.uint8)


def test_color_deviation_modes_under_lighting_change():
    rng = np.random.default_rng(1)
    render = np.zeros((30, 60, 3), np.uint8)
    render[:, :30] = (180, 60, 50)
    render[:, 30:] = (60, 140, 190)
    frame = _lit(render, [1.15, 0.95, 0.8])
    frame = np.clip(frame + rng.normal(0, 1.5, frame.shape), 0, 255).astype(np.uint8)
    mask = np.ones((30, 60), bool)
    lab = color_deviation(render, frame, mask, "lab")
    norm = color_deviation(render, frame, mask, "normalized")
    assert lab.dtype == np.float32 and norm.shape == (30, 60)
    assert np.nanmedian(norm) < 0.25 * np.nanmedian(lab)
    assert np.nanmedian(norm) < 2.0
    # per-part gains also absorb lighting that differs between parts
    part_id = np.zeros((30, 60), np.int16)
    part_id[:, 30:] = 1
    frame2 = frame.copy()
    frame2[:, 30:] = _lit(render[:, 30:], [0.7, 0.7, 0.7])
    global_gain = color_deviation(render, frame2, mask, "normalized")
    per_part = color_deviation(render, frame2, mask, "normalized", part_id=part_id)
    assert np.nanmedian(per_part[:, 30:]) < 0.5 * np.nanmedian(global_gain[:, 30:])


def test_color_deviation_mask_and_chroma_weight():
    render = np.full((10, 10, 3), 128, np.uint8)
    frame = np.full((10, 10, 3), 100, np.uint8)  # darker grey: a pure lightness change
    mask = np.zeros((10, 10), bool)
    mask[2:5, 2:5] = True
    de = color_deviation(render, frame, mask)
    assert np.isnan(de[~mask]).all() and np.isfinite(de[mask]).all()
    chroma = color_deviation(render, frame, mask, lightness_weight=0.0)
    assert np.nanmax(chroma) < 0.1 < np.nanmin(de[mask])
    assert np.isnan(color_deviation(render, frame, np.zeros((10, 10), bool))).all()


def test_color_deviation_bad_input():
    img = np.zeros((4, 4, 3), np.uint8)
    with pytest.raises(ValueError, match="color mode"):
        color_deviation(img, img, mode="hsv")
    with pytest.raises(FrameError, match="uint8"):
        color_deviation(img.astype(np.float32), img)
    with pytest.raises(FrameError, match="mask"):
        color_deviation(img, img, np.ones((3, 4), bool))


def test_occlusion_mask_seeds_grow_and_outside_twin():
    render = np.zeros((40, 40), np.float32)
    render[5:35, 5:35] = 500.0
    frame = render.copy()
    frame[frame == 0] = 520.0  # table around the twin, farther
    frame[10:20, 10:20] = 300.0  # an occluder far in front
    frame[10:20, 20:23] = 490.0  # its lower rim: nearer, but less than occlusion_mm
    frame[28:32, 28:32] = 485.0  # extra material 15 mm high, not connected: a deformation
    frame[0:3, 0:10] = 380.0  # an object outside the twin, above all of it
    occ = occlusion_mask(render, frame, occlusion_mm=40.0, grow_mm=5.0, margin_px=0)
    assert occ[10:20, 10:23].all()
    assert not occ[28:32, 28:32].any()
    assert occ[0:3, 0:10].all()
    assert occ.sum() == 10 * 13 + 30
    no_grow = occlusion_mask(render, frame, occlusion_mm=40.0, margin_px=0)
    assert not no_grow[10:20, 20:23].any()
    assert occlusion_mask(render, render, 40.0).sum() == 0


def test_an_occluder_grown_out_of_the_twin_is_material_not_an_occluder():
    """A housing's top (500 mm) beside a plate far below (600 mm): a blob grown out of the housing's edge hangs
    over the plate (100 mm nearer than the plate there: an occluder's seed). Its border with the housing's top
    continues that surface's depth, so with ``attached_share`` it is not an occluder; a box floating 50 mm above
    the housing steps away from the surface it covers and stays one, and so does a speck along an edge."""
    yy, xx = np.mgrid[0:60, 0:80]
    render = np.where(xx < 40, 500.0, 600.0).astype(np.float32)
    frame = render.copy()
    r = np.hypot(yy - 40.0, xx - 40.0)
    blob = r < 18.0  # a sphere of 25 px fused into the face: a cap 7.3 mm high meeting it at 46 deg
    frame[blob] = (500.0 - (np.sqrt(25.0**2 - r[blob] ** 2) - np.sqrt(25.0**2 - 18.0**2))).astype(np.float32)
    frame[2:14, 25:55] = 450.0  # a box in front of the housing and the plate
    frame[2, 70:72] = 495.0  # a speck over the plate
    kw = {"occlusion_mm": 60.0, "grow_mm": 1.5, "margin_px": 0}
    plain = occlusion_mask(render, frame, **kw)
    assert plain[blob & (xx >= 40)].all() and plain[blob].sum() > 0.9 * blob.sum()  # taken for an occluder
    occ = occlusion_mask(render, frame, attached_share=0.5, **kw)
    assert not occ[blob].any()
    assert occ[2:14, 25:55].all() and occ[2, 70:72].all()
    assert occ.sum() == 12 * 30 + 2


def test_deviation_volume_of_a_block():
    k = CameraIntrinsics(fx=1000.0, fy=1000.0, cx=9.5, cy=9.5, width=20, height=20)
    depth = np.full((20, 20), 500.0, np.float32)
    mask = np.zeros((20, 20), bool)
    mask[5:15, 5:15] = True  # 100 px of 0.5 x 0.5 mm at 500 mm
    dev = np.where(mask, 10.0, np.nan).astype(np.float32)
    assert deviation_volume_mm3(mask, dev, depth, k) == pytest.approx(100 * 0.25 * 10.0)


def test_opencv_lab_scale_is_float_zero_to_one():
    # the reason for the [0, 1] scaling: uint8 Lab would put L in 0..255
    white = np.ones((1, 1, 3), np.float32)
    assert cv2.cvtColor(white, cv2.COLOR_RGB2Lab)[0, 0, 0] == pytest.approx(100.0, abs=0.05)


def test_srgb_table_equals_the_formula():
    from twinspect.compare.deviation import _srgb_to_linear, srgb_to_linear

    x = np.arange(256, dtype=np.uint8).reshape(16, 16)
    ref = _srgb_to_linear(x.astype(np.float32) / 255.0)
    out = srgb_to_linear(x)
    assert out.dtype == np.float32 and np.array_equal(out, ref)
    assert np.array_equal(srgb_to_linear(x.astype(np.float32) / 255.0), ref)


def test_material_fused_to_the_twin_needs_a_body_of_2_x_2_px_one_pixel_inside():
    """A 4 x 4 px blob continuing the surface around it has a 2 x 2 px body 2 px inside its outline (exact distances:
    the smallest extra material the frame resolves, with a pixel of rim): fused. A sliver 2 px wide has none."""
    from twinspect.compare.deviation import _attached

    def attached(rows, cols):
        labels = np.zeros((20, 20), np.int32)
        labels[rows, cols] = 1
        fd = np.where(labels > 0, 995.0, 1000.0).astype(np.float32)  # 5 mm proud of the surface around it
        return bool(_attached(labels, 2, fd, labels == 0, 10.0, 50.0, 0.5)[1])

    assert attached(slice(8, 12), slice(8, 12))
    assert not attached(slice(8, 10), slice(4, 16))
