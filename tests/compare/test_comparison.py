import numpy as np
import pytest

from tests.compare import scenes
from twinspect.compare import CompareConfig, Comparison, compare_frame, fit_channel_gain
from twinspect.core import CameraIntrinsics, FrameError, RGBDFrame


@pytest.fixture(scope="module")
def model():
    return scenes.motor_model()


@pytest.fixture(scope="module")
def twin(model):
    return scenes.twin_render(model)


def _frame(mods=None, seed=0, **kw):
    return scenes.simulate_frame(scenes.scene_model(mods or scenes.Mods()), np.random.default_rng(seed), **kw)


def test_nominal_frame_has_no_regions(twin):
    gain = np.array([1.15, 0.9, 0.85])
    c = compare_frame(twin, _frame(gain=gain))
    assert isinstance(c, Comparison)
    assert c.regions == ()
    assert 1.0 <= c.depth_threshold_mm < 1.5  # floor over 0.2 mm noise
    assert c.delta_e_threshold == 8.0
    assert c.gain_rgb == pytest.approx(gain, abs=0.06)  # the shading ramp adds a little
    assert not c.occluded.any()
    assert c.agreeing.sum() > 0.95 * c.usable[c.judged_part_id >= 0].sum()
    judged = c.judged_part_id >= 0
    assert np.nanmedian(c.delta_e[judged]) < 3.0


def test_missing_coil_is_a_farther_region(twin):
    c = compare_frame(twin, _frame(scenes.Mods(removed=(2,))))
    far = c.regions_of("farther")
    assert len(far) == 1 and far[0].main_part == 3
    assert far[0].mean_deviation == pytest.approx(13.0, abs=2.5)  # coil height seen at a tilt
    assert not c.regions_of("nearer")


def test_normalized_mode_beats_lab_under_a_lighting_change(twin):
    frame = _frame(gain=[1.2, 1.0, 0.8])
    lab = compare_frame(twin, frame, CompareConfig(color_mode="lab", delta_e_threshold=8.0))
    norm = compare_frame(twin, frame, CompareConfig(color_mode="normalized", delta_e_threshold=8.0))
    judged = twin.part_id >= 0
    assert np.nanmean(norm.delta_e[judged]) < 0.5 * np.nanmean(lab.delta_e[judged])
    assert norm.color.sum() < lab.color.sum()
    assert lab.gain_rgb.tolist() == [1.0, 1.0, 1.0]


def test_occluder_is_masked_not_nearer(twin):
    c = compare_frame(twin, _frame(scenes.Mods(boxes=[scenes.occluder_box(6)])))
    coil = twin.part_id == 7
    assert c.occluded[coil].mean() > 0.9
    assert not c.regions_of("nearer")


def test_zero_depth_frame(twin):
    frame = _frame()
    blind = RGBDFrame(frame.rgb, np.zeros_like(frame.depth_mm), frame.intrinsics)
    c = compare_frame(twin, blind)
    assert not c.depth.valid.any() and not c.usable.any()
    assert c.regions_of("nearer") == [] and c.regions_of("farther") == []
    assert np.isfinite(c.gain_rgb).all()


def test_fixed_thresholds_and_config_validation(twin):
    c = compare_frame(twin, _frame(), CompareConfig(depth_threshold_mm=3.0, delta_e_threshold=20.0))
    assert c.depth_threshold_mm == 3.0 and c.delta_e_threshold == 20.0
    with pytest.raises(ValueError, match="depth_threshold_mm"):
        CompareConfig(depth_threshold_mm=-1.0)
    with pytest.raises(ValueError, match="color_mode"):
        CompareConfig(color_mode="rgb")
    with pytest.raises(ValueError, match="edge_band_px"):
        CompareConfig(edge_band_px=1.5)
    with pytest.raises(ValueError, match="floors"):
        CompareConfig(depth_floor_mm=6.0)


def test_size_mismatch(twin):
    frame = _frame()
    k = frame.intrinsics
    small = RGBDFrame(frame.rgb[:100], frame.depth_mm[:100], CameraIntrinsics(k.fx, k.fy, k.cx, k.cy, k.width, 100))
    with pytest.raises(FrameError, match="render is"):
        compare_frame(twin, small)


def test_gain_helper_matches_comparison(twin):
    frame = _frame(gain=[0.9, 1.1, 1.0], seed=3)
    c = compare_frame(twin, frame)
    again = fit_channel_gain(twin.rgb, frame.rgb, c.agreeing & (c.judged_part_id >= 0))
    assert again == pytest.approx(c.gain_rgb)


