"""Per-part tolerances and the local best-fit: a block lifted off its place by known offsets inside and beyond its
tolerance (seen from any view: the plate and the other blocks hold the global pose)."""

import numpy as np
import pytest

from twinspect.cad.model import Part, Tolerance, TwinModel
from twinspect.core import ModelError, Pose
from twinspect.inspect import Inspector
from twinspect.synth.scenes import SceneSimulator, box_part


def _kit(tolerance: Tolerance | None) -> TwinModel:
    """A base plate and three blocks of different sizes and colours (z up, plate on z = 0)."""
    spec = [((160, 120, 10), (0, 0, 5), (120, 120, 125)), ((40, 30, 25), (-40, -25, 22.5), (200, 60, 50)),
            ((30, 30, 35), (35, -20, 27.5), (60, 170, 70)), ((45, 25, 20), (10, 35, 20), (60, 80, 200))]
    items = []
    for i, (size, centre, col) in enumerate(spec):
        v, f = box_part(size, centre)
        frame = tuple(tuple(float(x) for x in row) for row in Pose(np.eye(3), centre).matrix)
        items.append((Part(i, f"part_{i}", f"type_{i}", col, None if i == 0 else tolerance, frame), v, f,
                      np.tile(col, (len(v), 1))))
    return TwinModel.merge(items, "kit")


def _moved(model: TwinModel, part: int, shift_mm) -> TwinModel:
    T = np.eye(4)
    T[:3, 3] = shift_mm
    return model.with_part_transforms({part: T})


@pytest.fixture(scope="module")
def scene():
    nominal = _kit(Tolerance(2.0, 5.0))
    cases = {}
    for name, shift in (("inside", (0.0, 0.0, 1.2)), ("beyond", (0.0, 0.0, 4.5)), ("none", (0.0, 0.0, 0.0))):
        with SceneSimulator(_moved(nominal, 2, shift)) as sim:
            cases[name] = sim.scene(7, depth_noise_mm=0.15, tilt_deg=(30.0, 40.0))
    return nominal, cases


def test_inside_tolerance_is_ok_with_its_offset(scene):
    nominal, cases = scene
    sc = cases["inside"]
    with Inspector(nominal) as ins:
        res = ins.inspect(sc.frame, initial_pose=sc.pose_gt)
    v = res.verdicts[2]
    assert v.verdict == "ok", v.evidence["reason"]
    assert v.evidence["local_fit_ok"] and v.evidence["local_offset_mm"] == pytest.approx(1.2, abs=0.4)
    assert "tolerance 2 mm" in v.evidence["local_fit"]
    assert [w.verdict for w in res.verdicts] == ["ok"] * 4


def test_beyond_tolerance_is_position_with_the_measured_offset(scene):
    nominal, cases = scene
    sc = cases["beyond"]
    with Inspector(nominal) as ins:
        res = ins.inspect(sc.frame, initial_pose=sc.pose_gt)
    v = res.verdicts[2]
    assert v.verdict == "position", v.evidence["reason"]
    assert v.evidence["offset_mm"] == pytest.approx(4.5, abs=0.6)
    assert "from its place (tolerance 2 mm" in v.evidence["reason"]
    assert [w.verdict for i, w in enumerate(res.verdicts) if i != 2] == ["ok"] * 3


def test_without_tolerance_no_local_fit(scene):
    _, cases = scene
    sc = cases["none"]
    with Inspector(_kit(None)) as ins:
        res = ins.inspect(sc.frame, initial_pose=sc.pose_gt)
    assert "local_fit" not in res.timings_ms and all("local_fit" not in v.evidence for v in res.verdicts)


def test_tolerance_and_part_frames_in_the_assembly_file(tmp_path):
    import json

    from twinspect.cad import load_model

    spec = {"name": "k", "tolerance": {"position_mm": 3},
            "parts": [{"name": "a", "type": "a", "color": [1, 2, 3],
                       "primitive": {"kind": "box", "size_mm": [10, 10, 10]}, "pose": {"t_mm": [50, 0, 0]}},
                      {"name": "b", "type": "b", "color": [4, 5, 6],
                       "tolerance": {"position_mm": 1, "rotation_deg": 2},
                       "primitive": {"kind": "sphere", "radius_mm": 5}}],
            "ignore_regions": [{"name": "a's top", "part": "a", "min_mm": [-5, -5, 4], "max_mm": [5, 5, 6]}]}
    (tmp_path / "a.json").write_text(json.dumps(spec))
    m = load_model(tmp_path / "a.json")
    assert m.parts[0].tolerance == Tolerance(3.0, 5.0) and m.parts[1].tolerance == Tolerance(1.0, 2.0)
    assert m.parts[0].frame_matrix[0, 3] == 50.0
    box = m.ignore_regions[0]
    assert box.contains(np.array([[50.0, 0.0, 5.0], [0.0, 0.0, 5.0]])).tolist() == [True, False]
    spec["ignore_regions"][0]["part"] = "c"
    (tmp_path / "b.json").write_text(json.dumps(spec))
    with pytest.raises(ModelError, match="part 'c' is not a part"):
        load_model(tmp_path / "b.json")
    spec["ignore_regions"] = []
    spec["tolerance"] = {"position_mm": -1}
    (tmp_path / "c.json").write_text(json.dumps(spec))
    with pytest.raises(ModelError, match="tolerance.position_mm"):
        load_model(tmp_path / "c.json")


