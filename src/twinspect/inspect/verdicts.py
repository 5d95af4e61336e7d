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
5. ``type`` / ``color``: geometry fine; the part's apparent albedo under the frame's shading (gain and
   highlight fitted over all parts, robustly, with saturated channels as bounds:
   :mod:`~twinspect.compare.shading`) is far from its own colour, and matches another interchangeable part's
   (``type``) or none (``color``).
6. ``ok``.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Literal

import numpy as np

from twinspect.annotations.categories import CategoryTree
from twinspect.annotations.io import build_annotation
from twinspect.annotations.schema import DefectAnnotation
from twinspect.cad.model import TwinModel
from twinspect.compare.comparison import CompareConfig, Comparison, compare_frame
from twinspect.compare.shading import ColorSpace
from twinspect.core.errors import FrameError, ModelError
from twinspect.core.frame import RGBDFrame
from twinspect.inspect.judging import JudgeState
from twinspect.inspect.logical import judge_colors, judge_missing_or_moved
from twinspect.inspect.structural import judge_cracks, judge_deformations
from twinspect.render.base import Render

__all__ = ["VERDICTS", "Verdict", "VerdictConfig", "PartVerdict", "judge_parts", "verdicts_to_annotations"]

log = logging.getLogger(__name__)

Verdict = Literal["ok", "existence", "position", "type", "color", "deformation", "crack", "unknown"]
VERDICTS: tuple[str, ...] = ("ok", "existence", "position", "type", "color", "deformation", "crack", "unknown")
@dataclass(frozen=True)
class VerdictConfig:
    """Thresholds of :func:`judge_parts` (units in the names; fractions are of a part's valid pixels).

    Parameters
    ----------
    compare : CompareConfig
        Depth / colour thresholds, morphology, occlusion and edge band of the comparison.
    min_expected_px : int
        A part with fewer judged pixels in view is ``unknown``.
    min_valid_fraction : float
        A part (or the assembly) with fewer valid, unoccluded pixels than this fraction of its judged pixels
        is ``unknown``.
    min_assembly_agreement : float
        When fewer of the assembly's valid pixels agree in depth, the pose is taken as failed: all ``unknown``.
    existence_min_far_fraction : float
        Farther on at least this fraction (without the nearer pixels of a displaced copy): the part is missing.
    existence_min_relief_fraction : float
        ... and farther by at least this fraction of the part's relief over its surroundings.
    position_min_area_mm2 : float
        Least farther area on a part to look for its displaced copy, and least nearer area of that copy, mm^2.
    position_min_near_ratio : float
        The copy's nearer pixels must number at least this fraction of the part's farther pixels (a missing
        part shows almost none; a shifted or rotated one about as many as it vacates).
    position_max_near_ratio : float
        ... and at most this multiple (more nearer than farther is extra material: a deformation, or a
        neighbour's).
    position_min_height_fraction : float
        Nearer pixels outside the part count for the copy when nearer by at least this fraction of the part's
        relief (the part's top over the surface it now covers).
    position_search_mm : float
        The displaced copy lies within this distance of the expected silhouette, mm.
    position_close_mm : float
        The position mask (expected region and the copy) is closed by this radius, mm: the blind band between
        the two where the tolerance grows at the silhouette.
    deformation_min_volume_cm3 : float
        Least extra volume of a deformation, cm^3 (the paper's test defects: 1 and 4 cm^3).
    deformation_min_height_mm : float
        Least mean height of extra material, mm.
    deformation_grow_mm : float
        A deformation's region grows into adjacent pixels nearer by more than this (its base), mm.
    deformation_continuity_mm : float
        Beyond the twin's silhouette a deformation extends over the continuous surface it is seen on:
        neighbouring pixels whose depths differ by less than this, mm (more is a jump to the background).
    crack_min_area_mm2 : float
        Least area of a farther component to be a crack, mm^2 (a 2 mm wide crack across an 18 mm part:
        ~36 mm^2 in view; noise and pose error leave single pixels).
    crack_min_depth_mm : float
        Least mean depth of missing material, mm (the paper's cracks: 3 and 10 mm deep).
    crack_max_width_mm : float
        Farther regions at most this wide are cracks at full score; wider ones score lower.
    crack_grow_mm : float
        A crack grows into adjacent pixels of the part farther by more than this, or without depth (its walls
        and the dropouts at a deep slot's edges), mm.
    defect_grow_mm : float
        How far (mm) deformation and crack regions grow into their rim.
    color_tolerance_delta_e : float
        Observed-vs-nominal ΔE up to which a part's colour is its own (and matches another part's for
        ``type``).
    color_lightness_weight : float
        Weight of the L difference in these ΔE (1 = CIE76; the shading fit already models lightness).
    color_space : {"srgb", "linear"}
        Space of the shading fit (:mod:`~twinspect.compare.shading`): ``"srgb"`` when shading acts on
        display values (tone-mapped cameras, our simulator), ``"linear"`` for a radiometrically linear camera.
    color_normal_tolerance_deg : float
        Colours are measured on pixels whose twin normal is within this angle of the assembly's dominant
        orientation (same incidence: same shading).
    min_color_px : int
        A part with fewer such pixels is not judged for colour.
    color_max_highlight : float
        Largest neutral highlight of the shading fit, relative to the albedo scale.
    type_match_ratio : float
        ``type`` needs ΔE to the other part at most this fraction of the ΔE to the own colour.
    type_area_tolerance : float
        Parts are interchangeable when their surface areas agree within this relative tolerance.
    gain_reference_part : int, optional
        Fit the shading for part colours on this part only (e.g. the plate; then without highlight);
        ``None`` = all parts, robustly.
    max_defective_fraction, min_parts_for_sanity : float, int
        When at least ``min_parts_for_sanity`` parts are judged and more than this fraction of them come out
        defective, the twin is taken as misaligned (a failed pose) and every part is ``unknown``.
    """

    compare: CompareConfig = field(default_factory=CompareConfig)
    min_expected_px: int = 30
    min_valid_fraction: float = 0.3
    min_assembly_agreement: float = 0.5
    existence_min_far_fraction: float = 0.6
    existence_min_relief_fraction: float = 0.5
    position_min_area_mm2: float = 5.0
    position_min_near_ratio: float = 0.1
    position_max_near_ratio: float = 4.0
    position_min_height_fraction: float = 0.5
    position_search_mm: float = 8.0
    position_close_mm: float = 2.0
    deformation_min_volume_cm3: float = 0.25
    deformation_min_height_mm: float = 2.0
    deformation_grow_mm: float = 0.6
    deformation_continuity_mm: float = 4.0
    crack_min_area_mm2: float = 4.0
    crack_min_depth_mm: float = 1.5
    crack_max_width_mm: float = 5.0
    crack_grow_mm: float = 0.6
    defect_grow_mm: float = 1.5
    color_tolerance_delta_e: float = 20.0
    color_lightness_weight: float = 1.0
    color_space: ColorSpace = "srgb"
    color_normal_tolerance_deg: float = 15.0
    min_color_px: int = 30
    color_max_highlight: float = 0.6
    type_match_ratio: float = 0.5
    type_area_tolerance: float = 0.25
    gain_reference_part: int | None = None
    max_defective_fraction: float = 0.5
    min_parts_for_sanity: int = 4

    def __post_init__(self) -> None:
        for name in ("min_valid_fraction", "min_assembly_agreement", "existence_min_far_fraction",
                     "existence_min_relief_fraction", "position_min_near_ratio", "position_min_height_fraction",
                     "type_match_ratio", "max_defective_fraction"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be a fraction in [0, 1], got {v!r}")
        if self.position_max_near_ratio < self.position_min_near_ratio:
            raise ValueError(f"position_max_near_ratio {self.position_max_near_ratio!r} is below "
                             f"position_min_near_ratio {self.position_min_near_ratio!r}")
        for name in ("position_min_area_mm2", "position_search_mm", "position_close_mm",
                     "deformation_min_volume_cm3", "deformation_min_height_mm", "deformation_grow_mm",
                     "deformation_continuity_mm",
                     "crack_min_area_mm2", "crack_min_depth_mm", "crack_max_width_mm", "crack_grow_mm",
                     "defect_grow_mm", "color_tolerance_delta_e", "color_lightness_weight",
                     "color_normal_tolerance_deg", "color_max_highlight", "type_area_tolerance"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.min_expected_px < 1:
            raise ValueError(f"min_expected_px must be >= 1, got {self.min_expected_px!r}")
        if self.min_color_px < 1:
            raise ValueError(f"min_color_px must be >= 1, got {self.min_color_px!r}")
        if self.color_space not in ("srgb", "linear"):
            raise ValueError(f"color_space must be 'srgb' or 'linear', got {self.color_space!r}")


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


def judge_parts(
    render: Render | None,
    frame: RGBDFrame,
    model: TwinModel,
    config: VerdictConfig | None = None,
    comparison: Comparison | None = None,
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
        ``config.compare`` when ``None``.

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
    cmp = comparison if comparison is not None else compare_frame(render, frame, cfg.compare)

    judged_any = cmp.judged_part_id >= 0
    n_judged = int(judged_any.sum())
    n_usable = int((judged_any & cmp.usable).sum())
    if n_judged < cfg.min_expected_px:
        return _unknown_all(model, shape, "the twin is not in view (pose failed?)", render)
    if n_usable < cfg.min_valid_fraction * n_judged:
        return _unknown_all(model, shape, f"valid unoccluded depth on {n_usable} of {n_judged} twin pixels", render)
    agreement = int((judged_any & cmp.agreeing).sum()) / n_usable
    if agreement < cfg.min_assembly_agreement:
        return _unknown_all(model, shape, f"depth agrees on only {agreement:.0%} of the twin (pose failed?)", render)

    st = JudgeState(render, frame, model, cmp, cfg)
    for p in range(st.n):
        ev = st.evidence[p]
        if ev["judged_px"] < cfg.min_expected_px:
            st.decide(p, "unknown", 0.0, st.expected[p], reason=f"{ev['judged_px']} judged pixels in view")
        elif ev["valid_px"] < cfg.min_valid_fraction * ev["judged_px"]:
            st.decide(p, "unknown", 0.0, st.expected[p],
                      reason=f"valid unoccluded depth on {ev['valid_px']} of {ev['judged_px']} pixels")
    judge_missing_or_moved(st)
    judge_deformations(st)
    judge_cracks(st)
    judge_colors(st)

    judged_parts = [p for p in range(st.n) if st.verdict.get(p, ("ok",))[0] != "unknown"]
    n_defects = sum(1 for p in judged_parts if p in st.verdict)
    if len(judged_parts) >= cfg.min_parts_for_sanity and n_defects > cfg.max_defective_fraction * len(judged_parts):
        return _unknown_all(model, shape, f"{n_defects} of {len(judged_parts)} judged parts deviate: "
                            "the twin is misaligned (pose failed?)", render)

    out = []
    for part in model.parts:
        p = part.index
        ev = st.evidence[p]
        if p in st.verdict:
            verdict, score, mask, extra = st.verdict[p]
        else:
            agree = ev["valid_px"] - ev["farther_px"] - ev["nearer_px"]
            verdict, score, mask, extra = "ok", agree / max(ev["valid_px"], 1), np.zeros(shape, bool), {}
        ev = {**ev, **extra}
        ev.setdefault("reason", verdict)
        out.append(PartVerdict(p, part.name, part.type, verdict, float(np.clip(score, 0, 1)),
                               MappingProxyType(ev), mask))
    return out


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
            raise ValueError(f"part {v.part_name!r}: unknown verdict {v.verdict!r}; expected one of {VERDICTS}")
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
