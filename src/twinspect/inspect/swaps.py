"""Swapped parts of different geometry: where a part should stand, does the frame show another part's shape?

The verdict rules see a part of the wrong type in a part's place as missing, moved or deformed material when the
two shapes differ (two parts of the same shape are told apart by colour, :func:`~twinspect.inspect.colors.
judge_colors`). For every part judged so, each other part type is tried in its place
(:meth:`~twinspect.cad.TwinModel.with_part_geometry`, rendered) when a fitter could mistake it for the part (every
sorted extent within ``SwapConfig.max_size_ratio``); when one explains the depth there clearly better than the
part itself, the verdict becomes ``type`` with the partner named. A part judged ``color`` whose colour is that
of a type of another shape (a thinner bolt in a thick one's hole passes the depth check) is tried with that
type's shape: where it explains the place as well as the part's own, it is ``type``. Two parts that traded
places are tried together (:func:`_resolve_trades`): the larger one hides the smaller one's place, which no
single shape explains; each may be mounted or dropped in the other's place.
"""

from __future__ import annotations

from collections.abc import MutableMapping
from dataclasses import replace
from itertools import product
from types import MappingProxyType

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.compare.comparison import Comparison
from twinspect.core.frame import RGBDFrame
from twinspect.core.geometry import comparable_extents, extent_ratio
from twinspect.core.pose import Pose
from twinspect.inspect.config import SwapConfig
from twinspect.inspect.judging import dilate
from twinspect.inspect.verdicts import PartVerdict
from twinspect.render.base import Render, Renderer, create_renderer

__all__ = ["may_hold_swaps", "resolve_swaps"]

_GEOMETRIC = ("existence", "position", "deformation", "crack")
_MAX_CACHED = 16
# triangles the cached swap twins may hold together (a 214k-triangle tray: 4 twins, not 16 holding ~600 MB)
_MAX_CACHED_FACES = 1_000_000
# pairs of flagged parts tried as a trade per frame (each a render of its own twin)
_MAX_TRADES = 6
# usable pixels where a swapped shape would be seen below which it is taken as hidden (not checked there)
_MIN_SEEN_PX = 20
# a trade with a part taken for its type alone (its own place looks sound or hidden) is not named where another
# trade of one of the two explains this share of as many pixels (two hidden bolts of that type: either may be it)
_RIVAL_SHARE = 0.95
# a neighbour's place within this many pixels of the traded parts may be read moved because of them
_BESIDE_PX = 2


def _shape_key(model: TwinModel, part: int) -> tuple[int, tuple[float, ...]]:
    """A signature of a part's shape in its own frame: face count and the rounded bounds (mm)."""
    faces = model.faces[model.face_part == part]
    if not len(faces):
        return 0, ()
    v = model.vertices_mm[np.unique(faces)].astype(np.float64)
    T = np.linalg.inv(model.parts[part].frame_matrix)
    local = v @ T[:3, :3].T + T[:3, 3]
    return len(faces), tuple(np.round(np.concatenate([local.min(0), local.max(0)]), 1).tolist())


def _comparable(a: tuple[int, tuple[float, ...]], b: tuple[int, tuple[float, ...]], ratio: float) -> bool:
    """Whether two shapes (:func:`_shape_key`) have every sorted extent within ``ratio`` of each other."""
    if ratio <= 0:
        return True
    if not a[1] or not b[1]:
        return False
    return comparable_extents(np.subtract(a[1][3:], a[1][:3]), np.subtract(b[1][3:], b[1][:3]), ratio)


def _size_ratio(a: tuple[int, tuple[float, ...]], b: tuple[int, tuple[float, ...]]) -> float:
    """The largest ratio between two shapes' (:func:`_shape_key`) sorted extents (inf for an empty one)."""
    if not a[1] or not b[1]:
        return float("inf")
    return extent_ratio(np.subtract(a[1][3:], a[1][:3]), np.subtract(b[1][3:], b[1][:3]))


def _agreement(frame: RGBDFrame, depth: np.ndarray, region: np.ndarray, usable: np.ndarray, tol_mm: float
               ) -> float:
    m = region & usable
    n = int(np.count_nonzero(m))
    if n == 0:
        return 0.0
    ok = (depth[m] > 0) & (np.abs(frame.depth_mm[m] - depth[m]) < tol_mm)
    return float(np.count_nonzero(ok) / n)


