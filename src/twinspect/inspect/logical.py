"""Logical defects (paper §3.2): a part missing (existence), moved (position), swapped (type), of a wrong colour.

Rules of :func:`~twinspect.inspect.verdicts.judge_parts`, run on its :class:`~twinspect.inspect.judging.JudgeState`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

from twinspect.compare.deviation import linear_to_srgb
from twinspect.compare.light import LightFit
from twinspect.compare.shading import (
    PartColors,
    ShadingFit,
    cofacing_mask,
    fit_shading,
    measure_part_colors,
    shading_delta_e,
    surface_normals,
)
from twinspect.core.errors import ModelError
from twinspect.core.stats import median
from twinspect.inspect.judging import JudgeState, dilate, ramp
from twinspect.inspect.shadows import frame_light, lit_pixels, shadow_delta_e
from twinspect.render.base import Render

if TYPE_CHECKING:
    from twinspect.pose.local import LocalFit

# of the pixels where a part moved far (beyond the position rule's search) is seen now and was not before, this
# share at least must show it standing out of the twin (nearer)
_MOVED_MIN_NEARER = 0.3

__all__ = ["judge_local_fits", "judge_missing_or_moved", "judge_colors"]


def _centroid_distance_px(a: np.ndarray, b: np.ndarray) -> float:
    ya, xa = np.nonzero(a)
    yb, xb = np.nonzero(b)
    if ya.size == 0 or yb.size == 0:
        return 0.0
    return float(np.hypot(xa.mean() - xb.mean(), ya.mean() - yb.mean()))


def _close(mask: np.ndarray, radius_px: float) -> np.ndarray:
    import cv2

    r = max(round(radius_px), 1)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    return cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, k).astype(bool)


def _owners(st: JudgeState, cands: list[int]) -> np.ndarray | None:
    """(H, W) int: the candidate whose expected region is nearest to each pixel (None with one candidate)."""
    if len(cands) < 2:
        return None
    from scipy import ndimage

    lab = np.full(st.shape, -1, np.int16)
    for q in cands:
        lab[st.expected[q]] = q
    _, (iy, ix) = ndimage.distance_transform_edt(lab < 0, return_indices=True)
    return lab[iy, ix]


def judge_local_fits(st: JudgeState, fits: Sequence[LocalFit], observed: Render | None) -> None:
    """``position`` for the parts whose local best-fit puts them beyond their tolerance by more than the frame
    resolves (:attr:`~twinspect.pose.local.LocalFit.within`: the measured offset, the mask where it should be and
    where it is); the offset of every fitted part goes into its evidence."""
    for f in fits:
        p = f.part
        name = st.model.parts[p].name
        st.evidence[p].update(local_fit_ok=f.ok, local_offset_mm=round(f.offset_mm, 3),
                              local_rotation_deg=round(f.rotation_deg, 3), tolerance_mm=f.tolerance_mm,
                              tolerance_deg=f.tolerance_deg, local_uncertainty_mm=round(f.uncertainty_mm, 3),
                              local_uncertainty_deg=round(f.uncertainty_deg, 3), local_fit=f.describe(name))
        if p in st.verdict or f.within:
            continue
        if not f.ok:
            _beyond_search(st, f, name)
            continue
        if observed is None:
            continue
        mask = st.expected[p] | (observed.part_id == p)
        excess = max(f.offset_mm / f.tolerance_mm, f.rotation_deg / f.tolerance_deg)
        st.decide(p, "position", ramp(excess, 1.0, 2.0), mask, offset_mm=f.offset_mm, rotation_deg=f.rotation_deg,
                  reason=f.describe(name))
        st.explained |= mask


def _beyond_search(st: JudgeState, f: LocalFit, name: str) -> None:
    """A part whose local best-fit failed (its search, a few times its tolerance, is narrow beside a real
    displacement): the refit, searching as far as the position rule does (further where no part of its type is
    near), measures it; beyond its tolerance by more than the frame resolves, with its surface matched and inside
    the refit's bounds, it is ``position`` (a refit that left its bounds turning is not trusted: a blob on a bolt
    pulls it round as far)."""
    p = f.part
    if st.refit is None or st.limits[p] is None:
        return
    g = st.refit(p)
    if g is None or not g.ok or g.camera_delta is None:
        return
    beyond_turn = g.rotation_deg > f.tolerance_deg + g.uncertainty_deg
    if g.offset_mm <= f.tolerance_mm + g.uncertainty_mm and not beyond_turn:
        return
    st.evidence[p].update(refit_offset_mm=round(g.offset_mm, 3), refit_rotation_deg=round(g.rotation_deg, 3),
                          refit_fitness=round(g.fitness, 3))
    seen = _moved_mask(st, p, g)
    if g.offset_mm > st.cfg.position_search_mm:
        # from the wider search: a part that is missing also matches some surface further off (a bolt's head
        # sunk into the plate), but only a part that is there stands out of the twin where it went: where it
        # left its place (moved across), or all over where it is seen (a bolt lifted out of its hole, seen over
        # its own place, nearer)
        usable = seen & st.cmp.depth.valid & ~st.cmp.occluded
        stands = max(_share(usable & ~st.expected[p], st.cmp.nearer), _share(usable, st.cmp.nearer))
        st.evidence[p].update(refit_new_nearer=round(stands, 3))
        if stands < _MOVED_MIN_NEARER:
            return
    mask = st.expected[p] | seen
    excess = max(g.offset_mm / f.tolerance_mm, g.rotation_deg / f.tolerance_deg)
    reason = replace(g, tolerance_mm=f.tolerance_mm, tolerance_deg=f.tolerance_deg).describe(name)
    st.decide(p, "position", ramp(excess, 1.0, 2.0), mask, offset_mm=g.offset_mm, rotation_deg=g.rotation_deg,
              reason=reason)
    st.explained |= mask


# a motion whose vacated strip (farther pixels over the part's least width) is narrower than this (px) is not
# proven: half a pixel, as the refit's own veto asks for less than half the offset the frame resolves
_MIN_STRIP_PX = 0.5


def _share(where: np.ndarray, what: np.ndarray) -> float:
    """The share of the pixels ``where`` that are ``what`` (0 where there are none)."""
    return float(np.count_nonzero(where & what)) / max(int(np.count_nonzero(where)), 1)


def _in_place(st: JudgeState, p: int, evidence: dict[str, Any], exp: np.ndarray, n_far: int) -> bool:
    """Whether a local best-fit of part ``p`` (when the pipeline offers one) finds it where the twin has it: its
    surface matched, moved by less than half the offset the frame resolves and turned by less than what moves its
    rim by that much. Then the farther and nearer pixels around it are someone else's (a neighbour's displaced
    copy, its extra material), not a displacement; the fit's figures go into the evidence either way.

    The refit underestimates a lateral shift that only the part's silhouette holds (a flat top whose walls along
    the shift are hidden: 6 mm reads about 3 on the test motor), hence the margin of half the resolved offset.
    It overestimates one where the assembly's pose is off by a millimetre or so (it takes up the pose's error),
    so the farther pixels are asked too: a part moved by more than the edge band the comparison does not judge
    vacates a strip of its place (``exp``) along its least width. Farther pixels that do not fill half a pixel
    of such a strip (:data:`_MIN_STRIP_PX`) are not a motion (a pose error's sliver along the outline, noise),
    whatever the refit reads: 0.1 px on a shaft line's housing with the assembly 1.3 mm off, 0.9 px on a coil
    turned 14 deg in place on a simulated Kinect."""
    fit, lim = _refit(st, p, evidence), st.limits[p]
    if fit is None or lim is None:
        return False
    least_turn = _least_turn_deg(st, p)
    if fit.offset_mm < 0.5 * lim.offset_mm and fit.rotation_deg < least_turn:
        return True
    strip_px = n_far / max(_least_width_px(exp), 1.0)
    evidence.update(vacated_strip_px=round(strip_px, 2))
    return strip_px < _MIN_STRIP_PX


def _least_width_px(mask: np.ndarray) -> float:
    """The least width (px) of ``mask``'s convex hull over all directions (rotating calipers)."""
    import cv2

    ys, xs = np.nonzero(mask)
    if len(xs) < 3:
        return float(len(xs))
    hull = cv2.convexHull(np.stack([xs, ys], 1).astype(np.int32)).reshape(-1, 2).astype(np.float64)
    if len(hull) < 3:
        return 1.0
    best = np.inf
    for i in range(len(hull)):
        a, b = hull[i], hull[(i + 1) % len(hull)]
        e = b - a
        n = np.hypot(*e)
        if n == 0:
            continue
        d = np.abs((hull[:, 0] - a[0]) * e[1] - (hull[:, 1] - a[1]) * e[0]) / n
        best = min(best, float(d.max()))
    return best + 1.0 if np.isfinite(best) else 1.0


def _refit(st: JudgeState, p: int, evidence: dict[str, Any]) -> LocalFit | None:
    """The local best-fit of part ``p`` when the pipeline offers one and it found the part's surface (None
    otherwise); its figures go into ``evidence`` and the part's evidence (kept whichever rule decides it)."""
    if st.refit is None or st.limits[p] is None:
        return None
    fit = st.refit(p)
    if fit is None or not fit.ok:
        return None
    figures = {"refit_offset_mm": round(fit.offset_mm, 3), "refit_rotation_deg": round(fit.rotation_deg, 3),
               "refit_fitness": round(fit.fitness, 3)}
    evidence.update(figures)
    st.evidence[p].update(figures)
    return fit


def _moved_mask(st: JudgeState, p: int, fit: LocalFit) -> np.ndarray:
    """(H, W) bool: where part ``p`` is seen after the motion its local best-fit measured: its twin pixels,
    back-projected with the twin's depth, moved (``fit.camera_delta``) and projected again, small gaps closed."""
    import cv2

    from twinspect.core.geometry import backproject_pixels

    out = np.zeros(st.shape, bool)
    if fit.camera_delta is None:
        return out
    ys, xs = np.nonzero(st.expected[p])
    k = st.frame.intrinsics
    moved = backproject_pixels(st.render.depth_mm, k, ys, xs) @ fit.camera_delta[:3, :3].T + fit.camera_delta[:3, 3]
    uv = np.rint(k.project(moved[moved[:, 2] > 0])).astype(np.int64)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < st.shape[1]) & (uv[:, 1] >= 0) & (uv[:, 1] < st.shape[0])
    out[uv[inside, 1], uv[inside, 0]] = True
    return cv2.morphologyEx(out.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)).astype(bool)


