"""Parts of different shapes that traded places (a kit: a tall cylinder and a flat box swap their spots on a
plate): both are ``type``, named as each other's partner, and no neighbour is blamed for the extra material;
the dropped reading (as it lies, centred on the place, resting on the assembly) on its own."""

from __future__ import annotations

import numpy as np
import pytest

from twinspect.cad.model import Part, Tolerance, TwinModel
from twinspect.core import Pose
from twinspect.inspect import Inspector
from twinspect.synth.scenes import SceneSimulator, box_part

TALL, FLAT = 1, 2


def _cylinder(radius: float, height: float, centre):
    import trimesh

    m = trimesh.creation.cylinder(radius=radius, height=height, sections=32)
    return np.asarray(m.vertices) + np.asarray(centre, float), np.asarray(m.faces)


def _kit() -> TwinModel:
    """A plate, a tall cylinder, a flat box and six small blocks; every part placed (a frame)."""
    return TwinModel.merge(_kit_items(), "kit")


def _kit_items() -> list:
    spec = [("plate", box_part((200, 150, 10), (0, 0, 5)), (0, 0, 5), (120, 120, 125)),
            ("tall", _cylinder(14.0, 50.0, (-50, -30, 35)), (-50, -30, 35), (200, 60, 50)),
            ("flat", box_part((60, 40, 14), (45, 30, 17)), (45, 30, 17), (60, 170, 70)),
            ("b0", box_part((25, 25, 20), (60, -45, 20)), (60, -45, 20), (60, 80, 200)),
            ("b1", box_part((25, 25, 20), (-60, 45, 20)), (-60, 45, 20), (200, 200, 80)),
            ("b2", box_part((20, 30, 16), (0, -50, 18)), (0, -50, 18), (180, 90, 160)),
            ("b3", box_part((30, 20, 16), (-5, 50, 18)), (-5, 50, 18), (90, 160, 170)),
            ("b4", box_part((20, 20, 24), (85, 0, 22)), (85, 0, 22), (150, 110, 60)),
            ("b5", box_part((20, 20, 24), (-85, 5, 22)), (-85, 5, 22), (70, 120, 90))]
    items = []
    for i, (name, (v, f), centre, col) in enumerate(spec):
        frame = tuple(tuple(float(x) for x in row) for row in Pose(np.eye(3), centre).matrix)
        items.append((Part(i, name, name, col, None if i == 0 else Tolerance(2.0, 5.0), frame), v, f,
                      np.tile(col, (len(v), 1))))
    return items


def _slide(model: TwinModel, src: int, dst: int) -> np.ndarray:
    """src's geometry slid onto dst's footprint centre, resting on the plate (z = 10), computed here directly."""
    vs = model.vertices_mm[np.unique(model.faces[model.face_part == src])]
    vd = model.vertices_mm[np.unique(model.faces[model.face_part == dst])]
    c = lambda v: (v[:, :2].min(0) + v[:, :2].max(0)) / 2  # noqa: E731
    T = np.eye(4)
    T[:2, 3] = c(vd) - c(vs)
    T[2, 3] = 10.0 - float(vs[:, 2].min())
    return T


def test_the_dropped_reading_rests_a_part_on_the_assembly():
    from twinspect.inspect.placing import dropped, resting_up

    model = _kit()
    up = resting_up(model)
    assert up == pytest.approx([0, 0, 1], abs=1e-6)
    T = dropped(model, FLAT, TALL, up)  # the cylinder in the box's place: on the plate, centred on the box
    assert T == pytest.approx(_slide(model, TALL, FLAT), abs=0.05)
    # a post standing in the place (top at z 40): the cylinder rests on it, 30 mm up
    v, f = box_part((10, 10, 30), (45, 30, 25))
    post = (Part(9, "post", "post", (90, 90, 90)), v, f, np.tile((90, 90, 90), (len(v), 1)))
    kit = TwinModel.merge([*_kit_items(), post], "kit_with_post")
    held = dropped(kit, FLAT, TALL, up)
    assert held[2, 3] == pytest.approx(30.0, abs=0.05)
    assert held[:2, 3] == pytest.approx(_slide(model, TALL, FLAT)[:2, 3], abs=0.05)


