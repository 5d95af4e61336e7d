"""Pose refinement: multi-scale point-to-plane ICP of the twin's camera-visible surface onto the frame's depth.

The source is what the camera can see of the model at the current pose (rendered, back-projected, grazing
points dropped), re-rendered between scales when the pose has moved; the target is the frame's depth inside the
detection box. A render-and-compare check at the end marks a pose ``failed`` instead of returning it silently
wrong (paper Sec. 3.3; probe results in ``shared/ENV.md``).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.core.errors import RegistrationError, RenderError, TwinspectError
from twinspect.core.frame import RGBDFrame
from twinspect.core.pose import Pose
from twinspect.detect.base import check_box, check_frame
from twinspect.pose.cloud import ICPTarget, prepare_target, stride_for, visible_source

__all__ = ["ICPScale", "ICPConfig", "RefineResult", "refine_pose", "render_check"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ICPScale:
    """One level of the multi-scale ICP.

    Attributes
    ----------
    voxel_mm : float
        Sampling spacing of the source (rendered pixels are taken every ``voxel_mm`` on the object), mm.
    max_corr_mm : float
        Largest source-target distance of a correspondence, mm (also the Tukey kernel's width).
    iterations : int
        Most Gauss-Newton iterations at this level.
    projective : bool
        Correspondences by projecting each source point into the depth image (the full-resolution target pixel
        on its ray, KinectFusion-style: exact and O(1)) instead of the nearest neighbour in a KD-tree of the
        subsampled target. Use it at fine scales, once the pose is within a few mm.
    """

    voxel_mm: float
    max_corr_mm: float
    iterations: int
    projective: bool = False


@dataclass(frozen=True)
class ICPConfig:
    """Settings of :func:`refine_pose` (defaults: ~150 mm object on a VGA frame at ~0.5 m).

    Attributes
    ----------
    scales : tuple of ICPScale
        Coarse to fine: voxel / max corr. 8/40, 4/20 mm by nearest neighbours, then 2/6, 1/2 mm projective (the
        probe's 4/20, 2/6, 1/2 plus a wider first scale for a wider basin).
    kernel : {"tukey", "none"}
        Robust kernel on the point-to-plane residual (Tukey's biweight of width ``max_corr_mm * kernel_scale``).
    plane : {"source", "target"}
        Whose tangent plane the point-to-plane residual uses: the rendered model's (exact normals, the default) or
        the depth's (classic; its normals are noisy and mixed at creases). The other normal only gates pairs.
    point_weight : float
        Weight of a point-to-point term added at nearest-neighbour scales (0 = pure point-to-plane); it keeps
        directions that the visible planes leave unconstrained from stalling or drifting. Seen from above, the
        motor's in-plane translation is held only by steep walls (mostly dropped as grazing): pure point-to-plane
        ended 7 % of 10 deg / 10 mm starts in a rotated local minimum, weight 1 none.
    solver : {"numpy", "open3d"}
        ``numpy``: Gauss-Newton on a scipy KD-tree built once per call and reused by every scale and iteration;
        ``open3d``: ``registration_icp`` with ``TransformationEstimationPointToPlane(TukeyLoss)`` per scale
        (target normals, nearest neighbours only).
    max_source_points, max_target_points : int
        Point budgets (evenly subsampled above them).
    max_incidence_deg : float
        Visible model points seen at a larger angle between surface normal and viewing ray are dropped (the sensor
        would not return them).
    max_normal_angle_deg : float
        Correspondences whose source (rendered) and target (depth) normals differ by more than this are dropped.
    rerender_mm : float
        The visible set is re-rendered before a scale when the pose moved by more than this (0 = always).
    depth_margin_mm : float
        Target points farther than this in front of / behind the model's rendered depth range are dropped.
    box_margin_px : int
        The detection box is grown by this before cropping the target.
    min_fitness : float
        Below this fraction of source points with a correspondence (final scale) the result is ``failed``.
    max_rmse_mm : float or None
        Above this point-to-plane RMSE of the correspondences (final scale) the result is ``failed``; None = 0.75 x
        the final ``max_corr_mm``.
    check_tolerance_mm : float
        Render-and-compare tolerance: a rendered pixel is supported when the frame's depth is within this.
    check_erode_px : int
        The rendered silhouette is eroded by this before the check (sensor depth edges are blurred and shifted).
    min_support, max_violation : float
        ``failed`` when fewer rendered pixels than ``min_support`` are supported, or more than ``max_violation``
        see the frame's depth *behind* the model (free space the model would fill). A defect changes a few
        percent of a part's pixels; a wrong local minimum (e.g. a ring of coils half a slot off) far more, so
        ``min_support`` 0.8 turns such poses into a clear failure instead of a silently wrong pose.
    target_smooth_px : int
        Box filter (px) on the depth before the target's normals (with ``plane="source"`` they only gate pairs).
    target_max_bend_deg : float or None
        Target pixels on creases (bend above this) are dropped; None keeps them.
    converge_rad, converge_mm : float
        The final scale stops when a step rotates and moves less than these.
    converge_scale_power : float
        Coarser scales stop at these tolerances times ``(max_corr_mm / final max_corr_mm) ** power``: they only
        have to bring the pose into the next scale's basin (2: 8/40 stops below 0.8 mm, 4/20 below 0.2 mm; this
        cut the mean iterations from 23.5 to 14.5 with the same accuracy, 300 trials at 10 deg / 10 mm).
    resolve_symmetry : bool
        For a model with ``symmetry_order`` n > 1, compare the rendered albedo at the estimate with its two
        neighbouring twins (+-360/n deg about the model z axis) and, when a twin's colour distance is below
        ``symmetry_colour_ratio`` times the estimate's, refine that twin instead (a start beyond half the symmetry
        period lands ICP on the neighbouring coil: geometry alone cannot tell). Costs three renders.
    twin_check_yaw_fraction : float
        The same colour check runs also without ``resolve_symmetry`` when ICP turned the pose about the model z
        axis by more than this fraction of the symmetry period: a start that far off may have been beyond half
        a period, in the basin of the neighbouring twin (0 disables).
    yaw_rescue_below_support, yaw_rescue_step_deg : float
        For a model with ``symmetry_order`` > 1 whose final depth support is below this fraction, level the
        estimate on the support plane around the box (when one within 25 deg of the model's z axis is found),
        re-centre it on the observation in the plane of the model's base (centroids of the visible surface above it),
        scan the yaw over one period in this step around the estimate and the re-centred pose (render-and-compare
        only) and refine the best (0 disables). Only poor fits pay for it; defects lower the support too, so the
        rescued pose must fit better to be kept.
    """

    scales: tuple[ICPScale, ...] = (
        ICPScale(8.0, 40.0, 10), ICPScale(4.0, 20.0, 10), ICPScale(2.0, 6.0, 6, projective=True),
        ICPScale(1.0, 2.0, 6, projective=True),
    )
    kernel: str = "tukey"
    kernel_scale: float = 1.0
    plane: str = "source"
    point_weight: float = 1.0
    solver: str = "numpy"
    max_source_points: int = 1500
    max_target_points: int = 12000
    max_incidence_deg: float = 75.0
    max_normal_angle_deg: float = 45.0
    rerender_mm: float = 0.5
    depth_margin_mm: float = 30.0
    box_margin_px: int = 8
    min_fitness: float = 0.3
    max_rmse_mm: float | None = None
    check_tolerance_mm: float = 5.0
    check_erode_px: int = 2
    min_support: float = 0.8
    max_violation: float = 0.2
    target_smooth_px: int = 1
    target_max_bend_deg: float | None = None
    converge_rad: float = 2e-5
    converge_mm: float = 2e-3
    converge_scale_power: float = 2.0
    resolve_symmetry: bool = False
    yaw_rescue_below_support: float = 0.93
    yaw_rescue_step_deg: float = 2.0
    symmetry_colour_ratio: float = 0.8
    twin_check_yaw_fraction: float = 0.2

    def __post_init__(self) -> None:
        if not self.scales:
            raise RegistrationError("ICPConfig.scales must hold at least one ICPScale")
        for s in self.scales:
            if s.voxel_mm <= 0 or s.max_corr_mm <= 0 or s.iterations < 1:
                raise RegistrationError(f"ICP scale needs voxel_mm > 0, max_corr_mm > 0, iterations >= 1, got {s}")
        if self.kernel not in ("tukey", "none"):
            raise RegistrationError(f"ICPConfig.kernel must be 'tukey' or 'none', got {self.kernel!r}")
        if self.plane not in ("source", "target"):
            raise RegistrationError(f"ICPConfig.plane must be 'source' or 'target', got {self.plane!r}")
        if self.solver not in ("numpy", "open3d"):
            raise RegistrationError(f"ICPConfig.solver must be 'numpy' or 'open3d', got {self.solver!r}")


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


def _grow(box, margin: int, shape) -> tuple[int, int, int, int]:
    h, w = shape
    x0, y0, x1, y1 = box
    return max(x0 - margin, 0), max(y0 - margin, 0), min(x1 + margin, w), min(y1 + margin, h)


def _rodrigues(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * (K @ K)


def _correspond(src, R, t, target: ICPTarget, scale: ICPScale, cos_normal: float):
    """Associate source points (model frame, with normals) at pose R, t; drop pairs whose normals disagree.

    Returns camera-space source points, their rotated source normals, and the target points and normals.
    """
    src_m, nrm_m = src
    p = src_m @ R.T + t
    sel, q, nt = target.associate(p, scale.max_corr_mm, scale.projective)
    ns = nrm_m[sel] @ R.T
    good = np.einsum("ij,ij->i", ns, nt) > cos_normal
    return p[sel[good]], ns[good], q[good], nt[good]


def _residuals(pp, ns, q, nt, plane: str) -> tuple[np.ndarray, np.ndarray]:
    """Point-to-plane residuals (mm) and their (n, 6) Jacobian w.r.t. a rotation about the source centroid.

    ``plane="source"``: distance of the target point to the source's tangent plane (the plane moves with the
    model; the rendered normals are exact, the depth's are noisy and mixed at creases); ``"target"``: the classic
    distance of the source point to the target's tangent plane.
    """
    c = pp.mean(0)
    if plane == "source":
        r = np.einsum("ij,ij->i", ns, pp - q)
        return r, np.hstack([np.cross(q - c, ns), ns])
    r = np.einsum("ij,ij->i", nt, pp - q)
    return r, np.hstack([np.cross(pp - c, nt), nt])


_MIN_EIGEN_RATIO = 1e-4


def _solve_step(A: np.ndarray, b: np.ndarray, rho: float) -> np.ndarray | None:
    """Gauss-Newton step (rotation vector, translation mm) from the normal equations ``A x = b``, degeneracy-aware.

    The equations are solved in units where rotations are scaled by the points' RMS radius ``rho``, and directions
    whose eigenvalue is below 1e-4 of the largest (sliding along a plane, turning a cylinder) are left unchanged
    instead of being driven by noise (cf. Zhang et al., ICRA 2016, "On degeneracy of optimization-based state
    estimation problems").
    """
    s = np.array([1.0 / rho] * 3 + [1.0] * 3)
    As = A * s[:, None] * s[None, :]
    bs = b * s
    try:
        evals, evecs = np.linalg.eigh(As)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(evals)) or evals[-1] <= 0:
        return None
    keep = evals > _MIN_EIGEN_RATIO * evals[-1]
    x = evecs[:, keep] @ ((evecs[:, keep].T @ bs) / evals[keep])
    return x * s


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _point_to_point_system(o: np.ndarray, d: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normal equations (6, 6), (6,) of the point-to-point residuals ``d = p - q`` (n, 3) with weights ``w`` (n,)
    for a rotation about the centroid (``o = p - c``): per point J = [-[o]x, I], summed in closed form."""
    wo = o * w[:, None]
    sw, swo = float(w.sum()), wo.sum(0)
    A = np.zeros((6, 6))
    A[:3, :3] = np.eye(3) * float(np.einsum("ij,ij->", wo, o)) - wo.T @ o
    A[:3, 3:] = _skew(swo)
    A[3:, :3] = -_skew(swo)
    A[3:, 3:] = np.eye(3) * sw
    b = -np.concatenate([np.cross(wo, d).sum(0), (d * w[:, None]).sum(0)])
    return A, b


def _icp_numpy(src, R, t, target: ICPTarget, scale: ICPScale, config: ICPConfig):
    """Point-to-plane Gauss-Newton with Tukey weights; returns R, t, iterations, converged."""
    k = scale.max_corr_mm * config.kernel_scale
    cos_normal = np.cos(np.deg2rad(config.max_normal_angle_deg))
    point_term = config.point_weight > 0 and not scale.projective
    # coarse scales only bring the pose into the next one's basin: their convergence test scales with their width
    loose = max(scale.max_corr_mm / config.scales[-1].max_corr_mm, 1.0) ** config.converge_scale_power
    it = 0
    for it in range(1, scale.iterations + 1):  # noqa: B007 - the count is returned
        pp, ns, q, nt = _correspond(src, R, t, target, scale, cos_normal)
        if len(pp) < 6:
            return R, t, it, False
        r, J = _residuals(pp, ns, q, nt, config.plane)
        c = pp.mean(0)
        o = pp - c
        w = (1.0 - (r / k) ** 2) ** 2 * (np.abs(r) < k) if config.kernel == "tukey" else np.ones(len(r))
        Jw = J * w[:, None]
        A, b = Jw.T @ J, -Jw.T @ r
        if point_term:
            # a weak point-to-point term (nearest neighbours only) pins the directions that planes leave free
            Ap, bp = _point_to_point_system(o, pp - q, config.point_weight * w)
            A, b = A + Ap, b + bp
        rho = max(float(np.sqrt(np.einsum("ij,ij->", o, o) / len(o))), 1.0)
        x = _solve_step(A, b, rho)
        if x is None:
            return R, t, it, False
        # trust region: no single step beyond the correspondence distance (or ~11 deg)
        x *= min(1.0, 0.2 / max(np.linalg.norm(x[:3]), 1e-12), scale.max_corr_mm / max(np.linalg.norm(x[3:]), 1e-12))
        dR = _rodrigues(x[:3])
        R = dR @ R
        t = dR @ (t - c) + c + x[3:]
        if np.linalg.norm(x[:3]) < config.converge_rad * loose and np.linalg.norm(x[3:]) < config.converge_mm * loose:
            return R, t, it, True
    return R, t, it, False


def _icp_open3d(src, R, t, target: ICPTarget, scale: ICPScale, config: ICPConfig):
    import open3d as o3d

    src_m = src[0]
    reg = o3d.pipelines.registration
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    kernel = reg.TukeyLoss(scale.max_corr_mm * config.kernel_scale) if config.kernel == "tukey" else reg.L2Loss()
    res = reg.registration_icp(
        o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src_m)), target.open3d_cloud(), scale.max_corr_mm, T,
        reg.TransformationEstimationPointToPlane(kernel),
        reg.ICPConvergenceCriteria(relative_fitness=1e-7, relative_rmse=1e-7, max_iteration=scale.iterations),
    )
    Tn = np.asarray(res.transformation)
    return Tn[:3, :3].copy(), Tn[:3, 3].copy(), scale.iterations, False


def _fit_stats(src, R, t, target: ICPTarget, scale: ICPScale, config: ICPConfig) -> tuple[float, float]:
    if len(src[0]) == 0:
        return 0.0, float("inf")
    pp, ns, q, nt = _correspond(src, R, t, target, scale, np.cos(np.deg2rad(config.max_normal_angle_deg)))
    if len(pp) == 0:
        return 0.0, float("inf")
    r, _ = _residuals(pp, ns, q, nt, config.plane)
    return len(pp) / len(src[0]), float(np.sqrt(np.mean(r**2)))


def _moved_mm(a: Pose, b: Pose, radius_mm: float) -> float:
    cos = np.clip((np.trace(a.R.T @ b.R) - 1) / 2, -1.0, 1.0)
    return float(np.linalg.norm(a.t_mm - b.t_mm) + np.arccos(cos) * radius_mm)


def render_check(frame: RGBDFrame, render_depth: np.ndarray, tolerance_mm: float, erode_px: int = 0
                 ) -> tuple[float, float, int]:
    """Render-and-compare in depth: (support, violation, n) over rendered pixels with valid frame depth.

    ``support``: fraction where |frame - render| < tolerance; ``violation``: fraction where the frame is farther
    than the render by more than the tolerance (the model would fill space the sensor sees through). The rendered
    mask is eroded by ``erode_px`` first.
    """
    m = render_depth > 0
    if erode_px > 0:
        import cv2

        k = np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8)
        m = cv2.erode(m.astype(np.uint8), k) > 0
    m &= frame.depth_mm > 0
    n = int(np.count_nonzero(m))
    if n == 0:
        return 0.0, 0.0, 0
    diff = frame.depth_mm[m] - render_depth[m]
    return float(np.mean(np.abs(diff) < tolerance_mm)), float(np.mean(diff > tolerance_mm)), n