def _painted(v: PartVerdict) -> str | None:
    """The type of another shape whose colour a ``color`` part shows (the colour rule's ``color_matches_type``)."""
    return v.evidence.get("color_matches_type") if v.verdict == "color" else None


def may_hold_swaps(verdicts: list[PartVerdict]) -> bool:
    """Whether :func:`resolve_swaps` has anything to try: a part missing, moved or deformed, one showing another
    shape's colour, or two hidden places (a large part put on a small one's place hides both)."""
    return (any(v.verdict in _GEOMETRIC or _painted(v) is not None for v in verdicts)
            or sum(v.verdict == "unknown" for v in verdicts) >= 2)


def resolve_swaps(frame: RGBDFrame, model: TwinModel, pose: Pose, render: Render, comparison: Comparison,
                  verdicts: list[PartVerdict], backend: str = "moderngl", config: SwapConfig | None = None,
                  renderers: MutableMapping[tuple[int, int], Renderer] | None = None,
                  up: np.ndarray | None = None,
                  placements: MutableMapping[tuple[int, int, tuple[int, ...]], list[np.ndarray]] | None = None
                  ) -> list[PartVerdict]:
    """``verdicts`` with the geometric ones turned into ``type`` where another part's shape stands in the place.

    Parameters
    ----------
    frame, model, pose, render, comparison
        The inspection so far (``render`` is the twin the verdicts were judged against).
    verdicts : list of PartVerdict
        One per part.
    backend : str
        Render backend for the swapped twins.
    config : SwapConfig, optional
    renderers : mutable mapping, optional
        Renderers of the swapped twins by (part, other part) for the mounted reading and (part, other part + n)
        for the dropped one, reused across calls (the caller closes them); a renderer per try, closed at once,
        when None.
    up : (3,) float, optional
        The assembly's up in its frame (:func:`~twinspect.inspect.placing.resting_up`, computed when None): the
        dropped reading's direction.
    placements : mutable mapping, optional
        The readings' placements by (place, other part, parts taken out), reused across calls: they follow from
        the model alone (computed per call when None).
    """
    cfg = config or SwapConfig()
    if len(model.parts) < 2 or not may_hold_swaps(verdicts):
        return verdicts
    if up is None:
        from twinspect.inspect.placing import resting_up

        up = resting_up(model)
    usable = (frame.depth_mm > 0) & ~comparison.occluded
    tol = 2.0 * float(comparison.depth_threshold_mm)
    out = list(verdicts)
    shapes = [_shape_key(model, q) for q in range(len(model.parts))]
    n = len(model.parts)

    def best_other(p: int, others: list[int]) -> tuple[float, float, int] | None:
        """(agreement swapped, agreement own, q) of the shape of ``others`` that explains ``p``'s place best."""
        own_region = render.part_id == p
        best: tuple[float, float, int] | None = None
        for q in others:
            readings = _readings(model, p, q, up, (), placements)
            for k, T in enumerate(readings):
                dropped_reading = k == len(readings) - 1  # the last one; the mounted one first where there is one
                key = (p, q + n) if dropped_reading else (p, q)
                if renderers is None:
                    with create_renderer(model.with_parts_placed({p: (q, T)}), backend) as r:
                        rv = r.render(pose, frame.intrinsics)
                else:
                    if key not in renderers:
                        # the oldest out: each holds a GL copy of the whole twin, so a dense model keeps fewer
                        limit = max(2, min(_MAX_CACHED, _MAX_CACHED_FACES // max(model.n_faces, 1)))
                        while len(renderers) >= limit:
                            renderers.pop(next(iter(renderers))).close()
                        renderers[key] = create_renderer(model.with_parts_placed({p: (q, T)}), backend)
                    rv = renderers[key].render(pose, frame.intrinsics)
                if not _seen(frame, rv, p, usable, tol, cfg.min_agreement):
                    continue  # the other shape is not where it would be seen: an emptied place agrees only around it
                region = own_region | (rv.part_id == p)
                a_swap = _agreement(frame, rv.depth_mm, region, usable, tol)
                a_own = _agreement(frame, render.depth_mm, region, usable, tol)
                if best is None or a_swap - a_own > best[0] - best[1]:
                    best = (a_swap, a_own, q)
        return best

    def swappable(p: int, q: int) -> bool:
        # the same shape changes nothing the depth can see (colour tells those); no plate for a bolt
        return (q != p and model.parts[q].type != model.parts[p].type and shapes[q] != shapes[p]
                and _comparable(shapes[p], shapes[q], cfg.max_size_ratio))

    for v in verdicts:
        p = v.part_index
        painted = _painted(v)
        if v.verdict not in _GEOMETRIC and painted is None:
            continue
        best = best_other(p, [q for q in range(n) if swappable(p, q)
                              and (painted is None or model.parts[q].type == painted)])
        if best is None:
            continue
        a_swap, a_own, q = best
        # missing, moved or deformed: the other shape must explain the place clearly better; with that shape's
        # colour, as well (a smaller part of that type stands in the place and passes the depth check there)
        gain = cfg.min_gain if painted is None else 0.0
        if a_swap >= cfg.min_agreement and a_swap - a_own >= gain:
            other = model.parts[q].name
            how = "shape" if painted is None else "colour and shape"
            ev = {**v.evidence, "swapped_with": other, "agreement_swapped": a_swap, "agreement_own": a_own,
                  "reason": f"where {v.part_name} should stand the frame shows {other}'s {how} (depth agrees on "
                            f"{a_swap:.0%} against {a_own:.0%} for its own)"}
            score = float(np.clip(0.5 + (a_swap - a_own), 0.0, 1.0))
            out[p] = replace(v, verdict="type", score=score, evidence=MappingProxyType(ev),
                             mask=render.part_id == p)
    return _resolve_trades(frame, model, pose, render, comparison, out, backend, cfg, shapes, up, placements)


def _readings(model: TwinModel, p: int, q: int, up: np.ndarray, gone: tuple[int, ...] = (),
              cache: MutableMapping[tuple[int, int, tuple[int, ...]], list[np.ndarray]] | None = None
              ) -> list[np.ndarray]:
    """The placements of ``q``'s geometry in ``p``'s place (:mod:`~twinspect.inspect.placing`): mounted (when
    both have frames) and dropped (resting on the assembly without ``gone``)."""
    from twinspect.inspect.placing import dropped, mounted

    key = (p, q, gone)
    if cache is not None and key in cache:
        return cache[key]
    T = mounted(model, p, q)
    out = ([] if T is None else [T]) + [dropped(model, p, q, up, gone)]
    if cache is not None:
        cache[key] = out
    return out


def _resolve_trades(frame: RGBDFrame, model: TwinModel, pose: Pose, render: Render, comparison: Comparison,
                    verdicts: list[PartVerdict], backend: str, cfg: SwapConfig,
                    shapes: list[tuple[int, tuple[float, ...]]], up: np.ndarray,
                    placements: MutableMapping[tuple[int, int, tuple[int, ...]], list[np.ndarray]] | None
                    ) -> list[PartVerdict]:
    """Two parts of different shapes that traded places: the smaller one's place looks emptied or moved, the
    larger one's is hidden under what now stands there (``unknown``, its pixels taken for an occluder), so
    neither place alone is explained by one other shape. Each such pair is tried jointly, the twin with both
    traded (:meth:`~twinspect.cad.TwinModel.with_parts_geometry`), against every valid pixel of both places (the
    "occluder" being what the trade explains); clearly better than the twin, both become ``type``. A part whose
    colour is another shape's (a smaller part of that type passes the depth check in its place) is tried with the
    parts of that type."""
    n = len(model.parts)
    hidden = [v.verdict == "unknown" and _hidden(render, comparison, v.part_index) for v in verdicts]
    # geometric: missing, moved, deformed, or found to hold another shape just now (its own place may be the
    # other half of a trade)
    geometric = [v.verdict in _GEOMETRIC or (v.verdict == "type" and "agreement_swapped" in v.evidence)
                 for v in verdicts]
    # painted: the colour of another shape's type where the part should stand (a smaller part of that type sits
    # in its place and passes the depth check there); tried only with parts of that type
    painted = [_painted(v) for v in verdicts]
    flagged = [g or h or c is not None for g, h, c in zip(geometric, hidden, painted, strict=True)]
    # the type whose shape a part's place was found to hold: where that part went, a part of that type may have
    # come from (its own place can look sound: a longer bolt in a shorter one's hole shows the same head, its
    # shank standing out of the part behind is taken for that part's extra material)
    partner = [_partner_type(model, v) for v in verdicts]

    def pairs(p: int, q: int) -> bool:
        return (flagged[p] and flagged[q]) or (flagged[p] and partner[p] == model.parts[q].type) or (
            flagged[q] and partner[q] == model.parts[p].type)

    def may_trade(p: int, q: int) -> bool:
        tp, tq = model.parts[p].type, model.parts[q].type
        return (pairs(p, q) and tp != tq and shapes[p] != shapes[q]
                and (geometric[p] or geometric[q] or painted[p] is not None or painted[q] is not None
                     or (hidden[p] and hidden[q]))  # a large part put on a small one's place hides both
                and painted[p] in (None, tq) and painted[q] in (None, tp)
                and _comparable(shapes[p], shapes[q], cfg.max_trade_size_ratio))  # no plate for a bolt

    strong = [g or c is not None for g, c in zip(geometric, painted, strict=True)]
    # the number tried is bounded: pairs with evidence on both places first, then the ones closer in size

    def order(pq: tuple[int, int]) -> tuple[int, float]:
        p, q = pq
        return -(int(strong[p]) + int(strong[q])), _size_ratio(shapes[p], shapes[q])

    tries = sorted(((p, q) for p in range(n) for q in range(p + 1, n) if may_trade(p, q)), key=order)
    if not tries:
        return verdicts
    valid = frame.depth_mm > 0
    tol = 2.0 * float(comparison.depth_threshold_mm)
    best: tuple[float, float, float, int, int, Render] | None = None
    gains: dict[tuple[int, int], float] = {}
    for p, q in tries[:_MAX_TRADES]:
        # each mounted or dropped (resting on the assembly without the other): a bearing fits a pulley's seat on
        # the shaft, the pulley does not fit the bearing's and lies on the housing
        for pq, qp in product(_readings(model, p, q, up, (q,), placements),
                              _readings(model, q, p, up, (p,), placements)):
            with create_renderer(model.with_parts_placed({p: (q, pq), q: (p, qp)}), backend) as r:
                rv = r.render(pose, frame.intrinsics)
            region = np.isin(render.part_id, (p, q)) | np.isin(rv.part_id, (p, q))
            a_trade = _agreement(frame, rv.depth_mm, region, valid, tol)
            a_own = _agreement(frame, render.depth_mm, region, valid, tol)
            # ranked by the pixels the trade explains beyond the twin: a share alone favours the pair with the
            # smaller places (a hidden bolt traded with the one whose shank stands out explains that shank too)
            gained = float((a_trade - a_own) * np.count_nonzero(region & valid))
            gains[(p, q)] = max(gains.get((p, q), -np.inf), gained)
            if best is None or gained > best[0]:
                best = (gained, a_trade, a_own, p, q, rv)
    assert best is not None
    top, a_trade, a_own, p, q, rv = best
    if a_trade < cfg.min_agreement or a_trade - a_own < cfg.min_gain:
        return verdicts
    if not (flagged[p] and flagged[q]) and any(
            g >= _RIVAL_SHARE * top for pq, g in gains.items() if pq != (p, q) and set(pq) & {p, q}):
        return verdicts  # a partner taken for its type alone, and another explains as much: which one is unknown
    out = list(verdicts)
    score = float(np.clip(0.5 + (a_trade - a_own), 0.0, 1.0))
    for a, b in ((p, q), (q, p)):
        v, other = verdicts[a], model.parts[b].name
        ev = {**v.evidence, "swapped_with": other, "agreement_swapped": a_trade, "agreement_own": a_own,
              "reason": f"{v.part_name} and {other} traded places (depth of both places agrees on {a_trade:.0%} "
                        f"with the trade against {a_own:.0%} with the twin)"}
        mask = (render.part_id == a) | (rv.part_id == a)
        out[a] = replace(v, verdict="type", score=score, evidence=MappingProxyType(ev), mask=mask)
    return _beside_trade(frame, model, render, rv, out, (p, q), valid, tol, cfg)


def _beside_trade(frame: RGBDFrame, model: TwinModel, render: Render, rv: Render, verdicts: list[PartVerdict],
                  pq: tuple[int, int], valid: np.ndarray, tol: float, cfg: SwapConfig) -> list[PartVerdict]:
    """``verdicts`` with the neighbours' defects that the trade of ``pq`` explains made ``ok``.

    Parameters
    ----------
    render, rv : Render
        The twin, and the twin with the two parts traded.
    valid : (H, W) bool
        Pixels with depth.
    tol : float
        Depth agreement tolerance, mm.
    """
    p, q = pq
    out = list(verdicts)
    traded = np.isin(rv.part_id, (p, q))
    # material a neighbour was blamed for that is the traded part overhanging its new place (too big for it)
    for o, v in enumerate(out):
        if o in (p, q) or v.verdict != "deformation" or not v.mask.any():
            continue
        if np.count_nonzero(v.mask & traded) >= 0.5 * np.count_nonzero(v.mask):
            ev = {**v.evidence, "reason": f"ok: its extra material is {model.parts[p].name} and "
                                          f"{model.parts[q].name} traded, overhanging their places"}
            out[o] = replace(v, verdict="ok", score=1.0, evidence=MappingProxyType(ev), mask=np.zeros_like(v.mask))
    # a neighbour read moved where the traded parts hide or border its place, and the frame agrees with the traded
    # twin over that place clearly better than with its own: its local fit slid on the traded part (a pulley in a
    # bearing's seat hides a third of a bolt on the housing's flange; the bolt read 4.6 mm off)
    near = dilate(traded, _BESIDE_PX)
    for o, v in enumerate(out):
        if o in (p, q) or v.verdict != "position":
            continue
        own = render.part_id == o
        if not np.count_nonzero(own & near):
            continue
        place = own | (rv.part_id == o)
        a_o = _agreement(frame, rv.depth_mm, place, valid, tol)
        a_n = _agreement(frame, render.depth_mm, place, valid, tol)
        if a_o >= cfg.min_agreement and a_o - a_n >= cfg.min_gain:
            ev = {**v.evidence, "agreement_traded": a_o, "agreement_own": a_n,
                  "reason": f"ok: {model.parts[p].name} and {model.parts[q].name} traded places beside it; its place "
                            f"agrees with that on {a_o:.0%} (with the twin {a_n:.0%})"}
            out[o] = replace(v, verdict="ok", score=1.0, evidence=MappingProxyType(ev), mask=np.zeros_like(v.mask))
    return out


def _partner_type(model: TwinModel, v: PartVerdict) -> str | None:
    """The type of the shape that a ``type`` verdict found in the part's place (None for any other verdict)."""
    other = v.evidence.get("swapped_with") if v.verdict == "type" else None
    if not other:
        return None
    names = {q.name: q.type for q in model.parts}
    return names.get(str(other))


def _seen(frame: RGBDFrame, rv: Render, p: int, usable: np.ndarray, tol_mm: float, least: float) -> bool:
    """Whether the frame shows the shape that ``rv`` puts in place ``p`` where it would be seen (agreement at least
    ``least``); true when fewer than :data:`_MIN_SEEN_PX` of those pixels are usable (hidden: nothing to check)."""
    m = (rv.part_id == p) & usable
    if np.count_nonzero(m) < _MIN_SEEN_PX:
        return True
    return _agreement(frame, rv.depth_mm, m, usable, tol_mm) >= least


def _hidden(render: Render, comparison: Comparison, p: int) -> bool:
    """Whether most of part ``p``'s place is covered by something nearer (taken for an occluder)."""
    own = render.part_id == p
    n = int(np.count_nonzero(own))
    return bool(n > 0 and np.count_nonzero(own & comparison.occluded) >= 0.5 * n)