@pytest.fixture(scope="module")
def traded():
    nominal = _kit()
    seen = nominal.with_parts_placed({TALL: (FLAT, _slide(nominal, FLAT, TALL)),
                                      FLAT: (TALL, _slide(nominal, TALL, FLAT))})
    with SceneSimulator(seen) as sim:
        sc = sim.scene(3, depth_noise_mm=0.15, tilt_deg=(30.0, 40.0))
    return nominal, sc


def test_two_parts_that_traded_places_are_both_type(traded):
    nominal, sc = traded
    with Inspector(nominal) as ins:
        res = ins.inspect(sc.frame, initial_pose=sc.pose_gt)
    v = {w.part_index: w for w in res.verdicts}
    assert v[TALL].verdict == "type" and v[FLAT].verdict == "type", [(w.part_name, w.verdict, w.evidence["reason"])
                                                                    for w in res.verdicts]
    assert v[TALL].evidence["swapped_with"] == "flat" and v[FLAT].evidence["swapped_with"] == "tall"
    assert "traded places" in v[TALL].evidence["reason"] and v[TALL].evidence["agreement_swapped"] > 0.9
    assert [v[p].verdict for p in (0, *range(3, 9))] == ["ok"] * 7
    # each mask covers where the part should be and where its partner's shape now stands
    for p in (TALL, FLAT):
        assert (v[p].mask & (res.render.part_id == p)).sum() >= 0.9 * (res.render.part_id == p).sum()


def test_an_emptied_place_is_not_explained_by_a_smaller_shape():
    """The flat box missing: a small block dropped into its emptied place would agree with the plate around it,
    but it is not seen where it would stand, so the box is ``existence``, not ``type``."""
    nominal = _kit()
    T = np.eye(4)
    T[2, 3] = -300.0  # under the table
    with SceneSimulator(nominal.with_part_transforms({FLAT: T})) as sim:
        sc = sim.scene(3, depth_noise_mm=0.15, tilt_deg=(30.0, 40.0))
    with Inspector(nominal) as ins:
        res = ins.inspect(sc.frame, initial_pose=sc.pose_gt)
    v = res.verdicts[FLAT]
    assert v.verdict == "existence", v.evidence["reason"]
    assert [w.verdict for i, w in enumerate(res.verdicts) if i != FLAT] == ["ok"] * (len(res.verdicts) - 1)


def _bolts() -> TwinModel:
    """A plate with two thick pegs and two thinner ones (another type, another colour), each in its own frame."""
    spec = [("plate", "plate", box_part((200, 150, 10), (0, 0, 5)), (0, 0, 5), (120, 120, 125)),
            ("thick_0", "thick", _cylinder(12.0, 20.0, (0, 0, 0)), (-50, -30, 20), (40, 40, 45)),
            ("thick_1", "thick", _cylinder(12.0, 20.0, (0, 0, 0)), (-50, 30, 20), (40, 40, 45)),
            ("thin_0", "thin", _cylinder(11.4, 20.0, (0, 0, 0)), (50, -30, 20), (200, 190, 120)),
            ("thin_1", "thin", _cylinder(11.4, 20.0, (0, 0, 0)), (50, 30, 20), (200, 190, 120))]
    items = []
    for i, (name, typ, (v, f), centre, col) in enumerate(spec):
        frame = tuple(tuple(float(x) for x in row) for row in Pose(np.eye(3), centre).matrix)
        items.append((Part(i, name, typ, col, None if i == 0 else Tolerance(2.0, 5.0), frame),
                      np.asarray(v) + np.asarray(centre, float), f, np.tile(col, (len(v), 1))))
    return TwinModel.merge(items, "pegs")