def _least_turn_deg(st: JudgeState, p: int) -> float:
    """The turn of part ``p`` in place that moves its rim by half the offset the frame resolves."""
    lim = st.limits[p]
    assert lim is not None  # the callers check
    radius_mm = 0.5 * float(np.sqrt(np.count_nonzero(st.expected[p]))) / max(st.px_per_mm[p], 1e-9)
    return float(np.degrees(0.5 * lim.offset_mm / max(radius_mm, 1e-9)))


def _turned(st: JudgeState, p: int, win: tuple[slice, slice], far: np.ndarray, evidence: dict[str, Any]
            ) -> tuple[LocalFit, np.ndarray] | None:
    """A part turned in place and where it is now: some farther surface on it (twice the position rule's least
    area) but no displaced copy beside it, the turn's rim moving inside the silhouette band that hides it. The
    local best-fit (refit) must measure a turn beyond :func:`_turn_limit_deg` (the mirror of :func:`_in_place`)
    that explains the farther surface: most of it where the turn vacates the part's place (within the band), not
    inside it (a crack's groove). Only a part of several has a place of its own: a model of one part is where its
    pose puts it. ``far``: the part's farther pixels in the window ``win``."""
    n_far = int(np.count_nonzero(far))
    if st.n < 2 or n_far < 2 * max(st.area_px(st.cfg.position_min_area_mm2, p), 1.0):
        return None
    fit = _refit(st, p, evidence)
    if fit is None or fit.rotation_deg < _turn_limit_deg(st, p):
        return None
    moved = _moved_mask(st, p, fit)
    vacated = dilate(st.expected[p][win] & ~moved[win], st.cmp.silhouette_band_px + 1)
    explained = np.count_nonzero(far & vacated) / n_far
    evidence["turn_explains_farther"] = round(explained, 3)
    if explained < 0.5:
        return None
    return fit, moved


