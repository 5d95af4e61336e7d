"""Measure a frame's depth sensor from the frame alone: noise and quantisation against range, dropouts.

Noise: second differences along rows and columns of valid depth (a locally planar surface cancels; independent
noise of standard deviation ``s`` gives ``6 s^2``), robustly (the lower 90 % of their magnitudes, calibrated for a
Gaussian) so edges and creases do not count; quantisation: the spacing of the distinct depth values that occur
in a range band (the disparity step of a triangulating sensor, or the storage step). Both per range band, then
fitted as power laws of the range.
"""

from __future__ import annotations

import math

import numpy as np

from twinspect.core.errors import FrameError
from twinspect.core.frame import RGBDFrame, check_frame
from twinspect.core.stats import median
from twinspect.core.typed import Mask
from twinspect.sensor.model import SensorModel

__all__ = ["measure_sensor", "band_figures"]

_TRIM = 0.9
# root mean square of the lower 90 % of |N(0, 1)| (numerically): the trimmed estimate's calibration
_TRIMMED_RMS_90 = 0.7449
_MIN_SAMPLES = 200
_MAD_TO_SIGMA = 1.4826
# pixels of the measured box up to which every pixel is used; a larger box (a part's window at VGA or 2 MP) is
# measured on row triplets spread over it: the same estimators on about this many pixels (some 10^5 second
# differences per frame, far more than the noise, the step and the dropout fraction need)
MAX_PIXELS = 60_000


