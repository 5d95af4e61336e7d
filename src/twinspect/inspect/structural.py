"""Structural defects (paper §3.2): extra material (deformation) and missing material (crack) on a part.

Rules of :func:`~twinspect.inspect.verdicts.judge_parts`, run on its :class:`~twinspect.inspect.judging.JudgeState`
after the logical existence / position rule (whose nearer and farther pixels they do not reuse).
"""

from __future__ import annotations

import warnings

import numpy as np

from twinspect.compare.deviation import depth_beside, deviation_volume_mm3
from twinspect.compare.regions import DefectRegion
from twinspect.core.stats import median
from twinspect.inspect.judging import JudgeState, dilate, ramp

__all__ = ["judge_deformations", "judge_cracks", "grow"]


def grow(seed: np.ndarray, allowed: np.ndarray, steps: int) -> np.ndarray:
    """Geodesic dilation: ``seed`` grown ``steps`` times by one pixel (8-neighbours) into ``allowed``."""
    import cv2

    out: np.ndarray = seed.astype(np.uint8)
    ok = allowed.astype(np.uint8)
    k = np.ones((3, 3), np.uint8)
    for _ in range(max(int(steps), 0)):
        grown: np.ndarray = cv2.dilate(out, k)
        nxt = grown & (ok | out)
        if np.array_equal(nxt, out):
            break
        out = nxt
    return out.astype(bool)


def _growth(st: JudgeState, p: int, grow_mm: float) -> tuple[float, int]:
    """How a defect region on part ``p`` grows into its rim: through pixels deviating by more than ``grow_mm`` or
    half the depth threshold (hysteresis: a coarse sensor's threshold leaves a defect's flanks out), over
    ``defect_grow_mm`` or the frame's lateral resolution, whichever is more pixels."""
    lim = st.limits[p]
    steps = int(np.ceil(st.cfg.defect_grow_mm * st.px_per_mm[p]))
    if lim is not None:
        steps = max(steps, int(np.ceil(lim.lateral_px)))
    return max(grow_mm, 0.5 * float(st.cmp.depth_threshold_mm)), steps


def judge_deformations(st: JudgeState) -> None:
    """``deformation``: nearer regions of enough volume and height owned by a part (most of their judged pixels).

    The volume is measured on the regions of the cleaned nearer mask; the mask reported is grown into their
    rim (nearer by more than ``deformation_grow_mm``: the base, and the silhouette where the tolerance is
    large), the dropouts next to it, and beyond the twin's silhouette where the material is seen against the
    background (:meth:`~twinspect.inspect.judging.JudgeState.beyond_silhouette`).
    """
    cfg, cmp = st.cfg, st.cmp
    found: dict[int, list[tuple[np.ndarray, float, float]]] = {}
    regions = [r for r in cmp.regions_of("nearer") if r.main_part >= 0]
    for r, p in zip(regions, _owners_across_band(st, regions), strict=True):
        p = _fused_to(st, r, p)
        if p in st.verdict:
            continue
        if np.count_nonzero(r.mask & st.explained) > 0.5 * r.area_px:
            continue  # a displaced neighbour's pixels
        vol_cm3 = deviation_volume_mm3(r.mask, cmp.depth.abs_mm, st.render.depth_mm, st.frame.intrinsics) / 1000
        lim = st.limits[p]
        min_vol = max(cfg.deformation_min_volume_cm3, lim.blob_volume_cm3 if lim is not None else 0.0)
        if vol_cm3 >= min_vol and r.mean_deviation >= cfg.deformation_min_height_mm:
            found.setdefault(p, []).append((r.mask, vol_cm3, r.max_deviation))
        elif vol_cm3 >= cfg.deformation_min_volume_cm3 and r.mean_deviation >= cfg.deformation_min_height_mm:
            st.evidence[p]["unresolved"] = (f"extra material of {vol_cm3:.2f} cm3: below the {min_vol:.2f} cm3 the "
                                            "frame resolves at this range")
    for p, items in found.items():
        mask = np.logical_or.reduce([m for m, _, _ in items])
        vol = sum(v for _, v, _ in items)
        height = max(h for _, _, h in items)
        low_mm, steps = _growth(st, p, cfg.deformation_grow_mm)
        with np.errstate(invalid="ignore"):
            rim = cmp.usable & (st.signed < -low_mm)
        mask = grow(mask, rim & ~st.explained, steps)
        mask |= grow(mask, st.dropout & ~st.explained, 1)
        mask = st.beyond_silhouette(p, mask, height, cfg.deformation_continuity_mm)
        st.explained |= mask
        st.decide(p, "deformation", ramp(vol, cfg.deformation_min_volume_cm3, 4 * cfg.deformation_min_volume_cm3),
                  mask, volume_cm3=vol, height_mm=height, region_px=int(mask.sum()),
                  reason=f"extra material of {vol:.2f} cm3, up to {height:.1f} mm nearer")