def _on_support_plane(frame: RGBDFrame, model: TwinModel, pose: Pose, box, max_tilt_deg: float = 25.0
                      ) -> Pose | None:
    """``pose`` turned so the model's z axis is the normal of the support plane around ``box``
    (:func:`~twinspect.pose.placement.fit_support_plane`) and moved along it until the model's base
    (``bounds_mm[0, 2]``) lies on the plane.

    None when no plane is found or its normal is more than ``max_tilt_deg`` from the model's z axis (the object
    does not stand on it).
    """
    from twinspect.pose.placement import fit_support_plane, rotation_between

    plane = fit_support_plane(frame, box)
    if plane is None:
        return None
    up, n = pose.R[:, 2], plane.normal
    if float(up @ n) < np.cos(np.deg2rad(max_tilt_deg)):
        return None
    out = Pose(rotation_between(up, n) @ pose.R, pose.t_mm)
    base = out.apply(np.array([[0.0, 0.0, float(model.bounds_mm[0, 2])]]))[0]
    return Pose(out.R, out.t_mm - float(plane.signed_distance(base[None])[0]) * n)


def _recentre(frame: RGBDFrame, renderer, model: TwinModel, pose: Pose, box, above_mm: float = 3.0
              ) -> Pose | None:
    """Slide ``pose`` in the plane of the model's base (normal = model z axis) until the model surface the camera
    would see above that plane is centred on the frame's points above it in ``box``
    (:func:`~twinspect.pose.placement.slide_to_observation`, rendered pixels only where the frame has depth).

    ICP of a ring of identical coils can stall a slot pitch off in translation (the plate's top holds only the
    tilt, the coils repeat); the centroids of what is seen do not repeat. None when fewer than 50 frame points
    stand above the base.
    """
    from twinspect.detect.geometry import Plane
    from twinspect.pose.placement import slide_to_observation

    up = pose.R[:, 2]
    base = pose.apply(np.array([[0.0, 0.0, float(model.bounds_mm[0, 2])]]))[0]
    plane = Plane(up, -float(up @ base), 0, 0.0)
    intr = frame.intrinsics
    x0, y0, x1, y1 = box
    inside = np.zeros(intr.shape, bool)
    inside[y0:y1, x0:x1] = True
    valid = frame.depth_mm > 0
    pts = intr.backproject(frame.depth_mm, inside & valid).astype(np.float64)
    h = plane.signed_distance(pts)
    pts = pts[(h > above_mm) & (h < float(model.diameter_mm))]
    if len(pts) < 50:
        return None
    return slide_to_observation(renderer, pose, intr, plane, plane.project(pts).mean(0), above_mm,
                                float(model.diameter_mm), valid)