def test_a_thinner_part_of_another_type_in_a_place_is_type_by_its_colour_and_shape():
    """A thin peg (its own colour) stands in a thick one's place: its top is where the thick one's would be and
    the rim it leaves is narrower than the frame resolves, so the depth agrees; the colour is the thin type's.
    That is ``type`` with the partner named, not ``color``. The pegs' areas are told apart (5 %), as a bolt's
    hidden shank tells an M8 from an M10, so the colour-only swap of equal shapes does not apply."""
    from twinspect.inspect import InspectConfig
    from twinspect.inspect.config import VerdictConfig
    from twinspect.inspect.placing import mounted

    nominal = _bolts()
    seen = nominal.with_parts_placed({1: (3, mounted(nominal, 1, 3))})
    with SceneSimulator(seen) as sim:
        sc = sim.scene(3, depth_noise_mm=0.15, tilt_deg=(30.0, 40.0))
    with Inspector(nominal, InspectConfig(verdicts=VerdictConfig(type_area_tolerance=0.05))) as ins:
        res = ins.inspect(sc.frame, initial_pose=sc.pose_gt)
    v = res.verdicts[1]
    assert v.verdict == "type", [(w.part_name, w.verdict, w.evidence.get("reason")) for w in res.verdicts]
    assert v.evidence["swapped_with"] in ("thin_0", "thin_1"), v.evidence["reason"]
    assert "colour and shape" in v.evidence["reason"]
    assert [w.verdict for i, w in enumerate(res.verdicts) if i != 1] == ["ok"] * 4


def _through_bolts() -> TwinModel:
    """A base, a raised bracket plate on a pillar and four bolts up through the plate, heads under it: two short
    ones (their tips end inside the plate, out of sight) and two long ones (their shanks stand 12 mm out of it)."""
    def bolt(shank: float):
        import trimesh

        head = trimesh.creation.cylinder(radius=7.0, height=8.0, sections=24)
        head.apply_translation((0, 0, 4.0))
        body = trimesh.creation.cylinder(radius=4.0, height=shank, sections=24)
        body.apply_translation((0, 0, 8.0 + shank / 2))
        m = trimesh.util.concatenate([head, body])
        return np.asarray(m.vertices), np.asarray(m.faces)

    pv, pf = box_part((160, 110, 10), (0, 0, 45))
    qv, qf = box_part((40, 40, 30), (0, 0, 25))
    bracket = (np.concatenate([pv, qv]), np.concatenate([pf, np.asarray(qf) + len(pv)]))
    spec = [("base", "base", box_part((200, 150, 10), (0, 0, 5)), (0, 0, 0), (120, 120, 125)),
            ("bracket", "bracket", bracket, (0, 0, 0), (90, 130, 170)),
            ("long_0", "long", bolt(22.0), (-50, -30, 32), (40, 40, 45)),
            ("long_1", "long", bolt(22.0), (-50, 30, 32), (40, 40, 45)),
            ("short_0", "short", bolt(8.0), (50, -30, 32), (40, 40, 45)),
            ("short_1", "short", bolt(8.0), (50, 30, 32), (40, 40, 45))]
    items = []
    for i, (name, typ, (v, f), at, col) in enumerate(spec):
        frame = tuple(tuple(float(x) for x in row) for row in Pose(np.eye(3), at).matrix)
        items.append((Part(i, name, typ, col, None if i < 2 else Tolerance(1.0, 5.0), frame),
                      np.asarray(v, float) + np.asarray(at, float), f, np.tile(col, (len(v), 1))))
    return TwinModel.merge(items, "through_bolts")


@pytest.mark.parametrize("seed", [3, 4])
def test_a_long_bolt_traded_with_a_hidden_short_one_is_a_trade_not_extra_material(seed):
    """A long bolt and a short one traded holes: the short one's place is out of sight (its tip ends inside the
    plate) and looks sound, the long one's shank now stands out of the plate there. The single check finds the
    short shape in the long bolt's place; the bolt it came from is looked for among the short ones: the trade is
    named and the plate is not called deformed."""
    from twinspect.inspect.placing import mounted

    nominal = _through_bolts()
    seen = nominal.with_parts_placed({2: (4, mounted(nominal, 2, 4)), 4: (2, mounted(nominal, 4, 2))})
    with SceneSimulator(seen) as sim:
        sc = sim.scene(seed, depth_noise_mm=0.15, tilt_deg=(30.0, 40.0))
    with Inspector(nominal) as ins:
        res = ins.inspect(sc.frame, initial_pose=sc.pose_gt)
    got = [(w.part_name, w.verdict, w.evidence.get("reason")) for w in res.verdicts]
    assert res.verdicts[2].verdict == "type" and res.verdicts[4].verdict == "type", got
    assert res.verdicts[2].evidence["swapped_with"] == "short_0", got
    assert res.verdicts[4].evidence["swapped_with"] == "long_0", got
    assert [res.verdicts[p].verdict for p in (0, 1, 3)] == ["ok"] * 3, got
    assert res.verdicts[5].verdict in ("ok", "unknown"), got