def _owners_across_band(st: JudgeState, regions: list[DefectRegion]) -> list[int]:
    """The part each nearer region belongs to. Where the sensor's edge band cut one piece of extra material in two
    along a depth edge between parts (a blob on a part seen over the part behind it), the pieces within the band of
    each other are one: it belongs to the front-most of their parts (extra material in front of a part is what
    stands on the part before it, not that part's own)."""
    owners = [r.main_part for r in regions]
    band = int(st.cmp.silhouette_band_px)
    if band <= 0 or len(regions) < 2:
        return owners
    grown = [dilate(r.mask, 2 * band + 1) for r in regions]  # the band lies on both sides of the edge
    group = list(range(len(regions)))

    def root(i: int) -> int:
        while group[i] != i:
            i = group[i]
        return i

    for i in range(len(regions)):
        for j in range(i + 1, len(regions)):
            if owners[i] != owners[j] and np.any(grown[i] & regions[j].mask):
                group[root(j)] = root(i)
    members: dict[int, list[int]] = {}
    for i in range(len(regions)):
        members.setdefault(root(i), []).append(i)
    depth = st.render.depth_mm
    for idx in members.values():
        parts = {owners[i] for i in idx}
        if len(parts) < 2:
            continue
        front = min(parts, key=lambda q: float(median(depth[np.logical_or.reduce(
            [regions[i].mask for i in idx if owners[i] == q]) & (depth > 0)])))
        for i in idx:
            owners[i] = front
    return owners


def _fused_to(st: JudgeState, r: DefectRegion, owner: int) -> int:
    """The part a nearer region is fused to: where it continues the surface of ``owner`` (the part of most of its
    judged pixels) on fewer than :data:`_MIN_FUSED_PX` of the agreeing twin pixels around it, edge bands included
    (the frame's depth across the border within twice the noise threshold), the part whose surface it continues on
    the most of them, at least that many; else ``owner``. A blob on a pulley's rim hangs over the plate far below:
    most of its pixels are the plate's, but it continues the pulley's surface. A small blob's ring is short: one
    that continues most of another part's border with it (at least :data:`_MIN_CONTINUED_PX`), on more pixels than
    its owner's surface, is that part's. A region that continues a part found moved (``position``) so (on
    ``_MIN_FUSED_PX`` ring pixels, or most of a short border) is that part's material where its refit left it,
    whatever else it continues (its base continues the floor the part stands on too)."""
    import cv2

    cmp = st.cmp
    m = r.mask.astype(np.uint8)
    k = np.ones((3, 3), np.uint8)
    # the twin's part map, not the judged one: a blob on a small part's rim is beside its edge band only
    pid = st.render.part_id
    ring = cv2.dilate(m, k).astype(bool) & ~r.mask & cmp.agreeing & (pid >= 0)
    if np.count_nonzero(ring) < _MIN_FUSED_PX:
        return owner
    fd = st.frame.depth_mm.astype(np.float32)
    lo, hi = depth_beside(r.mask, fd)
    step = 2.0 * float(cmp.depth_threshold_mm)
    with np.errstate(invalid="ignore"):
        cont = ring & (fd >= lo - step) & (fd <= hi + step)
    counts = np.bincount(pid[cont].astype(np.int64), minlength=st.n)
    # continued on enough of the ring, or on most of a short border with that part (a small blob's ring is short)
    fused = (counts >= _MIN_FUSED_PX) | ((counts >= _MIN_CONTINUED_PX)
                                         & (2 * counts > np.bincount(pid[ring].astype(np.int64), minlength=st.n)))
    moved = [int(q) for q in np.flatnonzero(fused) if st.verdict.get(int(q), ("ok",))[0] == "position"]
    if moved:  # a can moved further than its refit says overhangs the tray's floor beside it
        return max(moved, key=lambda q: counts[q])
    best = int(np.argmax(counts))
    if counts[best] < _MIN_FUSED_PX:
        # a small blob on a part's rim, seen over a far surface: the part whose border with it it continues on
        # most of it (4 of 5 ring pixels), where it continues its owner's surface on fewer pixels
        return best if best != owner and fused[best] and counts[best] > counts[owner] else owner
    # only a region that does not continue its owner's surface at all hangs over it (a blob on a part in a tray's
    # pocket continues both the part and the pocket's floor: its pixels' owner keeps it)
    return best if counts[owner] < _MIN_FUSED_PX else owner


