import dataclasses
import json

import numpy as np
import pytest

from tests.compare import scenes
from tests.compare.scenes import COIL_COLORS, Mods
from twinspect.annotations import CategoryTree, new_defect_file, read_defects, segmentation_to_mask, write_defects
from twinspect.cad import Part, TwinModel
from twinspect.compare import compare_frame
from twinspect.core import ModelError, Pose, RGBDFrame
from twinspect.inspect import VERDICTS, PartVerdict, VerdictConfig, judge_parts, verdicts_to_annotations

# part index = coil number + 1 (part 0 is the plate)
CASES = {
    "nominal": (Mods(), {}),
    "existence": (Mods(removed=(2,)), {3: "existence"}),
    "position": (Mods(radial_shift_mm={5: 6.0}), {6: "position"}),
    "type": (Mods(colors={3: COIL_COLORS[9], 9: COIL_COLORS[3]}), {4: "type", 10: "type"}),
    "color": (Mods(colors={10: (200, 200, 200)}), {11: "color"}),
    "deformation": (Mods(top_box_coil=4), {5: "deformation"}),
    "crack": (Mods(slot_coil=0), {1: "crack"}),
}


@pytest.fixture(scope="module")
def model():
    return scenes.motor_model()


@pytest.fixture(scope="module")
def twin(model):
    return scenes.twin_render(model)


def _frame(mods: Mods, seed: int = 0, **kw) -> RGBDFrame:
    return scenes.simulate_frame(scenes.scene_model(mods), np.random.default_rng(seed), **kw)


def _verdicts(vs: list[PartVerdict]) -> dict[int, str]:
    return {v.part_index: v.verdict for v in vs if v.verdict != "ok"}


@pytest.mark.parametrize("case", list(CASES))
def test_each_defect_is_found_on_its_part_only(case, model, twin):
    mods, expected = CASES[case]
    vs = judge_parts(twin, _frame(mods, seed=len(case)), model)
    assert [v.part_index for v in vs] == list(range(len(model.parts)))
    assert _verdicts(vs) == expected
    for v in vs:
        assert v.verdict in VERDICTS and 0.0 <= v.score <= 1.0
        assert v.mask.shape == twin.part_id.shape and v.mask.dtype == bool
        assert v.part_name == model.parts[v.part_index].name and v.part_type == model.parts[v.part_index].type
        if v.verdict == "ok":
            assert not v.mask.any() and v.score > 0.8
        else:
            assert v.score >= 0.5 and v.mask.any()
        for key in ("expected_px", "judged_px", "valid_px", "farther_px", "nearer_px", "mean_abs_depth_mm"):
            assert key in v.evidence


def test_defect_evidence_is_physical(model, twin):
    by_case = {c: judge_parts(twin, _frame(CASES[c][0], seed=len(c)), model) for c in ("deformation", "crack",
                                                                                        "position", "type")}
    deform = by_case["deformation"][5]
    assert deform.evidence["volume_cm3"] > 1.0  # a 3.8 cm3 box, plus what it hides of the plate
    assert (deform.mask & (twin.part_id == 5)).sum() > 0.5 * (twin.part_id == 5).sum()
    crack = by_case["crack"][1]
    assert crack.evidence["depth_mm"] > 3.0 and crack.evidence["width_mm"] <= 5.0
    assert crack.mask.sum() < 0.2 * (twin.part_id == 1).sum()  # the slot, not the coil
    pos = by_case["position"][6]
    assert 3.0 < pos.evidence["offset_mm"] < 9.0
    t4, t10 = by_case["type"][4], by_case["type"][10]
    assert t4.evidence["swapped_with"] == "coil_09" and t10.evidence["swapped_with"] == "coil_03"
    assert t4.evidence["best_match_part"] == "coil_09" and t4.evidence["delta_e_best_match"] < 5.0
    assert np.array_equal(t4.mask, twin.part_id == 4)  # logical verdicts mark the expected region


def test_noisy_sensor_and_pose_error_give_no_false_defects(model):
    twin = scenes.twin_render(model, scenes.estimated_pose(error_mm=0.5, error_deg=0.06))
    for seed in (1, 2):
        vs = judge_parts(twin, _frame(Mods(), seed=seed, depth_noise_mm=1.0, rgb_noise=4.0), model)
        assert _verdicts(vs) == {}


