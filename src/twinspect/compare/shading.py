"""Part colours under unknown lighting: co-facing pixels, a frame-wide shading fit and censored ΔE (paper eq. 2).

A camera sees a part's albedo scaled by the light it receives, plus a specular highlight, clipped at the
sensor's white level. Comparing a part's median colour with its nominal albedo through one white-balance
gain (fitted on the whole assembly) turns all three effects into false colour defects. This module:

* measures each part on its *co-facing* pixels only (surface normal within a tolerance of the assembly's
  dominant orientation, e.g. the tops of the coils and the plate of a motor): they receive the same light
  (same incidence), so one shading factor holds for all of them;
* fits, over all parts at once, the model ``observed_c = gain_c * (albedo_c + highlight)`` (a per-channel gain:
  white balance, exposure and shading; and one neutral additive highlight relative to the albedo, the
  specular reflection of a dichromatic surface), robustly (a part with a wrong colour is an outlier) and with
  *censored* channels: a channel saturated on most of a part's pixels only says ``observed >= white level``;
* inverts the model to the part's apparent albedo and compares it with a reference colour; a censored
  channel cannot contradict a reference that the model predicts at or above the white level.

The model is fitted in sRGB display values (``space="srgb"``: shading applied to encoded values, as by many
ISPs' tone curves and by our simulator) or in linear RGB (``space="linear"``: a radiometrically linear camera).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from twinspect.compare.deviation import delta_e, linear_to_srgb, rgb_to_lab, srgb_to_linear
from twinspect.core.camera import CameraIntrinsics
from twinspect.core.errors import ConfigError, FrameError
from twinspect.core.stats import counted_median, median_columns

__all__ = [
    "ColorSpace",
    "ShadingFit",
    "PartColors",
    "surface_normals",
    "cofacing_mask",
    "measure_part_colors",
    "fit_shading",
    "shading_delta_e",
    "to_space",
]

ColorSpace = Literal["srgb", "linear"]
_SPACES = ("srgb", "linear")
# a channel is saturated at or above this 8-bit value
SATURATED_U8 = 250


def to_space(rgb_u8: np.ndarray, space: ColorSpace) -> np.ndarray:
    """uint8 sRGB to float32 values in [0, 1] of the working space."""
    x = np.asarray(rgb_u8)
    return (x.astype(np.float32) / 255.0) if space == "srgb" else srgb_to_linear(x)


def _space_to_lab(values: np.ndarray, space: ColorSpace) -> np.ndarray:
    v = np.clip(np.asarray(values, np.float32), 0.0, 1.0)
    return rgb_to_lab(v if space == "srgb" else linear_to_srgb(v))


def surface_normals(depth_mm: np.ndarray, intrinsics: CameraIntrinsics,
                    offset: tuple[int, int] = (0, 0)) -> np.ndarray:
    """(H, W, 3) float32 unit camera-space normals of a depth map (central differences), towards the camera.

    Parameters
    ----------
    depth_mm : (H, W) float
        Depth in mm (0 = none): the whole image, or a window of it starting at ``offset``.
    intrinsics : CameraIntrinsics
        Of the whole image.
    offset : (int, int)
        Row and column of the window's first pixel.

    Returns
    -------
    (H, W, 3) float32
        NaN at pixels without depth, next to one, and on the window's border.
    """
    d = np.asarray(depth_mm, np.float32)
    r0, c0 = (int(v) for v in offset)
    if d.ndim != 2 or r0 < 0 or c0 < 0 or r0 + d.shape[0] > intrinsics.height or c0 + d.shape[1] > intrinsics.width:
        raise FrameError(f"depth of shape {d.shape} at offset {offset} does not fit a {intrinsics.shape} image")
    u = (np.arange(c0, c0 + d.shape[1], dtype=np.float32) - np.float32(intrinsics.cx)) / np.float32(intrinsics.fx)
    v = (np.arange(r0, r0 + d.shape[0], dtype=np.float32) - np.float32(intrinsics.cy)) / np.float32(intrinsics.fy)
    # per coordinate plane (x, y, z), the arithmetic of numpy's cross and norm on stacked points, without the
    # (H, W, 3) temporaries
    planes = (u[None, :] * d, v[:, None] * d, d)
    h, w = d.shape
    dx = [np.full((h, w), np.nan, np.float32) for _ in range(3)]
    dy = [np.full((h, w), np.nan, np.float32) for _ in range(3)]
    for k in range(3):
        dx[k][:, 1:-1] = planes[k][:, 2:] - planes[k][:, :-2]
        dy[k][1:-1] = planes[k][2:] - planes[k][:-2]
    hole = d <= 0
    near_hole = hole.copy()
    near_hole[:, 1:-1] |= hole[:, 2:] | hole[:, :-2]
    near_hole[1:-1] |= hole[2:] | hole[:-2]
    n = np.empty((h, w, 3), np.float32)
    n[..., 0] = dx[1] * dy[2] - dx[2] * dy[1]
    n[..., 1] = dx[2] * dy[0] - dx[0] * dy[2]
    n[..., 2] = dx[0] * dy[1] - dx[1] * dy[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n *= np.where(n[..., 2] > 0, np.float32(-1.0), np.float32(1.0))[..., None]  # towards the camera (negative z)
    np.copyto(n, np.float32(np.nan), where=near_hole[..., None])
    return n


def cofacing_mask(normals: np.ndarray, mask: np.ndarray, tolerance_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixels of ``mask`` whose normal is within ``tolerance_deg`` of the dominant normal over ``mask``.

    Returns
    -------
    cofacing : (H, W) bool
    dominant : (3,) float
        The median normal over ``mask`` (unit; NaN when ``mask`` holds no normal).
    """
    n = np.asarray(normals)
    m = np.asarray(mask, bool)
    if n.shape[:2] != m.shape or n.ndim != 3 or n.shape[2] != 3:
        raise FrameError(f"normals must be (H, W, 3) over a mask of (H, W), got {n.shape} and {m.shape}")
    sel = n[m]
    sel = sel[np.all(np.isfinite(sel), axis=1)]
    if sel.size == 0:
        return np.zeros(m.shape, bool), np.full(3, np.nan)
    dom = median_columns(sel)
    dom /= max(float(np.linalg.norm(dom)), 1e-12)
    with np.errstate(invalid="ignore"):
        cos = n @ dom.astype(np.float32)
        return m & (cos >= np.cos(np.deg2rad(tolerance_deg))), dom