_MIN_FUSED_PX = 5
_MIN_CONTINUED_PX = 2  # ... and of a small blob's short ring (one pixel may be a mixed one)


def _resolved(st: JudgeState, p: int, keep: np.ndarray, labels: np.ndarray, seeds: np.ndarray) -> np.ndarray:
    """``keep`` without the components narrower than the frame's lateral resolution on part ``p`` (the sensor's
    edge band widens or fills such a band: an edge artefact, not a crack it can see), noted in the evidence."""
    lim = st.limits[p]
    if lim is None or lim.lateral_px <= 1.0:
        return keep
    keep = keep.copy()
    for lab in np.flatnonzero(keep):
        width = st.width_mm(seeds & (labels == lab), p)
        if width * st.px_per_mm[p] < lim.lateral_px - 1e-6:
            keep[lab] = False
            st.evidence[p]["unresolved"] = (
                f"missing material {width:.1f} mm wide: narrower than the {lim.crack_width_mm:.1f} mm the frame "
                f"resolves ({lim.lateral_px:.0f} px at {lim.footprint_mm:.2f} mm/px)")
    return keep


def judge_cracks(st: JudgeState) -> None:
    """``crack``: farther (missing material) components inside a part's expected pixels, deep enough.

    Works on the uncleaned farther mask (a 2 mm slot is 2-3 px wide at 450 mm). Farther pixels connect through
    dropouts (a deep slot's edges lose depth); a component needs ``crack_min_area_mm2`` of farther pixels in
    the part's judged interior (a shifted silhouette only leaves thin lines along it) and a mean depth of
    ``crack_min_depth_mm``. A slot too deep and narrow for the sensor to see into is mostly dropout, its few
    farther pixels deep: :func:`_slots` counts its dropouts in the interior as its area, and they are its mask.
    A crack is grown into its walls (farther by more than ``crack_grow_mm``) and the dropouts next to it, within the
    part. Its pixels connect through dips of half the threshold (a groove seen edge-on, one pixel wide), and a
    component that is only a step of the twin seen a pixel off (:func:`_edge_shifted`) is none.
    """
    import cv2

    cfg, cmp = st.cfg, st.cmp
    for p in range(st.n):
        if p in st.verdict or st.evidence[p]["valid_px"] == 0:
            continue
        win = st.window(p, 1)
        exp = st.expected[p][win]
        dips, weak = _dips(st, p, win, exp, _WEAK_DIP)
        strong = exp & (cmp.farther_raw[win] | dips) & ~st.explained[win]
        min_px = max(st.area_px(cfg.crack_min_area_mm2, p), _CRACK_MIN_PX)
        if np.count_nonzero(strong) < _SLOT_MIN_FAR_PX:
            continue
        # a groove seen edge-on is a line one pixel wide, farther by 1-3 mm against a 1.7 mm threshold: its pixels
        # over the threshold are specks, joined by its dips of half the threshold (hysteresis, as Canny's)
        seeds = strong | (exp & weak & ~st.explained[win])
        drop = exp & st.dropout[win]
        # far pixels of one crack connect through the dropouts along a deep slot's edges
        n, labels = cv2.connectedComponents((seeds | drop).astype(np.uint8), connectivity=8)
        signed = st.signed[win]
        # counted inside the judged interior: a shifted silhouette leaves thin farther lines along it
        judged = st.judged[p][win]
        far_px = np.bincount(labels[seeds & judged], minlength=n)
        # the depth and a slot's count are the pixels' over the threshold: the weak dips only join them
        strong_px = np.bincount(labels[strong & judged], minlength=n)
        depth_sum = np.bincount(labels[strong], weights=signed[strong], minlength=n)
        far_px[0] = strong_px[0] = 0
        with np.errstate(invalid="ignore", divide="ignore"):
            mean_depth = depth_sum / strong_px
        # a component whose pixels are nearly all a step of the twin seen a pixel or two off is that step
        shifted = np.bincount(labels[_edge_shifted(st, p, win, strong)], minlength=n)
        along_step = shifted >= _EDGE_SHIFT_SHARE * np.bincount(labels[strong], minlength=n)
        deep = (mean_depth >= cfg.crack_min_depth_mm) & (strong_px >= _SLOT_MIN_FAR_PX) & ~along_step
        slots = _slots(labels, n, strong_px, drop & judged, min_px) & (strong_px < min_px) & deep
        if slots.any():  # counted again without the dropouts that are the sensor's shadow of an edge
            slots &= _slots(labels, n, strong_px, drop & judged & _off_edges(st, win), min_px)
        keep = _resolved(st, p, ((far_px >= min_px) & deep) | slots, labels, seeds)
        if not keep.any():
            continue
        depth = float(mean_depth[keep].max())
        core = keep[labels] & strong  # the mask grows from the pixels over the threshold, as before the weak joined
        lost = (keep & slots)[labels] & drop  # a slot: where the sensor lost its depth
        width = st.width_mm(core | lost, p)
        low_mm, steps = _growth(st, p, cfg.crack_grow_mm)
        with np.errstate(invalid="ignore"):
            walls = exp & cmp.usable[win] & (signed > low_mm)
        region = grow(core, walls, steps) | lost
        region |= grow(region, drop, 1)
        mask = np.zeros(st.shape, bool)
        mask[win] = region
        st.explained |= mask
        score = ramp(depth, cfg.crack_min_depth_mm, 3 * cfg.crack_min_depth_mm)
        if width > cfg.crack_max_width_mm:
            score *= 0.7
        n_lost = int(lost.sum())
        slot = {"lost_depth_px": n_lost} if n_lost else {}
        seen = f", {n_lost} px of it without depth (too deep and narrow to see into)" if n_lost else ""
        st.decide(p, "crack", score, mask, depth_mm=depth, width_mm=width, region_px=int(region.sum()), **slot,
                  reason=f"missing material {depth:.1f} mm deep, {width:.1f} mm wide{seen}")


