"""Per-part verdicts from the twin comparison (paper §3.2 categories): ok, a defect category, or unknown.

For every part the render's part map gives the pixels where the part should be seen (its *expected* pixels);
occluders are excluded. Depth rules work on the uncleaned nearer / farther masks inside a part's expected
pixels and next to them (the per-pixel tolerance already absorbs the pose error at silhouettes), colour on
its co-facing pixels. Decision order, first match wins:

1. ``unknown``: the whole assembly (no twin in view, too little valid depth, twin and frame disagree on most
   pixels or most parts come out defective: a failed pose) or the part (too few judged pixels in view, too
   few with valid depth).
2. ``existence`` / ``position`` (:mod:`~twinspect.inspect.logical`): the part's expected pixels see a surface
   farther than the twin. With nearer pixels standing out by about its relief next to (or on) it, owned by
   it (the part, shifted or rotated) it is ``position``; without, farther on most pixels by about the part's
   relief: ``existence`` (by much less than the relief: ``position``, the part sits lower; on a band wider
   than a crack with no displaced copy in view: ``position`` at score 0.5).
3. ``deformation`` (:mod:`~twinspect.inspect.structural`): a nearer region (extra material) of enough volume
   and height, owned by the part and not explained by a neighbour's position.
4. ``crack``: a farther component inside the part (missing material) of enough area and depth, without the
   displaced copy a position defect would show.
5. ``type`` / ``color`` (:mod:`~twinspect.inspect.colors`): geometry fine; the part's apparent albedo under the
   frame's shading (gain and highlight fitted over all parts, robustly, with saturated channels as bounds:
   :mod:`~twinspect.compare.shading`) is far from its own colour, and matches another interchangeable part's
   (``type``) or none (``color``).
6. ``ok``.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from twinspect.annotations.categories import CategoryTree
from twinspect.annotations.io import build_annotation
from twinspect.annotations.schema import DefectAnnotation
from twinspect.cad.model import TwinModel
from twinspect.compare.comparison import CompareConfig, Comparison, compare_frame
from twinspect.core.errors import AnnotationError, FrameError, ModelError
from twinspect.core.frame import RGBDFrame
from twinspect.inspect.colors import judge_colors
from twinspect.inspect.config import VerdictConfig
from twinspect.inspect.judging import JudgeState
from twinspect.inspect.logical import judge_local_fits, judge_missing_or_moved
from twinspect.inspect.structural import judge_cracks, judge_deformations
from twinspect.inspect.unseen import judge_unseen_moves
from twinspect.render.base import Render
from twinspect.sensor.model import SensorModel

if TYPE_CHECKING:
    from twinspect.inspect.unseen import UnseenFitter
    from twinspect.pose.local import LocalFit

__all__ = ["VERDICTS", "Verdict", "PartVerdict", "judge_parts", "verdicts_to_annotations"]

log = logging.getLogger(__name__)

Verdict = Literal["ok", "existence", "position", "type", "color", "deformation", "crack", "unknown"]
VERDICTS: tuple[str, ...] = ("ok", "existence", "position", "type", "color", "deformation", "crack", "unknown")
@dataclass(frozen=True, eq=False)
class PartVerdict:
    """The verdict on one part.

    Attributes
    ----------
    part_index : int
    part_name, part_type : str
    verdict : str
        One of :data:`VERDICTS`.
    score : float
        Confidence in the verdict, in [0, 1] (0 for ``unknown``).
    evidence : Mapping
        Measurements behind the verdict: pixel counts (``expected_px``, ``judged_px``, ``valid_px``,
        ``occluded_px``, ``farther_px``, ``nearer_px`` of the cleaned masks), ``mean_abs_depth_mm``,
        ``mean_delta_e``; the colour check (``observed_color_rgb``: apparent albedo, ``expected_color_rgb``,
        ``delta_e_own``, ``best_match_part``, ``delta_e_best_match``, ``shading_gain``, ``highlight``,
        ``saturated_channels``, ``color_px``); ``reason``; and per verdict ``volume_cm3``, ``depth_mm``,
        ``width_mm``, ``offset_mm``, ``far_fraction``, ``nearer_owned_px``, ``swapped_with``.
    mask : (H, W) bool
        Affected pixels: the defect region(s) for ``deformation`` / ``crack``; for ``position`` where the
        part should be and where it is seen; the part's expected pixels for the other logical verdicts and
        ``unknown``; none for ``ok``.
    """

    part_index: int
    part_name: str
    part_type: str
    verdict: Verdict
    score: float
    evidence: Mapping[str, Any]
    mask: np.ndarray

    @property
    def is_defect(self) -> bool:
        return self.verdict not in ("ok", "unknown")


def _unknown_all(model: TwinModel, shape: tuple[int, int], reason: str, render: Render | None) -> list[PartVerdict]:
    out = []
    for part in model.parts:
        mask = render.part_id == part.index if render is not None else np.zeros(shape, bool)
        out.append(PartVerdict(part.index, part.name, part.type, "unknown", 0.0,
                               MappingProxyType({"reason": reason}), mask))
    return out


def _assembly_unknown_reason(cmp: Comparison, cfg: VerdictConfig) -> str:
    """Why the whole assembly cannot be judged (the twin not in view, too little depth, a failed pose), or ""."""
    judged_any = cmp.judged_part_id >= 0
    n_judged = int(judged_any.sum())
    n_usable = int((judged_any & cmp.usable).sum())
    if n_judged < cfg.min_expected_px:
        return "the twin is not in view (pose failed?)"
    if n_usable < cfg.min_valid_fraction * n_judged:
        return f"valid unoccluded depth on {n_usable} of {n_judged} twin pixels"
    agreement = int((judged_any & cmp.agreeing).sum()) / n_usable
    if agreement < cfg.min_assembly_agreement:
        return f"depth agrees on only {agreement:.0%} of the twin (pose failed?)"
    return ""


def _mark_unjudgeable(st: JudgeState) -> None:
    """Parts with too few judged pixels in view, or too little valid depth on them, are ``unknown``."""
    cfg = st.cfg
    for p in range(st.n):
        ev = st.evidence[p]
        if ev["judged_px"] < cfg.min_expected_px:
            st.decide(p, "unknown", 0.0, st.expected[p], reason=f"{ev['judged_px']} judged pixels in view")
        elif ev["valid_px"] < cfg.min_valid_fraction * ev["judged_px"]:
            st.decide(p, "unknown", 0.0, st.expected[p],
                      reason=f"valid unoccluded depth on {ev['valid_px']} of {ev['judged_px']} pixels")


def _misaligned_reason(st: JudgeState) -> str:
    """The sanity rule: when most judged parts deviate, the twin is misaligned (a failed pose), not defective."""
    cfg = st.cfg
    judged_parts = [p for p in range(st.n) if st.verdict.get(p, ("ok",))[0] != "unknown"]
    n_defects = sum(1 for p in judged_parts if p in st.verdict)
    if len(judged_parts) >= cfg.min_parts_for_sanity and n_defects > cfg.max_defective_fraction * len(judged_parts):
        return f"{n_defects} of {len(judged_parts)} judged parts deviate: the twin is misaligned (pose failed?)"
    return ""


def _collect(st: JudgeState) -> list[PartVerdict]:
    out = []
    for part in st.model.parts:
        p = part.index
        ev = st.evidence[p]
        if p in st.verdict:
            verdict, score, mask, extra = st.verdict[p]
        else:
            agree = ev["valid_px"] - ev["farther_px"] - ev["nearer_px"]
            verdict, score, mask, extra = "ok", agree / max(ev["valid_px"], 1), np.zeros(st.shape, bool), {}
        ev = {**ev, **extra}
        ev.setdefault("reason", verdict)
        out.append(PartVerdict(p, part.name, part.type, verdict, float(np.clip(score, 0, 1)),
                               MappingProxyType(ev), mask))
    return out


def judge_parts(
    render: Render | None,
    frame: RGBDFrame,
    model: TwinModel,
    config: VerdictConfig | None = None,
    comparison: Comparison | None = None,
    compare_config: CompareConfig | None = None,
    sensor: SensorModel | None = None,
    local_fits: Sequence[LocalFit] = (),
    observed: Render | None = None,
    colour_tolerances: Mapping[int, float] | None = None,
    refit: Callable[[int], LocalFit | None] | None = None,
    occluder: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    unseen: UnseenFitter | None = None,
) -> list[PartVerdict]:
    """Judge every part of ``model`` in ``frame`` against the twin ``render`` at the estimated pose.

    Parameters
    ----------
    render : Render or None
        Twin rendered with ``model`` at the frame's estimated pose; ``None`` when the pose failed (all parts
        ``unknown``).
    frame : RGBDFrame
        Camera frame (lit, noisy, may contain occluders and a table).
    model : TwinModel
        The assembly; part ids of ``render`` index ``model.parts``.
    config : VerdictConfig, optional
    comparison : Comparison, optional
        Result of :func:`~twinspect.compare.compare_frame` for this pair, to reuse; computed with
        ``compare_config`` when ``None``.
    compare_config : CompareConfig, optional
        Settings of that comparison when it is computed here.
    sensor : SensorModel, optional
        The frame's depth sensor: each part's detection limits follow from it (recorded in the evidence as
        ``limits``); a deviation below them is not reported (the evidence's ``unresolved`` says which).
    local_fits : sequence of LocalFit
        Local best-fits of parts with a tolerance (:func:`~twinspect.pose.local.fit_parts_locally`; ``render``
        already shows the parts inside their tolerance where they are seen): a part beyond its tolerance is
        ``position`` with its measured offset, the others report their offset in the evidence.
    observed : Render, optional
        The twin with every fitted part where it is seen (the mask of a ``position`` verdict).
    colour_tolerances : mapping of part index to ΔE, optional
        Least colour tolerance of single parts (a station's teach-in: twice their good colour distance).
    refit : callable, optional
        ``refit(part) -> LocalFit``: a local best-fit of one part on demand; a part about to be called displaced
        that it finds confidently in place is not (:func:`~twinspect.inspect.logical.judge_missing_or_moved`).
    occluder : callable, optional
        ``occluder(points_cam, direction_cam) -> (n,) bool``: whether the twin at the frame's pose blocks the
        way from camera-space points to a light in a direction (:meth:`~twinspect.compare.light.ShadowCaster.
        occluded`). With it, a part whose colour fails is not a colour defect where the frame's shadows explain
        it (:mod:`~twinspect.inspect.shadows`); without it shadows are not reasoned about.
    unseen : UnseenFitter, optional
        Renders a part alone and refits it from its whole surface: a part out of sight at its place is looked
        for where it moved (:mod:`~twinspect.inspect.unseen`); without it such a part stays ``unknown``.

    Returns
    -------
    list of PartVerdict
        One per part, in part order. See the module docstring for the rules.
    """
    cfg = config or VerdictConfig()
    shape = frame.depth_mm.shape
    if render is None:
        return _unknown_all(model, shape, "no twin render (pose failed)", None)
    if render.part_id.shape != shape:
        raise FrameError(f"render is {render.part_id.shape} but the frame is {shape}")
    if render.part_id.size and int(render.part_id.max()) >= len(model.parts):
        raise ModelError(f"render has part id {int(render.part_id.max())} but model '{model.name}' has "
                         f"{len(model.parts)} parts: was it rendered from another model?")
    cmp = comparison if comparison is not None else compare_frame(render, frame, compare_config, sensor=sensor)
    reason = _assembly_unknown_reason(cmp, cfg)
    if reason:
        return _unknown_all(model, shape, reason, render)
    st = JudgeState(render, frame, model, cmp, cfg, sensor)
    st.colour_tolerances = dict(colour_tolerances or {})
    st.refit = None if refit is None else functools.cache(refit)  # one refit a part, whichever rule asks first
    st.occluder = occluder
    st.unseen = unseen
    _mark_unjudgeable(st)
    judge_local_fits(st, local_fits, observed)
    judge_missing_or_moved(st)
    judge_unseen_moves(st)
    judge_deformations(st)
    judge_cracks(st)
    judge_colors(st)
    reason = _misaligned_reason(st)
    if reason:
        return _unknown_all(model, shape, reason, render)
    return _collect(st)


def verdicts_to_annotations(
    verdicts: Sequence[PartVerdict],
    image_id: int,
    start_id: int = 1,
    model: TwinModel | None = None,
    categories: CategoryTree | None = None,
) -> list[DefectAnnotation]:
    """Defect annotations (predictions, with ``score``) of the defective parts; ``ok`` / ``unknown`` give none.

    Structural verdicts (``deformation``, ``crack``) are written as RLE masks of the defect region, logical
    ones (``existence``, ``position``, ``type``, ``color``) as polygons of the verdict's mask: the part's
    expected region, for ``position`` together with where it is seen (the geometry follows the category
    tree). Attributes: ``volume_cm3`` (deformation), ``depth_mm`` (crack), ``offset_mm`` (position),
    ``swapped_with`` (type, when the swap partner is known), expected and observed colours (type, color).

    Parameters
    ----------
    verdicts : sequence of PartVerdict
    image_id : int
        Id of the image the verdicts are for.
    start_id : int
        Id of the first annotation; the following ones count up.
    model : TwinModel, optional
        When given, each verdict's part must be the model's part of that index and name.
    categories : CategoryTree, optional
        Category tree (the default tree when ``None``).

    Returns
    -------
    list of DefectAnnotation
    """
    out: list[DefectAnnotation] = []
    next_id = int(start_id)
    for v in verdicts:
        if v.verdict not in VERDICTS:
            raise AnnotationError(f"part {v.part_name!r}: unknown verdict {v.verdict!r}; expected one of {VERDICTS}")
        if not v.is_defect:
            continue
        if model is not None:
            if not 0 <= v.part_index < len(model.parts) or model.parts[v.part_index].name != v.part_name:
                raise ModelError(f"verdict for part {v.part_index} ({v.part_name!r}) does not match model "
                                 f"'{model.name}'")
        if not np.any(v.mask):
            log.warning("part %s: %s verdict without pixels; no annotation written", v.part_name, v.verdict)
            continue
        ev = v.evidence
        attrs: dict[str, Any] = {}
        if v.verdict == "deformation" and ev.get("volume_cm3", 0) > 0:
            attrs["volume_cm3"] = float(ev["volume_cm3"])
        elif v.verdict == "crack" and ev.get("depth_mm", 0) > 0:
            attrs["depth_mm"] = float(ev["depth_mm"])
        elif v.verdict == "position" and "offset_mm" in ev:
            attrs["offset_mm"] = float(ev["offset_mm"])
        if v.verdict in ("type", "color"):
            for key in ("expected_color_rgb", "observed_color_rgb"):
                if key in ev:
                    attrs[key] = [int(c) for c in ev[key]]
            if v.verdict == "type" and ev.get("swapped_with"):
                attrs["swapped_with"] = str(ev["swapped_with"])
        out.append(build_annotation(v.mask, v.verdict, annotation_id=next_id, image_id=image_id,
                                    part=(v.part_index, v.part_name), attributes=attrs, score=float(v.score),
                                    categories=categories))
        next_id += 1
    return out
