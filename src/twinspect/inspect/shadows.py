"""Whether a part whose colour fails the colour rule is only in shadow (internal to the colour rule).

:func:`frame_light` fits the frame's dominant light once per judged frame, and only when some part fails the
colour rule (:mod:`~twinspect.compare.light`); :func:`shadow_delta_e` then gives the part's colour distance
from its own once on its lit pixels and once with all of it darkened to the frame's shadow level. The smaller
decides; it is in the part's evidence either way.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from twinspect.compare.light import LUMA, LightFit, fit_light, shading_ratio
from twinspect.compare.shading import SATURATED_U8, ShadingFit, shading_delta_e, to_space
from twinspect.core.geometry import backproject_pixels
from twinspect.core.stats import median, median_columns
from twinspect.inspect.judging import JudgeState

__all__ = ["Occluder", "facing_delta_e", "frame_light", "in_shadow", "lit_pixels", "lit_side", "shadow_delta_e",
           "shadow_fit"]

# ``occluded(points_cam, direction_cam) -> (n,) bool``: the twin at the frame's pose blocks the way to the light
Occluder = Callable[[np.ndarray, np.ndarray], np.ndarray]
# pixels the light is fitted on (a regular subsample of the depth-agreeing twin pixels)
_MAX_FIT_PX = 6000
# a shadow darkens by at least this much against the lit co-facing surfaces (as LightFit.shows_shadows asks)
_MAX_SHADOW_SCALE = 0.75
# a part measured on enough pixels (min_color_px) but split between light and shadow: each side's median needs
# at least this many pixels
_MIN_SPLIT_PX = 10
# the lit side of a part straddling a shadow's edge holds at least this share of its pixels (a highlight does not)
_MIN_LIT_SHARE = 0.25


def frame_light(st: JudgeState, win: tuple[slice, slice], normals: np.ndarray, agreeing: np.ndarray,
                occluded: Occluder) -> LightFit | None:
    """The frame's dominant light from the depth-agreeing twin pixels of the window ``win``.

    Parameters
    ----------
    normals : (h, w, 3) float
        The twin's normals over ``win``.
    agreeing : (h, w) bool
        Depth-agreeing twin pixels over ``win``.

    Returns
    -------
    LightFit or None
        None where the frame shows no shadows (:meth:`LightFit.shows_shadows`) or too few pixels to fit.
    """
    space = st.cfg.color_space
    ok = agreeing & np.all(np.isfinite(normals), axis=-1)
    ys, xs = np.nonzero(ok)
    if len(ys) > _MAX_FIT_PX:
        keep = np.linspace(0, len(ys) - 1, _MAX_FIT_PX).astype(np.intp)
        ys, xs = ys[keep], xs[keep]
    gy, gx = ys + win[0].start, xs + win[1].start
    ratio = shading_ratio(to_space(st.frame.rgb[gy, gx], space), to_space(st.render.rgb[gy, gx], space))
    fin = np.isfinite(ratio)
    if fin.sum() < 30:
        return None
    pts = backproject_pixels(st.render.depth_mm, st.frame.intrinsics, gy[fin], gx[fin])
    light = fit_light(ratio[fin], normals[ys[fin], xs[fin]], pts, occluded)
    return light if light is not None and light.shows_shadows() else None


def lit_pixels(st: JudgeState, win: tuple[slice, slice], light: LightFit) -> np.ndarray:
    """(h, w) bool over the window ``win``: twin pixels brighter than midway (geometric mean) between the frame's
    shadow and lit levels (:class:`~twinspect.compare.light.LightFit`)."""
    space = st.cfg.color_space
    f, a = st.frame.rgb[win], st.render.rgb[win]
    ratio = shading_ratio(to_space(f.reshape(-1, 3), space), to_space(a.reshape(-1, 3), space)).reshape(f.shape[:2])
    with np.errstate(invalid="ignore"):
        return np.isfinite(ratio) & (ratio >= np.sqrt(max(light.shadow_level, 0.0) * max(light.lit_level, 0.0)))


def in_shadow(st: JudgeState, light: LightFit, pixels: np.ndarray, normals: np.ndarray, win: tuple[slice, slice],
              occluded: Occluder, offset_mm: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Which of the twin's ``pixels`` the frame's ``light`` puts in shadow: facing away from it, or cast on by the
    twin (rays from the surface, lifted ``offset_mm`` along its normal, towards the light).

    Parameters
    ----------
    pixels : (H, W) bool
        Twin pixels (inside ``win``).
    normals : (h, w, 3) float
        The twin's normals over ``win``.

    Returns
    -------
    at : (2, n) int
        (ys, xs) of the pixels with a normal.
    shadowed : (n,) bool
    """
    ys, xs = np.nonzero(pixels)
    n = normals[ys - win[0].start, xs - win[1].start].astype(np.float64)
    ok = np.all(np.isfinite(n), axis=1)
    n, ys, xs = n[ok], ys[ok], xs[ok]
    if not len(ys):
        return np.zeros((2, 0), np.intp), np.zeros(0, bool)
    pts = backproject_pixels(st.render.depth_mm, st.frame.intrinsics, ys, xs) + offset_mm * n
    d = np.asarray(light.direction, np.float64)
    return np.stack([ys, xs]), (n @ d <= 0) | occluded(pts, d)