_SLOT_MIN_FAR_PX = 3  # a slot's farther pixels: enough for a mean depth (and a crack's over the threshold)
_WEAK_DIP = 0.5  # a crack's pixels continue through dips of this share of the noise threshold
_EDGE_SHIFT_PX = 2  # a step of the twin seen this far off is the pose's slack, not a crack along it ...
_EDGE_SHIFT_SHARE = 0.8  # ... where it makes this share of a component (a groove across a coil's edge is not)
_DIP_RADIUS_PX = 3  # the neighbourhood a dip is measured against (a crack 2-3 px wide is a seventh of it or less)
# the fewest farther pixels of a crack whatever the footprint: noise, flying pixels at depth edges and pose error
# leave single pixels and pairs (on a coarse grid, such as a QVGA camera, crack_min_area_mm2 is under one pixel)
_CRACK_MIN_PX = 4.0
_SHADOW_PX = 2  # a sensor's shadow beside a depth step of the twin (its projector or second camera hidden)
_SLOT_AREA_FACTOR = 4.0  # a slot seen mostly as dropout needs this many times a crack's measured area


def _dips(st: JudgeState, p: int, win: tuple[slice, slice], exp: np.ndarray, weak: float
          ) -> tuple[np.ndarray, np.ndarray]:
    """Two (h, w) bool over ``win``: pixels of part ``p`` farther than its noise threshold both from the twin and
    from the frame's own level around them (the median of its usable neighbours within :data:`_DIP_RADIUS_PX`),
    where the twin is a plane within that radius (no crease, step or edge); and those farther than ``weak``
    times the threshold (the same rings, measured once).

    The farther tolerance adds what a misaligned twin can show on a slope (the slope times the pose's slack),
    so a groove seen at a grazing angle (2-4 mm deep against a 1.4 mm noise threshold and a 3 mm slope term)
    is not farther. But a rigid misalignment moves a plane by a smooth offset that its neighbours share (a
    bracket's steep face 3.5 mm off shares it over 160 px), and a groove is narrower than their ring. On a plane
    the twin's depth rises as far as it falls over a disk; at a crease or step it does not, and there the slope
    term stands.
    """
    from twinspect.compare.regions import shift_deviation_bounds_mm

    cmp = st.cmp
    own = cmp.part_depth_thresholds_mm or {}
    thr = float(own.get(p, cmp.depth_threshold_mm))
    low = weak * thr
    signed = st.signed[win]
    usable = cmp.usable[win] & exp & np.isfinite(signed)
    out = np.zeros(exp.shape, bool)
    out_weak = np.zeros(exp.shape, bool)
    far, near = shift_deviation_bounds_mm(st.render.depth_mm[win], _DIP_RADIUS_PX)
    with np.errstate(invalid="ignore"):  # the farther pixels are seeds anyway
        cand = usable & ~cmp.farther_raw[win] & np.isfinite(far) & (np.abs(far - near) <= thr) & (signed > low)
    ys, xs = np.nonzero(cand)
    if len(ys) == 0:
        return out, out_weak
    r = _DIP_RADIUS_PX
    values = np.pad(np.where(usable, signed, np.nan).astype(np.float32), r, constant_values=np.nan)
    rings = np.lib.stride_tricks.sliding_window_view(values, (2 * r + 1, 2 * r + 1))[ys, xs].reshape(len(ys), -1)
    enough = np.count_nonzero(np.isfinite(rings), axis=1) >= 0.5 * rings.shape[1]
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a ring without usable pixels: NaN, not a dip
        level = np.nanmedian(rings, axis=1)
    excess = signed[ys, xs] - level
    out_weak[ys, xs] = enough & (excess > low)
    out[ys, xs] = enough & (excess > thr) & (signed[ys, xs] > thr)
    return out, out_weak


