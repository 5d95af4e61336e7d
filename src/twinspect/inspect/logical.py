"""Logical defects (paper §3.2) seen in the depth: a part missing (existence) or moved (position).

Rules of :func:`~twinspect.inspect.verdicts.judge_parts`, run on its :class:`~twinspect.inspect.judging.JudgeState`;
the colour rules (type by colour, colour) are in :mod:`~twinspect.inspect.colors`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

from twinspect.inspect.judging import JudgeState, dilate, ramp
from twinspect.render.base import Render

if TYPE_CHECKING:
    from twinspect.pose.local import LocalFit

# of the pixels where a part moved far (beyond the position rule's search) is seen now, outside its place or all
# over, this share at least must show it standing out of the twin (nearer)
_MOVED_MIN_NEARER = 0.3

__all__ = ["judge_local_fits", "judge_missing_or_moved"]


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
        if f.conforms:
            st.conforming[p] = f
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
        # its own place, nearer). Nearer than the occlusion threshold is standing out too: a bearing slid 13 mm
        # along its shaft, seen in front of the plate far below, is the twin's occluder there
        cmp = st.cmp
        ignored = cmp.ignored if cmp.ignored is not None else np.zeros(st.shape, bool)
        usable = seen & cmp.depth.valid & ~ignored
        out = cmp.nearer | (cmp.occluded & ~ignored)
        stands = max(_share(usable & ~st.expected[p], out), _share(usable, out))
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


def _allowed_offset(st: JudgeState, p: int, win: tuple[slice, slice], far: np.ndarray, evidence: dict[str, Any]
                    ) -> bool:
    """Whether part ``p``'s farther pixels ``far`` (window ``win``) are the strip its refit vacates while it stays
    within its bare tolerance (the local best-fit's offset, where the twin was moved to it, plus the refit's).
    Then they are its allowed offset, explained, not a displacement: a local best-fit that stopped a few degrees
    short of where the part sits (a hole puncher 3.8 mm / 3.0 deg off its CAD place on a real frame whose depth
    reads 10 mm far, 3.6 mm / 0.5 deg more by the refit) leaves such a strip along one side, and no other rule
    may take it for missing material. Farther pixels elsewhere on the part (a groove in it) are left alone."""
    tol = st.model.parts[p].tolerance
    fit = _refit(st, p, evidence) if tol is not None else None
    if tol is None or fit is None or fit.camera_delta is None:
        return False
    local = st.conforming.get(p)  # where the twin compared already shows it
    offset = fit.offset_mm + (local.offset_mm if local is not None else 0.0)
    turn = fit.rotation_deg + (local.rotation_deg if local is not None else 0.0)
    if offset > tol.position_mm or turn > tol.rotation_deg:  # the bare tolerance: the guard band beyond it is
        return False                                           # the position rule's to judge, as before
    vacated = dilate(st.expected[p][win] & ~_moved_mask(st, p, fit)[win], st.cmp.silhouette_band_px + 1)
    share = np.count_nonzero(far & vacated) / max(int(np.count_nonzero(far)), 1)
    evidence["offset_explains_farther"] = round(share, 3)
    if share < 0.5:
        return False
    st.explained[win] |= far & vacated
    st.evidence[p].update(offset_explains_farther=round(share, 3))
    return True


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

    from twinspect.core.geometry import moved_pixels

    out = np.zeros(st.shape, bool)
    if fit.camera_delta is None:
        return out
    ys, xs = np.nonzero(st.expected[p])
    uv, _ = moved_pixels(st.render.depth_mm, st.frame.intrinsics, ys, xs, fit.camera_delta)
    out[uv[:, 1], uv[:, 0]] = True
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
        if (moved or wide) and (_in_place(st, p, common, exp, n_far) or _allowed_offset(st, p, win, far, common)):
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