def test_thin_slot_survives_in_the_raw_farther_mask(twin):
    c = compare_frame(twin, _frame(scenes.Mods(slot_coil=0, slot_width_mm=1.0)))
    coil = twin.part_id == 1
    raw = (c.farther_raw & coil).sum()
    assert raw >= 15  # a ~2 px wide slot across the coil
    assert (c.farther & coil).sum() < 0.5 * raw  # the opening removes most of it
    assert not (c.farther_raw & ~coil & c.usable & (twin.part_id >= 0)).sum() > 5
    assert np.array_equal(c.depth_tolerance_mm, np.maximum(c.farther_tolerance_mm, c.nearer_tolerance_mm))
    assert (c.farther_tolerance_mm >= c.depth_threshold_mm).all() and (c.nearer_tolerance_mm >= 0).all()


def test_ignore_region_is_not_judged(model, twin):
    """A don't-care box around coil 2 (say the CAD knowingly differs there): its missing coil is not a defect,
    the box's pixels are marked ``ignored`` (and treated as occluded), the rest of the part map is judged."""
    from twinspect.cad import IgnoreBox
    from twinspect.compare import ignore_mask

    frame = _frame(scenes.Mods(removed=(2,)))
    c0 = compare_frame(twin, frame)
    assert c0.regions_of("farther") and not c0.ignored.any()
    centre = scenes.coil_center(2)
    box = IgnoreBox(tuple(centre - 25.0), tuple(centre + 25.0), "coil 2 area")
    mask = ignore_mask(twin.depth_mm, scenes.estimated_pose(), scenes.CAMERA, [box])
    assert mask.any() and not (mask & ~twin.mask).any()
    c = compare_frame(twin, frame, ignore=mask)
    assert not c.regions_of("farther") and not c.farther.any()
    assert np.array_equal(c.ignored, mask) and not (c.occluded ^ mask).any()
    assert not (c.judged_part_id[mask] >= 0).any() and (c.judged_part_id >= 0).sum() > 1000
    with pytest.raises(FrameError, match="ignore mask"):
        compare_frame(twin, frame, ignore=mask[:-1])


def test_ignore_box_validation_and_assembly(tmp_path):
    import json

    from twinspect.cad import IgnoreBox, load_assembly
    from twinspect.core import ModelError

    with pytest.raises(ModelError, match="below"):
        IgnoreBox((0, 0, 0), (1, -1, 1))
    with pytest.raises(ModelError, match="3 finite"):
        IgnoreBox((0, 0), (1, 1, 1))
    spec = {"name": "a", "parts": [{"name": "p", "type": "t", "color": [1, 2, 3],
                                    "primitive": {"kind": "box", "size_mm": [10, 10, 10]}}],
            "ignore_regions": [{"name": "label", "min_mm": [-1, -1, 4], "max_mm": [1, 1, 6]}]}
    path = tmp_path / "assembly.json"
    path.write_text(json.dumps(spec))
    m = load_assembly(path)
    assert m.ignore_regions == (IgnoreBox((-1.0, -1.0, 4.0), (1.0, 1.0, 6.0), "label"),)
    assert m.ignore_regions[0].contains(np.array([[0, 0, 5], [0, 0, 7]])).tolist() == [True, False]
    spec["ignore_regions"][0]["max_mm"] = [1, 1, 3]
    path.write_text(json.dumps(spec))
    with pytest.raises(ModelError, match="below"):
        load_assembly(path)
    assert m.with_ignore_regions([((0, 0, 0), (1, 1, 1))]).ignore_regions[0].max_mm == (1.0, 1.0, 1.0)


def test_bleeding_depth_edges_are_not_missing_material(twin):
    """A sensor whose depth edges bleed (the 2 px inside the silhouette read 60 mm behind) is recognised: the band
    is measured, and at the outline, where the table lies behind, nothing is reported; inside the outline, where
    the twin itself says what lies within reach, only a deviation beyond all of it is (60 mm is); with the band
    off, the whole rim is reported."""
    import cv2

    from twinspect.compare import silhouette_distance_px

    frame = _frame()
    d = silhouette_distance_px(twin.depth_mm)
    rim = twin.mask & (d <= 2) & (frame.depth_mm > 0)
    to_background = cv2.distanceTransform(twin.mask.astype(np.uint8), cv2.DIST_L2, 5)
    outline, inner = twin.mask & (to_background <= 2.5), twin.mask & (to_background > 4.5)
    depth = frame.depth_mm.copy()
    depth[rim] += 60.0
    bled = RGBDFrame(frame.rgb, depth, frame.intrinsics)
    c = compare_frame(twin, bled)
    assert c.silhouette_band_px == 2
    assert not (c.farther_raw & rim & outline).any()
    assert (c.farther_raw & rim & inner).sum() > 0.5 * (rim & inner).sum()
    off = compare_frame(twin, bled, CompareConfig(silhouette_band_px=0))
    assert off.silhouette_band_px == 0 and (off.farther_raw & rim).sum() > 0.5 * rim.sum()
    assert compare_frame(twin, frame).silhouette_band_px == 0  # the simulated sensor drops edges, no bleeding
    with pytest.raises(ValueError, match="silhouette_band_px"):
        CompareConfig(silhouette_band_px=-1)