def _yaw_rescue(frame: RGBDFrame, renderer, starts: list[tuple[Pose, float]], order: int, config
                ) -> Pose | None:
    """Scan the yaw about the model z axis over one symmetry period around each start by render-and-compare
    (depth support); the best pose when it beats every start's own support by 0.02, else None.

    A nearly symmetric part (a ring of coils) has ICP minima half a period off, where the robust kernel ignores
    the repeated features; the scan finds the yaw where they line up again. ``starts`` holds (pose, support).
    """
    from twinspect.pose.scores import rot_z
    from twinspect.render.base import render_depth

    period = 360.0 / order
    best = max(sup for _, sup in starts)
    best_pose = None
    for start, _ in starts:
        for d in np.arange(-period / 2, period / 2 + 1e-9, config.yaw_rescue_step_deg):
            pose = Pose(start.R @ rot_z(float(d)), start.t_mm)
            try:
                depth = render_depth(renderer, pose, frame.intrinsics)
            except RenderError:
                continue
            sup, _, n = render_check(frame, depth, config.check_tolerance_mm, config.check_erode_px)
            if n > 0 and sup > best + 0.02:
                best, best_pose = sup, pose
    return best_pose


def _yaw_moved_deg(a: Pose, b: Pose) -> float:
    """Rotation about the model z axis between two poses, degrees in [0, 180]."""
    d = a.R.T @ b.R
    return float(abs(np.degrees(np.arctan2(d[1, 0] - d[0, 1], d[0, 0] + d[1, 1]))))