def shadow_fit(fit: ShadingFit, light: LightFit) -> ShadingFit | None:
    """The frame's shading fit darkened to its shadow level (no highlight in shadow); None unless that level is
    at most :data:`_MAX_SHADOW_SCALE` of the lit co-facing one (``fit``'s gain)."""
    scale = light.shadow_level / max(float(fit.gain @ LUMA), 1e-9)
    if not 0.0 < scale <= _MAX_SHADOW_SCALE:
        return None
    return ShadingFit(fit.gain * scale, 0.0, fit.weights, fit.residual, fit.space)


def lit_side(st: JudgeState, fit: ShadingFit, light: LightFit, measured: np.ndarray, shadowed: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray] | None:
    """The median colour (working space) of the lit side of a part straddling a shadow's edge, or None.

    The part's pixels are split at midway (geometric mean) between its bright level (the 90th percentile of its
    shading ratio) and that level darkened by the frame's shadow contrast (lit co-facing level of ``fit`` over
    the light's shadow level). Measured against the twin's albedo, not the frame's levels: a repainted part's
    own brightness is not the twin's. It is a split where each side holds :data:`_MIN_SPLIT_PX` pixels, the lit
    one :data:`_MIN_LIT_SHARE` of them (not a highlight), the sides differ by the frame's shadow contrast
    (within its square root either way), and the light casts shadow on that share of the dark side too (a part
    it lights all over is not across a shadow's edge, however its shading varies).

    Parameters
    ----------
    measured : (H, W) bool
        The part's pixels its colour was measured on.
    shadowed : (H, W) bool
        Where the frame's light casts shadow (:func:`in_shadow`).

    Returns
    -------
    (colour, saturated) : (3,) float, (3,) bool; or None
        The lit side's median and its channels at the white level on half its pixels (a lower bound only).
    """
    contrast = float(fit.gain @ LUMA) / max(light.shadow_level, 1e-9)
    if contrast <= 1.0:
        return None
    ys, xs = np.nonzero(measured)
    raw = st.frame.rgb[ys, xs]
    values = to_space(raw, fit.space)
    ratio = shading_ratio(values, to_space(st.render.rgb[ys, xs], fit.space))
    fin = np.isfinite(ratio)
    if fin.sum() < 2 * _MIN_SPLIT_PX:
        return None
    raw, values, ratio, dark_cast = raw[fin], values[fin], ratio[fin], shadowed[ys[fin], xs[fin]]
    lit = ratio >= float(np.percentile(ratio, 90)) / np.sqrt(contrast)
    n_lit, n_dark = int(lit.sum()), int((~lit).sum())
    if (min(n_lit, n_dark) < _MIN_SPLIT_PX or n_lit < _MIN_LIT_SHARE * len(ratio)
            or np.count_nonzero(dark_cast[~lit]) < _MIN_LIT_SHARE * n_dark):
        return None
    sides = float(median(ratio[lit])) / max(float(median(ratio[~lit])), 1e-9)
    if not np.sqrt(contrast) <= sides <= contrast * np.sqrt(contrast):
        return None
    saturated = 2 * np.count_nonzero(raw[lit] >= SATURATED_U8, axis=0) >= n_lit
    return median_columns(values[lit]), saturated