def _array_case(vacated: bool):
    """Arrays of a 40 x 60 view: a bolt (part 3) at 500 mm beside a place (part 1) at 480 mm; traded, part 2's
    wider shape there hides the bolt's left third. The frame shows the traded twin, or with ``vacated`` also the
    surface behind the bolt (520 mm) on its right third: the bolt moved."""
    from twinspect.core import CameraIntrinsics, RGBDFrame
    from twinspect.inspect.verdicts import PartVerdict
    from twinspect.render.base import Render

    h, w = 40, 60
    depth = np.full((h, w), 520.0, np.float32)
    part = np.zeros((h, w), np.int16)
    depth[5:35, 5:20], part[5:35, 5:20] = 480.0, 1  # the place
    depth[10:30, 21:36], part[10:30, 21:36] = 500.0, 3  # the bolt, just beside it
    render = Render(np.zeros((h, w, 3), np.uint8), depth, part)
    tdepth, tpart = depth.copy(), part.copy()
    tdepth[5:35, 5:26], tpart[5:35, 5:26] = 480.0, 2  # the wider shape traded in
    rv = Render(np.zeros((h, w, 3), np.uint8), tdepth, tpart)
    seen = tdepth.copy()
    if vacated:
        seen[10:30, 31:36] = 520.0
    frame = RGBDFrame(np.zeros((h, w, 3), np.uint8), seen, CameraIntrinsics(50.0, 50.0, w / 2, h / 2, w, h))
    names = ["plate", "place", "wide", "bolt"]
    verdicts = [PartVerdict(i, n, n, "position" if i == 3 else "type", 0.8, {"reason": "x"}, part == i)
                for i, n in enumerate(names)]
    verdicts[0] = PartVerdict(0, "plate", "plate", "ok", 1.0, {"reason": "ok"}, np.zeros((h, w), bool))
    return frame, render, rv, verdicts, names


def test_a_neighbour_read_moved_beside_a_trade_is_ok_where_the_trade_explains_its_place():
    """A bolt read moved beside two parts that traded places: where the traded shape hides a third of it and the
    frame agrees with the traded twin over its place, its move was the traded part (a pulley in a bearing's seat
    on the shaft line); where its other side is vacated, it stays moved."""
    from twinspect.cad.model import TwinModel
    from twinspect.inspect.config import SwapConfig
    from twinspect.inspect.swaps import _beside_trade
    from twinspect.synth.scenes import box_part

    def model(names):
        items = []
        for i, n in enumerate(names):
            v, f = box_part((10, 10, 10), (20 * i, 0, 5))
            items.append((Part(i, n, n, (100, 100, 100)), v, f, np.tile((100, 100, 100), (len(v), 1))))
        return TwinModel.merge(items, "rig")

    for vacated, want in ((False, "ok"), (True, "position")):
        frame, render, rv, verdicts, names = _array_case(vacated)
        out = _beside_trade(frame, model(names), render, rv, verdicts, (1, 2), frame.depth_mm > 0, 2.0,
                            SwapConfig())
        assert out[3].verdict == want, out[3].evidence["reason"]
        assert [v.verdict for v in out[:3]] == ["ok", "type", "type"]
    frame, render, rv, verdicts, names = _array_case(False)
    out = _beside_trade(frame, model(names), render, rv, verdicts, (1, 2), frame.depth_mm > 0, 2.0, SwapConfig())
    assert out[3].evidence["agreement_traded"] == pytest.approx(1.0)
    assert out[3].evidence["agreement_own"] == pytest.approx(1 - 5 / 15, abs=0.01)