def _second_differences(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The centre depths and second differences along rows and columns where all three pixels are valid."""
    cs, ds = [], []
    valid = z > 0
    for c, a, b, ok in ((z[:, 1:-1], z[:, :-2], z[:, 2:], valid[:, 1:-1] & valid[:, :-2] & valid[:, 2:]),
                        (z[1:-1], z[:-2], z[2:], valid[1:-1] & valid[:-2] & valid[2:])):
        cs.append(c[ok])
        ds.append((a - 2.0 * c + b)[ok])
    return np.concatenate(cs), np.concatenate(ds)


def _triplet_rows(h: int, w: int, max_pixels: int) -> np.ndarray | None:
    """The rows to measure an ``h`` x ``w`` box on when it holds more than ``max_pixels`` pixels: every k-th group
    of three consecutive rows (k the smallest that brings it within the budget), in order; None: every row. The
    second differences within each triplet (along its rows and down its columns) are those of the full frame
    there."""
    if h * w <= max_pixels or h < 6:
        return None
    k = math.ceil(h * w / max_pixels)
    starts = np.arange(0, h - 2, 3 * k)
    return (starts[:, None] + np.arange(3)[None, :]).reshape(-1)


def _triplet_differences(z3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_second_differences` of stacked row triplets: along every row, and down the columns only within a
    triplet (its middle row the centre)."""
    valid = z3 > 0
    c, a, b = z3[:, 1:-1], z3[:, :-2], z3[:, 2:]
    ok = valid[:, 1:-1] & valid[:, :-2] & valid[:, 2:]
    t, tv = z3.reshape(-1, 3, z3.shape[1]), valid.reshape(-1, 3, z3.shape[1])
    okv = tv[:, 0] & tv[:, 1] & tv[:, 2]
    return (np.concatenate([c[ok], t[:, 1][okv]]),
            np.concatenate([(a - 2.0 * c + b)[ok], (t[:, 0] - 2.0 * t[:, 1] + t[:, 2])[okv]]))


def _band(sorted_values: np.ndarray, d2: np.ndarray, z_lo: float, z_hi: float, gate_mm: float | None
          ) -> tuple[float, float, int]:
    """(noise, step, samples) of one range band: ``sorted_values`` are all valid depths (sorted), ``d2`` the
    second differences whose centre depth lies in ``[z_lo, z_hi)``."""
    a, b = np.searchsorted(sorted_values, [z_lo, z_hi])
    vals = sorted_values[a:b]
    vals = vals[np.r_[True, vals[1:] != vals[:-1]]] if len(vals) else vals  # the distinct values
    step = float(median(np.diff(vals))) if len(vals) >= 5 else math.nan
    mag = np.abs(d2)
    if gate_mm is None:  # edges and creases out: far beyond a first robust estimate (or the quantisation step)
        rough = _MAD_TO_SIGMA * float(median(mag)) if len(mag) else 0.0
        gate_mm = max(10.0 * (step if math.isfinite(step) else 0.0), 8.0 * rough, 1e-3)
    mag = mag[mag < gate_mm]
    if len(mag) < _MIN_SAMPLES:
        return math.nan, step, int(len(mag))
    k = max(int(_TRIM * len(mag)), 1)
    low = (np.partition(mag, k - 1)[:k] if k < len(mag) else mag).astype(np.float64)  # the lower 90 %
    noise = float(np.sqrt(np.mean(low * low)) / _TRIMMED_RMS_90 / math.sqrt(6.0))
    return noise, step, int(len(mag))


def _sorted_quantiles(sorted_values: np.ndarray, qs: np.ndarray) -> np.ndarray:
    """``numpy.quantile(sorted_values, qs)`` (linear method) of an already sorted array, value for value: each
    from the two order statistics around it (no partition of the whole array per call)."""
    n = len(sorted_values)
    v = np.asarray(qs, np.float64) * (n - 1)
    lo = np.floor(v).astype(np.int64)
    return np.array([np.quantile(sorted_values[[a, min(a + 1, n - 1)]], g) for a, g in zip(lo, v - lo, strict=True)])


def _band_split(centres: np.ndarray, d2: np.ndarray, edges: np.ndarray) -> list[np.ndarray]:
    """``d2`` split by the band ``[edges[i], edges[i + 1])`` its centre depth falls in."""
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        with np.errstate(invalid="ignore"):
            out.append(d2[(centres >= float(lo)) & (centres < float(hi))])
    return out


def band_figures(depth_mm: np.ndarray, z_lo: float, z_hi: float, gate_mm: float | None = None
                 ) -> tuple[float, float, int]:
    """(noise mm, quantisation step mm, samples) of the valid pixels with depth in ``[z_lo, z_hi)``.

    NaN when fewer than 200 second differences (or 5 distinct values) are available.
    """
    z = np.asarray(depth_mm, np.float32)
    centres, d2 = _second_differences(z)
    with np.errstate(invalid="ignore"):
        d2 = d2[(centres >= z_lo) & (centres < z_hi)]
    return _band(np.sort(z[z > 0]), d2, z_lo, z_hi, gate_mm)


def _power_law(z: np.ndarray, v: np.ndarray, w: np.ndarray, ref: float, default_exp: float,
               max_exp: float = 2.5) -> tuple[float, float]:
    """(value at ``ref``, exponent) of ``v = a (z / ref)^p`` by weighted least squares in log space; the exponent
    defaults to ``default_exp`` when the range spans less than 15 %."""
    ok = np.isfinite(v) & (v > 0)
    z, v, w = z[ok], v[ok], w[ok]
    if len(z) == 0:
        return math.nan, default_exp
    x, y = np.log(z / ref), np.log(v)
    if len(z) < 3 or z.max() / z.min() < 1.15:
        p = default_exp
    else:
        xm, ym = np.average(x, weights=w), np.average(y, weights=w)
        p = float(np.clip(np.sum(w * (x - xm) * (y - ym)) / max(np.sum(w * (x - xm) ** 2), 1e-12), 0.0, max_exp))
    a = float(np.exp(np.average(y - p * x, weights=w)))
    return a, p


def measure_sensor(frame: RGBDFrame, mask: Mask | None = None, bands: int = 6, max_pixels: int = MAX_PIXELS
                   ) -> SensorModel:
    """Measure the depth sensor on ``frame`` (inside ``mask``, when given): noise and quantisation step as power
    laws of the range, and the dropout fraction.

    Parameters
    ----------
    frame : RGBDFrame
    mask : (H, W) bool, optional
        Where to measure (e.g. the detection box grown); the whole frame when None. Invalid pixels inside count
        as dropouts.
    bands : int
        Range bands (equal pixel counts) to measure in.
    max_pixels : int
        A box (of ``mask``) of more pixels is measured on row triplets spread over it, about this many pixels
        (:data:`MAX_PIXELS`).

    Returns
    -------
    SensorModel
        ``source="measured"``; ``bleed_px`` 0 (it needs the twin: the comparison measures it).

    Raises
    ------
    FrameError
        Not a frame, or no valid depth.
    """
    depth = check_frame(frame, "measure_sensor")
    region = np.ones(depth.shape, bool) if mask is None else np.asarray(mask, bool)
    if region.shape != depth.shape:
        raise FrameError(f"measure_sensor: the mask is {region.shape} but the depth is {depth.shape}")
    ys, xs = np.flatnonzero(region.any(1)), np.flatnonzero(region.any(0))
    if len(ys) == 0:
        return SensorModel(noise_mm=0.0, ref_mm=1000.0, dropout_fraction=1.0, range_mm=(1000.0, 1000.0))
    win = (slice(ys[0], ys[-1] + 1), slice(xs[0], xs[-1] + 1))  # everything below works on the mask's box
    region, box_depth = region[win], depth[win]
    picked = _triplet_rows(region.shape[0], region.shape[1], max_pixels)
    if picked is not None:
        region, box_depth = region[picked], box_depth[picked]
    z = np.where(region, box_depth, np.float32(0))
    valid = z[z > 0]
    dropout = 1.0 - len(valid) / max(int(np.count_nonzero(region)), 1)
    if len(valid) < _MIN_SAMPLES:
        ref = float(median(valid)) if len(valid) else 1000.0
        return SensorModel(noise_mm=0.0, ref_mm=ref, dropout_fraction=dropout, range_mm=(ref, ref))
    valid_sorted = np.sort(valid)
    edges = np.unique(_sorted_quantiles(valid_sorted, np.linspace(0.02, 0.98, bands + 1)))
    centres, d2 = _second_differences(z) if picked is None else _triplet_differences(z)  # one pass for all bands
    rows = []
    for lo, hi, d2_band in zip(edges[:-1], edges[1:], _band_split(centres, d2, edges), strict=True):
        noise, step, n = _band(valid_sorted, d2_band, float(lo), float(hi), None)
        rows.append((0.5 * (lo + hi), noise, step, n))
    zc = np.array([r[0] for r in rows], np.float64)
    w = np.array([r[3] for r in rows], np.float64)
    ref = float(median(valid))
    noise, p_noise = _power_law(zc, np.array([r[1] for r in rows]), w, ref, 2.0)
    step, p_step = _power_law(zc, np.array([r[2] for r in rows]), w, ref, 0.0)
    return SensorModel(noise_mm=0.0 if not math.isfinite(noise) else noise, noise_exponent=p_noise,
                       step_mm=0.0 if not math.isfinite(step) else step, step_exponent=p_step, ref_mm=ref,
                       dropout_fraction=float(dropout), range_mm=(float(edges[0]), float(edges[-1])))
