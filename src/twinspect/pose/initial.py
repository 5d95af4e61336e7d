"""Zero-shot initial pose: hypotheses from a support-plane prior and from FPFH + RANSAC, each briefly refined by
ICP and scored by render-and-compare; symmetric twins (a 12-coil motor) resolved by colour.

Generators
----------
``plane``
    The table is fitted on a ring of pixels *outside* the detection box (inside, RANSAC would pick the object's
    top); the model's z axis is set to the table normal, its base (``bounds_mm[0, 2]``) on the table, its xy at the
    centroid of the object's points projected onto the table, and the yaw sampled on a grid.
``global``
    Open3D FPFH features + RANSAC feature matching of model samples to the cropped scene cloud (6 DoF, no prior).

Symmetry: for ``model.symmetry_order`` n > 1 the best geometric pose is rotated by ``k * 360 / n`` deg about the
model z axis and the rotation whose rendered albedo best matches the frame's colour (CIELAB distance after a
per-channel gain) is kept, so the pose lands on the right coil, not on a geometric twin.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.core.errors import RegistrationError
from twinspect.core.frame import RGBDFrame, check_frame
from twinspect.core.geometry import Plane, backproject_pixels, box_mask, check_box, fit_plane
from twinspect.core.pose import Pose
from twinspect.core.typed import Box
from twinspect.detect.base import Detection
from twinspect.pose.cloud import ICPTarget, prepare_target
from twinspect.pose.placement import align_z, fit_support_plane, slide_to_observation
from twinspect.pose.refine import ICPConfig, RefineResult, safe_refine
from twinspect.pose.scores import colour_distance, depth_score, rot_z
from twinspect.pose.settings import GENERATORS, InitialPoseConfig
from twinspect.render.base import Renderer, render_depth
from twinspect.sensor.measure import measure_sensor
from twinspect.sensor.model import SensorModel

__all__ = [
    "InitialPoseConfig",
    "PoseCandidate",
    "InitialPoseResult",
    "estimate_initial_pose",
    "plane_hypotheses",
    "global_hypotheses",
    "depth_score",
    "colour_distance",
    "GENERATORS",
]

log = logging.getLogger(__name__)

@dataclass(frozen=True, eq=False)
class PoseCandidate:
    """A scored hypothesis (after its ICP)."""

    pose: Pose
    score: float
    method: str
    colour_distance: float | None = None


@dataclass(frozen=True, eq=False)
class InitialPoseResult:
    """Outcome of :func:`estimate_initial_pose`.

    Attributes
    ----------
    pose : Pose or None
        Best model-to-camera pose (refined); None when ``failed``.
    score : float
        Its render-and-compare score in [0, 1] (depth agreement over rendered-or-observed object pixels).
    n_hypotheses : int
        Hypotheses generated and refined.
    method : str
        Generator of the best one (``"plane"``, ``"global"``; ``"+colour"`` when symmetry was resolved by colour).
    time_s : float
        Wall time.
    candidates : tuple of PoseCandidate
        Best candidates, best first (for diagnostics; the symmetric rotations included).
    failed : bool
        No acceptable pose; ``reason`` says why.
    reason : str
    refine : RefineResult or None
        The final refinement of the chosen pose.
    ambiguous : bool
        The geometry fits several symmetric poses and the frame's colours cannot choose among them (a white,
        black, grey or saturated image): ``failed`` too, and no pose is guessed.
    """

    pose: Pose | None
    score: float
    n_hypotheses: int
    method: str
    time_s: float
    candidates: tuple[PoseCandidate, ...] = ()
    failed: bool = False
    reason: str = ""
    refine: RefineResult | None = field(default=None, repr=False)
    ambiguous: bool = False


# ------------------------------------------------------------------------------------------------ generators
def plane_hypotheses(model: TwinModel, plane: Plane, object_points: np.ndarray, yaw_step_deg: float = 10.0
                     ) -> list[Pose]:
    """Model-to-camera poses with the model z axis on the plane normal, base on the plane, xy at the object's
    centroid projected onto the plane, and the yaw on a grid over one symmetry period."""
    n = plane.normal
    c = plane.project(object_points).mean(0)
    lo, hi = model.bounds_mm
    base = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    period = 360.0 / max(int(model.symmetry_order), 1)
    n_yaw = max(3, int(np.ceil(period / yaw_step_deg - 1e-9)))
    Ra = align_z(n)
    poses = []
    for k in range(n_yaw):
        R = Ra @ rot_z(k * period / n_yaw)
        poses.append(Pose(R, c - R @ base))
    return poses


def global_hypotheses(model: TwinModel, object_points: np.ndarray, config: InitialPoseConfig = InitialPoseConfig()
                      ) -> list[Pose]:
    """6-DoF hypotheses from FPFH + RANSAC feature matching (Open3D) of model samples to the scene points."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    v = config.fpfh_voxel_mm
    pts, nrm = model.sample_surface(30000, config.seed)
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    src.normals = o3d.utility.Vector3dVector(nrm)
    src = src.voxel_down_sample(v)
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(object_points, np.float64)))
    tgt = tgt.voxel_down_sample(v)
    if len(tgt.points) < 10 or len(src.points) < 10:
        return []
    tgt.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * v, max_nn=30))
    tgt.orient_normals_towards_camera_location(np.zeros(3))
    param = o3d.geometry.KDTreeSearchParamHybrid(radius=config.fpfh_radius_mm, max_nn=100)
    # open3d's generated stub drops the default of ``indices`` (empty: every point)
    f_src = reg.compute_fpfh_feature(src, param)  # type: ignore[call-arg]
    f_tgt = reg.compute_fpfh_feature(tgt, param)  # type: ignore[call-arg]
    o3d.utility.random.seed(int(config.seed))
    dist = 1.5 * v
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        res = reg.registration_ransac_based_on_feature_matching(
            src, tgt, f_src, f_tgt, True, dist, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(dist)],
            reg.RANSACConvergenceCriteria(config.ransac_iterations, config.ransac_confidence),
        )
    T = np.asarray(res.transformation)
    if res.fitness <= 0 or not np.all(np.isfinite(T)):
        return []
    return [Pose.from_matrix(T)]