def _turn_limit_deg(st: JudgeState, p: int) -> float:
    """The least turn in place that is a position defect: what the frame resolves, or the part's declared
    rotation tolerance when that is larger."""
    tol = st.model.parts[p].tolerance
    return max(_least_turn_deg(st, p), 0.0 if tol is None else tol.rotation_deg)


def _standing_still(st: JudgeState, movers: list[int]) -> np.ndarray:
    """(H, W) bool: the expected pixels of the parts that stand out of their surroundings (positive relief) and
    show no sign of having moved: nearer pixels on them are their own (extra material), not a neighbour's copy."""
    out = np.zeros(st.shape, bool)
    for q in range(st.n):
        if q in movers or not st.expected[q].any():
            continue
        r = st.relief_mm(q)
        if np.isfinite(r) and r > st.cmp.depth_threshold_mm:
            out |= st.expected[q]
    return out


def _least_vacated_fraction(st: JudgeState, p: int, exp: np.ndarray) -> float:
    """The share of part ``p``'s pixels that the smallest displacement the frame resolves would vacate (its
    lateral resolution over the part's size): less farther surface than that is no displacement it can see."""
    lim = st.limits[p]
    if lim is None:
        return 0.0
    size_mm = float(np.sqrt(np.count_nonzero(exp))) / max(st.px_per_mm[p], 1e-9)
    return float(min(1.0, lim.offset_mm / max(size_mm, 1e-9)))