@dataclass(frozen=True, eq=False)
class PartColors:
    """Median colour of every part over its measured pixels (working space), with saturation.

    Attributes
    ----------
    observed : (n, 3) float
        Per-channel median of the frame, in [0, 1] of ``space``; NaN for parts not measured.
    albedo : (n, 3) float
        Per-channel median of the twin's albedo over the same pixels (the part's colour where unseen).
    saturated : (n, 3) bool
        The channel is at the white level on at least half the pixels: ``observed`` is only a lower bound.
    pixels : (n,) int
        Pixels measured per part.
    space : {"srgb", "linear"}
    """

    observed: np.ndarray
    albedo: np.ndarray
    saturated: np.ndarray
    pixels: np.ndarray
    space: ColorSpace


def measure_part_colors(
    frame_rgb: np.ndarray,
    render_rgb: np.ndarray,
    part_id: np.ndarray,
    mask: np.ndarray,
    part_colors_rgb: np.ndarray,
    space: ColorSpace = "srgb",
    min_pixels: int = 30,
) -> PartColors:
    """Per-part medians of the frame and twin colours over ``mask`` (e.g. co-facing, depth-agreeing pixels).

    Parameters
    ----------
    frame_rgb, render_rgb : (H, W, 3) uint8
        Camera image and twin albedo.
    part_id : (H, W) int
        Part of every pixel (-1 none).
    mask : (H, W) bool
        Pixels to measure on.
    part_colors_rgb : (n, 3) uint8
        Nominal part colours (the albedo of parts with fewer than ``min_pixels``).
    space : {"srgb", "linear"}
    min_pixels : int
        Parts with fewer pixels are not measured (``observed`` NaN).
    """
    if space not in _SPACES:
        raise ConfigError(f"colour space must be one of {_SPACES}, got {space!r}")
    f = np.asarray(frame_rgb)
    r = np.asarray(render_rgb)
    pid = np.asarray(part_id)
    if f.shape != r.shape or f.shape[:2] != pid.shape or np.shape(mask) != pid.shape:
        raise FrameError(f"frame {f.shape}, render {r.shape}, part map {pid.shape} and mask {np.shape(mask)} "
                         "must agree")
    cols = np.asarray(part_colors_rgb, np.uint8).reshape(-1, 3)
    n = len(cols)
    observed = np.full((n, 3), np.nan)
    albedo = to_space(cols, space).astype(np.float64)
    saturated = np.zeros((n, 3), bool)
    pixels = np.zeros(n, int)
    sel = np.asarray(mask, bool) & (pid >= 0) & (pid < n)
    part = pid[sel].astype(np.intp)
    pixels[:] = np.bincount(part, minlength=n)
    measured = pixels >= min_pixels
    if measured.any():
        # per-part medians from 256-bin histograms: the working space is a monotonic function of the byte, so the
        # median of the converted values is the median of the converted bytes' histogram (no sorting of pixels)
        table = to_space(np.arange(256, dtype=np.uint8), space)
        for values, out in ((f[sel], observed), (r[sel], albedo)):
            for c in range(3):
                hist = np.bincount(part * 256 + values[:, c], minlength=n * 256).reshape(n, 256)[measured]
                out[measured, c] = counted_median(table, hist)
                if out is observed:
                    saturated[measured, c] = 2 * hist[:, SATURATED_U8:].sum(axis=1) >= pixels[measured]
    return PartColors(observed, albedo, saturated, pixels, space)