# ------------------------------------------------------------------------------------------------ estimate
@dataclass
class _Scene:
    frame: RGBDFrame
    box: tuple[int, int, int, int]
    plane: Plane | None
    object_points: np.ndarray
    object_mask: np.ndarray
    target: ICPTarget
    sensor: SensorModel


def _prepare_scene(frame: RGBDFrame, model: TwinModel, box: Box, config: InitialPoseConfig,
                   sensor: SensorModel | None) -> _Scene | str:
    depth = frame.depth_mm
    intr = frame.intrinsics
    shape = intr.shape
    x0, y0, x1, y1 = box
    valid = depth > 0
    inside = np.zeros(shape, bool)
    inside[y0:y1, x0:x1] = True
    plane = fit_support_plane(frame, box, config.ring_px, config.plane_distance_mm, config.seed)
    vs, us = np.nonzero(inside & valid)
    if len(vs) == 0:
        return f"no valid depth inside the box {box}"
    pts = backproject_pixels(depth, intr, vs, us)
    if plane is None and (x1 - x0) * (y1 - y0) >= 0.9 * shape[0] * shape[1]:
        plane = fit_plane(pts, config.plane_distance_mm, seed=config.seed, min_inlier_fraction=0.3)
    keep = np.zeros(shape, bool)
    if plane is not None:
        hgt = plane.signed_distance(pts)
        sel = (hgt > config.above_mm) & (hgt < 1.5 * model.diameter_mm)
        keep[vs[hgt > -config.plane_distance_mm], us[hgt > -config.plane_distance_mm]] = True
    else:
        sel = np.ones(len(pts), bool)
        keep[vs, us] = True
    obj = pts[sel]
    if len(obj) < 50:
        return f"only {len(obj)} points stand above the support plane in the box {box}: no object there"
    object_mask = np.zeros(shape, bool)
    object_mask[vs[sel], us[sel]] = True
    z = obj[:, 2]
    zr = (float(z.min()) - 0.5 * model.diameter_mm, float(z.max()) + 0.5 * model.diameter_mm)
    h, w = shape
    g = config.final_icp.box_margin_px
    crop = (max(x0 - g, 0), max(y0 - g, 0), min(x1 + g, w), min(y1 + g, h))
    icp = config.final_icp
    target = prepare_target(frame, crop, zr, keep, icp.max_target_points, icp.target_smooth_px, icp.target_max_bend_deg)
    if sensor is None:
        sensor = measure_sensor(frame, box_mask(crop, shape))
    return _Scene(frame, box, plane, obj, object_mask, target, sensor)