def refine_pose(
    frame: RGBDFrame,
    model: TwinModel,
    renderer,
    initial_pose: Pose,
    box: tuple[int, int, int, int] | None = None,
    config: ICPConfig = ICPConfig(),
    target: ICPTarget | None = None,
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
        Scales, kernel, budgets and the acceptance checks.
    target : ICPTarget, optional
        A prepared target (:func:`prepare_target`), to refine many hypotheses against one frame; ``box`` is then
        ignored for cropping.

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
    check_frame(frame, "refine_pose")
    if not isinstance(initial_pose, Pose):
        raise RegistrationError(f"initial_pose must be a Pose, got {type(initial_pose).__name__}")
    if getattr(renderer, "model", model) is not model:
        raise RegistrationError("the renderer was created for another model than the one given to refine_pose")
    from twinspect.render.base import projected_box, render_depth

    intr = frame.intrinsics
    shape = intr.shape
    try:
        d0 = render_depth(renderer, initial_pose, intr)
    except RenderError as exc:
        raise RegistrationError(f"cannot render the model at the initial pose: {exc}") from None
    if not d0.any():
        raise RegistrationError(f"the model is not visible in the image at the initial pose {initial_pose}")
    if target is None:
        if box is not None:
            crop = _grow(check_box(box, shape, "detection box", RegistrationError), config.box_margin_px, shape)
        else:
            pb = projected_box(model, initial_pose, intr, margin_px=0) or (0, 0, intr.width, intr.height)
            m = int(0.15 * max(pb[2] - pb[0], pb[3] - pb[1]))
            crop = _grow(pb, m, shape)
        zr = d0[d0 > 0]
        target = prepare_target(
            frame, crop, (float(zr.min()) - config.depth_margin_mm, float(zr.max()) + config.depth_margin_mm),
            max_target_points=config.max_target_points, smooth_px=config.target_smooth_px,
            max_bend_deg=config.target_max_bend_deg,
        )
    radius = 0.5 * model.diameter_mm
    z_mm = float(initial_pose.t_mm[2])
    R, t = initial_pose.R.copy(), initial_pose.t_mm.copy()
    render, render_pose = d0, initial_pose
    icp = _icp_numpy if config.solver == "numpy" else _icp_open3d
    iterations, converged, lost, src = 0, False, False, (np.zeros((0, 3)), np.zeros((0, 3)))
    for i, scale in enumerate(config.scales):
        pose = Pose(R, t)
        if i > 0 and _moved_mm(pose, render_pose, radius) > config.rerender_mm:
            try:
                render, render_pose = render_depth(renderer, pose, intr), pose
            except RenderError:  # the estimate left the view (e.g. behind the camera): judged below
                lost = True
                break
        rbox = projected_box(model, render_pose, intr, margin_px=1) or (0, 0, intr.width, intr.height)
        if rbox == (0, 0, 0, 0):
            break
        src = visible_source(render, intr, render_pose, rbox, stride_for(scale.voxel_mm, intr, z_mm),
                             config.max_incidence_deg, config.max_source_points)
        if len(src[0]) < 6:
            break
        R, t, n_it, converged = icp(src, R, t, target, scale, config)
        iterations += n_it
    estimate = Pose(R, t)
    fitness, rmse = _fit_stats(src, R, t, target, config.scales[-1], config)
    if not lost and _moved_mm(estimate, render_pose, radius) > 1.0:
        try:
            render = render_depth(renderer, estimate, intr)
        except RenderError:
            lost = True
    support, violation, n_px = (0.0, 0.0, 0) if lost else render_check(
        frame, render, config.check_tolerance_mm, config.check_erode_px)
    if (config.yaw_rescue_below_support > 0 and model.symmetry_order > 1 and not lost and n_px > 0
            and support < config.yaw_rescue_below_support):
        starts = [(estimate, support)]
        level = _on_support_plane(frame, model, estimate, target.box)
        moved = _recentre(frame, renderer, model, level if level is not None else estimate, target.box)
        if moved is not None:
            starts.append((moved, 0.0))
        better = _yaw_rescue(frame, renderer, starts, int(model.symmetry_order), config)
        if better is not None:
            # the scan may land on any symmetric twin: the rescued pose always gets the colour check
            sub = replace(config, yaw_rescue_below_support=0.0, resolve_symmetry=True,
                          scales=config.scales[1:] or config.scales)
            res = refine_pose(frame, model, renderer, better, config=sub, target=target)
            if not res.failed and res.support > support:
                return replace(res, iterations=res.iterations + iterations, time_ms=(time.perf_counter() - t0) * 1e3)
    period = 360.0 / max(int(model.symmetry_order), 1)
    if (model.symmetry_order > 1 and not lost and (config.resolve_symmetry or (
            config.twin_check_yaw_fraction > 0
            and _yaw_moved_deg(initial_pose, estimate) > config.twin_check_yaw_fraction * period))):
        twin = _better_coloured_twin(frame, renderer, estimate, int(model.symmetry_order), config)
        if twin is not None:
            sub = replace(config, resolve_symmetry=False, twin_check_yaw_fraction=0.0,
                          scales=config.scales[1:] or config.scales)
            res = refine_pose(frame, model, renderer, twin, config=sub, target=target)
            return replace(res, iterations=res.iterations + iterations, time_ms=(time.perf_counter() - t0) * 1e3)
    max_rmse = 0.75 * config.scales[-1].max_corr_mm if config.max_rmse_mm is None else config.max_rmse_mm
    reason = ""
    if lost:
        reason = "the estimate left the camera's view"
    elif len(src[0]) < 6:
        reason = f"too few visible model points ({len(src[0])}) at the current pose"
    elif fitness < config.min_fitness:
        reason = f"fitness {fitness:.2f} < {config.min_fitness} (too few model points have a depth match)"
    elif rmse > max_rmse:
        reason = f"inlier RMSE {rmse:.2f} mm > {max_rmse:.2f} mm"
    elif n_px == 0:
        reason = "the model is not visible at the refined pose"
    elif violation > config.max_violation:
        reason = f"{violation:.0%} of the model's pixels see depth behind it (> {config.max_violation:.0%})"
    elif support < config.min_support:
        reason = f"only {support:.0%} of the model's pixels agree with the depth (< {config.min_support:.0%})"
    failed = bool(reason)
    if failed:
        log.debug("refinement failed: %s", reason)
    return RefineResult(
        None if failed else estimate, fitness, rmse, iterations, converged, failed, reason,
        (time.perf_counter() - t0) * 1e3, estimate, support, violation, len(src[0]), len(target),
    )


def _better_coloured_twin(frame: RGBDFrame, renderer, estimate: Pose, n: int, config: ICPConfig) -> Pose | None:
    """The neighbouring symmetric twin of ``estimate`` when its colours match the frame clearly better, else None."""
    from twinspect.pose.scores import colour_distance, rot_z

    try:
        render = renderer.render(estimate, frame.intrinsics)
    except RenderError:
        return None
    d0 = colour_distance(frame, render.rgb, render.depth_mm, config.check_tolerance_mm, stride=2)
    best, best_d = None, config.symmetry_colour_ratio * d0
    for k in (1, -1):
        twin = Pose(estimate.R @ rot_z(k * 360.0 / n), estimate.t_mm)
        try:
            r = renderer.render(twin, frame.intrinsics)
        except RenderError:
            continue
        d = colour_distance(frame, r.rgb, r.depth_mm, config.check_tolerance_mm, stride=2)
        if d < best_d:
            best, best_d = twin, d
    return best


def _safe_refine(*args, **kwargs) -> RefineResult | None:
    """:func:`refine_pose` that returns None instead of raising on unusable input (for hypothesis loops)."""
    try:
        return refine_pose(*args, **kwargs)
    except TwinspectError as exc:
        log.debug("hypothesis skipped: %s", exc)
        return None
