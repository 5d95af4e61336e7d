"""The position rule's refit veto: a part about to be called displaced is refitted on its own; found in place, it
is not displaced (the stray pixels are a neighbour's); found moved, the verdict stands."""

import dataclasses

import numpy as np
import pytest

from tests.compare import scenes
from tests.compare.scenes import Mods
from twinspect.cad.model import Tolerance
from twinspect.inspect import judge_parts
from twinspect.pose.local import LocalFit, refit_part
from twinspect.sensor.measure import measure_sensor

MOVED = 6  # coil 5, shifted 6 mm outwards


@pytest.fixture(scope="module")
def model():
    return scenes.motor_model()


@pytest.fixture(scope="module")
def twin(model):
    return scenes.twin_render(model)


@pytest.fixture(scope="module")
def moved_frame():
    return scenes.simulate_frame(scenes.scene_model(Mods(radial_shift_mm={5: 6.0})), np.random.default_rng(13))


def _fit(part: int, offset_mm: float, rotation_deg: float = 0.0, ok: bool = True) -> LocalFit:
    return LocalFit(part, ok, np.eye(4), offset_mm, rotation_deg, 0.9, 0.5, False, 1.0, 1.0)


def _defects(vs):
    return {v.part_index: v.verdict for v in vs if v.verdict != "ok"}


def test_without_a_refit_the_moved_coil_is_a_position(model, twin, moved_frame):
    sensor = measure_sensor(moved_frame)
    assert _defects(judge_parts(twin, moved_frame, model, sensor=sensor)) == {MOVED: "position"}


def test_a_confident_in_place_refit_vetoes_and_a_moved_one_does_not(model, twin, moved_frame):
    sensor = measure_sensor(moved_frame)
    asked = []

    def in_place(p):
        asked.append(p)
        return _fit(p, 0.1)

    vs = judge_parts(twin, moved_frame, model, sensor=sensor, refit=in_place)
    assert MOVED in asked and vs[MOVED].verdict != "position"
    assert vs[MOVED].evidence["refit_offset_mm"] == pytest.approx(0.1)
    for fit in (_fit(MOVED, 6.0), _fit(MOVED, 0.1, rotation_deg=30.0), _fit(MOVED, 0.1, ok=False)):
        vs = judge_parts(twin, moved_frame, model, sensor=sensor, refit=lambda p, f=fit: dataclasses.replace(f, part=p))
        assert _defects(vs) == {MOVED: "position"}, fit
    # no refit on demand for the parts that pass
    assert set(asked) <= {MOVED}


def test_the_real_refit_keeps_a_true_shift_and_finds_good_coils_in_place(model, twin, moved_frame):
    """With the pipeline's own refit the moved coil stays a position defect (its refit moves it by more than the
    veto allows) and a good coil refits in place. The refit underestimates a lateral shift of a flat-topped part
    whose walls along the shift are hidden (here 6 mm reads about 3): the veto only asks for less than half the
    offset the frame resolves."""
    sensor = measure_sensor(moved_frame)
    pose = scenes.estimated_pose()  # the pose the twin was rendered at
    bound = Tolerance(5.0, 10.0)

    def refit(p):
        return refit_part(moved_frame, model, twin, pose, p, sensor, tolerance=bound)

    vs = judge_parts(twin, moved_frame, model, sensor=sensor, refit=refit)
    assert _defects(vs) == {MOVED: "position"}
    assert vs[MOVED].evidence["refit_offset_mm"] > 2.0
    good = refit(3)
    assert good is not None and good.ok and good.offset_mm < 1.0, good


def _turn_about_centre(coil: int, deg: float) -> np.ndarray:
    """The camera-frame motion of coil ``coil`` turned by ``deg`` about its own centre and the plate normal."""
    pose = scenes.camera_pose()
    a = np.deg2rad(deg)
    Rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    c = scenes.coil_center(coil)
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = Rz, c - Rz @ c  # in the model frame
    return pose.matrix @ m @ pose.inverse().matrix