def _refine_and_score(scene: _Scene, model: TwinModel, renderer: Renderer, pose: Pose, icp: ICPConfig,
                      config: InitialPoseConfig, method: str) -> PoseCandidate | None:
    res = safe_refine(scene.frame, model, renderer, pose, config=icp, target=scene.target, sensor=scene.sensor)
    if res is None:
        return None
    est = res.estimate
    depth = render_depth(renderer, est, scene.frame.intrinsics)  # the score needs no colour or part map
    return PoseCandidate(est, depth_score(scene.frame, depth, scene.object_mask, config.score_tolerance_mm), method)


def _centre_on_observation(scene: _Scene, model: TwinModel, renderer: Renderer, pose: Pose, config: InitialPoseConfig,
                           iterations: int = 2) -> Pose:
    """Slide a plane hypothesis along the table until the model surface the camera would see above it is centred
    on the observed object points (:func:`~twinspect.pose.placement.slide_to_observation`)."""
    plane = scene.plane
    assert plane is not None  # the plane prior (the only caller) is skipped when no support plane was found
    observed = plane.project(scene.object_points).mean(0)
    return slide_to_observation(renderer, pose, scene.frame.intrinsics, plane, observed, config.above_mm,
                                iterations=iterations)


def _yaw_scan(scene: _Scene, model: TwinModel, renderer: Renderer, best: PoseCandidate, config: InitialPoseConfig
              ) -> PoseCandidate:
    period = min(360.0 / max(int(model.symmetry_order), 1), 60.0)
    steps = np.arange(-period / 2, period / 2 + 1e-9, config.yaw_scan_step_deg)
    scored = []
    for d in steps:
        pose = Pose(best.pose.R @ rot_z(float(d)), best.pose.t_mm)
        depth = render_depth(renderer, pose, scene.frame.intrinsics)
        scored.append((depth_score(scene.frame, depth, scene.object_mask, config.score_tolerance_mm), float(d)))
    top, d_best = max(scored)
    if abs(d_best) < config.yaw_scan_step_deg / 2 or top <= best.score:
        return best
    start = Pose(best.pose.R @ rot_z(d_best), best.pose.t_mm)
    rc = _refine_and_score(scene, model, renderer, start, config.final_icp, config, best.method + "+yaw")
    return rc if rc is not None and rc.score > best.score else best


def _resolve_symmetry(scene: _Scene, model: TwinModel, renderer: Renderer, best: PoseCandidate,
                      config: InitialPoseConfig) -> tuple[list[PoseCandidate], int, float]:
    """The ``n`` rotations of ``best`` about the model z axis, ranked (depth first, then colour); the index of the
    chosen one; and how little colour tells it from the runner-up (best / second colour distance, 0 when only
    one rotation fits the depth)."""
    n = int(model.symmetry_order)
    out = []
    cds: list[float] = []
    for k in range(n):
        R = best.pose.R @ rot_z(k * 360.0 / n)
        pose = Pose(R, best.pose.t_mm)
        r = renderer.render(pose, scene.frame.intrinsics)
        score = depth_score(scene.frame, r.depth_mm, scene.object_mask, config.score_tolerance_mm)
        cd = colour_distance(scene.frame, r.rgb, r.depth_mm, config.score_tolerance_mm, config.lightness_weight)
        out.append(PoseCandidate(pose, score, best.method + "+colour", cd))
        cds.append(cd)
    # geometry first (a rotation that does not fit the depth is out), then colour; index 0 = the unrotated pose
    top = max(c.score for c in out)
    ok = [k for k, c in enumerate(out) if c.score >= top - 0.1]
    order = sorted(ok, key=lambda k: cds[k]) + [k for k in range(n) if k not in ok]
    ratio = 0.0
    if len(ok) > 1:
        a, b = cds[order[0]], cds[order[1]]
        ratio = 1.0 if not np.isfinite(b) or b <= 0 else float(a / b)
    return [out[k] for k in order], order[0], ratio