def _displacement_evidence(st: JudgeState, cands: list[int]) -> dict[int, tuple[Any, ...]]:
    """Per candidate part: its window, expected, farther and owned nearer pixels (inside and in the ring around
    it), their counts, the farther share of its judgeable pixels and its relief."""
    cfg, cmp = st.cfg, st.cmp
    relief = {p: st.relief_mm(p) for p in cands}
    # only a part standing out of its surroundings shows a nearer copy when moved (not, e.g., a base plate
    # under the other parts: the nearer pixels on it are theirs)
    movers = [p for p in cands if np.isfinite(relief[p]) and relief[p] > cmp.depth_threshold_mm]
    owner = _owners(st, movers)
    standing = _standing_still(st, movers) if cmp.nearer_unbanded is not None else None
    info: dict[int, tuple[Any, ...]] = {}
    for p in cands:
        reach = cfg.position_search_mm * st.px_per_mm[p]
        win = st.window(p, reach + 2)
        exp = st.expected[p][win]
        far = exp & cmp.farther_raw[win]
        own = np.zeros(exp.shape, bool)
        ring_near = own
        if p in movers:
            lift = cfg.position_min_height_fraction * relief[p]
            near = cmp.nearer_raw[win] & dilate(exp, reach) & ~st.explained[win]
            outside = near
            if cmp.nearer_unbanded is not None and standing is not None:
                # inside the edge band too, but not over another standing part (its own extra material)
                outside = near | (cmp.nearer_unbanded[win] & dilate(exp, reach) & ~st.explained[win]
                                  & ~standing[win])
            with np.errstate(invalid="ignore"):
                ring_near = outside & ~exp & (st.signed[win] < -lift)
            own = (near & exp) | ring_near
            if owner is not None:
                mine = owner[win] == p
                own &= mine
                ring_near &= mine
        n_far, n_near = int(far.sum()), int(own.sum())
        n_valid = int((exp & cmp.depth_judgeable[win]).sum())
        info[p] = (win, exp, far, own, ring_near, n_far, n_near, n_far / max(n_valid, 1), relief[p])
    return info