def test_with_part_geometry_puts_one_shape_in_anothers_place():
    m = _kit(None)
    swapped = m.with_part_geometry(1, 2)
    lo = swapped.vertices_mm[np.unique(swapped.faces[swapped.face_part == 1])].min(0)
    hi = swapped.vertices_mm[np.unique(swapped.faces[swapped.face_part == 1])].max(0)
    # part 2's 30 x 30 x 35 box, centred where part 1 was
    assert np.allclose(hi - lo, (30, 30, 35)) and np.allclose((hi + lo) / 2, (-40, -25, 22.5))
    assert swapped.parts == m.parts
    # a trade: each place holds the other's shape, both taken from the original model
    traded = m.with_parts_geometry({1: 2, 2: 1})
    for place, size, centre in ((1, (30, 30, 35), (-40, -25, 22.5)), (2, (40, 30, 25), (35, -20, 27.5))):
        v = traded.vertices_mm[np.unique(traded.faces[traded.face_part == place])]
        assert np.allclose(v.max(0) - v.min(0), size) and np.allclose((v.max(0) + v.min(0)) / 2, centre)
    assert traded.n_faces == m.n_faces


def test_an_offset_inside_the_guard_band_is_not_a_position_defect(scene):
    """The block lifted 1.2 mm, its tolerance 0.6 mm: beyond the bare tolerance, but by less than one pixel's
    footprint at its range (the guard band), so the frame does not prove it moved; 4.5 mm does."""
    _, cases = scene
    model = _kit(Tolerance(0.6, 5.0))
    with Inspector(model) as ins:
        res = ins.inspect(cases["inside"].frame, initial_pose=cases["inside"].pose_gt)
        beyond = ins.inspect(cases["beyond"].frame, initial_pose=cases["beyond"].pose_gt)
    k = cases["inside"].frame.intrinsics
    ev = res.verdicts[2].evidence
    z = float(np.median(res.render.depth_mm[res.render.part_id == 2]))
    assert ev["local_uncertainty_mm"] == pytest.approx(z / np.sqrt(k.fx * k.fy), rel=0.15)
    assert 0.6 < ev["local_offset_mm"] < 0.6 + ev["local_uncertainty_mm"]  # in the band: what this test is about
    assert ev["local_uncertainty_deg"] > 0.0 and "measured to" in ev["local_fit"]
    assert [v.verdict for v in res.verdicts] == ["ok"] * 4, ev["local_fit"]
    assert beyond.verdicts[2].verdict == "position"


@pytest.fixture(scope="module")
def far():
    nominal = _kit(Tolerance(1.0, 5.0))
    cases = {}
    with SceneSimulator(_moved(nominal, 2, (12.0, 0.0, 0.0))) as sim:  # beyond the position rule's 8 mm search
        cases["moved"] = sim.scene(7, depth_noise_mm=0.15, tilt_deg=(30.0, 40.0))
    with SceneSimulator(_moved(nominal, 2, (0.0, 0.0, -300.0))) as sim:  # under the table: missing
        cases["missing"] = sim.scene(7, depth_noise_mm=0.15, tilt_deg=(30.0, 40.0))
    return nominal, cases


def test_beyond_the_local_search_moved_is_position_and_missing_is_existence(far):
    """Moved 12 mm with a 1 mm tolerance: the local fit (3 mm search) loses it, and it is ``position`` all the same;
    missing, the wider refit (no part of its type near) does not "find" it on some other surface."""
    nominal, cases = far
    with Inspector(nominal) as ins:
        res = ins.inspect(cases["moved"].frame, initial_pose=cases["moved"].pose_gt)
        gone = ins.inspect(cases["missing"].frame, initial_pose=cases["missing"].pose_gt)
    v = res.verdicts[2]
    assert v.verdict == "position", v.evidence["reason"]
    assert not v.evidence["local_fit_ok"]
    assert [w.verdict for i, w in enumerate(res.verdicts) if i != 2] == ["ok"] * 3
    assert gone.verdicts[2].verdict == "existence", gone.verdicts[2].evidence["reason"]
    assert [w.verdict for i, w in enumerate(gone.verdicts) if i != 2] == ["ok"] * 3