def _edge_shifted(st: JudgeState, p: int, win: tuple[slice, slice], far: np.ndarray) -> np.ndarray:
    """(h, w) bool over ``win``: the pixels of ``far`` beside a step of the twin (a neighbour within
    :data:`_EDGE_SHIFT_PX` farther than it by more than the comparison's ``silhouette_jump_mm``) whose depth is that
    neighbour's, within the noise threshold: the step seen a pixel or two off (the pose's slack, an edge's mixed
    pixels). A block's top edge over its flange 60 mm below reads as a line one pixel wide, 60 mm deep: a
    component made of such pixels (:data:`_EDGE_SHIFT_SHARE`) is not missing material; a groove that crosses
    a step keeps all its pixels (its bottom may lie at the depth of the surface beyond)."""
    cmp = st.cmp
    out = np.zeros(far.shape, bool)
    if not far.any():
        return out
    thr = float((cmp.part_depth_thresholds_mm or {}).get(p, cmp.depth_threshold_mm))
    r = _EDGE_SHIFT_PX
    twin = np.pad(st.render.depth_mm[win].astype(np.float32), r, constant_values=0.0)
    seen = st.frame.depth_mm[win]
    own = twin[r:-r, r:-r]
    h, w = far.shape
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            if dy or dx:
                nb = twin[r + dy:r + dy + h, r + dx:r + dx + w]
                out |= (nb > 0) & (nb - own > cmp.silhouette_jump_mm) & (np.abs(seen - nb) <= thr)
    return out & far


def _off_edges(st: JudgeState, win: tuple[slice, slice]) -> np.ndarray:
    """The window's pixels farther than the edge band plus :data:`_SHADOW_PX` from the twin's depth edges: where a
    dropout is not the sensor's shadow of an edge (the edges as the comparison's band found them)."""
    from twinspect.compare.regions import silhouette_distance_px

    dist = silhouette_distance_px(st.render.depth_mm[win], st.cmp.silhouette_jump_mm)
    return dist > max(float(st.cmp.silhouette_band_px), 0.0) + _SHADOW_PX


def _slots(labels: np.ndarray, n: int, far_px: np.ndarray, inner_drop: np.ndarray, min_px: float) -> np.ndarray:
    """Per component: a slot the sensor cannot see into. Its area in the part's judged interior is mostly dropout
    (the projector or the second camera does not reach its bottom), and the few pixels it measures lie deep:
    at least :data:`_SLOT_MIN_FAR_PX` farther pixels, no more than its dropouts. Lost depth is weaker evidence than
    measured depth (every sensor loses some, in holes next to stray deep pixels): the area must be
    :data:`_SLOT_AREA_FACTOR` times a crack's."""
    drop_px = np.bincount(labels[inner_drop], minlength=n)
    drop_px[0] = 0
    return (far_px >= _SLOT_MIN_FAR_PX) & (drop_px >= far_px) & (far_px + drop_px >= _SLOT_AREA_FACTOR * min_px)