def test_distractors_on_the_table_are_ignored(model, twin):
    boxes = [((30.0, 30.0, 40.0), np.array(c), (40, 200, 40)) for c in ([110, 0, 20], [0, 110, 20], [0, -110, 20])]
    assert _verdicts(judge_parts(twin, _frame(Mods(boxes=boxes)), model)) == {}


def test_occluded_coil_is_unknown_not_a_defect(model, twin):
    vs = judge_parts(twin, _frame(Mods(boxes=[scenes.occluder_box(6)])), model)
    found = _verdicts(vs)
    assert found.get(7) == "unknown"
    assert set(found.values()) <= {"unknown"}
    assert vs[7].evidence["occluded_px"] > 0.9 * vs[7].evidence["judged_px"]


def test_all_zero_depth_is_unknown(model, twin):
    frame = _frame(Mods(removed=(2,)))
    blind = RGBDFrame(frame.rgb, np.zeros_like(frame.depth_mm), frame.intrinsics)
    vs = judge_parts(twin, blind, model)
    assert {v.verdict for v in vs} == {"unknown"}
    assert all(v.score == 0.0 for v in vs)
    assert verdicts_to_annotations(vs, image_id=0) == []


def test_failed_pose_is_unknown(model, twin):
    frame = _frame(Mods())
    assert {v.verdict for v in judge_parts(None, frame, model)} == {"unknown"}
    p = scenes.camera_pose()
    for off in ([8.0, 0.0, 0.0], [0.0, 30.0, 0.0]):  # the twin misplaced on the assembly / off it
        bad = scenes.twin_render(model, Pose(p.R, p.t_mm + off))
        assert {v.verdict for v in judge_parts(bad, frame, model)} == {"unknown"}
    off_image = scenes.twin_render(model, Pose(p.R, p.t_mm + [2000.0, 0.0, 0.0]))
    assert not off_image.mask.any()
    assert {v.verdict for v in judge_parts(off_image, frame, model)} == {"unknown"}


def test_frame_without_the_assembly_is_unknown(model, twin):
    v = np.array([[-400.0, -400.0, -0.2], [400.0, -400.0, -0.2], [400.0, 400.0, -0.2], [-400.0, 400.0, -0.2]])
    table = TwinModel.merge([(Part(0, "table", "table", (150, 140, 120)), v, np.array([[0, 1, 2], [0, 2, 3]]),
                              np.full((4, 3), 150, np.uint8))], name="table")
    frame = scenes.simulate_frame(table, np.random.default_rng(0))
    vs = judge_parts(twin, frame, model)
    assert {v.verdict for v in vs} == {"unknown"}
    assert "pose failed" in vs[0].evidence["reason"]


def test_plate_as_white_balance_reference_and_reused_comparison(model, twin):
    frame = _frame(CASES["type"][0], seed=4, gain=[1.2, 0.9, 0.8])
    cfg = VerdictConfig(gain_reference_part=0)
    cmp = compare_frame(twin, frame)
    assert _verdicts(judge_parts(twin, frame, model, cfg, comparison=cmp)) == {4: "type", 10: "type"}
    with pytest.raises(ModelError, match="gain_reference_part"):
        judge_parts(twin, frame, model, VerdictConfig(gain_reference_part=99), comparison=cmp)


def test_render_of_another_model_is_rejected(model, twin):
    one = TwinModel.merge([scenes.motor_items()[0]], name="plate_only")
    with pytest.raises(ModelError, match="part id"):
        judge_parts(twin, _frame(Mods()), one)