def judge_missing_or_moved(st: JudgeState) -> None:
    """``existence`` / ``position``: parts whose expected pixels see a surface farther than the twin.

    A displaced (shifted or rotated) part leaves farther pixels where it should be and shows nearer pixels,
    standing out by about its relief, just outside (or inside, over its own hole or side faces) its expected
    region; a missing part only leaves farther pixels, on most of its region. Nearer pixels are owned by the
    nearest candidate that stands out of its surroundings (positive relief). Farther pixels without nearer
    ones on a small fraction of the part are left to the crack rule (unless the band is wider than a crack:
    a displaced part whose copy is not in view).
    """
    cfg, cmp = st.cfg, st.cmp
    cands = []
    for p in range(st.n):
        if p in st.verdict or st.evidence[p]["valid_px"] == 0:
            continue
        y0, y1, x0, x1 = st.bbox[p]
        n_far = int((st.expected[p][y0:y1, x0:x1] & cmp.farther_raw[y0:y1, x0:x1]).sum())
        if n_far >= max(st.area_px(cfg.position_min_area_mm2, p), 1.0):
            cands.append(p)
    if not cands:
        return
    info = _displacement_evidence(st, cands)
    for p in sorted(info, key=lambda q: -info[q][7]):
        win, exp, far, own, ring_near, n_far, n_near, far_frac, relief_p = info[p]
        far_dev = float(np.nanmean(st.signed[win][far]))
        common = {"far_fraction": far_frac, "farther_mean_mm": far_dev, "relief_mm": relief_p,
                  "farther_raw_px": n_far, "nearer_owned_px": n_near}
        full = np.zeros(st.shape, bool)
        min_near = max(st.area_px(cfg.position_min_area_mm2, p), cfg.position_min_near_ratio * n_far)
        moved = min_near <= n_near <= cfg.position_max_near_ratio * n_far
        wide = not moved and far_frac < cfg.existence_min_far_fraction and st.width_mm(far, p) > \
            cfg.crack_max_width_mm and far_frac >= _least_vacated_fraction(st, p, exp)
        if (moved or wide) and _in_place(st, p, common, exp, n_far):
            continue
        if moved:
            # where it should be and where it is (as the ground truth of a position defect), the blind band
            # between the two (tolerance grows at the silhouette) closed
            region = _close(exp | ring_near, cfg.position_close_mm * st.px_per_mm[p]) & (exp | dilate(ring_near, 2))
            full[win] = region | exp
            observed = (exp & ~far) | ring_near
            offset_mm = _centroid_distance_px(exp, observed) / max(st.px_per_mm[p], 1e-9)
            sim = min(n_near, n_far) / max(n_near, n_far)
            st.decide(p, "position", 0.5 + 0.5 * sim, full, offset_mm=offset_mm, **common,
                      reason=f"farther on {far_frac:.0%} of its pixels and {n_near} px of it nearer next to that")
        elif far_frac >= cfg.existence_min_far_fraction:
            full[win] = exp
            score = ramp(far_frac, cfg.existence_min_far_fraction, 1.0)
            if np.isfinite(relief_p) and relief_p > 0 and far_dev < cfg.existence_min_relief_fraction * relief_p:
                st.decide(p, "position", score, full, offset_mm=far_dev, **common,
                          reason=f"farther by {far_dev:.1f} mm only (relief {relief_p:.1f} mm): sits lower")
            else:
                st.decide(p, "existence", score, full, **common,
                          reason=f"surface behind the part seen on {far_frac:.0%} of its pixels")
        elif wide:
            full[win] = exp
            st.decide(p, "position", 0.5, full, **common, width_mm=st.width_mm(far, p),
                      reason=f"farther on {far_frac:.0%} in a wide band; the displaced part is not seen")
        elif (turn := _turned(st, p, win, far, common)) is not None:
            fit, moved_to = turn
            full[win] = exp | moved_to[win]
            least = _turn_limit_deg(st, p)
            st.decide(p, "position", ramp(fit.rotation_deg / max(least, 1e-9), 1.0, 2.0), full, offset_mm=fit.offset_mm,
                      rotation_deg=fit.rotation_deg, **common,
                      reason=f"turned by {fit.rotation_deg:.1f} deg in place (its local best-fit; the least "
                             f"turn judged {least:.1f} deg), farther on {far_frac:.0%} of its pixels")
        if p in st.verdict:
            st.explained[win] |= far | own


def _colour_tolerance(base: float, factor: float, own: list[float]) -> float:
    """The ΔE up to which a part's colour is its own: the config's, or ``factor`` times the median ΔE of the
    measured parts from their own colours where the frame's colours agree with the twin less well (real light,
    scanned textures: with three or more parts measured)."""
    if factor <= 0 or len(own) < 3:
        return base
    return max(base, factor * float(median(own)))


