"""Compare one frame with the twin's render: deviation maps, thresholds and regions in one result."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from twinspect.compare.deviation import (
    ColorMode,
    DepthDeviation,
    color_deviation,
    depth_deviation,
    fit_channel_gain,
)
from twinspect.compare.regions import (
    DefectRegion,
    clean_mask,
    find_regions,
    opening_px,
    part_interiors,
    robust_threshold,
)
from twinspect.compare.tolerances import depth_bounds, depth_candidates, occluders
from twinspect.core.config import check_choice, check_fractions, check_ints, check_non_negative, check_positive
from twinspect.core.errors import ConfigError, FrameError
from twinspect.core.frame import RGBDFrame
from twinspect.render.base import Render
from twinspect.sensor.model import SensorModel, blob_side_px

__all__ = ["CompareConfig", "Comparison", "compare_frame"]


@dataclass(frozen=True)
class CompareConfig:
    """Thresholds and filters of :func:`compare_frame`.

    Parameters
    ----------
    depth_threshold_mm : float, optional
        Depth deviation that counts as nearer/farther, mm; ``None`` = from the frame's own noise
        (:func:`~twinspect.compare.regions.robust_threshold` over the agreeing twin pixels, ``noise_k``
        robust standard deviations, clipped to ``[depth_floor_mm, depth_ceiling_mm]``; with a sensor model whose
        noise at the twin's median range is ``s``, to ``[max(depth_floor_mm, noise_k s), max(depth_ceiling_mm,
        noise_k * max_spread_noise_ratio * s)]``: the sensor's own noise is the least a deviation must exceed,
        and the twin may disagree with a real part by up to a few times it before that is taken for a bad fit).
    max_spread_noise_ratio : float
        How many times the sensor's noise the residual spread may reach for the automatic threshold (see above;
        the pose check uses the same allowance, :class:`~twinspect.pose.settings.ICPConfig`).
    delta_e_threshold : float, optional
        ΔE that counts as a colour deviation; ``None`` = from the noise, clipped to
        ``[delta_e_floor, delta_e_ceiling]``.
    noise_k : float
        Robust standard deviations above the median for automatic thresholds.
    pose_tolerance_mm : float
        Expected pose misalignment, mm: the farther (nearer) threshold of a pixel grows by how much farther
        (nearer) the twin's depth gets within ``ceil(pose_tolerance_mm * f / Z)`` pixels
        (:func:`~twinspect.compare.regions.shift_deviation_bounds_mm`: the deviation such a shift can cause on
        slopes, at creases and steps, in each direction). With a sensor model it grows to the residuals' robust
        spread where that is larger (up to ``max_spread_noise_ratio`` times the sensor noise).
    seen_range_cap : bool
        That allowance, and the edge band's, never exceed how much farther (nearer) than the pixel the frame itself
        shows around it within the shift (a shifted twin shows the frame's own depths a shift away): a pit or a
        ridge of the CAD that the frame shows as a flat surface deviates. False: the twin's bounds alone.
    color_mode : {"lab", "normalized"}
        ΔE of :func:`~twinspect.compare.deviation.color_deviation`; ``"normalized"`` fits one white-balance
        gain over all agreeing twin pixels (a per-part gain would hide whole-part colour defects).
    lightness_weight : float
        Weight of the L difference in ΔE (1 = CIE76).
    occlusion_mm : float
        Nearer than the twin by more than this (mm) is an occluder, not extra material
        (:func:`~twinspect.compare.deviation.occlusion_mask`). Measured along the viewing ray, so it must
        exceed the largest deformation to detect *seen obliquely over a lower surface*: a 22 mm tall blob on a
        coil 12 mm above the plate, seen at 50 deg elevation over the plate, deviates by about 45 mm.
    occlusion_margin_px : int
        Dilation of the occluder mask, px.
    occluder_attached_share : float or None
        An occluder whose border with the twin's agreeing surface continues that surface's depth (within the
        noise threshold) on this share of it is taken for material grown out of the twin (a blob hanging over a
        surface far below), not an occluder (:func:`~twinspect.compare.deviation.occlusion_mask`); only where the
        frame shows no edge band (a sensor that bleeds depth across edges ramps every occluder's border); None:
        off.
    edge_band_px : int
        Band along every part's silhouette that is not judged, px.
    silhouette_band_px : int, optional
        Band along the twin's depth edges (its silhouette, and steps of more than ``silhouette_jump_mm`` where a
        part stands in front of another) where depth and colour candidates are dropped, px, because the sensor's
        depth edges bleed across there (Kinect-class sensors: a few px). ``None`` = measured on the frame
        (:func:`~twinspect.compare.regions.silhouette_bleed_band_px`, at most ``max_silhouette_band_px``; 0 where
        the edges do not bleed, as on the synthetic sensor); 0 = off.
    max_silhouette_band_px : int
        Widest band the measurement may return, px.
    silhouette_jump_mm : float
        Depth step between neighbouring twin pixels that counts as an occluding edge for the band, mm.
    open_px, close_px : int
        Morphological opening / closing radii of the candidate masks, px.
    min_region_px : int, optional
        Fewest pixels of a region; None: what the frame resolves, the larger of the smallest region the opening
        leaves (its structuring element, :func:`~twinspect.compare.regions.opening_px`: the 5 px cross of radius
        1) and the smallest extra material the sensor model resolves (``(lateral + 1)^2`` px with a lateral
        resolution of ``1 + band`` px: :func:`~twinspect.sensor.model.detection_limits`).
    """

    depth_threshold_mm: float | None = None
    delta_e_threshold: float | None = None
    noise_k: float = 4.0
    depth_floor_mm: float = 1.0
    depth_ceiling_mm: float = 5.0
    max_spread_noise_ratio: float = 4.0
    delta_e_floor: float = 8.0
    delta_e_ceiling: float = 25.0
    pose_tolerance_mm: float = 0.5
    seen_range_cap: bool = True
    color_mode: ColorMode = "normalized"
    lightness_weight: float = 1.0
    occlusion_mm: float = 60.0
    occlusion_margin_px: int = 2
    occluder_attached_share: float | None = 0.5
    edge_band_px: int = 2
    silhouette_band_px: int | None = None
    max_silhouette_band_px: int = 6
    silhouette_jump_mm: float = 10.0
    open_px: int = 1
    close_px: int = 1
    min_region_px: int | None = None

    def __post_init__(self) -> None:
        check_positive(self, "depth_threshold_mm", "delta_e_threshold", allow_none=True)
        check_non_negative(self, "noise_k", "pose_tolerance_mm", "lightness_weight", "occlusion_mm", "depth_floor_mm",
                           "depth_ceiling_mm", "delta_e_floor", "delta_e_ceiling", "silhouette_jump_mm",
                           "max_spread_noise_ratio")
        if self.depth_floor_mm > self.depth_ceiling_mm or self.delta_e_floor > self.delta_e_ceiling:
            raise ConfigError("CompareConfig: threshold floors must not exceed their ceilings, got depth "
                              f"{self.depth_floor_mm}-{self.depth_ceiling_mm} mm, ΔE "
                              f"{self.delta_e_floor}-{self.delta_e_ceiling}")
        check_ints(self, "silhouette_band_px", allow_none=True)
        check_ints(self, "min_region_px", minimum=1, allow_none=True)
        check_ints(self, "occlusion_margin_px", "edge_band_px", "max_silhouette_band_px", "open_px", "close_px")
        check_choice(self, "color_mode", ("lab", "normalized"))
        if self.occluder_attached_share is not None:
            check_fractions(self, "occluder_attached_share")


@dataclass(frozen=True, eq=False)
class Comparison:
    """Everything :func:`compare_frame` derives from a (render, frame) pair.

    Attributes
    ----------
    depth : DepthDeviation
        ``abs_mm``, ``signed_mm`` (frame - render) and ``valid`` maps.
    delta_e : (H, W) float32
        Colour deviation over the twin's unoccluded pixels; NaN elsewhere.
    occluded : (H, W) bool
        Occluder pixels and don't-care pixels (``ignored``), excluded from all judging.
    judged_part_id : (H, W) int16
        Part map without the silhouette edge band (-1 = not judged).
    usable : (H, W) bool
        Twin pixels with valid depth that are not occluded (edge band included).
    farther_tolerance_mm, nearer_tolerance_mm : (H, W) float32
        Per-pixel thresholds of ``signed_mm`` (farther: ``signed > farther_tolerance_mm``; nearer:
        ``signed < -nearer_tolerance_mm``): ``depth_threshold_mm`` plus the pose-misalignment allowance.
    nearer, farther, color : (H, W) bool
        Cleaned candidate masks (opened: features narrower than ``2 * open_px + 1`` px are gone).
    nearer_raw, farther_raw : (H, W) bool
        The depth candidates before cleaning: usable pixels nearer / farther than their tolerance (thin
        defects such as a 2 mm crack seen from 450 mm, 2-3 px wide, survive only here).
    regions : tuple of DefectRegion
        Connected regions of the three candidate masks.
    depth_threshold_mm, delta_e_threshold : float
        Thresholds used (given or automatic).
    gain_rgb : (3,) float64
        White-balance gain fitted in linear RGB (ones in ``"lab"`` mode).
    ignored : (H, W) bool or None
        Twin pixels in a don't-care region of the model (not judged); all False when it has none.
    silhouette_band_px : int
        Width of the depth-bleeding band along the twin's depth edges whose candidates were dropped (0 = none).
    edge_band : (H, W) bool or None
        That band's pixels (None when there is none).
    nearer_unbanded : (H, W) bool or None
        ``nearer_raw`` before the band was dropped (None when there is no band): a displaced part's copy next to
        its place lies in the band (a missing part has nothing there to bleed).
    silhouette_jump_mm : float
        The depth step between neighbours that was an edge of the twin for the band (``CompareConfig``'s).
    part_depth_thresholds_mm : mapping of part index to mm or None
        The parts' own depth thresholds where they replaced ``depth_threshold_mm`` (``compare_frame``'s).
    """

    depth: DepthDeviation
    delta_e: np.ndarray
    occluded: np.ndarray
    judged_part_id: np.ndarray
    usable: np.ndarray
    farther_tolerance_mm: np.ndarray
    nearer_tolerance_mm: np.ndarray
    nearer: np.ndarray
    farther: np.ndarray
    color: np.ndarray
    nearer_raw: np.ndarray
    farther_raw: np.ndarray
    regions: tuple[DefectRegion, ...]
    depth_threshold_mm: float
    delta_e_threshold: float
    gain_rgb: np.ndarray
    ignored: np.ndarray | None = None
    silhouette_band_px: int = 0
    edge_band: np.ndarray | None = None
    nearer_unbanded: np.ndarray | None = None
    silhouette_jump_mm: float = CompareConfig.silhouette_jump_mm
    part_depth_thresholds_mm: Mapping[int, float] | None = None

    @property
    def depth_judgeable(self) -> np.ndarray:
        """(H, W) bool: usable twin pixels whose depth can deviate: outside the sensor's edge band and where the
        farther tolerance is finite (not at a silhouette the pose tolerance spans)."""
        m = self.usable & np.isfinite(self.farther_tolerance_mm)
        return m if self.edge_band is None else m & ~self.edge_band

    @property
    def agreeing(self) -> np.ndarray:
        """(H, W) bool: usable twin pixels whose depth agrees within tolerance."""
        s = self.depth.signed_mm
        with np.errstate(invalid="ignore"):
            return self.usable & (s <= self.farther_tolerance_mm) & (s >= -self.nearer_tolerance_mm)

    @property
    def depth_tolerance_mm(self) -> np.ndarray:
        """(H, W) float32: the larger of the farther and nearer tolerances."""
        return np.maximum(self.farther_tolerance_mm, self.nearer_tolerance_mm)

    def regions_of(self, kind: str) -> list[DefectRegion]:
        """The regions of one kind (``"nearer"``, ``"farther"`` or ``"color"``), largest first."""
        return [r for r in self.regions if r.kind == kind]


def compare_frame(render: Render, frame: RGBDFrame, config: CompareConfig | None = None,
                  ignore: np.ndarray | None = None, sensor: SensorModel | None = None,
                  part_thresholds_mm: Mapping[int, float] | None = None) -> Comparison:
    """Compare a camera frame with the twin rendered at the frame's estimated pose.

    Parameters
    ----------
    render : Render
        Twin render (unlit albedo, depth in mm, part ids) for ``frame.intrinsics``.
    frame : RGBDFrame
        The camera's RGB-D frame.
    config : CompareConfig, optional
    ignore : (H, W) bool, optional
        Don't-care pixels (:func:`~twinspect.compare.regions.ignore_mask`): judged like occluded pixels (not at
        all), and not used for the noise or colour-gain estimates.
    sensor : SensorModel, optional
        The frame's depth sensor (:func:`~twinspect.sensor.measure_sensor`): bounds the automatic depth threshold.
    part_thresholds_mm : mapping of part index to mm, optional
        Depth thresholds of single parts (learnt on good frames by ``twinspect calibrate``) instead of the
        frame's automatic one on their pixels.

    Returns
    -------
    Comparison
    """
    cfg = config or CompareConfig()
    if render.depth_mm.shape != frame.depth_mm.shape:
        raise FrameError(f"render is {render.depth_mm.shape} but the frame is {frame.depth_mm.shape}")
    if ignore is not None and np.shape(ignore) != render.depth_mm.shape:
        raise FrameError(f"ignore mask is {np.shape(ignore)} but the render is {render.depth_mm.shape}")
    dd = depth_deviation(render.depth_mm, frame.depth_mm)
    judged = part_interiors(render.part_id, cfg.edge_band_px)
    ignored = np.zeros(render.depth_mm.shape, bool) if ignore is None else np.asarray(ignore, bool)
    if ignore is not None:
        judged = np.where(ignored, np.int16(-1), judged).astype(judged.dtype)
    bounds = depth_bounds(render, cfg, sensor)
    occluded = occluders(render, frame, dd, judged, ignored, cfg, bounds)
    dc = depth_candidates(render, frame, dd, judged, cfg, bounds, occluded, part_thresholds_mm)
    if cfg.occluder_attached_share is not None and dc.band_px == 0 and occluded.any():
        # where the sensor does not mix depths across edges (no band measured), an occluder whose border
        # continues the twin's surface is material grown out of it (judged), not something in front
        fewer = occluders(render, frame, dd, judged, ignored, cfg, bounds, cfg.occluder_attached_share)
        if not np.array_equal(fewer, occluded):
            grown = depth_candidates(render, frame, dd, judged, cfg, bounds, fewer, part_thresholds_mm)
            if grown.band_px == 0:
                dc = grown
    nearer = clean_mask(dc.nearer_raw, cfg.open_px, cfg.close_px) & dc.usable
    farther = clean_mask(dc.farther_raw, cfg.open_px, cfg.close_px) & dc.usable
    agree = dc.usable & ~dc.nearer_raw & ~dc.farther_raw
    de, de_thr, gain, colour = _colour_candidates(render, frame, judged, dc.occluded, agree, nearer | farther,
                                                  dc.bleed, cfg)
    min_px = (cfg.min_region_px if cfg.min_region_px is not None
              else max(opening_px(cfg.open_px), int(blob_side_px(dc.band_px)) ** 2))
    regions = (
        find_regions(nearer, dd.abs_mm, "nearer", judged, min_area_px=min_px)
        + find_regions(farther, dd.abs_mm, "farther", judged, min_area_px=min_px)
        + find_regions(colour, de, "color", judged, min_area_px=min_px)
    )
    return Comparison(
        depth=dd,
        delta_e=de,
        occluded=dc.occluded,
        judged_part_id=judged,
        usable=dc.usable,
        farther_tolerance_mm=dc.far_tol,
        nearer_tolerance_mm=dc.near_tol,
        nearer=nearer,
        farther=farther,
        color=colour,
        nearer_raw=dc.nearer_raw,
        farther_raw=dc.farther_raw,
        regions=tuple(regions),
        depth_threshold_mm=dc.threshold_mm,
        delta_e_threshold=de_thr,
        gain_rgb=gain,
        ignored=ignored,
        silhouette_band_px=dc.band_px,
        edge_band=dc.bleed,
        nearer_unbanded=dc.nearer_unbanded if dc.bleed is not None else None,
        silhouette_jump_mm=float(cfg.silhouette_jump_mm),
        part_depth_thresholds_mm=dict(part_thresholds_mm) if part_thresholds_mm else None,
    )


def _colour_candidates(render: Render, frame: RGBDFrame, judged: np.ndarray, occluded: np.ndarray, agree: np.ndarray,
                       depth_defect: np.ndarray, bleed: np.ndarray | None, cfg: CompareConfig
                       ) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """ΔE map, its threshold, the white-balance gain and the cleaned colour mask (where the geometry agrees)."""
    twin = render.mask
    colour_px = twin & ~occluded
    fit = agree & (judged >= 0)
    if not fit.any():  # no depth to tell agreeing pixels: fit on all judged colour pixels
        fit = colour_px & (judged >= 0)
    gain = fit_channel_gain(render.rgb, frame.rgb, fit) if cfg.color_mode == "normalized" else np.ones(3)
    de = color_deviation(render.rgb, frame.rgb, colour_px, cfg.color_mode, fit_mask=fit,
                         lightness_weight=cfg.lightness_weight,
                         gain=gain if cfg.color_mode == "normalized" else None)
    geometry_ok = colour_px & ~depth_defect
    if cfg.delta_e_threshold is not None:
        de_thr = float(cfg.delta_e_threshold)
    else:
        de_thr = robust_threshold(de, geometry_ok & (judged >= 0), cfg.noise_k, cfg.delta_e_floor,
                                  cfg.delta_e_ceiling)
    with np.errstate(invalid="ignore"):
        colour_raw = geometry_ok & (de > de_thr)
    if bleed is not None:
        colour_raw &= ~bleed
    colour = clean_mask(colour_raw, cfg.open_px, cfg.close_px) & geometry_ok
    return de, de_thr, gain, colour