@dataclass(frozen=True, eq=False)
class ShadingFit:
    """``observed_c = gain[c] * (albedo_c + highlight)`` in ``space`` (values in [0, 1]).

    Attributes
    ----------
    gain : (3,) float
        White balance, exposure and the shading of the co-facing surfaces, per channel.
    highlight : float
        Neutral additive specular term, relative to the albedo scale (0 = matte).
    weights : (n,) float
        Final robust weight of each part in the fit (0 = outlier or not measured).
    residual : float
        Weighted RMS residual of the inliers, in working-space units.
    space : {"srgb", "linear"}
    """

    gain: np.ndarray
    highlight: float
    weights: np.ndarray
    residual: float
    space: ColorSpace

    def apparent_albedo(self, observed: np.ndarray) -> np.ndarray:
        """(..., 3) albedo that explains ``observed`` under this fit (the inverse model)."""
        return np.asarray(observed, np.float64) / self.gain - self.highlight

    @property
    def white_albedo(self) -> np.ndarray:
        """(3,) albedo at which each channel reaches the sensor's white level."""
        return 1.0 / self.gain - self.highlight


def _best_gains(alb: np.ndarray, obs: np.ndarray, sat: np.ndarray, w: np.ndarray, highlights: np.ndarray,
                iterations: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel gains minimising the censored squared residual, for every highlight at once.

    For a fixed highlight the cost of channel ``c``, ``sum_q w_q r_qc^2`` with ``r = obs - a x`` (uncensored)
    or ``max(0, 1 - a x)`` (censored), is convex and piecewise quadratic in the gain ``a``: an active-set
    iteration (censored entries count while their prediction is below the white level) finds its minimum.

    Returns
    -------
    gains : (h, 3)
    costs : (h,)
    """
    x = alb[None] + highlights[:, None, None]  # (h, q, 3)
    o = np.nan_to_num(obs)[None]
    wq = w[None, :, None]
    unc = ~sat[None] & (wq > 0)
    num0 = np.sum(np.where(unc, wq * x * o, 0.0), axis=1)
    den0 = np.sum(np.where(unc, wq * x * x, 0.0), axis=1)
    cen = sat[None] & (wq > 0)
    # start: the uncensored fit, or the least gain that brings every censored channel to the white level
    with np.errstate(divide="ignore", invalid="ignore"):
        lift = np.max(np.where(cen, 1.0 / np.maximum(x, 1e-9), 0.0), axis=1)
        a = np.where(den0 > 0, num0 / den0, np.where(lift > 0, lift, 1.0))
    for _ in range(iterations):
        active = cen & (a[:, None, :] * x < 1.0)
        num = num0 + np.sum(np.where(active, wq * x, 0.0), axis=1)
        den = den0 + np.sum(np.where(active, wq * x * x, 0.0), axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            nxt = np.where(den > 0, num / den, a)
        if np.allclose(nxt, a, rtol=1e-9, atol=0.0):
            break
        a = nxt
    a = np.maximum(a, 1e-6)
    pred = a[:, None, :] * x
    r = np.where(sat[None], np.maximum(0.0, 1.0 - pred), o - pred)
    cost = np.sum(wq * r * r, axis=(1, 2))
    return a, cost


def fit_shading(
    albedo: np.ndarray,
    observed: np.ndarray,
    saturated: np.ndarray | None = None,
    *,
    pixels: np.ndarray | None = None,
    delta_e_tolerance: float | None = None,
    lightness_weight: float = 1.0,
    space: ColorSpace = "srgb",
    max_highlight: float = 0.6,
    highlight_step: float = 0.01,
    min_parts_for_highlight: int = 4,
    outlier_k: float = 4.0,
    residual_floor: float = 0.02,
    iterations: int = 4,
) -> ShadingFit:
    """Robust fit of the shading model over parts (each part one data point of 3 channels).

    Parameters
    ----------
    albedo, observed : (n, 3) float
        Twin albedo and observed median per part in [0, 1] of ``space``; rows of ``observed`` that are NaN
        are not used.
    saturated : (n, 3) bool, optional
        Censored channels (observed only as ``>= 1``).
    pixels : (n,) int, optional
        Pixels each part was measured on (default: one each). The fit treats every part as one data point;
        the pixels rank its two starts (below).
    delta_e_tolerance, lightness_weight : float, optional
        With a tolerance, the start under which fewer parts lie farther than it from their own colour (ΔE of
        :func:`shading_delta_e`) is kept, then the one under which fewer pixels do.
    space : {"srgb", "linear"}
        Recorded in the result.
    max_highlight, highlight_step : float
        Search range and step of the highlight term.
    min_parts_for_highlight : int
        With fewer measured parts only the gains are fitted (highlight 0).
    outlier_k, residual_floor : float
        A part whose RMS residual exceeds ``outlier_k`` robust standard deviations (at least
        ``residual_floor``) gets weight 0 (Tukey biweight below).
    iterations : int
        Reweighting rounds.

    Returns
    -------
    ShadingFit

    Notes
    -----
    Two starts are reweighted: all parts alike (least squares), and the parts that the median gain explains (a
    high-breakdown start, each part counted by its pixels). Where a third of the parts lie in shadow, least
    squares bends every part's residual alike and the reweighting cannot tell the shadowed ones (a 0.25 gain
    with a 0.5 highlight once "explained" a frame whose lit parts showed 0.72). Where the parts differ in
    sheen, the compromise of least squares explains more of them than the exact fit of the largest. So the
    start that leaves fewer parts off their own colour is kept (with ``delta_e_tolerance``), and otherwise, or
    on a tie, the one with the smaller median residual over the measured pixels (least median of squares).
    A repainted part that covers most of the view never sets the white balance: under the start it would set,
    all the other parts are off.
    """
    alb = np.asarray(albedo, np.float64)
    obs = np.asarray(observed, np.float64)
    if alb.ndim != 2 or alb.shape[1] != 3 or obs.shape != alb.shape:
        raise FrameError(f"albedo and observed must both be (n, 3), got {alb.shape} and {obs.shape}")
    sat = np.zeros(alb.shape, bool) if saturated is None else np.asarray(saturated, bool)
    if sat.shape != alb.shape:
        raise FrameError(f"saturated must be {alb.shape}, got {sat.shape}")
    px = np.ones(len(alb), np.int64) if pixels is None else np.asarray(pixels, np.int64)
    if px.shape != (len(alb),):
        raise FrameError(f"pixels must be ({len(alb)},), got {px.shape}")
    if space not in _SPACES:
        raise ConfigError(f"colour space must be one of {_SPACES}, got {space!r}")
    have = np.all(np.isfinite(obs), axis=1)
    w0 = have.astype(np.float64)
    if not have.any():
        return ShadingFit(np.ones(3), 0.0, w0, float("nan"), space)
    highlights = np.arange(0.0, max_highlight + 1e-9, highlight_step) if have.sum() >= min_parts_for_highlight \
        else np.zeros(1)
    one = np.ones(len(alb), np.int64)
    fits = [_reweighted(alb, obs, sat, w0, w0, one, highlights, outlier_k, residual_floor, iterations)]
    start = _median_gain_weights(alb, obs, sat, have, px, outlier_k, residual_floor)
    if start is not None:
        fits.append(_reweighted(alb, obs, sat, w0, start, px, highlights, outlier_k, residual_floor, iterations))

    def rank(f: tuple[np.ndarray, float, np.ndarray, np.ndarray]) -> tuple[float, ...]:
        lms = float(_weighted_median(f[3][have], px[have]))
        if delta_e_tolerance is None:
            return (lms,)
        cand = ShadingFit(f[0], f[1], f[2], 0.0, space)
        off = np.array([shading_delta_e(cand, obs[q], sat[q], alb[[q]], lightness_weight)[0] > delta_e_tolerance
                        for q in np.flatnonzero(have)])
        return float(off.sum()), float(px[have][off].sum()), lms

    gain, hl, w, _ = min(fits, key=rank)
    pred = gain * (alb + hl)
    r = np.where(sat, np.maximum(0.0, 1.0 - pred), np.nan_to_num(obs) - pred)
    res = float(np.sqrt(np.sum(w[:, None] * r * r) / max(3 * w.sum(), 1e-12)))
    return ShadingFit(np.asarray(gain, np.float64), float(hl), w, res, space)


def _part_residuals(alb: np.ndarray, obs: np.ndarray, sat: np.ndarray, gain: np.ndarray, hl: float) -> np.ndarray:
    """(n,) RMS residual of every part under ``gain * (albedo + hl)`` (censored channels as lower bounds)."""
    pred = gain * (alb + hl)
    r = np.where(sat, np.maximum(0.0, 1.0 - pred), np.nan_to_num(obs) - pred)
    return np.asarray(np.sqrt(np.mean(r * r, axis=1)))


def _tukey_weights(rq: np.ndarray, w0: np.ndarray, have: np.ndarray, px: np.ndarray, outlier_k: float,
                   residual_floor: float) -> np.ndarray:
    """Tukey biweights of the parts' residuals, on a scale from their median (each part counted ``px`` times)."""
    scale = max(1.4826 * _weighted_median(rq[have], px[have]), residual_floor)
    u = rq / (outlier_k * scale)
    w = w0 * np.where(u < 1.0, (1.0 - u * u) ** 2, 0.0)
    return w if w.any() else w0


