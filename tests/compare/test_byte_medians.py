"""The white-balance gain and the per-part colour medians, counted from byte histograms, are the medians of the
pixels' values, bit for bit (checked against the direct computation on random images)."""

import numpy as np

from twinspect.compare.deviation import _MIN_LINEAR_FOR_GAIN, _SATURATED_U8, fit_channel_gain, srgb_to_linear
from twinspect.compare.shading import SATURATED_U8, measure_part_colors, to_space
from twinspect.core.stats import median, median_columns


def _gain_directly(r, f, m, min_pixels):
    f8, rl = f[m], srgb_to_linear(r[m])
    fl = srgb_to_linear(f8)
    gain = np.ones(3)
    for c in range(3):
        use = (rl[:, c] > _MIN_LINEAR_FOR_GAIN) & (f8[:, c] < _SATURATED_U8)
        if np.count_nonzero(use) >= min_pixels:
            gain[c] = median(fl[use, c] / rl[use, c])
    return gain


def _part_colours_directly(f, r, pid, m, n, space, min_pixels):
    observed, albedo = np.full((n, 3), np.nan), np.full((n, 3), np.nan)
    saturated, pixels = np.zeros((n, 3), bool), np.zeros(n, int)
    for p in range(n):
        sel = m & (pid == p)
        pixels[p] = np.count_nonzero(sel)
        if pixels[p] >= min_pixels:
            observed[p] = median_columns(to_space(f[sel], space))
            albedo[p] = median_columns(to_space(r[sel], space))
            saturated[p] = np.mean(f[sel] >= SATURATED_U8, axis=0) >= 0.5
    return observed, albedo, saturated, pixels


def test_gain_is_the_median_of_the_pixel_ratios():
    rng = np.random.default_rng(11)
    for t in range(60):
        h, w = (int(v) for v in rng.integers(1, 50, 2))
        r = rng.integers(0, 256, (h, w, 3), np.uint8)
        f = rng.integers(0, 256, (h, w, 3), np.uint8)
        if t % 2:  # a white-balanced copy: many equal ratios, and an even count now and then
            f = np.clip(r * rng.uniform(0.5, 1.5) + rng.integers(-2, 3, r.shape), 0, 255).astype(np.uint8)
        m = rng.random((h, w)) < rng.uniform(0.1, 1.0)
        k = int(rng.integers(1, 30))
        assert np.array_equal(fit_channel_gain(r, f, m, k), _gain_directly(r, f, m, k))


def test_part_colours_are_the_medians_of_each_part():
    rng = np.random.default_rng(12)
    for t in range(60):
        h, w = (int(v) for v in rng.integers(1, 60, 2))
        n = int(rng.integers(1, 14))
        f = rng.integers(0, 256, (h, w, 3), np.uint8)
        r = rng.integers(0, 256, (h, w, 3), np.uint8)
        f[rng.random((h, w)) < 0.4 * (t % 2)] = 255  # saturated pixels on every other image
        pid = rng.integers(-1, n + 2, (h, w)).astype(np.int16)  # parts beyond the list are not measured
        m = rng.random((h, w)) < rng.uniform(0.2, 1.0)
        cols = rng.integers(0, 256, (n, 3), np.uint8)
        space = "srgb" if t % 3 else "linear"
        k = int(rng.integers(1, 40))
        got = measure_part_colors(f, r, pid, m, cols, space, k)
        observed, albedo, saturated, pixels = _part_colours_directly(f, r, pid, m, n, space, k)
        unmeasured = pixels < k
        albedo[unmeasured] = to_space(cols, space)[unmeasured]  # the nominal colour where too few pixels
        assert np.array_equal(got.observed, observed, equal_nan=True)
        assert np.array_equal(got.albedo, albedo)
        assert np.array_equal(got.saturated, saturated) and np.array_equal(got.pixels, pixels)