def test_a_part_seen_nearer_is_refitted_from_where_it_would_be_lifted(scene):
    """The refit's second start: a block standing 12 mm out of its seat is seen nearer on most of its pixels, and
    the lift along the assembly's up that the depth implies is what it was lifted by."""
    from twinspect.pose.local import _lift_mm
    from twinspect.render.base import create_renderer
    from twinspect.sensor.measure import measure_sensor

    nominal, _ = scene
    with SceneSimulator(_moved(nominal, 2, (0.0, 0.0, 12.0))) as sim:
        sc = sim.scene(7, depth_noise_mm=0.15, tilt_deg=(30.0, 40.0))
    with create_renderer(nominal) as r:
        twin = r.render(sc.pose_gt, sc.frame.intrinsics)
    sensor = measure_sensor(sc.frame)
    up = np.array([0.0, 0.0, 1.0])
    assert _lift_mm(sc.frame, twin, sc.pose_gt, 2, sensor, up) == pytest.approx(12.0, abs=1.5)
    assert _lift_mm(sc.frame, twin, sc.pose_gt, 1, sensor, up) is None  # in its seat: not nearer


def test_the_fit_is_counted_off_the_sensor_s_edge_band():
    """Seen from 1.2 m the 30 mm block is 255 px, 46 % of them within 4 px of a depth edge; a sensor that mixes
    the depths there (+-25 mm, no surface at all) leaves 46 % of its samples matched: under the fit's 50 %,
    though the fit found the block's 1.2 mm lift. Counted off the sensor's 4 px band, as the comparison measures
    it, 76 % match: the fit counts."""
    from twinspect.compare.regions import silhouette_distance_px
    from twinspect.core import RGBDFrame
    from twinspect.pose.local import LocalFitConfig, refit_part
    from twinspect.pose.settings import ICPConfig
    from twinspect.render.base import create_renderer
    from twinspect.sensor.measure import measure_sensor

    nominal, tol = _kit(Tolerance(2.0, 5.0)), Tolerance(2.0, 5.0)
    with SceneSimulator(_moved(nominal, 2, (0.0, 0.0, 1.2))) as sim:
        sc = sim.scene(7, depth_noise_mm=0.15, tilt_deg=(30.0, 40.0), height_mm=1200.0)
    with create_renderer(nominal) as r:
        twin = r.render(sc.pose_gt, sc.frame.intrinsics)
    band = twin.mask & (silhouette_distance_px(twin.depth_mm) <= 4)
    depth = sc.frame.depth_mm.copy()
    depth[band] += np.random.default_rng(0).uniform(-25.0, 25.0, int(band.sum())).astype(np.float32)
    frame = RGBDFrame(sc.frame.rgb, depth, sc.frame.intrinsics)
    sensor = measure_sensor(frame)
    fits = [refit_part(frame, nominal, twin, sc.pose_gt, 2, sensor.with_bleed(b), ICPConfig(), LocalFitConfig(), tol)
            for b in (0, 4)]
    assert not fits[0].ok and fits[0].fitness < 0.5 and "matches the depth" in fits[0].reason
    assert fits[1].ok and fits[1].fitness > 0.7
    assert fits[1].offset_mm == pytest.approx(fits[0].offset_mm)  # the same fit, counted where the sensor sees
    assert fits[1].offset_mm == pytest.approx(1.2, abs=0.4)


def test_the_turned_starts_turn_the_part_about_up_through_its_visible_centre(scene):
    """The refit's turned starts: the part's visible centre stays put, every point turns by the angle about up."""
    from twinspect.pose.icp import rodrigues
    from twinspect.pose.local import _turn_starts
    from twinspect.render.base import create_renderer

    nominal, cases = scene
    sc = cases["none"]
    with create_renderer(nominal) as r:
        twin = r.render(sc.pose_gt, sc.frame.intrinsics)
    up = np.array([0.0, 0.0, 2.0])  # any length
    starts = _turn_starts(twin, sc.pose_gt, 2, sc.frame.intrinsics, up, 15.0)
    assert len(starts) == 2
    ys, xs = np.nonzero(twin.part_id == 2)
    from twinspect.core.geometry import backproject_pixels

    centre = sc.pose_gt.R.T @ (backproject_pixels(twin.depth_mm, sc.frame.intrinsics, ys, xs).mean(0) - sc.pose_gt.t_mm)
    for start, deg in zip(starts, (15.0, -15.0), strict=True):
        assert start[:3, :3] == pytest.approx(rodrigues(np.deg2rad(deg) * np.array([0.0, 0.0, 1.0])))
        assert start[:3, :3] @ centre + start[:3, 3] == pytest.approx(centre)
    assert _turn_starts(twin, sc.pose_gt, 2, sc.frame.intrinsics, up, 0.0) == []
    assert _turn_starts(twin, sc.pose_gt, 99, sc.frame.intrinsics, up, 15.0) == []  # not in view