def _reweighted(alb: np.ndarray, obs: np.ndarray, sat: np.ndarray, w0: np.ndarray, w: np.ndarray, px: np.ndarray,
                highlights: np.ndarray, outlier_k: float, residual_floor: float, iterations: int
                ) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """Iteratively reweighted fit from the weights ``w`` (residual scale: median with each part counted ``px``
    times): gain, highlight, final weights, per-part residuals."""
    have = w0 > 0
    gain, hl = np.ones(3), 0.0
    for _ in range(max(int(iterations), 1)):
        gains, costs = _best_gains(alb, obs, sat, w, highlights)
        i = int(np.argmin(costs))
        gain, hl = gains[i], float(highlights[i])
        w = _tukey_weights(_part_residuals(alb, obs, sat, gain, hl), w0, have, px, outlier_k, residual_floor)
    return gain, hl, w, _part_residuals(alb, obs, sat, gain, hl)


def _weighted_median(values: np.ndarray, counts: np.ndarray) -> float:
    """The median of ``values`` with ``counts[i]`` copies of ``values[i]``."""
    order = np.argsort(values, kind="stable")
    return float(counted_median(np.asarray(values, np.float64)[order], np.asarray(counts)[order]))


def _median_gain_weights(alb: np.ndarray, obs: np.ndarray, sat: np.ndarray, have: np.ndarray, px: np.ndarray,
                         outlier_k: float, residual_floor: float) -> np.ndarray | None:
    """Robust weights of the parts under the per-channel median gain (observed over albedo, no highlight, each
    part counted by its pixels), or None with fewer than three parts to take a median of."""
    ok = have & np.all(~sat & (alb > 0.02), axis=1)
    if ok.sum() < 3:
        return None
    ratio = obs[ok] / alb[ok]
    gain = np.array([_weighted_median(ratio[:, c], px[ok]) for c in range(3)])
    return _tukey_weights(_part_residuals(alb, obs, sat, gain, 0.0), have.astype(np.float64), have, px,
                          outlier_k, residual_floor)


