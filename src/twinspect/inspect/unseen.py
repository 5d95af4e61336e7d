"""A part out of sight at its place but seen where it moved (a rule of :func:`~twinspect.inspect.verdicts.
judge_parts`, run on its :class:`~twinspect.inspect.judging.JudgeState` after the missing-or-moved rule).

A bolt whose place lies behind the bracket, or a bearing behind the pulley, has too few pixels in view to be
judged (``unknown``). Moved, it can stand in the open: its pixels are then nearer than the twin next to its
place, and the structural rule would call them a neighbour's extra material. Here such a part is fitted again
from its whole surface facing the camera (the part rendered alone, :class:`UnseenFitter`), from its place and
from where the nearer material next to it lies, and once more on the points of that fit the frame does not
hide. The fit is taken where the part is seen at its new place (most of its unhidden surface matches the
depth, most of what matches stands out of the twin, and it covers most of the nearer material), moved beyond
its tolerance: ``position``, its mask its place and where it is seen.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from twinspect.core.geometry import backproject_pixels
from twinspect.core.stats import median
from twinspect.inspect.judging import JudgeState, dilate, ramp
from twinspect.render.base import Render, Renderer, render_variant

if TYPE_CHECKING:
    from twinspect.cad.model import TwinModel
    from twinspect.core.frame import RGBDFrame
    from twinspect.core.pose import Pose
    from twinspect.inspect.config import InspectConfig
    from twinspect.pose.local import LocalFit
    from twinspect.sensor.model import SensorModel

__all__ = ["UnseenFitter", "judge_unseen_moves"]

# of the moved part's surface the frame does not hide, at least this share must match the depth ...
_MIN_MATCHED = 0.6
# ... of what matches, this share must stand out of the twin (a part that went there is seen in front of what
# the twin shows there; a fit that slid onto the bracket's own face matches it but stands out nowhere) ...
_MIN_STANDS_OUT = 0.5
# ... and it must cover this share of the nearer material it was looked for from
_MIN_COVERED = 0.5
# the refit searches this many times the position rule's search, as its far refit does (wider, a hidden bolt slid
# onto a 1 cm^3 blob on the bracket 20 mm off), and no further than half way to a part of its type
_SEARCH_FACTOR = 2.0


class UnseenFitter:
    """Renders one part alone at the frame's pose and refits it from there (:func:`~twinspect.pose.local.
    refit_part`, searching :data:`_SEARCH_FACTOR` times ``position_search_mm`` at most, no further than half
    way to a part of its type).

    Parameters
    ----------
    frame, model, pose, sensor
        The inspection (``frame`` as judged: windowed or decimated frames keep their own intrinsics).
    config : InspectConfig
    renderer : Renderer
        A renderer of ``model`` (its vertices are swapped for one draw per part, :func:`~twinspect.render.base.
        render_variant`).
    reach_mm : list of float
        Per part, half the way to the nearest part of its type (:func:`~twinspect.pose.local.part_reach_mm`).
    up : callable
        ``up() -> (3,)``: the assembly's up in its frame (:func:`~twinspect.inspect.placing.resting_up`).
    """

    def __init__(self, frame: RGBDFrame, model: TwinModel, pose: Pose, sensor: SensorModel, config: InspectConfig,
                 renderer: Renderer, reach_mm: list[float], up: Callable[[], np.ndarray]) -> None:
        self.frame, self.model, self.pose, self.sensor = frame, model, pose, sensor
        self.config, self.renderer, self.reach_mm, self.up = config, renderer, reach_mm, up

    def lift_mm(self, p: int, fit: LocalFit) -> float:
        """How far ``fit`` moves part ``p``'s centre along the assembly's up (mm; < 0: down)."""
        c = self.model.vertices_mm[self.model.vertex_part == p].astype(np.float64).mean(0)
        moved = fit.delta[:3, :3] @ c + fit.delta[:3, 3] - c
        return float(moved @ np.asarray(self.up(), np.float64))

    def alone(self, p: int) -> Render:
        """Part ``p`` rendered without the rest of the twin (every other part collapsed onto a point)."""
        vp = self.model.vertex_part
        c = self.model.vertices_mm[vp == p].astype(np.float64).mean(0)
        collapse = np.zeros((4, 4))
        collapse[:3, 3], collapse[3, 3] = c, 1.0
        others = {q: collapse for q in range(len(self.model.parts)) if q != p}
        return render_variant(self.renderer, self.model.with_part_transforms(others), self.pose,
                              self.frame.intrinsics)

    def fit(self, p: int, alone: Render, start: np.ndarray | None, any_fitness: bool = False) -> LocalFit | None:
        """The refit of ``p`` from its surface in ``alone`` (pixels of it may be removed), from ``start`` (a (4, 4)
        model-frame motion; its place when None). ``any_fitness``: a fit inside the search bounds is kept whatever
        share of the surface matches (most of a part moved from behind another can still be hidden)."""
        from twinspect.cad.model import Tolerance
        from twinspect.pose.local import refit_part

        cfg = self.config
        search = min(_SEARCH_FACTOR * cfg.verdicts.position_search_mm, self.reach_mm[p])
        bound = Tolerance(search / cfg.local.search_factor, 10.0)
        local = replace(cfg.local, min_fitness=0.0) if any_fitness else cfg.local
        return refit_part(self.frame, self.model, alone, self.pose, p, self.sensor, cfg.icp, local, bound, start)


def _seen(st: JudgeState, alone: Render, p: int, motion: np.ndarray, tol_mm: float) -> dict[str, np.ndarray]:
    """Part ``p``'s pixels in ``alone`` moved by the camera-frame ``motion``: ``at`` (2, n) their (ys, xs) in
    ``alone``, ``uv`` (n, 2) where they land; per pixel whether the frame shows depth there (``judged``), hides
    it (``hidden``: something nearer by more than ``tol_mm``), matches it (``matched``) and whether it stands out
    of the twin there (``stands``: nearer than it, or where the twin shows nothing)."""
    intr = st.frame.intrinsics
    ys, xs = np.nonzero(alone.part_id == p)
    pts = backproject_pixels(alone.depth_mm, intr, ys, xs) @ motion[:3, :3].T + motion[:3, 3]
    z = pts[:, 2]
    ok = z > 0
    uv = np.zeros((len(z), 2), np.int64)
    uv[ok] = np.rint(intr.project(pts[ok])).astype(np.int64)
    ok &= (uv[:, 0] >= 0) & (uv[:, 0] < intr.width) & (uv[:, 1] >= 0) & (uv[:, 1] < intr.height)
    d = np.zeros(len(z))
    twin = np.zeros(len(z))
    d[ok] = st.frame.depth_mm[uv[ok, 1], uv[ok, 0]]
    twin[ok] = st.render.depth_mm[uv[ok, 1], uv[ok, 0]]
    judged = ok & (d > 0)
    matched = judged & (np.abs(d - z) < tol_mm)
    return {"at": np.stack([ys, xs]), "uv": uv, "judged": judged, "hidden": judged & (d < z - tol_mm),
            "matched": matched, "stands": matched & ((twin <= 0) | (d < twin - tol_mm))}


def _count(mask: np.ndarray) -> int:
    return int(np.count_nonzero(mask))


def _unhidden(alone: Render, p: int, at: np.ndarray, hidden: np.ndarray) -> Render:
    """``alone`` without part ``p``'s pixels at ``at`` (2, n) that ``hidden`` marks."""
    ys, xs = at[0][hidden], at[1][hidden]
    depth, part = alone.depth_mm.copy(), alone.part_id.copy()
    depth[ys, xs], part[ys, xs] = 0.0, -1
    return replace(alone, depth_mm=depth, part_id=part)


def _near_enough(st: JudgeState, fitter: UnseenFitter, p: int, loose: np.ndarray) -> bool:
    """Whether ``min_expected_px`` of the nearer pixels ``loose`` lie in part ``p``'s projected bounding box grown
    by the search (before it is rendered alone)."""
    v = st.model.vertices_mm[st.model.vertex_part == p].astype(np.float64)
    if not len(v):
        return False
    cam = fitter.pose.apply(v)
    cam = cam[cam[:, 2] > 0]
    if not len(cam):
        return False
    uv = st.frame.intrinsics.project(cam)
    grow = _SEARCH_FACTOR * st.cfg.position_search_mm * st.focal_px / float(cam[:, 2].min())
    h, w = st.shape
    x0, y0 = (max(int(np.floor(c - grow)), 0) for c in uv.min(0))
    x1, y1 = (int(np.ceil(c + grow)) + 1 for c in uv.max(0))
    x1, y1 = min(x1, w), min(y1, h)
    return bool(x1 > x0 and y1 > y0 and np.count_nonzero(loose[y0:y1, x0:x1]) >= st.cfg.min_expected_px)


def judge_unseen_moves(st: JudgeState) -> None:
    """``position`` for parts out of sight at their place (``unknown``: too few judged pixels) seen moved next to
    it (see the module docstring); the figures of the best try go into the part's evidence as ``unseen_fit``
    (offset, turn, the shares matched, standing out and covered, and the lift along the assembly's up)."""
    fitter = st.unseen
    if fitter is None:
        return
    cfg, cmp = st.cfg, st.cmp
    tol_mm = 2.0 * float(cmp.depth_threshold_mm)
    ignored = cmp.ignored if cmp.ignored is not None else np.zeros(st.shape, bool)
    for p, part in enumerate(st.model.parts):
        decided = st.verdict.get(p)
        if (part.tolerance is None or decided is None or decided[0] != "unknown"
                or st.evidence[p]["judged_px"] >= cfg.min_expected_px):
            continue
        loose = cmp.nearer & ~st.explained & ~ignored
        if not _near_enough(st, fitter, p, loose):
            continue
        alone = fitter.alone(p)
        mine = alone.part_id == p
        if np.count_nonzero(mine) < cfg.min_expected_px:
            continue
        z = float(median(alone.depth_mm[mine]))
        reach_px = _SEARCH_FACTOR * cfg.position_search_mm * st.focal_px / max(z, 1e-6)
        blob = loose & dilate(mine, reach_px)
        if np.count_nonzero(blob) < cfg.min_expected_px:
            continue
        by, bx = np.nonzero(blob)
        my, mx = np.nonzero(mine)
        shift = np.eye(4)  # from where the nearer material lies: the part's centre onto its centre
        shift[:3, 3] = fitter.pose.R.T @ (backproject_pixels(st.frame.depth_mm, st.frame.intrinsics, by, bx).mean(0)
                                          - backproject_pixels(alone.depth_mm, st.frame.intrinsics, my, mx).mean(0))
        best: tuple[tuple[bool, bool, float], LocalFit, np.ndarray, dict[str, float]] | None = None
        for start in (None, shift):
            f = fitter.fit(p, alone, start, any_fitness=True)
            if f is None or f.camera_delta is None:
                continue
            s0 = _seen(st, alone, p, f.camera_delta, tol_mm)
            # again on what the frame does not hide there, where the fit must match as any refit must
            f = fitter.fit(p, _unhidden(alone, p, s0["at"], s0["hidden"]), f.delta)
            if f is None or f.camera_delta is None:
                continue
            s1 = _seen(st, alone, p, f.camera_delta, tol_mm)
            uv, matched = s1["uv"], s1["matched"]
            seen = np.zeros(st.shape, bool)
            seen[uv[matched, 1], uv[matched, 0]] = True
            figures = {"offset_mm": round(f.offset_mm, 3), "rotation_deg": round(f.rotation_deg, 3),
                       "fit_ok": float(f.ok), "matched_px": float(_count(matched)),
                       "matched": round(_count(matched) / max(_count(s1["judged"] & ~s1["hidden"]), 1), 3),
                       "stands_out": round(_count(s1["stands"]) / max(_count(matched), 1), 3),
                       "covered": round(_count(seen & blob) / len(by), 3),
                       "lift_mm": round(fitter.lift_mm(p, f), 3)}
            seen_there = (figures["matched_px"] >= cfg.min_expected_px and figures["matched"] >= _MIN_MATCHED
                          and figures["stands_out"] >= _MIN_STANDS_OUT and figures["covered"] >= _MIN_COVERED)
            score = figures["matched"] + figures["stands_out"] + figures["covered"]
            if best is None or (f.ok, seen_there, score) > best[0]:
                best = ((f.ok, seen_there, score), f, seen, figures)
        if best is None:
            continue
        (ok, seen_there, _), f, seen, figures = best
        st.evidence[p]["unseen_fit"] = figures
        tol = part.tolerance
        moved = (f.offset_mm > tol.position_mm + f.uncertainty_mm
                 or f.rotation_deg > tol.rotation_deg + f.uncertainty_deg)
        if not (ok and seen_there and moved):
            continue
        mask = st.expected[p] | (dilate(seen, 1.0) & cmp.depth.valid)
        excess = max(f.offset_mm / tol.position_mm, f.rotation_deg / tol.rotation_deg)
        reason = (f"{part.name} is out of sight at its place but seen {f.offset_mm:.1f} mm / {f.rotation_deg:.1f} "
                  f"deg from it (tolerance {tol.position_mm:g} mm / {tol.rotation_deg:g} deg), standing out of "
                  f"the twin on {figures['stands_out']:.0%} of what matches")
        st.decide(p, "position", ramp(excess, 1.0, 2.0), mask, offset_mm=f.offset_mm, rotation_deg=f.rotation_deg,
                  reason=reason)
        st.explained |= mask