def test_a_part_turned_in_place_is_a_position_when_its_refit_measures_the_turn(model, twin):
    """Farther surface on a part and no displaced copy beside it (a turn whose rim stays in the silhouette band):
    the refit decides. A turn beyond the least the frame resolves that explains the farther surface (where the
    turn vacates the part's place) is ``position``, with where the part is now; a refit that finds it in place,
    a few farther pixels, or farther pixels inside the part (a crack's groove) leave it to the other rules."""
    from twinspect.compare import compare_frame
    from twinspect.inspect.config import VerdictConfig
    from twinspect.inspect.judging import JudgeState
    from twinspect.inspect.logical import _least_turn_deg, _moved_mask, _turned

    frame = scenes.simulate_frame(scenes.scene_model(Mods()), np.random.default_rng(3))
    sensor = measure_sensor(frame)
    st = JudgeState(twin, frame, model, compare_frame(twin, frame, sensor=sensor), VerdictConfig(), sensor)
    p = 4  # coil 3
    least = _least_turn_deg(st, p)
    assert 1.0 < least < 20.0
    deg = max(15.0, 2 * least)
    turned = dataclasses.replace(_fit(p, 0.5, rotation_deg=deg), camera_delta=_turn_about_centre(3, deg))
    st.refit = lambda q: turned if q == p else _fit(q, 0.0)
    win = st.window(p, 4)
    exp = st.expected[p][win]
    moved = _moved_mask(st, p, turned)
    inter = np.count_nonzero(moved & st.expected[p])
    assert 0.5 * exp.sum() < inter < 0.9 * exp.sum() and 0.8 < moved.sum() / exp.sum() < 1.2  # turned, not lost
    vacated = exp & ~moved[win]
    found = _turned(st, p, win, vacated, {})
    assert found is not None and found[0] is turned and found[1].sum() == moved.sum()
    ys, xs = np.nonzero(exp)
    groove = np.zeros_like(exp)
    groove[int(np.median(ys)) - 1:int(np.median(ys)) + 1, xs.min() + 3:xs.max() - 3] = True  # across the middle
    evidence = {}
    assert _turned(st, p, win, groove & exp, evidence) is None and evidence["turn_explains_farther"] < 0.5
    few = np.zeros_like(exp)
    few[ys[0], xs[0]] = True
    assert _turned(st, p, win, few, {}) is None  # a few farther pixels: no refit asked
    st.refit = lambda q: _fit(q, 0.1, rotation_deg=0.5 * least)
    assert _turned(st, p, win, vacated, {}) is None  # found in place
    assert not _moved_mask(st, p, _fit(p, 0.0)).any()  # no motion measured: no place


def _failed_local_fit(part: int) -> LocalFit:
    """A local fit whose narrow search (a few times the 1 mm tolerance) lost the part."""
    return LocalFit(part, False, np.eye(4), 6.0, 2.0, 0.9, 0.5, False, 1.0, 5.0, "the fit left the search bounds")


def _shift(offset_mm: float, camera_shift_mm, ok: bool = True, rotation_deg: float = 0.0) -> LocalFit:
    T = np.eye(4)
    T[:3, 3] = camera_shift_mm
    return LocalFit(MOVED, ok, np.eye(4), offset_mm, rotation_deg, 0.9, 0.5, False, 8.0 / 3.0, 10.0,
                    camera_delta=T, uncertainty_mm=0.8, uncertainty_deg=2.0)


def test_a_lost_local_fit_is_measured_by_the_refit(model, twin, moved_frame):
    """The local fit lost the moved coil: the refit's offset decides, against the part's own tolerance plus the
    guard band; inside the band it is not the refit that calls it (the movement rule still may)."""
    sensor = measure_sensor(moved_frame)
    fits = [_failed_local_fit(MOVED)]
    vs = judge_parts(twin, moved_frame, model, sensor=sensor, local_fits=fits, refit=lambda p: _shift(6.0, (0, 0, 0)))
    assert vs[MOVED].verdict == "position"
    assert "tolerance 1 mm" in vs[MOVED].evidence["reason"] and "measured to 0.8 mm" in vs[MOVED].evidence["reason"]
    assert vs[MOVED].evidence["offset_mm"] == pytest.approx(6.0)
    # inside tolerance + guard band (1 + 0.8 mm): not the refit's call
    vs = judge_parts(twin, moved_frame, model, sensor=sensor, local_fits=fits, refit=lambda p: _shift(1.5, (0, 0, 0)))
    assert "measured to" not in vs[MOVED].evidence["reason"]
    # a refit that left its bounds (turned 90 deg: a blob pulls a bolt's fit round) is not the refit's call
    vs = judge_parts(twin, moved_frame, model, sensor=sensor, local_fits=fits,
                     refit=lambda p: _shift(6.0, (0, 0, 0), ok=False, rotation_deg=90.0))
    assert "measured to" not in vs[MOVED].evidence["reason"]