def _generate(scene: _Scene, model: TwinModel, renderer: Renderer, config: InitialPoseConfig,
              hint: Pose | None = None) -> tuple[list[PoseCandidate], int]:
    """Every generator's hypotheses, each briefly refined and scored; the candidates and the hypothesis count.
    A detection's pose (``hint``, already checked against the frame by the detector) is the only hypothesis."""
    if hint is not None:
        depth = render_depth(renderer, hint, scene.frame.intrinsics)
        score = depth_score(scene.frame, depth, scene.object_mask, config.score_tolerance_mm)
        return [PoseCandidate(hint, score, "detection")], 1
    cands: list[PoseCandidate] = []
    n_hyp = 0
    for method in config.methods:
        if method == "plane":
            if scene.plane is None:
                log.info("no support plane around the box: plane prior skipped")
                continue
            hyps = plane_hypotheses(model, scene.plane, scene.object_points, config.yaw_step_deg)
            hyps = [_centre_on_observation(scene, model, renderer, h, config) for h in hyps]
        else:
            if cands and max(c.score for c in cands) >= config.global_if_score_below:
                continue
            hyps = global_hypotheses(model, scene.object_points, config)
        n_hyp += len(hyps)
        for h in hyps:
            c = _refine_and_score(scene, model, renderer, h, config.short_icp, config, method)
            if c is not None:
                cands.append(c)
    return cands, n_hyp


def _pick_coloured_twin(scene: _Scene, model: TwinModel, renderer: Renderer, best: PoseCandidate,
                        config: InitialPoseConfig) -> tuple[PoseCandidate, list[PoseCandidate], float]:
    """The symmetric rotation of ``best`` whose colours fit (refined when it is not ``best`` itself), the
    ranking of the rotations and the colour ambiguity ratio (:func:`_resolve_symmetry`)."""
    sym, k_best, ratio = _resolve_symmetry(scene, model, renderer, best, config)
    if k_best == 0:
        best = PoseCandidate(best.pose, best.score, sym[0].method, sym[0].colour_distance)
    else:
        rc = _refine_and_score(scene, model, renderer, sym[0].pose, config.final_icp, config, sym[0].method)
        if rc is not None and rc.score >= best.score - 0.1:
            best = PoseCandidate(rc.pose, rc.score, rc.method, sym[0].colour_distance)
    return best, [best] + sym[1:], ratio


def _refine_best(scene: _Scene, model: TwinModel, renderer: Renderer, cands: list[PoseCandidate],
                 config: InitialPoseConfig) -> list[PoseCandidate]:
    """The ``keep_best`` highest-scoring hypotheses refined and rescored, best first (those that refine)."""
    cands.sort(key=lambda c: -c.score)
    refined = []
    for c in cands[: config.keep_best]:
        rc = _refine_and_score(scene, model, renderer, c.pose, config.final_icp, config, c.method)
        if rc is not None:
            refined.append(rc)
    return sorted(refined, key=lambda c: -c.score)


def _check_inputs(frame: RGBDFrame, model: TwinModel, renderer: Renderer, box: Box | Detection | None,
                  search: tuple[TwinModel, Renderer] | None) -> tuple[Box, tuple[TwinModel, Renderer]]:
    """The box (whole image when None) and the model and renderer the search runs on, checked."""
    check_frame(frame, "estimate_initial_pose")
    if getattr(renderer, "model", model) is not model:
        raise RegistrationError("the renderer was created for another model than the one given")
    light, light_renderer = search if search is not None else (model, renderer)
    if getattr(light_renderer, "model", light) is not light or len(light.parts) != len(model.parts):
        raise RegistrationError("search: expected a copy of the model with the same parts and its own renderer")
    shape = frame.intrinsics.shape
    if isinstance(box, Detection):
        box = box.bbox_xyxy
    box = (0, 0, shape[1], shape[0]) if box is None else check_box(box, shape, "box", RegistrationError)
    return box, (light, light_renderer)