def test_verdict_config_validation():
    with pytest.raises(ValueError, match="min_valid_fraction"):
        VerdictConfig(min_valid_fraction=1.5)
    with pytest.raises(ValueError, match="position_min_near_ratio"):
        VerdictConfig(position_min_near_ratio=1.5)
    with pytest.raises(ValueError, match="crack_min_area_mm2"):
        VerdictConfig(crack_min_area_mm2=-1.0)
    with pytest.raises(ValueError, match="color_space"):
        VerdictConfig(color_space="hsv")
    with pytest.raises(ValueError, match="crack_min_depth_mm"):
        VerdictConfig(crack_min_depth_mm=-1.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        VerdictConfig().min_expected_px = 3


def test_verdicts_to_annotations_round_trip(model, twin, tmp_path):
    mods = Mods(removed=(2,), top_box_coil=7, slot_coil=0, colors={3: COIL_COLORS[9], 9: COIL_COLORS[3]})
    frame = _frame(mods, seed=5)
    vs = judge_parts(twin, frame, model)
    assert _verdicts(vs) == {1: "crack", 3: "existence", 4: "type", 8: "deformation", 10: "type"}
    anns = verdicts_to_annotations(vs, image_id=7, start_id=100, model=model)
    tree = CategoryTree.default()
    by_part = {a.part.index: a for a in anns}
    assert [a.id for a in anns] == list(range(100, 105))
    assert all(a.image_id == 7 and 0.5 <= a.score <= 1.0 for a in anns)
    assert sorted(by_part) == [1, 3, 4, 8, 10]
    assert tree.get(by_part[1].category_id).name == "crack" and by_part[1].is_rle
    assert by_part[1].attributes.depth_mm > 3.0
    assert tree.get(by_part[8].category_id).name == "deformation" and by_part[8].is_rle
    assert by_part[8].attributes.volume_cm3 > 1.0
    ex = by_part[3]
    assert tree.get(ex.category_id).name == "existence" and not ex.is_rle
    drawn = segmentation_to_mask(ex.segmentation, *twin.part_id.shape)
    expected = twin.part_id == 3
    assert (drawn & expected).sum() / (drawn | expected).sum() > 0.9  # polygon of the expected region
    assert by_part[4].attributes.swapped_with == "coil_09"
    assert by_part[4].attributes.expected_color_rgb == list(COIL_COLORS[3])
    assert by_part[4].part.name == "coil_03"

    h, w = twin.part_id.shape
    image = {"id": 7, "file_name": "rgb/000007.png", "width": w, "height": h, "scene_id": 0, "im_id": 7}
    path = write_defects(tmp_path / "defects.json", new_defect_file([image], anns))
    back = read_defects(path)
    assert len(back.annotations) == 5
    assert json.loads(path.read_text())["annotations"][0]["score"] == pytest.approx(anns[0].score)


def test_annotations_check_the_model(model, twin):
    vs = judge_parts(twin, _frame(CASES["existence"][0]), model)
    other = TwinModel.merge([(Part(i, f"x{i}", "x", (1, 2, 3)), *it[1:]) for i, it in enumerate(scenes.motor_items())],
                            name="other")
    with pytest.raises(ModelError, match="does not match"):
        verdicts_to_annotations(vs, image_id=0, model=other)
    assert len(verdicts_to_annotations(vs, image_id=0)) == 1


def test_thin_crack_is_found_on_the_raw_mask(model, twin):
    vs = judge_parts(twin, _frame(Mods(slot_coil=0, slot_width_mm=1.0), seed=11), model)
    assert _verdicts(vs) == {1: "crack"}
    crack = vs[1]
    assert crack.evidence["depth_mm"] > 3.0 and crack.evidence["width_mm"] < 3.0
    assert crack.mask.any() and not (crack.mask & (twin.part_id != 1)).any()


def test_rotated_coil_is_a_position_with_both_regions(model, twin):
    vs = judge_parts(twin, _frame(Mods(rotation_deg={5: 20.0}), seed=12), model)
    assert _verdicts(vs) == {6: "position"}
    pos = vs[6]
    expected = twin.part_id == 6
    assert (pos.mask & expected).sum() == expected.sum()
    assert (pos.mask & ~expected).sum() > 20  # the corners swung out over the plate
    assert pos.evidence["nearer_owned_px"] >= pos.evidence["farther_raw_px"] * 0.1


def test_base_plate_does_not_take_a_moved_coils_pixels(model, twin):
    vs = judge_parts(twin, _frame(CASES["position"][0], seed=13), model)
    assert _verdicts(vs) == {6: "position"}
    assert vs[0].verdict == "ok"


def test_highlight_and_saturation_give_no_false_colour_defects(model, twin):
    for seed, (gain, sheen) in enumerate([([1.3, 1.2, 1.25], 0.15), ([0.9, 1.0, 1.1], 0.3)]):
        vs = judge_parts(twin, _frame(Mods(), seed=20 + seed, gain=gain, highlight=sheen), model)
        assert _verdicts(vs) == {}
        assert vs[4].evidence["highlight"] == pytest.approx(sheen, abs=0.05)
        # modelled, the sheen leaves the apparent albedo on its own colour (unmodelled: ΔE 11-17 here)
        assert max(v.evidence["delta_e_own"] for v in vs) < 5.0


def test_wrong_colour_and_swap_are_found_under_a_highlight(model, twin):
    mods = Mods(colors={10: (200, 200, 200), 3: COIL_COLORS[9], 9: COIL_COLORS[3]})
    vs = judge_parts(twin, _frame(mods, seed=30, gain=[1.2, 1.1, 1.15], highlight=0.15), model)
    assert _verdicts(vs) == {11: "color", 4: "type", 10: "type"}
    assert vs[4].evidence["swapped_with"] == "coil_09"
    assert vs[11].evidence["color_fit_weight"] == 0.0  # the wrong colour did not bend the shading fit


def test_deformation_mask_covers_the_extra_material(model, twin):
    mods = Mods(top_box_coil=4)
    scene = scenes.scene_model(mods)
    from twinspect.render import create_renderer

    with create_renderer(scene) as r:
        truth = r.render(scenes.camera_pose(), scenes.CAMERA)
    lump = truth.part_id == scene.part_index("lump")
    vs = judge_parts(twin, scenes.simulate_frame(scene, np.random.default_rng(14)), model)
    m = vs[5].mask
    assert vs[5].verdict == "deformation"
    assert (m & lump).sum() / (m | lump).sum() > 0.8


@pytest.mark.parametrize("case", ["nominal", "type", "color"])
def test_linear_colour_space_judges_colours_too(case, model, twin):
    mods, expected = CASES[case]
    vs = judge_parts(twin, _frame(mods, seed=40 + len(case)), model, VerdictConfig(color_space="linear"))
    assert _verdicts(vs) == expected


def test_slot_the_sensor_cannot_see_into_is_a_crack(model, twin):
    """A deep narrow slot is mostly dropout (the sensor does not reach its bottom): with a few deep pixels left it
    is a crack whose mask is where the depth was lost; the same dropouts with no deep pixel, or on a sound coil,
    are not."""
    frame = _frame(Mods(slot_coil=0), seed=11)
    coil = twin.part_id == 1
    slot = coil & (frame.depth_mm > twin.depth_mm + 2.0)
    assert slot.sum() > 60
    keep = np.zeros_like(slot)
    ys, xs = np.nonzero(slot)
    keep[ys[::len(ys) // 4][:4], xs[::len(xs) // 4][:4]] = True  # 4 deep pixels spread along the slot
    lost = slot & ~keep

    def with_dropout(f: RGBDFrame, where: np.ndarray) -> RGBDFrame:
        return RGBDFrame(f.rgb, np.where(where, 0, f.depth_mm).astype(np.float32), f.intrinsics)

    vs = judge_parts(twin, with_dropout(frame, lost), model)
    assert _verdicts(vs) == {1: "crack"}
    assert (vs[1].mask & lost).sum() >= 0.8 * lost.sum() and not (vs[1].mask & ~coil).any()
    assert vs[1].evidence["lost_depth_px"] >= 0.8 * lost.sum() and "without depth" in vs[1].evidence["reason"]
    assert vs[1].evidence["width_mm"] >= 1.5  # the slot's width, not that of the few pixels measured in it
    import cv2

    walls = coil & cv2.dilate(slot.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert _verdicts(judge_parts(twin, with_dropout(frame, walls), model)) == {}  # nothing deep: no evidence
    sound = _frame(Mods(), seed=11)
    assert _verdicts(judge_parts(twin, with_dropout(sound, lost), model)) == {}
