"""Render-and-compare scores of a pose hypothesis: depth agreement and colour distance (CIELAB, lit frame)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twinspect.core.frame import RGBDFrame
from twinspect.core.stats import median

__all__ = ["depth_score", "colour_distance", "render_check", "depth_check", "DepthCheck", "rot_z"]


def rot_z(deg: float) -> np.ndarray:
    """(3, 3) rotation by ``deg`` degrees about the z axis."""
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])


def _rendered_window(render_depth: np.ndarray, pad: int = 0) -> tuple[slice, slice] | None:
    """Slices of the rendered pixels' bounding box grown by ``pad`` (clipped), or None when nothing is rendered:
    the scores below count inside it, which is where every rendered pixel lies."""
    rows = np.flatnonzero(render_depth.any(axis=1))
    if len(rows) == 0:
        return None
    cols = np.flatnonzero(render_depth[rows[0]:rows[-1] + 1].any(axis=0))
    h, w = render_depth.shape
    return (slice(max(int(rows[0]) - pad, 0), min(int(rows[-1]) + 1 + pad, h)),
            slice(max(int(cols[0]) - pad, 0), min(int(cols[-1]) + 1 + pad, w)))


def depth_score(frame: RGBDFrame, render_depth: np.ndarray, object_mask: np.ndarray, tolerance_mm: float) -> float:
    """Render-and-compare score in [0, 1]: rendered pixels whose frame depth agrees within ``tolerance_mm``, over
    the union of rendered pixels (with valid depth) and observed object pixels (``object_mask``)."""
    n_object = int(np.count_nonzero(object_mask))
    win = _rendered_window(render_depth)
    if win is None:
        return 0.0
    fd, rd = frame.depth_mm[win], render_depth[win]
    rendered = (rd > 0) & (fd > 0)
    agree = rendered & (np.abs(fd - rd) < tolerance_mm)
    # |rendered U object| = |rendered| + |object| - |rendered & object| (all of rendered lies in the window)
    union = int(np.count_nonzero(rendered)) + n_object - int(np.count_nonzero(rendered & object_mask[win]))
    return float(np.count_nonzero(agree) / union) if union else 0.0


def colour_distance(frame: RGBDFrame, render_rgb: np.ndarray, render_depth: np.ndarray, tolerance_mm: float = 5.0,
                    lightness_weight: float = 0.3, stride: int = 1, max_channel_gain: float | None = None,
                    robust: bool = False) -> float:
    """Mean CIELAB distance between the rendered albedo and the frame where both see the model's surface.

    The albedo is first scaled by a per-channel gain (least squares over the pixels), since the frame is lit;
    L* is weighted by ``lightness_weight``. Only every ``stride``-th pixel (both axes) is compared (2 = a quarter
    of the work, for ranking hypotheses). Returns inf when no pixel is comparable.

    ``max_channel_gain``: each channel's gain is held within this factor of the channels' mean gain (the white
    balance, not a repainting: a one-colour blue model cannot be made yellow); None leaves the gains free.
    ``robust``: the median distance instead of the mean (neighbours' pixels at the model's rim do not count).
    """
    import cv2

    box = _rendered_window(render_depth)
    if box is None:
        return float("inf")
    st = max(int(stride), 1)
    win = (slice(box[0].start, box[0].stop, st), slice(box[1].start, box[1].stop, st))
    rd, fd = render_depth[win], frame.depth_mm[win]
    m = (rd > 0) & (fd > 0) & (np.abs(fd - rd) < tolerance_mm)
    if np.count_nonzero(m) < 20:
        return float("inf")
    f = frame.rgb[win][m].astype(np.float32) / 255.0
    a = render_rgb[win][m].astype(np.float32) / 255.0
    gain = (f * a).sum(0) / np.maximum((a * a).sum(0), 1e-6)
    if max_channel_gain is not None:
        mean = float(gain.mean())
        gain = np.clip(gain, mean / max_channel_gain, mean * max_channel_gain)
    a = np.clip(a * gain, 0.0, 1.0)
    lab_f = cv2.cvtColor(f[None], cv2.COLOR_RGB2Lab)[0]
    lab_a = cv2.cvtColor(a[None], cv2.COLOR_RGB2Lab)[0]
    d = lab_f - lab_a
    d[:, 0] *= lightness_weight
    dist = np.linalg.norm(d, axis=1)
    return float(np.median(dist) if robust else np.mean(dist))


def render_check(frame: RGBDFrame, render_depth: np.ndarray, tolerance_mm: float, erode_px: int = 0
                 ) -> tuple[float, float, int]:
    """Render-and-compare in depth: (support, violation, n) over rendered pixels with valid frame depth.

    ``support``: fraction where |frame - render| < tolerance; ``violation``: fraction where the frame is farther
    than the render by more than the tolerance (the model would fill space the sensor sees through). The rendered
    mask is eroded by ``erode_px`` first.
    """
    # inside the rendered box grown past the erosion: the same pixels as the whole image (zeros around)
    win = _rendered_window(render_depth, max(int(erode_px), 0) + 1)
    if win is None:
        return 0.0, 0.0, 0
    rd, fd = render_depth[win], frame.depth_mm[win]
    m = rd > 0
    if erode_px > 0:
        import cv2

        k = np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8)
        m = cv2.erode(m.astype(np.uint8), k) > 0
    m &= fd > 0
    n = int(np.count_nonzero(m))
    if n == 0:
        return 0.0, 0.0, 0
    diff = fd[m] - rd[m]
    return float(np.mean(np.abs(diff) < tolerance_mm)), float(np.mean(diff > tolerance_mm)), n


_MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class DepthCheck:
    """Render-and-compare in depth at a pose, occluders and don't-care pixels left out.

    Attributes
    ----------
    support, violation : float
        Fractions of the judged pixels whose frame depth agrees within ``tolerance_mm`` / lies behind the model by
        more than it.
    n_px : int
        Judged pixels: rendered (eroded), with valid frame depth, not occluded, not don't-care.
    tolerance_mm : float
        The agreement tolerance used: the base tolerance, grown with the residuals' robust spread.
    spread_mm : float
        Robust standard deviation (1.4826 MAD) of frame - render over the judged pixels, mm.
    occluded_fraction : float
        Rendered pixels with valid depth that an occluder in front of the model hides.
    parts_judged, parts_passing : int
        With a part map: parts with at least 50 judged pixels, and those whose own support and violation pass
        ``min_support`` / ``max_violation`` (0 without a part map).
    passing_px_fraction : float
        Share of the judged pixels on the passing parts.
    """

    support: float
    violation: float
    n_px: int
    tolerance_mm: float
    spread_mm: float
    occluded_fraction: float
    parts_judged: int = 0
    parts_passing: int = 0
    passing_px_fraction: float = 0.0


def depth_check(frame: RGBDFrame, render_depth: np.ndarray, base_tolerance_mm: float, erode_px: int = 0,
                noise_mm: float = 0.0, spread_factor: float = 3.0, max_spread_noise_ratio: float = 4.0,
                occlusion_mm: float = 60.0, ignore: np.ndarray | None = None, part_id: np.ndarray | None = None,
                min_support: float = 0.8, max_violation: float = 0.2) -> DepthCheck:
    """How well the twin's depth at a pose agrees with the frame, on the pixels that can say so.

    Occluders (the frame nearer than the twin by more than ``occlusion_mm``, grown through pixels nearer than the
    base tolerance: another object in front) and don't-care pixels (``ignore``, unless they are nearly all of the
    twin) are not judged: they neither support nor contradict the pose. The tolerance is ``max(base, spread_factor *
    spread)`` where the spread (the residuals' robust standard deviation) is capped at ``max_spread_noise_ratio``
    times the sensor's noise ``noise_mm`` at the object's range: a real sensor and a real part disagree with the CAD
    by a few times the sensor noise everywhere (calibration, scan, tolerances), a wrong pose by the part's relief on
    a large share.
    """
    from twinspect.compare.deviation import occlusion_mask

    m = render_depth > 0
    if erode_px > 0:
        import cv2

        k = np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8)
        m = cv2.erode(m.astype(np.uint8), k) > 0
    m &= frame.depth_mm > 0
    n_rendered = int(np.count_nonzero(m))
    if ignore is not None and np.count_nonzero(m & ~np.asarray(ignore, bool)) >= 0.1 * n_rendered:
        m &= ~np.asarray(ignore, bool)  # (when nearly all is don't-care, the pose is checked on all of it)
    occluded = occlusion_mask(render_depth, frame.depth_mm, occlusion_mm, grow_mm=base_tolerance_mm, margin_px=0)
    n_occ = int(np.count_nonzero(m & occluded))
    m &= ~occluded
    n = int(np.count_nonzero(m))
    if n == 0:
        return DepthCheck(0.0, 0.0, 0, base_tolerance_mm, 0.0, n_occ / max(n_rendered, 1))
    diff = frame.depth_mm[m] - render_depth[m]
    med = float(median(diff))
    spread = _MAD_TO_SIGMA * float(median(np.abs(diff - med)))
    used = min(spread, max_spread_noise_ratio * noise_mm)
    tol = max(float(base_tolerance_mm), spread_factor * used)
    support, violation = float(np.mean(np.abs(diff) < tol)), float(np.mean(diff > tol))
    judged = passing = 0
    passing_px = 0
    if part_id is not None:
        ids = np.asarray(part_id)[m].astype(np.int64)
        good = np.abs(diff) < tol
        far = diff > tol
        for q in np.unique(ids[ids >= 0]):
            mine = ids == q
            n_q = int(np.count_nonzero(mine))
            if n_q < 50:
                continue
            judged += 1
            if np.mean(good[mine]) >= min_support and np.mean(far[mine]) <= max_violation:
                passing += 1
                passing_px += n_q
    return DepthCheck(support, violation, n, tol, spread, n_occ / max(n_rendered, 1), judged, passing,
                      passing_px / n)