def _measure(st: JudgeState, win: tuple[slice, slice], mask: np.ndarray, fallback: PartColors | None = None
             ) -> tuple[PartColors, ShadingFit, dict[int, tuple[float, dict[int, float]]]]:
    """The parts' colours over ``mask`` (window coordinates), the frame's shading fit over them, and per part not
    decided yet its ΔE from its own colour and from each interchangeable part's (similar surface area, other type).
    With ``fallback``, a part with too few pixels in ``mask`` takes its colour from there."""
    cfg, model = st.cfg, st.model
    nominal = np.array([p.color_rgb for p in model.parts], np.uint8)
    meas = measure_part_colors(st.frame.rgb[win], st.render.rgb[win], st.cmp.judged_part_id[win], mask, nominal,
                               cfg.color_space, cfg.min_color_px)
    if fallback is not None:
        gone = ~np.all(np.isfinite(meas.observed), axis=1)
        meas = PartColors(np.where(gone[:, None], fallback.observed, meas.observed),
                          np.where(gone[:, None], fallback.albedo, meas.albedo),
                          np.where(gone[:, None], fallback.saturated, meas.saturated),
                          np.where(gone, fallback.pixels, meas.pixels), meas.space)
    # parts already judged (missing, moved, deformed) do not show their albedo: not fitted, not judged
    fit_obs = meas.observed.copy()
    for p in st.verdict:
        fit_obs[p] = np.nan
    if fallback is not None:
        fit_obs[gone] = np.nan  # the shaded ones do not bend the fit of the lit surfaces
    if cfg.gain_reference_part is not None:
        ref = fit_obs[cfg.gain_reference_part].copy()
        fit_obs[:] = np.nan
        fit_obs[cfg.gain_reference_part] = ref
    fit = fit_shading(meas.albedo, fit_obs, meas.saturated, space=cfg.color_space,
                      max_highlight=cfg.color_max_highlight)
    areas = np.bincount(model.face_part, weights=model.face_areas_mm2, minlength=st.n)
    measured: dict[int, tuple[float, dict[int, float]]] = {}
    for p in range(st.n):
        if p in st.verdict:
            continue
        if not np.all(np.isfinite(meas.observed[p])):
            st.evidence[p].update(color_px=int(meas.pixels[p]),
                                  color_reason=f"colour not judged: {int(meas.pixels[p])} co-facing pixels")
            continue
        part = model.parts[p]
        cands = [q for q in range(st.n) if q != p and model.parts[q].type != part.type
                 and abs(areas[q] - areas[p]) <= cfg.type_area_tolerance * max(areas[p], 1e-9)]
        des = shading_delta_e(fit, meas.observed[p], meas.saturated[p], meas.albedo[[p, *cands]],
                              cfg.color_lightness_weight)
        measured[p] = (float(des[0]), {q: float(d) for q, d in zip(cands, des[1:], strict=True)})
    return meas, fit, measured


def _other_shape_colour(st: JudgeState, fit: ShadingFit, meas: PartColors, p: int, de_own: float, tol: float
                        ) -> tuple[str, float] | None:
    """The type (of another shape: not interchangeable) whose colour part ``p`` shows, as a ``type`` by colour
    would need it (within ``tol`` and at most ``type_match_ratio`` of its ΔE from its own), and that ΔE."""
    own = st.model.parts[p].type
    reps: dict[str, int] = {}
    for q, part in enumerate(st.model.parts):
        if part.type != own:
            reps.setdefault(part.type, q)
    if not reps:
        return None
    des = shading_delta_e(fit, meas.observed[p], meas.saturated[p], meas.albedo[list(reps.values())],
                          st.cfg.color_lightness_weight)
    k = int(np.argmin(des))
    if des[k] <= tol and des[k] <= st.cfg.type_match_ratio * de_own:
        return list(reps)[k], float(des[k])
    return None