def shading_delta_e(
    fit: ShadingFit,
    observed: np.ndarray,
    saturated: np.ndarray,
    references: np.ndarray,
    lightness_weight: float = 1.0,
) -> np.ndarray:
    """ΔE between a part's apparent albedo and each reference albedo, with censored channels.

    A saturated channel only bounds the apparent albedo from below (by :attr:`ShadingFit.white_albedo`): it
    takes the reference's value when that lies at or above the bound, else the bound.

    Parameters
    ----------
    fit : ShadingFit
    observed : (3,) float
        The part's observed median in the fit's space.
    saturated : (3,) bool
    references : (m, 3) float
        Reference albedos in the fit's space.
    lightness_weight : float
        Weight of the L difference (1 = CIE76).

    Returns
    -------
    (m,) float32
    """
    ref = np.atleast_2d(np.asarray(references, np.float64))
    if ref.shape[1] != 3:
        raise FrameError(f"references must be (m, 3), got {ref.shape}")
    est = np.broadcast_to(fit.apparent_albedo(observed), ref.shape).copy()
    sat = np.asarray(saturated, bool)
    white = fit.white_albedo
    for c in np.flatnonzero(sat):
        est[:, c] = np.maximum(ref[:, c], white[c])
    return delta_e(_space_to_lab(est, fit.space), _space_to_lab(ref, fit.space), lightness_weight)