def test_a_far_refit_counts_only_where_the_part_stands_out_at_its_new_place(model, twin, moved_frame):
    """A refit 12 mm off (beyond the position rule's 8 mm search, as a missing bolt's head matches the plate
    further on): where it puts the part, the frame must stand out of the twin; here it does not."""
    sensor = measure_sensor(moved_frame)
    vs = judge_parts(twin, moved_frame, model, sensor=sensor, local_fits=[_failed_local_fit(MOVED)],
                     refit=lambda p: _shift(12.0, (0.0, 12.0, 0.0)))
    assert vs[MOVED].evidence["refit_new_nearer"] < 0.3
    assert "measured to" not in vs[MOVED].evidence["reason"]



def test_a_far_refit_stands_out_where_the_part_is_seen_far_in_front_of_the_twin(model, twin):
    """Where the refit puts a part in front of a surface far behind it (a bearing slid along its shaft, seen
    against the plate below), the frame is nearer than the twin by more than the occlusion threshold: the part
    stands out there as much as where it is nearer by less. The coil is gone from its place and a block of its
    size stands 70 mm above the plate, over its middle, where the refit finds it."""
    pose = scenes.camera_pose()
    centre = scenes.coil_center(MOVED - 1)
    outward = centre[:2] / np.linalg.norm(centre[:2])
    motion = np.array([-45.0 * outward[0], -45.0 * outward[1], 70.0])
    mods = Mods(removed=(MOVED - 1,), boxes=((scenes.COIL_SIZE_MM, tuple(centre + motion), (200, 40, 40)),))
    frame = scenes.simulate_frame(scenes.scene_model(mods), np.random.default_rng(13))
    shift = pose.R @ motion
    vs = judge_parts(twin, frame, model, sensor=measure_sensor(frame), local_fits=[_failed_local_fit(MOVED)],
                     refit=lambda p: _shift(float(np.linalg.norm(motion)), shift))
    assert vs[MOVED].verdict == "position", vs[MOVED].evidence["reason"]
    assert vs[MOVED].evidence["refit_new_nearer"] >= 0.3
    # without the part there (the same refit, nothing in front): the vacated place is a missing part
    frame = scenes.simulate_frame(scenes.scene_model(Mods(removed=(MOVED - 1,))), np.random.default_rng(13))
    vs = judge_parts(twin, frame, model, sensor=measure_sensor(frame), local_fits=[_failed_local_fit(MOVED)],
                     refit=lambda p: _shift(float(np.linalg.norm(motion)), shift))
    assert vs[MOVED].verdict == "existence"


def test_the_vacated_strip_keeps_a_real_shift_whatever_the_refit_reads(model, twin):
    """A refit that reads 1.5 mm but not "in place" is asked to show the motion in the frame: a part moved by more
    than the unjudged edge band vacates a strip of its place, at least half a pixel wide along its least width.
    Moved 1.5 and 6 mm, the coils do (1 px and 10 px), and stay ``position``."""
    def lying(p):
        return _fit(p, 1.5)

    for shift, least_px in ((1.5, 1.0), (6.0, 8.0)):
        frame = scenes.simulate_frame(scenes.scene_model(Mods(radial_shift_mm={5: shift})), np.random.default_rng(13))
        vs = judge_parts(twin, frame, model, sensor=measure_sensor(frame), refit=lying)
        assert _defects(vs) == {MOVED: "position"}, (shift, vs[MOVED].evidence["reason"])
        assert vs[MOVED].evidence["vacated_strip_px"] >= least_px


def test_the_least_width_of_a_mask():
    from twinspect.inspect.logical import _least_width_px

    m = np.zeros((200, 200), bool)
    m[50:70, 20:180] = True  # 20 x 160 px
    assert _least_width_px(m) == pytest.approx(20.0, abs=1.0)
    yy, xx = np.mgrid[:200, :200]
    tilted = np.abs((xx - 100) * 0.6 + (yy - 100) * 0.8) <= 12  # a band 24 px wide, at 53 deg
    tilted &= np.hypot(xx - 100, yy - 100) < 90
    assert _least_width_px(tilted) == pytest.approx(25.0, abs=2.0)
