"""Per-pixel deviations between the digital twin's render and the camera frame (paper §3.1, steps 4-5).

Conventions
-----------
* Depth maps are camera-space Z in mm, 0 = no data (background in a render, dropout in a frame).
* Deviation maps are float32 with ``NaN`` where the deviation is unknown (the twin does not cover the pixel,
  or the frame has no depth / the pixel is outside the colour mask); a separate boolean ``valid`` says the same.
* ``signed_mm = frame - render``: NEGATIVE where the real surface is nearer to the camera than the twin
  (extra material, an occluder), POSITIVE where it is farther (missing material, a missing part).
"""

from __future__ import annotations

import functools
from typing import Literal, NamedTuple

import numpy as np

from twinspect.core.camera import CameraIntrinsics
from twinspect.core.errors import ConfigError, FrameError
from twinspect.core.stats import counted_median

__all__ = [
    "DepthDeviation",
    "ColorMode",
    "depth_beside",
    "depth_deviation",
    "color_deviation",
    "fit_channel_gain",
    "srgb_to_linear",
    "linear_to_srgb",
    "rgb_to_lab",
    "delta_e",
    "occlusion_mask",
    "deviation_volume_mm3",
]

ColorMode = Literal["lab", "normalized"]

# render channels darker than this (linear RGB) carry too little signal for a gain ratio
_MIN_LINEAR_FOR_GAIN = 0.01
# frame channels at or above this (8-bit) are saturated (highlights) and say nothing about the gain
_SATURATED_U8 = 250


class DepthDeviation(NamedTuple):
    """Depth deviation maps (paper eq. 1).

    Attributes
    ----------
    abs_mm : (H, W) float32
        ``|D_render - D_real|`` in mm; NaN where not ``valid``.
    signed_mm : (H, W) float32
        ``D_real - D_render`` in mm: < 0 where the real surface is nearer than the twin, > 0 where farther;
        NaN where not ``valid``.
    valid : (H, W) bool
        The twin covers the pixel (render depth > 0) and the frame measured depth there (> 0).
    """

    abs_mm: np.ndarray
    signed_mm: np.ndarray
    valid: np.ndarray