def judge_colors(st: JudgeState) -> None:
    """``type`` / ``color``: the part's apparent albedo under the frame's fitted shading is not its own.

    Colours are measured on co-facing, depth-agreeing pixels (:mod:`~twinspect.compare.shading`); the shading
    (gain + highlight) is fitted over all parts not decided yet, robustly, so a wrong colour does not bend it.
    A part far from its own colour that matches an interchangeable part's (similar surface area, other type)
    is ``type``; otherwise ``color``.
    """
    cfg, cmp, render, frame, model = st.cfg, st.cmp, st.render, st.frame, st.model
    if cfg.gain_reference_part is not None and not 0 <= cfg.gain_reference_part < st.n:
        raise ModelError(f"gain_reference_part {cfg.gain_reference_part} is not a part of '{model.name}'")
    base = cmp.agreeing & (cmp.judged_part_id >= 0) & ~cmp.nearer & ~cmp.farther
    if not base.any():
        return
    ys, xs = np.nonzero(render.mask)
    win = (slice(int(ys.min()), int(ys.max()) + 1), slice(int(xs.min()), int(xs.max()) + 1))
    normals = surface_normals(render.depth_mm[win], frame.intrinsics, offset=(int(ys.min()), int(xs.min())))
    cofacing, _ = cofacing_mask(normals, base[win], cfg.color_normal_tolerance_deg)
    meas, fit, measured = _measure(st, win, cofacing)
    tol = _colour_tolerance(cfg.color_tolerance_delta_e, cfg.color_spread_factor, [m[0] for m in measured.values()])
    light: LightFit | None = None  # the frame's light, fitted once when a part's colour fails
    light_tried = False
    if st.occluder is not None and any(m[0] > max(tol, st.colour_tolerances.get(p, 0.0)) for p, m in measured.items()):
        light_tried = True
        light = frame_light(st, win, normals, base[win], st.occluder)
        if light is not None:
            # shadows bend the one shading gain (half the parts lit, half not): measured again on the lit pixels
            # only, the parts with too few of them keeping their colour over all (the shadow test judges them)
            lit = cofacing & lit_pixels(st, win, light)
            meas2, fit2, measured2 = _measure(st, win, lit, fallback=meas)
            if fit2.residual < fit.residual:
                for p in measured2:
                    st.evidence[p].update(color_on_lit_pixels=bool(meas2.pixels[p] != meas.pixels[p]),
                                          frame_light=light.to_dict())
                meas, fit, measured = meas2, fit2, measured2
                tol = _colour_tolerance(cfg.color_tolerance_delta_e, cfg.color_spread_factor,
                                        [m[0] for m in measured.values()])
    best_of: dict[int, int] = {}
    base_tol = tol
    for p, (de_own, de_other) in measured.items():
        part = model.parts[p]
        tol = max(base_tol, st.colour_tolerances.get(p, 0.0))
        best = min(de_other, key=lambda q: de_other[q]) if de_other else None
        app = np.clip(fit.apparent_albedo(meas.observed[p]), 0.0, 1.0)
        app = app if fit.space == "srgb" else linear_to_srgb(app)
        info = {"observed_color_rgb": [int(round(255 * float(v))) for v in app],
                "expected_color_rgb": [int(c) for c in part.color_rgb], "delta_e_own": de_own,
                "color_px": int(meas.pixels[p]), "saturated_channels": int(meas.saturated[p].sum()),
                "shading_gain": [float(g) for g in fit.gain], "highlight": fit.highlight,
                "color_fit_weight": float(fit.weights[p]), "color_tolerance_delta_e": tol}
        if best is not None:
            info.update(best_match_part=model.parts[best].name, delta_e_best_match=de_other[best])
        st.evidence[p].update(info)
        if de_own <= tol:
            continue
        if st.occluder is not None:
            if light is None and not light_tried:
                light_tried = True
                light = frame_light(st, win, normals, base[win], st.occluder)
            if light is not None:
                measured_px = np.zeros(st.shape, bool)
                measured_px[win] = cofacing & (cmp.judged_part_id[win] == p)
                de_shadow, figures = shadow_delta_e(st, fit, light, measured_px, meas.albedo[p],
                                                    meas.saturated[p], meas.observed[p])
                st.evidence[p].update(shadow=figures)
                # shadow must explain the colour within the configured tolerance (not one widened by a frame whose
                # colours all disagree: a bad shading fit), and better than another part's colour does (a swap)
                explains = de_shadow <= min(tol, cfg.color_tolerance_delta_e)
                if explains and (best is None or de_shadow < de_other[best]):
                    st.evidence[p].update(color_reason=f"colour ΔE {de_own:.1f} from its own, but it is in shadow "
                                                       f"(ΔE {de_shadow:.1f} at the frame's shadow level)")
                    continue
        if best is not None and de_other[best] <= tol and de_other[best] <= cfg.type_match_ratio * de_own:
            best_of[p] = best
            st.decide(p, "type", ramp(de_own - de_other[best], 0.0, 2 * tol), st.expected[p],
                      reason=f"colour matches {model.parts[best].name} (ΔE {de_other[best]:.1f}) not its own "
                             f"(ΔE {de_own:.1f})")
        else:
            match = _other_shape_colour(st, fit, meas, p, de_own, tol)
            said = (f"matches {match[0]}'s (ΔE {match[1]:.1f}), a part of another shape" if match is not None
                    else "matches no other part")
            if match is not None:  # the swap check tries that shape in its place (a trade)
                st.evidence[p].update(color_matches_type=match[0], delta_e_color_match=match[1])
            st.decide(p, "color", ramp(de_own, tol, 3 * tol), st.expected[p],
                      reason=f"colour ΔE {de_own:.1f} from its own (tolerance {tol:.1f}), {said}")
    for p, q in best_of.items():
        if best_of.get(q) == p:  # each shows the other's colour: a swap
            verdict, score, mask, extra = st.verdict[p]
            st.verdict[p] = (verdict, score, mask, {**extra, "swapped_with": model.parts[q].name})