def estimate_initial_pose(
    frame: RGBDFrame,
    model: TwinModel,
    renderer: Renderer,
    box: Box | Detection | None = None,
    config: InitialPoseConfig = InitialPoseConfig(),
    sensor: SensorModel | None = None,
    search: tuple[TwinModel, Renderer] | None = None,
) -> InitialPoseResult:
    """Estimate the model-to-camera pose from scratch (zero-shot: CAD model + depth + colour, no training).

    Parameters
    ----------
    frame : RGBDFrame
        The observation.
    model : TwinModel
        The object (its ``symmetry_order`` drives the yaw grid and the colour resolution).
    renderer : Renderer
        Renders ``model``; reused for every hypothesis.
    box : (x0, y0, x1, y1) or Detection, optional
        Where the object is (end exclusive); the whole image when None. A detection with a ``pose_hint`` (the
        clutter detector's) starts from that pose alone, scored on the rendered pixels only (neighbours in the box
        do not count against it).
    config : InitialPoseConfig
    sensor : SensorModel, optional
        The frame's depth sensor; measured around the box when None.
    search : (TwinModel, Renderer), optional
        A lighter copy of ``model`` (the same parts, fewer triangles: ``search_max_faces``) and its renderer: the
        hypotheses are generated, refined and ranked on it, and only the final refinement runs on ``model``.

    Returns
    -------
    InitialPoseResult
        ``failed`` (pose None) when no object stands in the box or no hypothesis scores ``min_score``.

    Raises
    ------
    FrameError
        Depth all zero, NaN/inf, or of another size than the intrinsics.
    """
    t0 = time.perf_counter()
    hint = box.pose_hint if isinstance(box, Detection) else None
    box, (light, light_renderer) = _check_inputs(frame, model, renderer, box, search)

    def fail(reason: str, n: int = 0, cands=()) -> InitialPoseResult:
        log.info("initial pose failed: %s", reason)
        best = max((c.score for c in cands), default=0.0)
        return InitialPoseResult(None, best, n, "", time.perf_counter() - t0, tuple(cands), True, reason)

    scene = _prepare_scene(frame, model, box, config, sensor)
    if isinstance(scene, str):
        return fail(scene)
    if hint is not None:  # in clutter the box holds neighbours: the scores count the rendered pixels only
        scene.object_mask = np.zeros_like(scene.object_mask)
    cands, n_hyp = _generate(scene, light, light_renderer, config, hint)
    if not cands:
        return fail("no hypothesis could be refined", n_hyp)
    refined = _refine_best(scene, light, light_renderer, cands, config)
    if not refined:
        return fail("no candidate survived the full refinement", n_hyp, cands)
    best = refined[0]
    if config.yaw_scan_step_deg > 0:
        best = _yaw_scan(scene, light, light_renderer, best, config)  # scoring only: not counted as hypotheses
    ranked = [best] + refined[1:]
    if config.resolve_symmetry and model.symmetry_order > 1:
        best, ranked, ratio = _pick_coloured_twin(scene, light, light_renderer, best, config)
        n_hyp += int(model.symmetry_order)
        if ratio > config.colour_ambiguity_ratio:
            res = fail(f"ambiguous: the frame's colours cannot tell the {model.symmetry_order} symmetric poses apart "
                       f"(colour distance of the best {ratio:.2f} x the next's, > {config.colour_ambiguity_ratio})",
                       n_hyp, ranked[:10])
            return replace(res, ambiguous=True)
    if best.score < config.min_score:
        return fail(f"best render-and-compare score {best.score:.2f} < {config.min_score}", n_hyp, ranked[:10])
    # a detection's pose is refined on the frame around its own projection (the box may hold its neighbours)
    final = safe_refine(frame, model, renderer, best.pose, config=config.final_icp,
                        target=None if hint is not None else scene.target, sensor=scene.sensor)
    if final is None or final.failed:
        why = "not refinable" if final is None else final.reason
        return fail(f"the best candidate failed its final refinement: {why}", n_hyp, ranked[:10])
    return InitialPoseResult(final.pose, best.score, n_hyp, best.method, time.perf_counter() - t0,
                             tuple(ranked[:10]), False, "", final)