def shadow_delta_e(st: JudgeState, fit: ShadingFit, light: LightFit, measured: np.ndarray, albedo: np.ndarray,
                   saturated: np.ndarray, observed: np.ndarray) -> tuple[float, dict[str, float | int]]:
    """A part's least ΔE from its own colour where shadow explains its darkness, with the figures.

    Parameters
    ----------
    fit : ShadingFit
        The frame's shading fit (of the lit, co-facing surfaces).
    light : LightFit
    measured : (H, W) bool
        The part's pixels its colour was measured on.
    albedo, saturated, observed : (3,) float, (3,) bool, (3,) float
        The part's albedo and measured colour (:class:`~twinspect.compare.shading.PartColors`).

    Returns
    -------
    delta_e : float
        The smaller of: the ΔE of its pixels brighter than midway (geometric mean) between the shadow level and
        the lit co-facing level (when there are ``min_color_px`` of them), and the ΔE of its measured colour
        with the shading gain scaled to the shadow level (no highlight in shadow; only where that level is at
        most 0.75 of the lit co-facing one). With fewer lit pixels than ``min_color_px`` but at least
        :data:`_MIN_SPLIT_PX` on either side of midway, also the larger of the lit side's ΔE at the lit level and
        the dark side's at the shadow level (a part half in shadow). ``inf`` when none holds.
    figures : dict
    """
    space = fit.space
    lit_level = float(fit.gain @ LUMA)  # the ratio of a lit co-facing surface under the fit
    dark = shadow_fit(fit, light)
    figures: dict[str, float | int] = {"shadow_level": round(light.shadow_level, 4), "lit_level": round(lit_level, 4)}
    best = float("inf")
    if dark is not None:
        de = float(shading_delta_e(dark, observed, saturated, albedo, st.cfg.color_lightness_weight)[0])
        figures["delta_e_in_shadow"] = round(de, 3)
        best = de
    ys, xs = np.nonzero(measured)
    values = to_space(st.frame.rgb[ys, xs], space)
    ratio = shading_ratio(values, to_space(st.render.rgb[ys, xs], space))
    lit = np.isfinite(ratio) & (ratio >= np.sqrt(max(light.shadow_level, 0.0) * lit_level))
    figures["lit_px"] = int(lit.sum())
    no_sat = np.zeros(3, bool)
    if lit.sum() >= st.cfg.min_color_px:
        de = float(shading_delta_e(fit, median_columns(values[lit]), no_sat, albedo, st.cfg.color_lightness_weight)[0])
        figures["delta_e_lit"] = round(de, 3)
        best = min(best, de)
    elif min(int(lit.sum()), int((~lit).sum())) >= _MIN_SPLIT_PX and dark is not None:
        # half in the light, half not (a bearing half under the housing's shadow): each half its own level
        de = max(float(shading_delta_e(fit, median_columns(values[lit]), no_sat, albedo,
                                       st.cfg.color_lightness_weight)[0]),
                 float(shading_delta_e(dark, median_columns(values[~lit]), no_sat, albedo,
                                       st.cfg.color_lightness_weight)[0]))
        figures["delta_e_split"] = round(de, 3)
        best = min(best, de)
    return best, figures


def facing_delta_e(st: JudgeState, fit: ShadingFit, light: LightFit, measured: np.ndarray, normals: np.ndarray,
                   win: tuple[slice, slice], dominant: np.ndarray, albedos: np.ndarray
                   ) -> tuple[np.ndarray, dict[str, float | int]] | None:
    """A part's ΔE from each of ``albedos`` on its pixels that the frame's light reaches, under the shading of
    surfaces that face the light as they do.

    The shading fit holds for the co-facing surfaces (normal ``dominant``); a part turned more squarely towards
    a low light (a bottle lying on a tray, its side towards the light) takes more of it, one turned away less.
    The fitted light predicts by how much: its gain is scaled by ``ambient + diffuse * cos`` at the part's median
    incidence over the same at the co-facing surfaces' (Lambert, :class:`~twinspect.compare.light.LightFit`). Only
    the part's pixels facing the light and not in its cast shadow count, at least ``min_color_px`` of them.

    Parameters
    ----------
    measured : (H, W) bool
        The part's pixels its colour was measured on.
    normals : (h, w, 3) float
        The twin's normals over ``win``.
    dominant : (3,) float
        The co-facing surfaces' normal (:func:`~twinspect.compare.shading.cofacing_mask`).
    albedos : (m, 3) float
        Reference albedos in the fit's space (the part's own first).

    Returns
    -------
    (delta_e, figures) : (m,) float, dict; or None where too few pixels are lit or the light predicts no shading
    """
    assert st.occluder is not None  # the callers check
    d = np.asarray(light.direction, np.float64)
    ref = light.ambient + light.diffuse * max(float(np.asarray(dominant, np.float64) @ d), 0.0)
    at, shadowed = in_shadow(st, light, measured, normals, win, st.occluder)
    if not np.isfinite(ref) or ref <= 0 or np.count_nonzero(~shadowed) < st.cfg.min_color_px:
        return None
    ys, xs = at[0][~shadowed], at[1][~shadowed]
    cos = normals[ys - win[0].start, xs - win[1].start].astype(np.float64) @ d
    own = light.ambient + light.diffuse * float(median(np.clip(cos, 0.0, None)))
    if own <= 0:
        return None
    scale = own / ref
    raw = st.frame.rgb[ys, xs]
    observed = median_columns(to_space(raw, fit.space))
    saturated = 2 * np.count_nonzero(raw >= SATURATED_U8, axis=0) >= len(ys)
    facing = ShadingFit(fit.gain * scale, fit.highlight, fit.weights, fit.residual, fit.space)
    des = shading_delta_e(facing, observed, saturated, albedos, st.cfg.color_lightness_weight)
    return des, {"facing_scale": round(scale, 4), "facing_px": len(ys), "delta_e_facing": round(float(des[0]), 3)}
