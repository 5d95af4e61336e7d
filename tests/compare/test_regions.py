import numpy as np
import pytest

from twinspect.compare import (
    DefectRegion,
    clean_mask,
    find_regions,
    local_depth_range_mm,
    part_interiors,
    robust_threshold,
    shift_deviation_bounds_mm,
)
from twinspect.core import ConfigError, FrameError


def test_robust_threshold_follows_noise_and_ignores_outliers():
    rng = np.random.default_rng(0)
    v = rng.normal(0.0, 0.5, 20000)
    assert robust_threshold(v, k=4.0) == pytest.approx(2.0, rel=0.05)
    v[:4000] = 50.0  # 20 % defects barely move it
    assert robust_threshold(v, k=4.0) < 3.0
    assert robust_threshold(rng.normal(0, 0.05, 1000), k=4.0, floor=1.0) == 1.0
    assert robust_threshold(rng.normal(0, 5.0, 1000), k=4.0, ceiling=5.0) == 5.0


def test_robust_threshold_mask_nan_and_empty():
    v = np.array([[0.1, np.nan], [100.0, 0.2]])
    m = np.array([[True, True], [False, True]])
    assert robust_threshold(v, m, k=0.0) == pytest.approx(0.15)
    assert robust_threshold(np.full((3, 3), np.nan), floor=8.0) == 8.0
    with pytest.raises(FrameError, match="mask"):
        robust_threshold(v, np.ones((3, 3), bool))


def test_part_interiors_removes_edge_band():
    pid = np.full((20, 30), -1, np.int16)
    pid[5:15, 5:15] = 0
    pid[5:15, 15:25] = 1
    inner = part_interiors(pid, edge_band_px=2)
    assert inner.dtype == np.int16
    assert (inner == 0).sum() == 6 * 6 and (inner == 1).sum() == 6 * 6
    assert inner[7:13, 7:13].min() == 0 and inner[7:13, 17:23].min() == 1
    assert np.array_equal(part_interiors(pid, 0), pid)


def test_local_depth_range_on_a_slope_and_at_a_silhouette():
    depth = np.tile(400.0 + 0.5 * np.arange(40, dtype=np.float32), (30, 1))
    depth[:, 35:] = 0.0
    rng_map = local_depth_range_mm(depth, 2)
    assert rng_map[15, 10] == pytest.approx(2.0)  # 2 px either side, 0.5 mm per px
    assert np.isinf(rng_map[15, 34])
    assert not local_depth_range_mm(depth, 0).any()


def test_shift_deviation_bounds_on_a_slope_at_a_step_and_a_silhouette():
    depth = np.tile(400.0 + 0.5 * np.arange(40, dtype=np.float32), (30, 1))
    depth[:, 20:] -= 12.0  # a step up (nearer) at column 20
    depth[:, 35:] = 0.0
    far, near = shift_deviation_bounds_mm(depth, 1)
    assert far.dtype == np.float32 and far.shape == depth.shape
    assert far[15, 10] == pytest.approx(0.5) and near[15, 10] == pytest.approx(0.5)  # slope x 1 px
    assert far[15, 20] == pytest.approx(11.5)  # the lower surface behind the step's top edge
    assert near[15, 20] == 0.0  # ... but nothing nearer than that edge can show there
    assert near[15, 19] == pytest.approx(11.5) and far[15, 19] == 0.0  # the mirror case below the step
    assert np.isinf(far[15, 34]) and np.isinf(near[15, 34])
    z_far, z_near = shift_deviation_bounds_mm(depth, 0)
    assert not z_far.any() and not z_near.any()
    with pytest.raises(FrameError):
        shift_deviation_bounds_mm(depth[None], 1)


def test_clean_mask_opens_and_closes():
    m = np.zeros((30, 30), bool)
    m[3, 3] = True  # speckle
    m[10:20, 10:20] = True
    m[14, 14] = False  # pinhole
    out = clean_mask(m, open_px=1, close_px=1)
    assert not out[3, 3] and out[14, 14] and out[12:18, 12:18].all()
    assert np.array_equal(clean_mask(m, 0, 0), m)


def test_find_regions_components_and_stats():
    cand = np.zeros((40, 40), bool)
    cand[2:12, 2:12] = True  # 100 px, on parts 0 and 1
    cand[30:35, 30:34] = True  # 20 px
    cand[20, 20] = True  # 1 px: dropped
    dev = np.where(cand, 3.0, np.nan)
    dev[2:4, 2:12] = -7.0  # magnitudes are used
    pid = np.full((40, 40), -1, np.int16)
    pid[:, :8] = 0
    pid[:, 8:] = 1
    regions = find_regions(cand, dev, "nearer", pid, min_area_px=10)
    assert [r.area_px for r in regions] == [100, 20]
    big = regions[0]
    assert isinstance(big, DefectRegion) and big.unit == "mm"
    assert big.parts == {0: 60, 1: 40} and big.main_part == 0 and big.judged_px == 100
    assert big.bbox == (2, 2, 10, 10)
    assert big.max_deviation == pytest.approx(7.0)
    assert big.mean_deviation == pytest.approx((20 * 7 + 80 * 3) / 100)
    assert big.mask.sum() == 100 and not big.mask[30, 30]
    color = find_regions(cand, dev, "color", min_area_px=10)
    assert color[0].unit == "delta_e" and color[0].parts == {-1: 100}
    assert find_regions(np.zeros((5, 5), bool), np.zeros((5, 5)), "farther") == []


