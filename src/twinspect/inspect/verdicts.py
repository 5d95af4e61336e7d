"""Per-part verdicts from the twin comparison (paper §3.2 categories): ok, a defect category, or unknown.

For every part the render's part map gives the pixels where the part should be seen (its *expected* pixels);
the silhouette edge band is not judged, occluders are excluded. Decision order, first match wins:

1. ``unknown``: the whole assembly (no twin in view, too little valid depth, twin and frame disagree on most
   pixels or most parts come out defective: a failed pose) or the part (too few expected pixels in view, too
   few with valid depth).
2. ``existence`` / ``position``: much of the part's valid pixels see a surface farther than the twin. With a
   nearer region next to the part of about the same area and depth (the part, shifted or rotated) it is
   ``position``; without, and farther on most pixels by about the part's relief, ``existence`` (farther on
   most pixels but by much less than the relief: ``position``, the part sits lower; farther on a band wider
   than a crack with no displaced copy in view: ``position`` at score 0.5).
3. ``deformation``: a nearer region (extra material) of enough volume and height, owned by the part (most of
   its judged pixels lie on the part) and not explained by a neighbour's position.
4. ``crack``: a farther region (missing material) owned by the part, deep enough.
5. ``type`` / ``color``: geometry fine; the part's observed colour (white balance fitted on the whole
   assembly, or a reference part, never on the part itself) is far from its own nominal colour, and matches
   another interchangeable part's colour (``type``) or none (``color``).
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
from twinspect.compare.deviation import (
    delta_e,
    deviation_volume_mm3,
    fit_channel_gain,
    linear_to_srgb,
    rgb_to_lab,
    srgb_to_linear,
)
from twinspect.compare.regions import DefectRegion
from twinspect.core.errors import FrameError, ModelError
from twinspect.core.frame import RGBDFrame
from twinspect.render.base import Render

__all__ = ["VERDICTS", "Verdict", "VerdictConfig", "PartVerdict", "judge_parts", "verdicts_to_annotations"]

log = logging.getLogger(__name__)

Verdict = Literal["ok", "existence", "position", "type", "color", "deformation", "crack", "unknown"]
VERDICTS: tuple[str, ...] = ("ok", "existence", "position", "type", "color", "deformation", "crack", "unknown")
_STRUCTURAL = ("deformation", "crack")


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
        Farther on at least this fraction: the part is missing (unless a matching nearer region makes it
        ``position``).
    existence_min_relief_fraction : float
        ... and farther by at least this fraction of the part's relief over its surroundings.
    position_min_far_fraction : float
        Farther on at least this fraction starts the search for the part's displaced copy.
    position_search_mm : float
        The displaced copy lies within this distance of the expected silhouette, mm.
    position_area_ratio, position_depth_ratio : float
        Nearer and farther areas (and mean deviations) must agree within these factors.
    deformation_min_volume_cm3 : float
        Least extra volume of a deformation, cm^3 (the paper's test defects: 1 and 4 cm^3).
    deformation_min_height_mm : float
        Least mean height of extra material, mm.
    crack_min_depth_mm : float
        Least mean depth of missing material, mm (the paper's cracks: 3 and 10 mm deep).
    crack_max_width_mm : float
        Farther regions at most this wide are cracks at full score; wider ones score lower.
    color_tolerance_delta_e : float
        Observed-vs-nominal ΔE up to which a part's colour is its own (and matches another part's for
        ``type``).
    color_lightness_weight : float
        Weight of the L difference in these ΔE (< 1: shading-robust, chroma-weighted).
    type_match_ratio : float
        ``type`` needs ΔE to the other part at most this fraction of the ΔE to the own colour.
    type_area_tolerance : float
        Parts are interchangeable when their surface areas agree within this relative tolerance.
    gain_reference_part : int, optional
        Fit the white balance for part colours on this part (e.g. the plate); ``None`` = whole assembly.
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
    position_min_far_fraction: float = 0.1
    position_search_mm: float = 30.0
    position_area_ratio: float = 3.0
    position_depth_ratio: float = 3.0
    deformation_min_volume_cm3: float = 0.25
    deformation_min_height_mm: float = 2.0
    crack_min_depth_mm: float = 1.5
    crack_max_width_mm: float = 5.0
    color_tolerance_delta_e: float = 12.0
    color_lightness_weight: float = 0.5
    type_match_ratio: float = 0.5
    type_area_tolerance: float = 0.25
    gain_reference_part: int | None = None
    max_defective_fraction: float = 0.5
    min_parts_for_sanity: int = 4

    def __post_init__(self) -> None:
        for name in ("min_valid_fraction", "min_assembly_agreement", "existence_min_far_fraction",
                     "existence_min_relief_fraction", "position_min_far_fraction", "type_match_ratio",
                     "max_defective_fraction"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be a fraction in [0, 1], got {v!r}")
        for name in ("position_area_ratio", "position_depth_ratio"):
            if not getattr(self, name) >= 1.0:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("position_search_mm", "deformation_min_volume_cm3", "deformation_min_height_mm",
                     "crack_min_depth_mm", "crack_max_width_mm", "color_tolerance_delta_e",
                     "color_lightness_weight", "type_area_tolerance"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.min_expected_px < 1:
            raise ValueError(f"min_expected_px must be >= 1, got {self.min_expected_px!r}")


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
        ``occluded_px``, ``farther_px``, ``nearer_px``), ``mean_abs_depth_mm``, ``mean_delta_e``, colours
        and ΔE to the own and the best other colour, ``reason``, and per verdict ``volume_cm3``,
        ``depth_mm``, ``width_mm``, ``offset_mm``, ``swapped_with``.
    mask : (H, W) bool
        Affected pixels: the defect region(s) for ``deformation`` / ``crack``, the part's expected pixels
        for the logical verdicts and ``unknown``, none for ``ok``.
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


def _ramp(x: float, lo: float, hi: float) -> float:
    """0.5 at ``lo`` rising linearly to 1 at ``hi`` (clipped): the score of a measurement over a threshold."""
    if hi <= lo:
        return 1.0 if x >= lo else 0.5
    return float(0.5 + 0.5 * np.clip((x - lo) / (hi - lo), 0.0, 1.0))


def _disk(radius_px: int) -> np.ndarray:
    import cv2

    r = max(int(radius_px), 1)
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def _dilate(mask: np.ndarray, radius_px: float) -> np.ndarray:
    import cv2

    return cv2.dilate(mask.astype(np.uint8), _disk(round(radius_px))).astype(bool)


class _State:
    """Per-call working data of :func:`judge_parts` (not public)."""

    def __init__(self, render: Render, frame: RGBDFrame, model: TwinModel, cmp: Comparison, cfg: VerdictConfig):
        self.render, self.frame, self.model, self.cmp, self.cfg = render, frame, model, cmp, cfg
        self.n = len(model.parts)
        self.verdict: dict[int, tuple[str, float, np.ndarray, dict]] = {}
        self.claimed: set[int] = set()  # ids of regions explained by a verdict
        self._far_dist: np.ndarray | None = None
        k = frame.intrinsics
        self.focal_px = float(np.sqrt(k.fx * k.fy))
        self.evidence: list[dict[str, Any]] = []
        self.expected: list[np.ndarray] = []
        self.judged: list[np.ndarray] = []
        self.px_per_mm: list[float] = []
        for p in range(self.n):
            exp = render.part_id == p
            jud = cmp.judged_part_id == p
            self.expected.append(exp)
            self.judged.append(jud)
            z = render.depth_mm[exp]
            self.px_per_mm.append(self.focal_px / float(np.median(z)) if z.size else 0.0)
            self.evidence.append(self._part_evidence(p, exp, jud))

    def _part_evidence(self, p: int, exp: np.ndarray, jud: np.ndarray) -> dict[str, Any]:
        c = self.cmp
        valid = jud & c.usable
        with np.errstate(invalid="ignore"):
            mad = float(np.nanmean(c.depth.abs_mm[valid])) if valid.any() else float("nan")
            seen = jud & np.isfinite(c.delta_e)
            mde = float(np.mean(c.delta_e[seen])) if seen.any() else float("nan")
        return {
            "expected_px": int(exp.sum()),
            "judged_px": int(jud.sum()),
            "valid_px": int(valid.sum()),
            "occluded_px": int((jud & c.occluded).sum()),
            "farther_px": int((jud & c.farther).sum()),
            "nearer_px": int((jud & c.nearer).sum()),
            "mean_abs_depth_mm": mad,
            "mean_delta_e": mde,
            "depth_threshold_mm": c.depth_threshold_mm,
        }

    def decide(self, p: int, verdict: str, score: float, mask: np.ndarray, **extra: Any) -> None:
        self.verdict[p] = (verdict, float(np.clip(score, 0.0, 1.0)), mask, extra)

    def width_mm(self, mask: np.ndarray, p: int) -> float:
        """Width of the widest farther blob within ``mask`` (twice its largest inscribed radius), mm at part p."""
        if self._far_dist is None:
            import cv2

            self._far_dist = cv2.distanceTransform(self.cmp.farther.astype(np.uint8), cv2.DIST_L2, 3)
        if not mask.any():
            return 0.0
        return 2.0 * float(self._far_dist[mask].max()) / max(self.px_per_mm[p], 1e-9)

    def relief_mm(self, p: int) -> float:
        """How far the part stands out of the twin around it (median depth of a ring minus the part's), mm."""
        exp = self.expected[p]
        ring_px = max(3.0, 3.0 * self.px_per_mm[p])
        ring = _dilate(exp, ring_px) & ~exp & self.render.mask
        if not ring.any() or not exp.any():
            return float("nan")
        return float(np.median(self.render.depth_mm[ring]) - np.median(self.render.depth_mm[exp]))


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

    st = _State(render, frame, model, cmp, cfg)
    for p in range(st.n):
        ev = st.evidence[p]
        if ev["judged_px"] < cfg.min_expected_px:
            st.decide(p, "unknown", 0.0, st.expected[p], reason=f"{ev['judged_px']} judged pixels in view")
        elif ev["valid_px"] < cfg.min_valid_fraction * ev["judged_px"]:
            st.decide(p, "unknown", 0.0, st.expected[p],
                      reason=f"valid unoccluded depth on {ev['valid_px']} of {ev['judged_px']} pixels")
    _judge_missing_or_moved(st)
    _judge_deformations(st)
    _judge_cracks(st)
    _judge_colors(st)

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


def _judge_missing_or_moved(st: _State) -> None:
    cfg, cmp = st.cfg, st.cmp
    nearer = cmp.regions_of("nearer")
    order = sorted(range(st.n), key=lambda p: -st.evidence[p]["farther_px"] / max(st.evidence[p]["valid_px"], 1))
    for p in order:
        ev = st.evidence[p]
        if p in st.verdict or ev["valid_px"] == 0:
            continue
        far = st.judged[p] & cmp.farther
        n_far = int(far.sum())
        far_frac = n_far / ev["valid_px"]
        if far_frac < cfg.position_min_far_fraction or n_far < cfg.compare.min_region_px:
            continue
        far_dev = float(np.nanmean(cmp.depth.abs_mm[far]))
        zone = _dilate(st.expected[p], cfg.position_search_mm * st.px_per_mm[p])
        # the displaced part: nearer regions in reach, about as far in front of the twin as the part is missing
        matched = [
            r for r in nearer
            if id(r) not in st.claimed and (r.mask & zone).any()
            and 1 / cfg.position_depth_ratio <= r.mean_deviation / max(far_dev, 1e-6) <= cfg.position_depth_ratio
        ]
        near_area = sum(r.judged_px for r in matched)
        relief = st.relief_mm(p)
        common = {"far_fraction": far_frac, "farther_mean_mm": far_dev, "relief_mm": relief}
        if matched and 1 / cfg.position_area_ratio <= near_area / n_far <= cfg.position_area_ratio:
            observed = (st.expected[p] & ~far) | np.logical_or.reduce([r.mask for r in matched])
            offset_mm = _centroid_distance_px(st.expected[p], observed) / max(st.px_per_mm[p], 1e-9)
            st.claimed.update(id(r) for r in matched)
            sim = min(near_area, n_far) / max(near_area, n_far)
            st.decide(p, "position", 0.5 + 0.5 * sim, st.expected[p], offset_mm=offset_mm,
                      matched_nearer_px=int(near_area), **common,
                      reason=f"farther on {far_frac:.0%} with a matching nearer region next to it")
        elif far_frac >= cfg.existence_min_far_fraction:
            if np.isfinite(relief) and relief > 0 and far_dev < cfg.existence_min_relief_fraction * relief:
                st.decide(p, "position", _ramp(far_frac, cfg.existence_min_far_fraction, 1.0), st.expected[p],
                          offset_mm=far_dev, **common,
                          reason=f"farther by {far_dev:.1f} mm only (relief {relief:.1f} mm): sits lower")
            else:
                st.decide(p, "existence", _ramp(far_frac, cfg.existence_min_far_fraction, 1.0), st.expected[p],
                          **common, reason=f"surface behind the part seen on {far_frac:.0%} of its pixels")
        elif st.width_mm(far, p) > cfg.crack_max_width_mm:
            # too wide for a crack, too little for a missing part: displaced, its copy not seen (outside the
            # twin's silhouette, or occluded)
            st.decide(p, "position", 0.5, st.expected[p], **common, width_mm=st.width_mm(far, p),
                      reason=f"farther on {far_frac:.0%} in a wide band; the displaced part is not seen")
        if p in st.verdict:
            st.claimed.update(id(r) for r in cmp.regions_of("farther") if r.main_part == p)


def _centroid_distance_px(a: np.ndarray, b: np.ndarray) -> float:
    ya, xa = np.nonzero(a)
    yb, xb = np.nonzero(b)
    if ya.size == 0 or yb.size == 0:
        return 0.0
    return float(np.hypot(xa.mean() - xb.mean(), ya.mean() - yb.mean()))


def _judge_deformations(st: _State) -> None:
    cfg, cmp = st.cfg, st.cmp
    found: dict[int, list[tuple[DefectRegion, float]]] = {}
    for r in cmp.regions_of("nearer"):
        p = r.main_part
        if id(r) in st.claimed or p < 0 or p in st.verdict:
            continue
        vol_cm3 = deviation_volume_mm3(r.mask, cmp.depth.abs_mm, st.render.depth_mm, st.frame.intrinsics) / 1000
        if vol_cm3 >= cfg.deformation_min_volume_cm3 and r.mean_deviation >= cfg.deformation_min_height_mm:
            found.setdefault(p, []).append((r, vol_cm3))
    for p, items in found.items():
        vol = sum(v for _, v in items)
        height = max(r.max_deviation for r, _ in items)
        mask = np.logical_or.reduce([r.mask for r, _ in items])
        st.claimed.update(id(r) for r, _ in items)
        st.decide(p, "deformation", _ramp(vol, cfg.deformation_min_volume_cm3, 4 * cfg.deformation_min_volume_cm3),
                  mask, volume_cm3=vol, height_mm=height, region_px=int(mask.sum()),
                  reason=f"extra material of {vol:.2f} cm3, up to {height:.1f} mm nearer")


def _judge_cracks(st: _State) -> None:
    cfg, cmp = st.cfg, st.cmp
    regions = [r for r in cmp.regions_of("farther") if id(r) not in st.claimed and r.main_part >= 0]
    found: dict[int, list[tuple[DefectRegion, float]]] = {}
    for r in regions:
        p = r.main_part
        if p in st.verdict or r.parts[p] < 0.5 * r.judged_px or r.mean_deviation < cfg.crack_min_depth_mm:
            continue
        found.setdefault(p, []).append((r, st.width_mm(r.mask, p)))
    for p, items in found.items():
        depth = max(r.mean_deviation for r, _ in items)
        width = max(w for _, w in items)
        mask = np.logical_or.reduce([r.mask for r, _ in items])
        score = _ramp(depth, cfg.crack_min_depth_mm, 3 * cfg.crack_min_depth_mm)
        if width > cfg.crack_max_width_mm:
            score *= 0.7
        st.claimed.update(id(r) for r, _ in items)
        st.decide(p, "crack", score, mask, depth_mm=depth, width_mm=width, region_px=int(mask.sum()),
                  reason=f"missing material {depth:.1f} mm deep, {width:.1f} mm wide")


def _median_linear(rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    return np.median(srgb_to_linear(rgb[mask]), axis=0)


def _judge_colors(st: _State) -> None:
    cfg, cmp, render, frame, model = st.cfg, st.cmp, st.render, st.frame, st.model
    if cfg.gain_reference_part is not None:
        if not 0 <= cfg.gain_reference_part < st.n:
            raise ModelError(f"gain_reference_part {cfg.gain_reference_part} is not a part of '{model.name}'")
        ref = st.judged[cfg.gain_reference_part] & cmp.agreeing
        gain = fit_channel_gain(render.rgb, frame.rgb, ref) if ref.any() else cmp.gain_rgb
    else:
        gain = cmp.gain_rgb if cfg.compare.color_mode == "normalized" else fit_channel_gain(
            render.rgb, frame.rgb, cmp.agreeing & (cmp.judged_part_id >= 0))
    areas = np.bincount(model.face_part, weights=model.face_areas_mm2, minlength=st.n)
    # reference colours: the twin's albedo where the part is seen, else its nominal colour
    ref_lab = np.zeros((st.n, 3), np.float32)
    for q, part in enumerate(model.parts):
        if st.judged[q].any():
            ref_lab[q] = rgb_to_lab(_median_linear(render.rgb, st.judged[q]), linear=True)
        else:
            ref_lab[q] = rgb_to_lab(np.asarray(part.color_rgb, np.uint8))
    observed_lab: dict[int, np.ndarray] = {}
    best_of: dict[int, int] = {}
    w = cfg.color_lightness_weight
    for p in range(st.n):
        if p in st.verdict:
            continue
        px = st.judged[p] & ~cmp.occluded & ~cmp.nearer & ~cmp.farther
        if np.count_nonzero(px) < cfg.min_expected_px:
            continue
        obs_lin = np.clip(_median_linear(frame.rgb, px) / gain, 0.0, 1.0)
        obs_lab = rgb_to_lab(obs_lin.astype(np.float32), linear=True)
        observed_lab[p] = obs_lab
        de_own = float(delta_e(obs_lab, ref_lab[p], w))
        part = model.parts[p]
        cands = [q for q in range(st.n) if q != p and model.parts[q].type != part.type
                 and abs(areas[q] - areas[p]) <= cfg.type_area_tolerance * max(areas[p], 1e-9)]
        de_other = {q: float(delta_e(obs_lab, ref_lab[q], w)) for q in cands}
        best = min(de_other, key=de_other.get) if de_other else None
        obs_rgb = [int(round(v)) for v in np.clip(255 * linear_to_srgb(obs_lin), 0, 255)]
        exp_rgb = [int(c) for c in part.color_rgb]
        info = {"observed_color_rgb": obs_rgb, "expected_color_rgb": exp_rgb, "delta_e_own": de_own,
                "white_balance_gain": [float(g) for g in gain]}
        if best is not None:
            info.update(best_match_part=model.parts[best].name, delta_e_best_match=de_other[best])
        st.evidence[p].update(info)
        tol = cfg.color_tolerance_delta_e
        if de_own <= tol:
            continue
        if best is not None and de_other[best] <= tol and de_other[best] <= cfg.type_match_ratio * de_own:
            best_of[p] = best
            st.decide(p, "type", _ramp(de_own - de_other[best], 0.0, 2 * tol), st.expected[p],
                      reason=f"colour matches {model.parts[best].name} (ΔE {de_other[best]:.1f}) not its own "
                             f"(ΔE {de_own:.1f})")
        else:
            st.decide(p, "color", _ramp(de_own, tol, 3 * tol), st.expected[p],
                      reason=f"colour ΔE {de_own:.1f} from its own, matches no other part")
    for p, q in best_of.items():
        if best_of.get(q) == p:  # each shows the other's colour: a swap
            verdict, score, mask, extra = st.verdict[p]
            st.verdict[p] = (verdict, score, mask, {**extra, "swapped_with": model.parts[q].name})


def verdicts_to_annotations(
    verdicts: Sequence[PartVerdict],
    image_id: int,
    start_id: int = 1,
    model: TwinModel | None = None,
    categories: CategoryTree | None = None,
) -> list[DefectAnnotation]:
    """Defect annotations (predictions, with ``score``) of the defective parts; ``ok`` / ``unknown`` give none.

    Structural verdicts (``deformation``, ``crack``) are written as RLE masks of the defect region, logical
    ones (``existence``, ``position``, ``type``, ``color``) as polygons of the part's expected region
    (the geometry follows the category tree). Attributes: ``volume_cm3`` (deformation), ``depth_mm`` (crack),
    ``offset_mm`` (position), ``swapped_with`` (type, when the swap partner is known), expected and observed
    colours (type, color).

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