def _check_depth(depth: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(depth)
    if arr.ndim != 2:
        raise FrameError(f"{name} must have shape (H, W), got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise FrameError(f"{name} must be float depth in mm, got dtype {arr.dtype}")
    return arr.astype(np.float32, copy=False)


def _check_rgb(rgb: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(rgb)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8:
        raise FrameError(f"{name} must be (H, W, 3) uint8, got {arr.shape} {arr.dtype}")
    return arr


def _check_mask(mask: np.ndarray | None, shape: tuple[int, int], name: str) -> np.ndarray:
    if mask is None:
        return np.ones(shape, bool)
    arr = np.asarray(mask)
    if arr.shape != shape:
        raise FrameError(f"{name} must have shape {shape}, got {arr.shape}")
    return arr.astype(bool, copy=False)


def depth_deviation(render_depth_mm: np.ndarray, frame_depth_mm: np.ndarray) -> DepthDeviation:
    """Per-pixel L1 depth deviation between twin and frame (paper eq. 1).

    Parameters
    ----------
    render_depth_mm : (H, W) float
        Twin depth in mm, 0 on the background.
    frame_depth_mm : (H, W) float
        Measured depth in mm, 0 where invalid.

    Returns
    -------
    DepthDeviation
        ``(abs_mm, signed_mm, valid)``; ``signed_mm = frame - render``, NaN outside ``valid``.
    """
    rd = _check_depth(render_depth_mm, "render_depth_mm")
    fd = _check_depth(frame_depth_mm, "frame_depth_mm")
    if rd.shape != fd.shape:
        raise FrameError(f"render depth is {rd.shape} but frame depth is {fd.shape}")
    valid = (rd > 0) & (fd > 0) & np.isfinite(rd) & np.isfinite(fd)
    signed = np.full(rd.shape, np.nan, np.float32)
    signed[valid] = fd[valid] - rd[valid]
    return DepthDeviation(np.abs(signed), signed, valid)


def srgb_to_linear(rgb: np.ndarray) -> np.ndarray:
    """sRGB (uint8, or float in [0, 1]) to linear RGB float32 in [0, 1] (IEC 61966-2-1)."""
    x = np.asarray(rgb)
    if x.dtype == np.uint8:  # a table of the 256 values (the same float32 arithmetic, once)
        return _SRGB_U8_TO_LINEAR()[x]
    return _srgb_to_linear(np.clip(x.astype(np.float32), 0.0, 1.0))


def _srgb_to_linear(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)


@functools.cache
def _SRGB_U8_TO_LINEAR() -> np.ndarray:  # noqa: N802 (a constant, made on first use)
    table = _srgb_to_linear(np.arange(256, dtype=np.uint8).astype(np.float32) / 255.0)
    table.setflags(write=False)
    return table


def linear_to_srgb(linear: np.ndarray) -> np.ndarray:
    """Linear RGB float in [0, 1] (clipped) to sRGB float32 in [0, 1]."""
    x = np.clip(np.asarray(linear, dtype=np.float32), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055).astype(np.float32)


def rgb_to_lab(rgb: np.ndarray, linear: bool = False) -> np.ndarray:
    """CIELAB (D65) of RGB colours with OpenCV: L in 0..100, a and b about -128..127.

    Parameters
    ----------
    rgb : (..., 3) uint8 or float
        sRGB (uint8 0..255 or float 0..1), or linear RGB float 0..1 when ``linear``.
    linear : bool
        Input is linear RGB (``cv2.COLOR_LRGB2Lab``) instead of sRGB (``cv2.COLOR_RGB2Lab``).

    Returns
    -------
    (..., 3) float32
    """
    import cv2

    arr = np.asarray(rgb)
    if arr.shape[-1] != 3:
        raise FrameError(f"colours must have 3 channels in the last axis, got shape {arr.shape}")
    x = arr.astype(np.float32) / 255.0 if arr.dtype == np.uint8 else np.clip(arr.astype(np.float32), 0.0, 1.0)
    flat = np.ascontiguousarray(x.reshape(-1, 1, 3))
    lab = cv2.cvtColor(flat, cv2.COLOR_LRGB2Lab if linear else cv2.COLOR_RGB2Lab)
    return lab.reshape(arr.shape).astype(np.float32)


def delta_e(lab_a: np.ndarray, lab_b: np.ndarray, lightness_weight: float = 1.0) -> np.ndarray:
    """Euclidean CIELAB distance (CIE76 ΔE, paper eq. 2), with the L difference scaled by ``lightness_weight``.

    ``lightness_weight < 1`` gives a chroma-weighted ΔE, less sensitive to shading and exposure.
    """
    d = np.asarray(lab_a, np.float32) - np.asarray(lab_b, np.float32)
    d[..., 0] *= np.float32(lightness_weight)
    return np.sqrt(np.sum(d * d, axis=-1)).astype(np.float32)


def fit_channel_gain(
    render_rgb: np.ndarray, frame_rgb: np.ndarray, mask: np.ndarray | None = None, min_pixels: int = 20
) -> np.ndarray:
    """Robust per-channel gain ``frame ≈ gain * render`` in linear RGB: the median of per-pixel ratios.

    Pixels where the render channel is near black or the frame channel saturated are ignored per channel.
    The median tolerates up to half of the pixels disagreeing (defects, highlights).

    Parameters
    ----------
    render_rgb, frame_rgb : (H, W, 3) uint8
        Twin albedo and camera image (sRGB).
    mask : (H, W) bool, optional
        Pixels to fit on (e.g. the twin's pixels whose depth agrees).
    min_pixels : int
        A channel with fewer usable pixels gets gain 1.

    Returns
    -------
    (3,) float64
        Gains of R, G, B.
    """
    r = _check_rgb(render_rgb, "render_rgb")
    f = _check_rgb(frame_rgb, "frame_rgb")
    if r.shape != f.shape:
        raise FrameError(f"render_rgb is {r.shape} but frame_rgb is {f.shape}")
    m = _check_mask(mask, r.shape[:2], "mask")
    # the ratio of a pixel depends on its (render, frame) byte pair only: the median of the pixels' ratios is the
    # median of the usable pair ratios, each counted once (no division or partition per pixel)
    codes = ((r.astype(np.uint16) << 8) | f)[m]
    ratios, pairs = _GAIN_RATIOS()
    gain = np.ones(3)
    for c in range(3):
        counts = np.bincount(codes[:, c], minlength=65536)[pairs]
        if int(counts.sum()) >= min_pixels:
            gain[c] = float(counted_median(ratios, counts))
    return gain


@functools.cache
def _GAIN_RATIOS() -> tuple[np.ndarray, np.ndarray]:  # noqa: N802 (constants, made on first use)
    """The gain ratios ``linear(frame) / linear(render)`` (float32, ascending) of the byte pairs a gain is fitted
    on (render channel not near black, frame channel not saturated), and those pairs as ``render * 256 + frame``."""
    lin = _SRGB_U8_TO_LINEAR()
    r, f = np.divmod(np.arange(65536), 256)
    usable = np.flatnonzero((lin[r] > _MIN_LINEAR_FOR_GAIN) & (f < _SATURATED_U8))
    ratio = (lin[f[usable]] / lin[r[usable]]).astype(np.float32)
    order = np.argsort(ratio, kind="stable")
    ratios, pairs = ratio[order], usable[order]
    ratios.setflags(write=False)
    pairs.setflags(write=False)
    return ratios, pairs


def color_deviation(
    render_rgb: np.ndarray,
    frame_rgb: np.ndarray,
    mask: np.ndarray | None = None,
    mode: ColorMode = "lab",
    *,
    part_id: np.ndarray | None = None,
    fit_mask: np.ndarray | None = None,
    lightness_weight: float = 1.0,
    min_fit_pixels: int = 20,
    gain: np.ndarray | None = None,
) -> np.ndarray:
    """Per-pixel CIELAB colour deviation ΔE between twin and frame (paper eq. 2).

    Parameters
    ----------
    render_rgb, frame_rgb : (H, W, 3) uint8
        Twin albedo (unlit) and camera image, sRGB.
    mask : (H, W) bool, optional
        Pixels to compare (e.g. the twin's mask); all when ``None``.
    mode : {"lab", "normalized"}
        ``"lab"``: plain ΔE of the two images (the paper's eq. 2). ``"normalized"``: first fit a per-channel
        gain (white balance and exposure, :func:`fit_channel_gain`) between frame and render in linear RGB and
        apply it to the render. With ``part_id`` one gain per part (parts with too few pixels use the gain of
        all of ``fit_mask``); without it one gain for the whole ``fit_mask``. Note that a per-part gain also
        cancels a colour defect covering a whole part: judge whole-part colour with one shared gain.
    part_id : (H, W) int, optional
        Render part map (-1 = background), for per-part gains in ``"normalized"`` mode.
    fit_mask : (H, W) bool, optional
        Pixels the gains are fitted on (e.g. where depth agrees); ``mask`` when ``None``.
    lightness_weight : float
        Weight of the L difference (1 = CIE76 ΔE; < 1 down-weights shading and exposure).
    min_fit_pixels : int
        Fewest pixels (per channel) to fit a gain on.
    gain : (3,) float, optional
        The whole-``fit_mask`` gain when already fitted (:func:`fit_channel_gain`), to reuse.

    Returns
    -------
    (H, W) float32
        ΔE; NaN outside ``mask``.
    """
    r = _check_rgb(render_rgb, "render_rgb")
    f = _check_rgb(frame_rgb, "frame_rgb")
    if r.shape != f.shape:
        raise FrameError(f"render_rgb is {r.shape} but frame_rgb is {f.shape}")
    shape = r.shape[:2]
    m = _check_mask(mask, shape, "mask")
    if mode not in ("lab", "normalized"):
        raise ConfigError(f"color mode must be 'lab' or 'normalized', got {mode!r}")
    if not np.isfinite(lightness_weight) or lightness_weight < 0:
        raise ConfigError(f"lightness_weight must be a finite number >= 0, got {lightness_weight!r}")
    out = np.full(shape, np.nan, np.float32)
    if not m.any():
        return out
    frame_lab = rgb_to_lab(f[m])
    if mode == "lab":
        render_lab = rgb_to_lab(r[m])
    else:
        fm = m if fit_mask is None else _check_mask(fit_mask, shape, "fit_mask") & m
        g = fit_channel_gain(r, f, fm, min_fit_pixels) if gain is None else np.asarray(gain, np.float64)
        if g.shape != (3,):
            raise FrameError(f"gain must have shape (3,), got {g.shape}")
        gains = np.tile(g, (int(m.sum()), 1))
        if part_id is not None:
            pid = np.asarray(part_id)
            if pid.shape != shape:
                raise FrameError(f"part_id must have shape {shape}, got {pid.shape}")
            pm = pid[m]
            for p in np.unique(pm[pm >= 0]):
                sel = fm & (pid == p)
                if np.count_nonzero(sel) >= min_fit_pixels:
                    gains[pm == p] = fit_channel_gain(r, f, sel, min_fit_pixels)
        render_lab = rgb_to_lab(srgb_to_linear(r[m]) * gains.astype(np.float32), linear=True)
    out[m] = delta_e(render_lab, frame_lab, lightness_weight)
    return out


def occlusion_mask(
    render_depth_mm: np.ndarray,
    frame_depth_mm: np.ndarray,
    occlusion_mm: float = 40.0,
    grow_mm: float | None = None,
    margin_px: int = 2,
    attached_share: float | None = None,
) -> np.ndarray:
    """Pixels where something other than the part is seen in front of the twin (an occluder, a distractor).

    A pixel seeds an occluder when the frame is nearer than the twin by more than ``occlusion_mm``, or, outside
    the twin's silhouette, nearer than the twin's nearest point by more than ``occlusion_mm`` (above the twin's
    whole extent). Seeds grow through connected twin pixels that are nearer by more than ``grow_mm`` (the
    occluder's slanted or lower rim), then the mask is dilated by ``margin_px`` (mixed depth at its edge).

    Parameters
    ----------
    render_depth_mm, frame_depth_mm : (H, W) float
        Twin and frame depth in mm, 0 = none.
    occlusion_mm : float
        Nearer-than-twin distance that makes a pixel an occluder rather than extra material, mm.
        Keep it above the height of the largest deformation to detect.
    grow_mm : float, optional
        Nearer-than-twin distance through which seeds grow, mm; no growing when ``None``.
    margin_px : int
        Final dilation radius in pixels.
    attached_share : float, optional
        With ``grow_mm``: an occluder whose border with the twin's agreeing surface continues that surface's depth
        (within twice ``grow_mm``) on at least this share of it is material grown out of the twin, not an occluder (a
        blob on a housing, hanging over the plate far below); one seeded outside the twin, above all of it, stays an
        occluder (an object beside the part, touching it). None: every seeded component is an occluder.

    Returns
    -------
    (H, W) bool
    """
    import cv2

    rd = _check_depth(render_depth_mm, "render_depth_mm")
    fd = _check_depth(frame_depth_mm, "frame_depth_mm")
    if rd.shape != fd.shape:
        raise FrameError(f"render depth is {rd.shape} but frame depth is {fd.shape}")
    twin = rd > 0
    have = fd > 0
    seeds = have & twin & (fd < rd - occlusion_mm)
    above = np.zeros_like(seeds)
    if twin.any():
        above = have & ~twin & (fd < float(rd[twin].min()) - occlusion_mm)
        seeds |= above
    if not seeds.any():
        return seeds
    if grow_mm is not None:
        region = seeds | (have & twin & (fd < rd - grow_mm))
        n, labels = cv2.connectedComponents(region.astype(np.uint8), connectivity=8)
        keep = np.zeros(n, bool)
        keep[np.unique(labels[seeds])] = True
        keep[0] = False
        if attached_share is not None:
            # two neighbours' depths, each within the noise threshold of its surface, differ by up to twice it
            # (not one seen above the whole twin outside it: an object standing beside the part, touching it)
            fused = _attached(labels, n, fd, have & twin & ~region, 2.0 * grow_mm, occlusion_mm, attached_share)
            fused[np.unique(labels[above])] = False
            keep &= ~fused
        seeds = keep[labels]
    if margin_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin_px + 1, 2 * margin_px + 1))
        seeds = cv2.dilate(seeds.astype(np.uint8), k).astype(bool)
    return seeds


def depth_beside(inside: np.ndarray, depth_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The nearest and the farthest depth of the ``inside`` pixels among each pixel's 8 neighbours and itself.

    Parameters
    ----------
    inside : (H, W) bool
    depth_mm : (H, W) float

    Returns
    -------
    lo, hi : (H, W) float32
        mm; NaN where no such pixel is beside (with them, a border pixel continues a region's depth within ``t``
        mm when ``lo - t <= depth <= hi + t``).
    """
    import cv2

    k = np.ones((3, 3), np.uint8)
    big = np.float32(1e9)
    d = np.asarray(depth_mm, np.float32)
    lo = cv2.erode(np.where(inside, d, big).astype(np.float32), k)
    hi = cv2.dilate(np.where(inside, d, -big).astype(np.float32), k)
    none = hi <= -big
    lo[none], hi[none] = np.nan, np.nan
    return lo, hi


def _attached(labels: np.ndarray, n: int, fd: np.ndarray, agreeing: np.ndarray, step_mm: float, reach_mm: float,
              share: float, min_border_px: int = 5, min_body_px: int = 4) -> np.ndarray:
    """(n,) bool per component of ``labels``: a body (``min_body_px`` pixels 2 px or more inside its outline, exact
    distances to the nearest pixel outside: not a sliver or speck along an edge; 2 x 2 px within a pixel of rim,
    the smallest extra material the frame resolves where no edge band is measured:
    :func:`~twinspect.sensor.model.detection_limits`) whose border with ``agreeing`` twin pixels (its
    8-neighbours there, less than ``reach_mm`` behind it) continues the frame's depth within ``step_mm`` of the
    component's own depth beside it on ``share`` of at least ``min_border_px`` pixels (an occluder in front steps
    away from the surface it covers)."""
    import cv2

    inside = labels > 0
    depth_in = cv2.distanceTransform(inside.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    body = np.bincount(labels[depth_in >= 2.0], minlength=n)[:n]
    lo, hi = depth_beside(inside, fd)
    owner = cv2.dilate(labels.astype(np.float32), np.ones((3, 3), np.uint8)).astype(np.int64)  # the label beside
    # the border where the component lies beside the surface at a depth it could reach (not its outline against a
    # surface far behind it, which says nothing of what it is fused to)
    with np.errstate(invalid="ignore"):
        border = agreeing & (owner > 0) & (fd - hi < reach_mm)
        cont = border & (fd >= lo - step_mm) & (fd <= hi + step_mm)
    total = np.bincount(owner[border], minlength=n)[:n]
    near = np.bincount(owner[cont], minlength=n)[:n]
    out = (body >= min_body_px) & (total >= min_border_px) & (near >= share * np.maximum(total, 1))
    out[0] = False
    return out


def deviation_volume_mm3(
    mask: np.ndarray, abs_mm: np.ndarray, depth_mm: np.ndarray, intrinsics: CameraIntrinsics
) -> float:
    """Volume between twin and real surface over ``mask``, mm^3: sum of |deviation| times pixel footprint.

    The footprint of a pixel at depth Z is ``(Z / fx) * (Z / fy)`` mm^2 (fronto-parallel approximation), so
    the result is the volume of extra (or missing) material as seen along the viewing rays.

    Parameters
    ----------
    mask : (H, W) bool
    abs_mm : (H, W) float
        Absolute depth deviation in mm (NaN ignored).
    depth_mm : (H, W) float
        Depth of the twin in mm (sets the pixel footprint).
    intrinsics : CameraIntrinsics
    """
    m = np.asarray(mask, bool)
    dev = np.asarray(abs_mm, np.float64)[m]
    z = np.asarray(depth_mm, np.float64)[m]
    ok = np.isfinite(dev) & (z > 0)
    return float(np.sum(dev[ok] * z[ok] ** 2) / (intrinsics.fx * intrinsics.fy))