def test_a_region_mostly_in_the_edge_band_is_kept_and_owned_by_its_judged_pixels():
    # a blob on a small part's rim: 12 px, 3 of them judged (the rest in the part's edge band), a region of the
    # frame's resolution; one with no judged pixel says nothing of a part and is dropped
    cand = np.zeros((20, 20), bool)
    cand[2:5, 2:6] = True  # 12 px
    cand[12:15, 12:15] = True  # 9 px, all in a band
    pid = np.full((20, 20), -1, np.int16)
    pid[4, 3:6] = 2
    regions = find_regions(cand, np.where(cand, 9.0, np.nan), "nearer", pid, min_area_px=9)
    assert [(r.area_px, r.parts, r.main_part) for r in regions] == [(12, {2: 3}, 2)]
    assert find_regions(cand, np.where(cand, 9.0, np.nan), "nearer", pid, min_area_px=13) == []


def test_the_smallest_region_is_what_the_frame_resolves():
    from twinspect.compare import CompareConfig

    assert CompareConfig().min_region_px is None  # derived: the opening's element and (2 + band)^2 px
    assert CompareConfig(min_region_px=20).min_region_px == 20
    with pytest.raises(ConfigError):
        CompareConfig(min_region_px=0)


def test_the_smallest_region_the_opening_leaves_is_its_structuring_element():
    """The opening of radius 1 is a 5 px cross: a cross of pixels over the threshold survives it (a 1 cm^3 blob
    seen from 1.3 m shows 5-8 such pixels), a 2 x 2 square does not; the region floor counts the cross."""
    from twinspect.compare.regions import clean_mask, opening_px

    assert (opening_px(0), opening_px(1), opening_px(2)) == (1, 5, 17)
    cross = np.zeros((9, 9), bool)
    cross[4, 3:6] = cross[3:6, 4] = True
    assert np.array_equal(clean_mask(cross, 1, 1), cross)
    square = np.zeros((9, 9), bool)
    square[3:5, 3:5] = True
    assert not clean_mask(square, 1, 1).any()
    regions = find_regions(clean_mask(cross, 1, 1), np.where(cross, 9.0, np.nan), "nearer", min_area_px=opening_px(1))
    assert [r.area_px for r in regions] == [5]


def test_find_regions_bad_input():
    with pytest.raises(ValueError, match="kind"):
        find_regions(np.zeros((5, 5), bool), np.zeros((5, 5)), "bigger")
    with pytest.raises(FrameError, match="same"):
        find_regions(np.zeros((5, 5), bool), np.zeros((5, 6)), "nearer")


def test_silhouette_distance_counts_outer_and_occluding_edges():
    from twinspect.compare import silhouette_distance_px

    z = np.zeros((12, 16), np.float32)
    z[2:10, 2:14] = 500.0
    z[4:8, 4:8] = 480.0  # a block 20 mm in front of the plate
    d = silhouette_distance_px(z, jump_mm=10.0)
    assert (d[z == 0] == 0).all()
    assert d[2, 6] == 1 and d[3, 10] == 2 and d[5, 10] == 3  # from the outer silhouette
    assert d[3, 5] == 1 and d[4, 5] == 1  # both sides of the block's occluding edge
    assert silhouette_distance_px(z, jump_mm=50.0)[4, 5] > 1  # a 20 mm step is no edge at 50 mm
    assert not silhouette_distance_px(np.zeros((4, 4), np.float32)).any()


def test_bleed_band_is_found_only_where_edges_bleed():
    """Farther pixels concentrated in the 3 px along the silhouette (a sensor's edge bleeding) give a 3 px band;
    farther pixels spread over the whole depth of a part (a missing part at the edge) give none."""
    from twinspect.compare import silhouette_bleed_band_px, silhouette_distance_px

    rng = np.random.default_rng(0)
    z = np.zeros((120, 160), np.float32)
    z[10:110, 10:150] = 500.0
    d = silhouette_distance_px(z)
    usable = z > 0
    bleed = usable & (d <= 3) & (rng.random(z.shape) < 0.4)
    assert silhouette_bleed_band_px(d, bleed, usable, max_px=6) == 3
    missing = np.zeros(z.shape, bool)
    missing[10:40, 10:40] = True  # a 30 px part gone at a corner: far at every distance into it
    assert silhouette_bleed_band_px(d, missing, usable, max_px=6) == 0
    assert silhouette_bleed_band_px(d, np.zeros(z.shape, bool), usable, max_px=6) == 0
    assert silhouette_bleed_band_px(d, bleed, usable, max_px=0) == 0
