"""Pose refinement: multi-scale point-to-plane ICP of the twin's camera-visible surface onto the frame's depth.

The source is what the camera can see of the model at the current pose (rendered, back-projected, grazing
points dropped), re-rendered between scales when the pose has moved; the target is the frame's depth inside the
detection box. A render-and-compare check at the end marks a pose ``failed`` instead of returning it silently
wrong (paper Sec. 3.3; probe results in ``shared/ENV.md``).

This module holds the settings, the result and the orchestration; the solver lives in
:mod:`~twinspect.pose.icp`, the rescue of poor symmetric fits in :mod:`~twinspect.pose.rescue`, and the
acceptance rule is :func:`acceptance_reason`.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.core.errors import RegistrationError, RenderError, TwinspectError
from twinspect.core.frame import RGBDFrame, check_frame
from twinspect.core.geometry import box_mask, check_box, grow_box
from twinspect.core.pose import Pose
from twinspect.core.stats import median
from twinspect.core.typed import Box, DepthMM
from twinspect.pose.cloud import ICPTarget, prepare_target, stride_for, visible_source
from twinspect.pose.icp import ICPScale, Source, fit_stats, icp_numpy, icp_open3d, moved_mm
from twinspect.pose.rescue import better_coloured_twin, on_support_plane, recentre, yaw_moved_deg, yaw_rescue
from twinspect.pose.scores import DepthCheck, depth_check, render_check
from twinspect.pose.settings import ICPConfig
from twinspect.render.base import Renderer, projected_box, render_depth
from twinspect.sensor.measure import measure_sensor
from twinspect.sensor.model import SensorModel

__all__ = ["ICPScale", "ICPConfig", "RefineResult", "FitCheck", "acceptance_reason", "for_sensor", "refine_pose",
           "render_check", "safe_refine"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FitCheck:
    """What the acceptance rule looks at, measured at the final estimate.

    Attributes
    ----------
    lost : bool
        The estimate left the camera's view (it could not be rendered).
    n_source : int
        Visible model points at the last scale.
    fitness, rmse_mm : float
        Correspondence fraction and point-to-plane RMSE (mm) at the final scale.
    n_px, support, violation : int, float, float
        Judged pixels (rendered, valid depth, not occluded, not don't-care), and the fractions of them that agree
        / see depth behind the model (:func:`~twinspect.pose.scores.depth_check`).
    tolerance_mm, spread_mm, occluded_fraction : float
        The agreement tolerance used, the residuals' robust spread, and the share of the rendered pixels hidden
        by an occluder.
    parts_judged, parts_passing, passing_px_fraction : int, int, float
        Per part (assemblies of three or more parts, measured when the whole twin does not pass): parts judged,
        those passing on their own, and the share of the pixels on them.
    """

    lost: bool
    n_source: int
    fitness: float
    rmse_mm: float
    n_px: int
    support: float
    violation: float
    tolerance_mm: float = 0.0
    spread_mm: float = 0.0
    occluded_fraction: float = 0.0
    parts_judged: int = 0
    parts_passing: int = 0
    passing_px_fraction: float = 0.0

    @property
    def most_parts_pass(self) -> bool:
        """Most parts (by count and by pixels, three or more judged) fit on their own: a few parts off their CAD
        place (what the inspection is for) do not make the assembly's pose a failure."""
        return (self.parts_judged >= 3 and 2 * self.parts_passing > self.parts_judged
                and self.passing_px_fraction >= 0.5)


def acceptance_reason(check: FitCheck, config: ICPConfig) -> str:
    """Why a refined pose is not accepted (the first failing test), or ``""`` when it is."""
    max_rmse = 0.75 * config.scales[-1].max_corr_mm if config.max_rmse_mm is None else config.max_rmse_mm
    if check.lost:
        return "the estimate left the camera's view"
    if check.n_source < 6:
        return f"too few visible model points ({check.n_source}) at the current pose"
    if check.fitness < config.min_fitness:
        return f"fitness {check.fitness:.2f} < {config.min_fitness} (too few model points have a depth match)"
    if check.rmse_mm > max_rmse:
        return f"inlier RMSE {check.rmse_mm:.2f} mm > {max_rmse:.2f} mm"
    if check.n_px == 0:
        return "the model is not visible at the refined pose"
    if (check.violation > config.max_violation or check.support < config.min_support) and check.most_parts_pass:
        return ""
    if check.violation > config.max_violation:
        return f"{check.violation:.0%} of the model's pixels see depth behind it (> {config.max_violation:.0%})"
    if check.support < config.min_support:
        return f"only {check.support:.0%} of the model's pixels agree with the depth (< {config.min_support:.0%})"
    return ""


@dataclass(frozen=True, eq=False)
class RefineResult:
    """Outcome of :func:`refine_pose`.

    Attributes
    ----------
    pose : Pose or None
        Refined model-to-camera pose; None when ``failed``.
    fitness : float
        Fraction of visible model points with a correspondence within the final ``max_corr_mm``.
    inlier_rmse_mm : float
        RMS point-to-plane residual of those correspondences, mm.
    iterations : int
        Gauss-Newton iterations over all scales.
    converged : bool
        The final scale stopped on its convergence test, not its iteration limit.
    failed : bool
        The pose did not pass the checks; ``reason`` says which.
    reason : str
        Empty when not failed.
    time_ms : float
        Wall time of the call.
    estimate : Pose
        The last estimate, also when failed (for diagnostics only).
    support, violation : float
        Render-and-compare fractions at the estimate (see :class:`ICPConfig`).
    n_source, n_target : int
        Points of the last source set and of the target.
    check : FitCheck or None
        Everything the acceptance rule looked at (tolerance, spread, occlusion included).
    """

    pose: Pose | None
    fitness: float
    inlier_rmse_mm: float
    iterations: int
    converged: bool
    failed: bool
    reason: str
    time_ms: float
    estimate: Pose
    support: float = 0.0
    violation: float = 0.0
    n_source: int = 0
    n_target: int = 0
    check: FitCheck | None = None


@dataclass(frozen=True, eq=False)
class _Fit:
    """The state after the scales: the estimate, its render, the source and the checks' inputs."""

    estimate: Pose
    check: FitCheck
    iterations: int
    converged: bool


def _prepare(frame: RGBDFrame, model: TwinModel, renderer: Renderer, initial_pose: Pose, box: Box | None,
             config: ICPConfig, target: ICPTarget | None) -> tuple[DepthMM, ICPTarget]:
    """Render the initial pose (checking the inputs) and crop the target: the box grown by the margin, or the
    model's projected box grown by 15 %."""
    check_frame(frame, "refine_pose")
    if not isinstance(initial_pose, Pose):
        raise RegistrationError(f"initial_pose must be a Pose, got {type(initial_pose).__name__}")
    if getattr(renderer, "model", model) is not model:
        raise RegistrationError("the renderer was created for another model than the one given to refine_pose")
    intr = frame.intrinsics
    try:
        d0 = render_depth(renderer, initial_pose, intr)
    except RenderError as exc:
        raise RegistrationError(f"cannot render the model at the initial pose: {exc}") from None
    if not d0.any():
        raise RegistrationError(f"the model is not visible in the image at the initial pose {initial_pose}")
    if target is not None:
        return d0, target
    if box is not None:
        crop = grow_box(check_box(box, intr.shape, "detection box", RegistrationError), config.box_margin_px,
                        intr.shape)
    else:
        pb = projected_box(model, initial_pose, intr, margin_px=0) or (0, 0, intr.width, intr.height)
        crop = grow_box(pb, int(0.15 * max(pb[2] - pb[0], pb[3] - pb[1])), intr.shape)
    zr = d0[d0 > 0]
    target = prepare_target(
        frame, crop, (float(zr.min()) - config.depth_margin_mm, float(zr.max()) + config.depth_margin_mm),
        max_target_points=config.max_target_points, smooth_px=config.target_smooth_px,
        max_bend_deg=config.target_max_bend_deg, subpixel=config.subpixel_association,
    )
    return d0, target


def for_sensor(config: ICPConfig, sensor: SensorModel, z_mm: float) -> ICPConfig:
    """``config`` with every scale's correspondence distance at least ``sensor_corr_factor`` times the sensor's
    noise plus quantisation step at range ``z_mm`` (the same object when nothing needs to grow)."""
    floor = config.sensor_corr_factor * (sensor.noise_at(z_mm) + sensor.step_at(z_mm))
    if not floor > 0 or all(s.max_corr_mm >= floor for s in config.scales):
        return config
    scales = tuple(replace(s, max_corr_mm=max(s.max_corr_mm, floor)) for s in config.scales)
    return replace(config, scales=scales)


def _depth_check(frame: RGBDFrame, model: TwinModel, renderer: Renderer, pose: Pose, render: DepthMM,
                 config: ICPConfig, noise_mm: float) -> DepthCheck:
    """The render-and-compare check at ``pose``; per part too when the whole twin does not pass and the model has
    three or more parts."""
    ignore = None
    if model.ignore_regions:
        from twinspect.compare.regions import ignore_mask

        ignore = ignore_mask(render, pose, frame.intrinsics, model.ignore_regions)
    args = (config.check_tolerance_mm, config.check_erode_px, noise_mm, config.check_spread_factor,
            config.check_max_spread_ratio, config.check_occlusion_mm, ignore)
    dc = depth_check(frame, render, *args)
    if len(model.parts) >= 3 and (dc.support < config.min_support or dc.violation > config.max_violation):
        try:
            part_id = renderer.render(pose, frame.intrinsics).part_id
        except RenderError:
            return dc
        dc = depth_check(frame, render, *args, part_id=part_id, min_support=config.min_support,
                         max_violation=config.max_violation)
    return dc


def _run_scales(frame: RGBDFrame, model: TwinModel, renderer: Renderer, initial_pose: Pose, d0: DepthMM,
                target: ICPTarget, config: ICPConfig, noise_mm: float, balanced: bool = False) -> _Fit:
    """ICP over the scales (re-rendering the visible source when the pose moved), then the final checks' inputs;
    ``balanced``: the source drawn evenly over its normals' directions."""
    intr = frame.intrinsics
    radius = 0.5 * model.diameter_mm
    # sampling range: the model origin's, unless it lies outside the rendered surface (an assembly framed elsewhere)
    zr = d0[d0 > 0]
    z_mm = float(initial_pose.t_mm[2])
    if not float(zr.min()) <= z_mm <= float(zr.max()):
        z_mm = float(median(zr))
    R, t = initial_pose.R.copy(), initial_pose.t_mm.copy()
    render, render_pose = d0, initial_pose
    icp = icp_numpy if config.solver == "numpy" else icp_open3d
    iterations, converged, lost = 0, False, False
    src: Source = (np.zeros((0, 3)), np.zeros((0, 3)))
    for i, scale in enumerate(config.scales):
        pose = Pose(R, t)
        if i > 0 and moved_mm(pose, render_pose, radius) > config.rerender_mm:
            try:
                render, render_pose = render_depth(renderer, pose, intr), pose
            except RenderError:  # the estimate left the view (e.g. behind the camera): judged below
                lost = True
                break
        rbox = projected_box(model, render_pose, intr, margin_px=1) or (0, 0, intr.width, intr.height)
        if rbox == (0, 0, 0, 0):
            break
        src = visible_source(render, intr, render_pose, rbox, stride_for(scale.voxel_mm, intr, z_mm),
                             config.max_incidence_deg, config.max_source_points, balanced)
        if len(src[0]) < 6:
            break
        R, t, n_it, converged = icp(src, R, t, target, scale, config)
        iterations += n_it
    estimate = Pose(R, t)
    fitness, rmse = fit_stats(src, R, t, target, config.scales[-1], config)
    if not lost and moved_mm(estimate, render_pose, radius) > 1.0:
        try:
            render = render_depth(renderer, estimate, intr)
        except RenderError:
            lost = True
    if lost:
        check = FitCheck(lost, len(src[0]), fitness, rmse, 0, 0.0, 0.0, config.check_tolerance_mm)
    else:
        dc = _depth_check(frame, model, renderer, estimate, render, config, noise_mm)
        check = FitCheck(lost, len(src[0]), fitness, rmse, dc.n_px, dc.support, dc.violation, dc.tolerance_mm,
                         dc.spread_mm, dc.occluded_fraction, dc.parts_judged, dc.parts_passing,
                         dc.passing_px_fraction)
    return _Fit(estimate, check, iterations, converged)


def _polish(frame: RGBDFrame, model: TwinModel, renderer: Renderer, fit: _Fit, target: ICPTarget,
            config: ICPConfig, noise_mm: float) -> _Fit:
    """``fit``, or its refit over the finest two scales from a source balanced over its normals' directions where
    ``fit`` leaves free space violated (``ICPConfig.polish_above_violation``) and the refit leaves less of it while
    supporting at least as much."""
    c = fit.check
    if c.lost or c.violation <= config.polish_above_violation:
        return fit
    try:
        d = render_depth(renderer, fit.estimate, frame.intrinsics)
    except RenderError:
        return fit
    alt = _run_scales(frame, model, renderer, fit.estimate, d, target, replace(config, scales=config.scales[-2:]),
                      noise_mm, balanced=True)
    a = alt.check
    if a.lost or not (a.violation < c.violation and a.support >= c.support):
        return fit
    return replace(alt, iterations=fit.iterations + alt.iterations)


def _rescue(frame: RGBDFrame, model: TwinModel, renderer: Renderer, fit: _Fit, target: ICPTarget,
            config: ICPConfig, sensor: SensorModel) -> RefineResult | None:
    """A symmetric part's poor fit: level, re-centre, scan the yaw and refine the best; None when nothing better
    (or the rescue does not apply)."""
    c = fit.check
    if not (config.yaw_rescue_below_support > 0 and model.symmetry_order > 1 and not c.lost and c.n_px > 0
            and c.support < config.yaw_rescue_below_support):
        return None
    starts = [(fit.estimate, c.support)]
    level = on_support_plane(frame, model, fit.estimate, target.box)
    moved = recentre(frame, renderer, model, level if level is not None else fit.estimate, target.box)
    if moved is not None:
        starts.append((moved, 0.0))
    better = yaw_rescue(frame, renderer, starts, int(model.symmetry_order), config)
    if better is None:
        return None
    # the scan may land on any symmetric twin: the rescued pose always gets the colour check
    sub = replace(config, yaw_rescue_below_support=0.0, resolve_symmetry=True,
                  scales=config.scales[1:] or config.scales)
    res = refine_pose(frame, model, renderer, better, config=sub, target=target, sensor=sensor)
    return res if not res.failed and res.support > c.support else None


def _twin(frame: RGBDFrame, model: TwinModel, renderer: Renderer, initial_pose: Pose, fit: _Fit,
          target: ICPTarget, config: ICPConfig, sensor: SensorModel) -> RefineResult | None:
    """The neighbouring symmetric twin refined, when its colours match clearly better (asked for, or when ICP
    turned the yaw far); None otherwise."""
    period = 360.0 / max(int(model.symmetry_order), 1)
    far_turn = (config.twin_check_yaw_fraction > 0
                and yaw_moved_deg(initial_pose, fit.estimate) > config.twin_check_yaw_fraction * period)
    if model.symmetry_order <= 1 or fit.check.lost or not (config.resolve_symmetry or far_turn):
        return None
    twin = better_coloured_twin(frame, renderer, fit.estimate, int(model.symmetry_order), config)
    if twin is None:
        return None
    sub = replace(config, resolve_symmetry=False, twin_check_yaw_fraction=0.0,
                  scales=config.scales[1:] or config.scales)
    return refine_pose(frame, model, renderer, twin, config=sub, target=target, sensor=sensor)


def refine_pose(
    frame: RGBDFrame,
    model: TwinModel,
    renderer: Renderer,
    initial_pose: Pose,
    box: Box | None = None,
    config: ICPConfig = ICPConfig(),
    target: ICPTarget | None = None,
    sensor: SensorModel | None = None,
) -> RefineResult:
    """Refine a model-to-camera pose by multi-scale point-to-plane ICP on the camera-visible model surface.

    Parameters
    ----------
    frame : RGBDFrame
        The observation (depth in mm, 0 = invalid).
    model : TwinModel
        The object; ``renderer`` must have been created for it.
    renderer : Renderer
        Renders ``model`` (reuse one for many calls).
    initial_pose : Pose
        Starting model-to-camera pose (mm); ICP converges from within roughly 10 deg / 10 mm, a symmetric part
        standing on a plane from 25 deg / 25 mm with the rescue (``yaw_rescue_below_support``).
    box : (x0, y0, x1, y1), optional
        Detection box (end exclusive); the target is cropped to it (grown by ``config.box_margin_px``).
        Without it, the model's projected box at ``initial_pose`` grown by 15 % is used.
    config : ICPConfig
        Scales, kernel, budgets and the acceptance checks (:func:`acceptance_reason`).
    target : ICPTarget, optional
        A prepared target (:func:`~twinspect.pose.cloud.prepare_target`), to refine many hypotheses against one
        frame; ``box`` is then ignored for cropping.
    sensor : SensorModel, optional
        The frame's depth sensor (:func:`~twinspect.sensor.measure_sensor`, or a station's); measured on the
        target's crop when None.

    Returns
    -------
    RefineResult
        ``failed`` (and ``pose`` None) when the final fit or the render-and-compare check is poor.

    Raises
    ------
    FrameError
        Depth all zero, NaN/inf, or of another size than the intrinsics.
    RegistrationError
        The model is not visible at ``initial_pose``, or no target point is left after cropping.
    """
    t0 = time.perf_counter()
    d0, target = _prepare(frame, model, renderer, initial_pose, box, config, target)
    if sensor is None:
        sensor = measure_sensor(frame, box_mask(target.box, frame.intrinsics.shape))
    z0 = float(median(d0[d0 > 0]))
    config = for_sensor(config, sensor, z0)
    fit = _run_scales(frame, model, renderer, initial_pose, d0, target, config, sensor.noise_at(z0))
    fit = _polish(frame, model, renderer, fit, target, config, sensor.noise_at(z0))
    follow_up = _rescue(frame, model, renderer, fit, target, config, sensor)
    if follow_up is None:
        follow_up = _twin(frame, model, renderer, initial_pose, fit, target, config, sensor)
    if follow_up is not None:
        return replace(follow_up, iterations=follow_up.iterations + fit.iterations,
                       time_ms=(time.perf_counter() - t0) * 1e3)
    c = fit.check
    reason = acceptance_reason(c, config)
    if reason:
        log.debug("refinement failed: %s", reason)
    return RefineResult(
        None if reason else fit.estimate, c.fitness, c.rmse_mm, fit.iterations, fit.converged, bool(reason), reason,
        (time.perf_counter() - t0) * 1e3, fit.estimate, c.support, c.violation, c.n_source, len(target), c,
    )


def safe_refine(*args, **kwargs) -> RefineResult | None:
    """:func:`refine_pose` that returns None instead of raising on unusable input (for hypothesis loops)."""
    try:
        return refine_pose(*args, **kwargs)
    except TwinspectError as exc:
        log.debug("hypothesis skipped: %s", exc)
        return None