def test_inside_the_edge_band_depth_within_reach_is_bleeding_and_beyond_it_a_defect(twin):
    """The near side of each depth step reads the farthest depth within 2 px (a structured-light sensor's
    bleeding): nothing reported. A blob standing 10 mm proud on a coil's rim, inside that band, still is."""
    import cv2

    from twinspect.compare import silhouette_distance_px

    frame = _frame()
    d = silhouette_distance_px(twin.depth_mm)
    band = twin.mask & (d <= 2)
    farthest = cv2.dilate(frame.depth_mm, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))
    depth = frame.depth_mm.copy()
    depth[band] = farthest[band]
    cfg = CompareConfig(silhouette_band_px=2)
    c = compare_frame(twin, RGBDFrame(frame.rgb, depth, frame.intrinsics), cfg)
    assert not (c.farther_raw & band).any() and not (c.nearer_raw & band).any()
    coil = (twin.part_id == 3) & band & (np.abs(frame.depth_mm - twin.depth_mm) < 1.0)  # the coil itself seen
    ys, xs = np.nonzero(coil)
    yy, xx = np.mgrid[: depth.shape[0], : depth.shape[1]]
    blob = coil & (np.hypot(yy - ys[len(ys) // 2], xx - xs[len(xs) // 2]) < 4)
    assert blob.sum() >= 5
    depth[blob] = frame.depth_mm[blob] - 6.0  # seen on the coil itself
    c = compare_frame(twin, RGBDFrame(frame.rgb, depth, frame.intrinsics), cfg)
    assert (c.nearer_raw & blob).sum() > 0.5 * blob.sum()


def _flat_scene(pit: bool, shift_px: int = 0, seed: int = 0):
    """An 80 x 80 px view of a plate 500 mm away (f = 500 px) carrying a block 20 mm proud; the twin's plate has
    a pit 6 x 6 px and 15 mm deep where ``pit``; the frame shows the plate flat and the block ``shift_px`` to the
    right of the twin's, with 0.3 mm noise."""
    from twinspect.render import Render

    intr = CameraIntrinsics(fx=500.0, fy=500.0, cx=39.5, cy=39.5, width=80, height=80)
    part = np.full((80, 80), -1, np.int16)
    part[10:70, 10:70] = 0
    part[20:40, 45:60] = 1
    twin = np.where(part >= 0, 500.0, 0.0).astype(np.float32)
    twin[part == 1] = 480.0
    if pit:
        twin[50:56, 25:31] += 15.0
    seen = np.where(part >= 0, 500.0, 600.0).astype(np.float32)
    seen[20:40, 45 + shift_px:60 + shift_px] = 480.0
    seen += np.random.default_rng(seed).normal(0.0, 0.3, seen.shape).astype(np.float32)
    rgb = np.full((80, 80, 3), 128, np.uint8)
    return Render(rgb, twin, part), RGBDFrame(rgb, seen, intr)


def test_a_pit_of_the_cad_seen_flat_is_no_misalignment():
    """A pose tolerance of 3 px lets every pixel of a 6 px pit see its rim within the shift: per pixel, a flat
    real surface there passes as the twin shifted. But a shifted twin shows the frame's own depths a shift away,
    and nowhere around the pit does the frame show its depth: the whole pit deviates (nearer: extra material).
    A block seen 2 px off is the shift it is, on both sides of it."""
    cfg = CompareConfig(depth_threshold_mm=3.0, pose_tolerance_mm=3.0, silhouette_band_px=0)
    render, frame = _flat_scene(pit=True)
    pit = np.zeros((80, 80), bool)
    pit[50:56, 25:31] = True
    per_pixel = compare_frame(render, frame, CompareConfig(**{**cfg.__dict__, "seen_range_cap": False}))
    assert not (per_pixel.nearer_raw & pit).any()
    c = compare_frame(render, frame, cfg)
    assert c.nearer_raw[pit].all() and not (c.nearer_raw & ~pit).any()
    (region,) = c.regions_of("nearer")  # the opening rounds its corners off
    assert region.area_px >= 32 and not (region.mask & ~pit).any()
    render, frame = _flat_scene(pit=False, shift_px=2)
    c = compare_frame(render, frame, cfg)
    assert not c.nearer_raw.any() and not c.farther_raw.any()
    assert c.regions == ()
