"""The frame's images drawn from the part's window are the images of the full-frame maps, pixel for pixel."""

import cv2
import numpy as np
import pytest

from twinspect.report.figures import _DIM, heatmap_fast_png, overlay_png


def _read(path):
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)


def test_windowed_heatmap_is_the_full_frame_heatmap(tmp_path):
    rng = np.random.default_rng(3)
    bg = rng.integers(0, 256, (60, 80, 3), np.uint8)
    win = (10, 5, 50, 40)
    values = rng.uniform(0, 9, (35, 40)).astype(np.float32)
    values[rng.random(values.shape) < 0.3] = np.nan
    full = np.full((60, 80), np.nan, np.float32)
    full[5:40, 10:50] = values
    a = heatmap_fast_png(full, tmp_path / "a.png", "mm", 6.0, background=bg, title="t")
    b = heatmap_fast_png(values, tmp_path / "b.png", "mm", 6.0, background=bg, title="t", window=win)
    assert np.array_equal(_read(a), _read(b))
    # the dimmed background is the camera image at 35 %, as the float formula gives it
    assert np.array_equal(_DIM[bg], (bg.astype(np.float32) * 0.35).astype(np.uint8))
    with pytest.raises(ValueError, match="do not fill the window"):
        heatmap_fast_png(values[:-1], tmp_path / "c.png", "mm", 6.0, background=bg, window=win)
    with pytest.raises(ValueError, match="needs the background"):
        heatmap_fast_png(values, tmp_path / "c.png", "mm", 6.0, window=win)


def test_overlay_tints_each_defect_box_by_box_as_the_float_formula(tmp_path):
    rng = np.random.default_rng(4)
    rgb = rng.integers(0, 256, (50, 70, 3), np.uint8)
    m1 = np.zeros((50, 70), bool)
    m1[25:40, 8:30] = True  # the labels are drawn above each box
    m2 = np.zeros((50, 70), bool)
    m2[30:45, 40:60] = rng.random((15, 20)) < 0.6
    out = _read(overlay_png(rgb, [(m1, "crack", "a"), (m2.astype(np.uint8), "existence", "b"),
                                  (np.zeros((50, 70), bool), "color", "c")], tmp_path / "o.png"))
    out = cv2.cvtColor(out, cv2.COLOR_BGR2RGB)
    expect = rgb.astype(np.float32)
    for m, tint in ((m1, (255, 255, 0)), (m2, (255, 60, 60))):
        expect[m] = 0.45 * expect[m] + 0.55 * np.array(tint, np.float32)
    expect = expect.astype(np.uint8)
    inside = (m1 | m2) & ~(cv2.dilate((m1 | m2).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
                            & ~cv2.erode((m1 | m2).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool))
    assert inside.sum() > 100  # away from the outlines and labels drawn on top
    assert np.array_equal(out[inside], expect[inside])
    # nothing tinted outside the defects: above every label, and the corner below the first box
    assert np.array_equal(out[:8], rgb[:8]) and np.array_equal(out[42:, :35], rgb[42:, :35])


def test_frame_images_of_a_windowed_result_are_those_of_its_full_frame_maps(tmp_path):
    from twinspect.inspect import Inspector
    from twinspect.inspect.outputs import twin_rgb, write_frame_images
    from twinspect.synth.dataset import SynthConfig, simulate_view
    from twinspect.synth.motor import assemble, motor_parts

    frame, _, _, _ = simulate_view(3, SynthConfig(), defects=[{"category": "existence", "coil": 2}])
    with Inspector(assemble(motor_parts())) as ins:
        res = ins.inspect(frame)
    assert res.pose is not None and res.window is not None, "the motor is inspected in its window"
    paths = {p.name: p for p in write_frame_images(res, frame, tmp_path, "f")}
    assert np.array_equal(twin_rgb(res), res.render.rgb)
    c = res.comparison  # the full-frame maps, pasted from the window's
    full = heatmap_fast_png(np.where(c.usable, c.depth.abs_mm, np.nan), tmp_path / "full.png", "|dz| mm",
                            vmax=max(3 * float(c.depth_threshold_mm), 3.0), background=frame.rgb,
                            title=f"depth deviation, threshold {c.depth_threshold_mm:.2f} mm")
    assert np.array_equal(_read(paths["f_depth_dev.png"]), _read(full))
    full = heatmap_fast_png(c.delta_e, tmp_path / "full.png", "dE Lab", vmax=max(2 * float(c.delta_e_threshold), 20.0),
                            background=frame.rgb, cmap="viridis",
                            title=f"colour deviation, threshold dE {c.delta_e_threshold:.1f}")
    assert np.array_equal(_read(paths["f_color_dev.png"]), _read(full))
    assert sorted(paths) == sorted(["f_rgb.png", "f_render.png", "f_depth_dev.png", "f_color_dev.png",
                                    "f_overlay.png"] + [f"f_mask_{v.part_name}_{v.verdict}.png" for v in res.defects])
