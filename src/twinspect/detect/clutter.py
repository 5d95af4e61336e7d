"""Training-free detector for cluttered scenes: the CAD model's footprint matched in a height map over the support
plane, then pose hypotheses at the best places checked by render-and-compare (depth and colour).

Steps
-----
1. The support plane (seeded RANSAC over the whole frame, as :mod:`twinspect.detect.plane`).
2. A height map of every point over a grid in the plane (:func:`~twinspect.detect.topview.height_map`); its cell
   is a fraction of the model's diameter, never finer than the frame's pixel footprint at its median range.
3. The model's footprint at every yaw step matched at every cell, by geometry alone and by geometry weighted by
   the likelihood of the model's own colours: the best places of both rankings are proposals.
4. Each proposal is a pose (model z on the plane normal, base on the plane, the matched yaw), rendered in its
   window and scored: depth agreement over the rendered pixels whose depth is not in front (occluders are
   neutral, seeing *through* the model is not), times the visible share, times a colour factor (CIELAB distance
   after a per-channel gain). The best few are refined by a short ICP and scored again.
5. Each detection carries its refined pose (``pose_hint``), and its box is the box of the model's visible pixels
   at that pose (rendered and not hidden by something in front), as BOP's ``bbox_visib``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.core.config import check_fractions, check_ints, check_positive
from twinspect.core.errors import DetectionError
from twinspect.core.frame import RGBDFrame, check_frame
from twinspect.core.geometry import Plane, backproject_pixels, box_mask, fit_plane
from twinspect.core.pose import Pose
from twinspect.core.typed import Box
from twinspect.detect.base import Detection
from twinspect.render.base import Renderer

__all__ = ["ClutterDetectorConfig", "ClutterDetector", "visible_check"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ClutterDetectorConfig:
    """Settings of :class:`ClutterDetector` (lengths in mm).

    Attributes
    ----------
    cell_fraction : float
        Height-map cell as a fraction of the model's diameter ...
    min_cell_px : float
        ... but at least this many of the frame's pixels at its median range (so cells hold points).
    max_cells : int
        Grid budget: the cell grows until the grid holds no more.
    yaw_step_deg : float
        Footprint yaw grid (over one symmetry period).
    proposals : int
        Best places kept from each ranking (geometry; geometry x colour).
    colour_weight : float
        Weight of the colour likelihood in the second ranking (score x (1 - w + w x colour)).
    verify : int
        Proposals turned about the plane normal in ``turn_step_deg`` steps (the best turn kept), refined by a short
        ICP and scored again.
    keep : int
        Detections returned at most (best first).
    rival : float
        A detection after the best is returned only when it scores at least this share of the best: a rival
        worth trying when the best's pose does not fit, not a clearly worse explanation (on LM-O the wrong
        places of a missed object score about 0.4-0.55 against 0.73-0.77 for the found objects).
    tolerance_mm : float
        Depth agreement of the render-and-compare score (grown by the sensor's noise and step where measured).
    colour_scale : float
        CIELAB distance at which the colour factor is 1/e.
    max_channel_gain : float
        The per-channel gain that maps the model's albedo to the lit frame stays within this factor of the mean
        gain (white balance, not repainting).
    min_visible : float
        A pose needs at least this share of its rendered pixels confirmed by the depth for a full score.
    min_score : float
        Detections scoring less are dropped: the score is a product of agreements (depth support, confirmed
        share, colour factor), and below one half the pose explains less of its own render than it leaves
        unexplained. (Found objects score 0.73-0.77 on LM-O and 0.89 on the synthetic clutter scenes, 55 %
        hidden; a picture frame taken for the LM-O can 0.40, wrong places 0.17-0.18.)
    """

    plane_distance_mm: float = 4.0
    ransac_iterations: int = 300
    max_plane_points: int = 8000
    min_plane_fraction: float = 0.1
    cell_fraction: float = 1.0 / 24.0
    min_cell_px: float = 2.0
    max_cells: int = 60_000
    yaw_step_deg: float = 10.0
    proposals: int = 12
    colour_weight: float = 0.7
    colour_bins: int = 16
    verify: int = 6
    turn_step_deg: float = 30.0
    keep: int = 3
    rival: float = 0.8
    tolerance_mm: float = 5.0
    colour_scale: float = 20.0
    max_channel_gain: float = 1.5
    min_visible: float = 0.3
    min_score: float = 0.5
    surface_samples: int = 20_000
    seed: int = 0

    def __post_init__(self) -> None:
        check_positive(self, "plane_distance_mm", "cell_fraction", "min_cell_px", "yaw_step_deg", "turn_step_deg",
                       "tolerance_mm",
                       "colour_scale", "max_channel_gain")
        check_fractions(self, "min_plane_fraction", "colour_weight", "min_visible", "min_score", "rival")
        check_ints(self, "ransac_iterations", "max_plane_points", "max_cells", "proposals", "verify", "keep",
                   "colour_bins", "surface_samples", minimum=1)
        check_ints(self, "seed")


def visible_check(frame: RGBDFrame, render_depth: np.ndarray, tolerance_mm: float, ignored: np.ndarray | None = None
                  ) -> tuple[float, float, np.ndarray]:
    """Render-and-compare of a pose (``frame`` and ``render_depth`` of one size: the pose's window); ``ignored``
    rendered pixels (the model's don't-care regions) count for nothing.

    Returns
    -------
    support : float
        Rendered pixels whose depth agrees within ``tolerance_mm``, over those that agree or lie *behind* the
        render (the frame sees through the model there); pixels with something in front are neutral.
    seen : float
        Agreeing pixels over all rendered ones.
    visible : (h, w) bool
        Rendered pixels not hidden by something in front (invalid depth counts as visible).
    """
    from twinspect.pose.scores import render_check

    fd = frame.depth_mm
    rendered = render_depth > 0
    visible = rendered & ~((fd > 0) & (fd < render_depth - tolerance_mm))
    rd = render_depth if ignored is None else np.where(ignored, 0.0, render_depth).astype(np.float32)
    agree, behind, n = render_check(frame, rd, tolerance_mm)
    support = agree / (agree + behind) if agree + behind > 0 else 0.0
    seen = agree * n / max(int(np.count_nonzero(rd > 0)), 1)
    return support, seen, visible


@dataclass(frozen=True, eq=False)
class _Hypothesis:
    pose: Pose
    score: float
    box: tuple[int, int, int, int] | None


def _cells_in(hmap, intr, region: Box, height_mm: float) -> np.ndarray:
    """(H, W) bool: the height map's cells whose point ``height_mm`` above the plane projects into ``region``."""
    rows, cols = hmap.height_mm.shape
    r, c = np.mgrid[0:rows, 0:cols]
    p = (hmap.cell_point(r, c) + height_mm * hmap.axes[:, 2]).reshape(-1, 3)
    ok = p[:, 2] > 1e-6
    uv = np.full((len(p), 2), -1.0)
    uv[ok] = intr.project(p[ok])
    x0, y0, x1, y1 = region
    hit = ok & (uv[:, 0] >= x0) & (uv[:, 0] < x1) & (uv[:, 1] >= y0) & (uv[:, 1] < y1)
    return hit.reshape(rows, cols)


class ClutterDetector:
    """Finds one CAD model among other objects on a support plane (no training); see the module docstring.

    Parameters
    ----------
    model : TwinModel
    renderer : Renderer, optional
        Renders ``model`` (or a lighter copy of it with the same shape); created when None and closed by
        :meth:`close`.
    config : ClutterDetectorConfig
    """

    name = "clutter"

    def __init__(self, model: TwinModel, renderer: Renderer | None = None,
                 config: ClutterDetectorConfig = ClutterDetectorConfig()) -> None:
        if not isinstance(model, TwinModel):
            raise DetectionError(f"ClutterDetector needs a TwinModel, got {type(model).__name__}")
        if not isinstance(config, ClutterDetectorConfig):
            raise DetectionError(f"config must be a ClutterDetectorConfig, got {type(config).__name__}")
        self.model = model
        self.config = config
        self._renderer = renderer
        self._own = renderer is None
        lo, hi = model.bounds_mm
        self._base = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
        self._height = float(hi[2] - lo[2])
        self._local: np.ndarray | None = None
        from twinspect.pose.settings import InitialPoseConfig

        self._icp = InitialPoseConfig().short_icp  # the initial pose's brief refinement of a hypothesis

    @property
    def renderer(self) -> Renderer:
        if self._renderer is None:
            from twinspect.render import create_renderer

            self._renderer = create_renderer(self.model)
        return self._renderer

    def close(self) -> None:
        if self._own and self._renderer is not None:
            self._renderer.close()
        self._renderer = None

    def __enter__(self) -> ClutterDetector:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------------------------------------
    def detect(self, frame: RGBDFrame, plane: Plane | None = None, region: Box | None = None) -> list[Detection]:
        """Detections of the model, best first, each with its pose (``pose_hint``); [] when nothing fits.

        Parameters
        ----------
        frame : RGBDFrame
        plane : Plane, optional
            The support plane when already known (fitted on the whole frame otherwise).
        region : (x0, y0, x1, y1) int, optional
            Only places whose model centre projects into this pixel box (end exclusive) are proposed: a box from
            another detector (e.g. a trained one) made into poses.
        """
        depth = check_frame(frame, "clutter detector")
        cfg = self.config
        intr = frame.intrinsics
        vs, us = np.nonzero(depth > 0)
        pts = backproject_pixels(depth, intr, vs, us)
        if plane is None:
            plane = fit_plane(pts, cfg.plane_distance_mm, cfg.ransac_iterations, cfg.max_plane_points,
                              cfg.min_plane_fraction, cfg.seed)
        if plane is None:
            log.info("clutter detector: no support plane holds %.0f %% of the depth", 100 * cfg.min_plane_fraction)
            return []
        from twinspect.detect.yolo_decode import box_iou

        proposals, cell = self._propose(frame, plane, pts, vs, us, region)
        tol = self._tolerance(frame, pts[:, 2])
        # a proposal is off by up to half a cell and half a yaw step at the model's rim
        slack = cell + 0.5 * self.model.diameter_mm * np.sin(np.deg2rad(cfg.yaw_step_deg / 2))
        coarse = [self._score(frame, p, tol + slack) for p in proposals]
        coarse = sorted((h for h in coarse if h.box is not None), key=lambda h: -h.score)[: cfg.verify]
        coarse = [self._turn(frame, h, plane, tol + slack) for h in coarse]
        refined = [self._refine(frame, h.pose, plane, tol) for h in coarse]
        ranked = sorted((h for h in refined if h is not None and h.score >= cfg.min_score), key=lambda h: -h.score)
        out: list[Detection] = []
        for h in ranked:
            if out and h.score < cfg.rival * out[0].score:
                break
            if h.box is None or (out and box_iou(np.array(h.box), np.array([d.bbox_xyxy for d in out])).max() > 0.5):
                continue
            out.append(Detection(h.box, h.score, box_mask(h.box, intr.shape), self.model.name, pose_hint=h.pose))
            if len(out) >= cfg.keep:
                break
        return out

    # ------------------------------------------------------------------------------------------------
    def _tolerance(self, frame: RGBDFrame, z: np.ndarray) -> float:
        """The agreement tolerance: the configured one, or 3 sigma + one step of the sensor at the median range."""
        from twinspect.sensor.measure import measure_sensor

        try:
            s = measure_sensor(frame)
            zm = float(np.median(z))
            return max(self.config.tolerance_mm, 3.0 * float(s.noise_at(zm)) + float(s.step_at(zm)))
        except Exception as exc:  # noqa: BLE001 - a frame the sensor model cannot measure keeps the default
            log.debug("sensor not measured (%s): tolerance %.1f mm", exc, self.config.tolerance_mm)
            return self.config.tolerance_mm

    def _propose(self, frame: RGBDFrame, plane: Plane, pts: np.ndarray, vs: np.ndarray, us: np.ndarray,
                 region: Box | None = None) -> tuple[list[Pose], float]:
        """Poses at the best footprint matches of both rankings (geometry; geometry x colour), and the height
        map's cell (mm); within ``region`` (pixels) when given."""
        from twinspect.detect.topview import colour_likelihood, footprints, grid_peaks, height_map, match_footprint
        from twinspect.pose.placement import align_z
        from twinspect.pose.scores import rot_z

        cfg = self.config
        m = self.model
        d = m.diameter_mm
        z_med = float(np.median(pts[:, 2]))
        cell = max(cfg.cell_fraction * d, cfg.min_cell_px * z_med / frame.intrinsics.fx)
        h = plane.signed_distance(pts)
        keep = (h > -cfg.plane_distance_mm) & (h < 1.5 * d)
        uv = pts[keep] @ align_z(plane.normal)[:, :2]
        span = uv.max(0) - uv.min(0) if len(uv) else np.zeros(2)
        cell = max(cell, float(np.sqrt(span[0] * span[1] / cfg.max_cells)))
        like = colour_likelihood(frame.rgb, m.vertex_colors, cfg.colour_bins)[vs, us]
        hmap = height_map(pts, plane, cell, 1.5 * d, cfg.plane_distance_mm, like)
        if self._local is None:  # the model's surface, and which of it is don't-care
            sample = m.sample_surface(cfg.surface_samples, cfg.seed)[0]
            self._dont_care = np.zeros(len(sample), bool)
            for ignore in m.ignore_regions:
                self._dont_care |= ignore.contains(sample)
            self._local = sample - self._base
        period = 360.0 / max(int(m.symmetry_order), 1)
        geo, col, yaw = [], [], []
        for fp in footprints(self._local, cell, cfg.yaw_step_deg, period, dont_care=self._dont_care):
            g, like_map = match_footprint(hmap, fp, self._height)
            geo.append(g)
            col.append(g * (1.0 - cfg.colour_weight + cfg.colour_weight * like_map))
            yaw.append(fp.yaw_deg)
        radius = int(0.25 * d / cell)
        inside = None if region is None else _cells_in(hmap, frame.intrinsics, region, 0.5 * self._height)
        poses: list[Pose] = []
        seen: set[tuple[int, int, int]] = set()
        for stack in (np.stack(col), np.stack(geo)):
            best, arg = stack.max(0), stack.argmax(0)
            if inside is not None:
                best = np.where(inside, best, 0.0)
            for r, c in grid_peaks(best, radius, 0.05, cfg.proposals):
                key = (r, c, int(arg[r, c]))
                if key in seen:
                    continue
                seen.add(key)
                R = hmap.axes @ rot_z(yaw[int(arg[r, c])])
                poses.append(Pose(R, hmap.cell_point(r, c) - R @ self._base))
        return poses, cell

    def _score(self, frame: RGBDFrame, pose: Pose, tolerance_mm: float) -> _Hypothesis:
        """Render ``pose`` in its projected box and score it (support x visible share x colour factor)."""
        from twinspect.compare.regions import ignore_mask
        from twinspect.pose.scores import colour_distance
        from twinspect.render.base import projected_box

        intr = frame.intrinsics
        box = projected_box(self.model, pose, intr)
        if box is None:
            return _Hypothesis(pose, 0.0, None)
        x0, y0, x1, y1 = box
        sub = RGBDFrame(frame.rgb[y0:y1, x0:x1], frame.depth_mm[y0:y1, x0:x1], intr.cropped(box))
        r = self.renderer.render(pose, sub.intrinsics)
        ignored = ignore_mask(r.depth_mm, pose, sub.intrinsics, self.model.ignore_regions)
        support, seen, visible = visible_check(sub, r.depth_mm, tolerance_mm, ignored)
        cd = colour_distance(sub, r.rgb, r.depth_mm, tolerance_mm, max_channel_gain=self.config.max_channel_gain,
                             robust=True)
        colour = float(np.exp(-cd / self.config.colour_scale)) if np.isfinite(cd) else 0.0
        score = support * min(seen / self.config.min_visible, 1.0) * colour
        rows, cols = np.nonzero(visible)
        vbox = None if len(rows) == 0 else (x0 + int(cols.min()), y0 + int(rows.min()), x0 + int(cols.max()) + 1,
                                            y0 + int(rows.max()) + 1)
        return _Hypothesis(pose, float(score), vbox)

    def _turn(self, frame: RGBDFrame, hyp: _Hypothesis, plane: Plane, tolerance_mm: float) -> _Hypothesis:
        """The best of ``hyp`` turned about the plane normal through its base by ``turn_step_deg`` steps (a
        footprint that looks alike from two sides, a duck facing either way, is told apart by its render)."""
        from twinspect.pose.placement import align_z
        from twinspect.pose.scores import rot_z

        n = int(round(360.0 / max(int(self.model.symmetry_order), 1) / self.config.turn_step_deg))
        best = hyp
        centre = hyp.pose.R @ self._base + hyp.pose.t_mm
        axes = align_z(plane.normal)
        for k in range(1, n):
            turn = axes @ rot_z(k * 360.0 / max(int(self.model.symmetry_order), 1) / n) @ axes.T
            R = turn @ hyp.pose.R
            h = self._score(frame, Pose(R, centre - R @ self._base), tolerance_mm)
            if h.box is not None and h.score > best.score:
                best = h
        return best

    def _refine(self, frame: RGBDFrame, pose: Pose, plane: Plane, tolerance_mm: float) -> _Hypothesis | None:
        """A short ICP from ``pose`` on the frame around it (the plane's underside left out), scored again."""
        from twinspect.core.geometry import grow_box
        from twinspect.pose.cloud import prepare_target
        from twinspect.pose.refine import safe_refine
        from twinspect.render.base import projected_box

        intr = frame.intrinsics
        box = projected_box(self.model, pose, intr)
        if box is None:
            return None
        icp = self._icp
        crop = grow_box(box, icp.box_margin_px, intr.shape)
        x0, y0, x1, y1 = crop
        d = self.model.diameter_mm
        zc = float(pose.t_mm[2])
        vs, us = np.nonzero(frame.depth_mm[y0:y1, x0:x1] > 0)
        if len(vs) < 50:
            return None
        vs, us = vs + y0, us + x0
        above = plane.signed_distance(backproject_pixels(frame.depth_mm, intr, vs, us)) > -self.config.plane_distance_mm
        keep = np.zeros(intr.shape, bool)
        keep[vs[above], us[above]] = True
        try:
            target = prepare_target(frame, crop, (zc - d, zc + d), keep, icp.max_target_points, icp.target_smooth_px,
                                    icp.target_max_bend_deg)
        except Exception as exc:  # noqa: BLE001 - an empty target: this place holds no surface to fit
            log.debug("clutter proposal skipped: %s", exc)
            return None
        res = safe_refine(frame, self.model, self.renderer, pose, config=icp, target=target)
        if res is None:
            return None
        return self._score(frame, res.estimate, tolerance_mm)
