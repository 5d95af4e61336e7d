"""The tools a user would pick instead of ours, set up as a user would, for the pose benchmarks.

Refinement: Open3D's multi-scale point-to-plane :func:`open3d.pipelines.registration.registration_icp` of model
samples onto the observed cloud (the frame's depth back-projected inside the grown box, normals estimated on it),
as in Open3D's multi-scale ICP tutorial and the do-it-yourself stack around FoundationPose
(:func:`open3d_icp`). Initial pose from scratch: Open3D FPFH features + RANSAC, then that ICP
(:func:`fpfh_ransac_pose`, Rusu et al., "Fast Point Feature Histograms (FPFH) for 3D registration", ICRA 2009),
and OpenCV's point-pair-feature matcher ``cv2.ppf_match_3d`` with its ICP (:class:`PPFMatcher`, Drost et al.,
"Model globally, match locally: efficient and robust 3D object recognition", CVPR 2010).

All lengths are in mm, poses model-to-camera. Open3D and OpenCV are imported when a function runs.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from twinspect.core.errors import BackendUnavailableError, ConfigError, RegistrationError
from twinspect.core.geometry import backproject_pixels, check_box, grow_box
from twinspect.core.pose import Pose

if TYPE_CHECKING:
    from twinspect.cad.model import TwinModel
    from twinspect.core.frame import RGBDFrame
    from twinspect.pose.settings import ICPConfig

__all__ = [
    "PeerScale", "PeerICPConfig", "PeerResult", "ModelCloud", "model_cloud", "observed_points", "open3d_icp",
    "FPFHConfig", "FPFHModel", "fpfh_model", "fpfh_ransac_pose", "PPFConfig", "PPFMatcher",
    "object_points_above_table",
]

Box = tuple[int, int, int, int]


@dataclass(frozen=True)
class PeerScale:
    """One level of the peer's coarse-to-fine ICP: voxel size, maximum correspondence distance (mm), and the
    iteration cap (Open3D also stops when fitness and RMSE change by less than 1e-6)."""

    voxel_mm: float
    max_corr_mm: float
    max_iterations: int = 30


@dataclass(frozen=True)
class PeerICPConfig:
    """Settings of :func:`open3d_icp`.

    Attributes
    ----------
    scales : tuple of PeerScale
        Coarse to fine; default ours (:class:`~twinspect.pose.settings.ICPConfig`): 8/40, 4/20, 2/6, 1/2 mm.
    visible_only : bool
        Keep only the model samples that Open3D's hidden point removal (Katz et al., SIGGRAPH 2007) sees from
        the camera at the initial pose; False uses every sample (hidden faces too).
    model_points : int
        Surface samples of the model (model frame), voxel-downsampled per scale.
    normal_radius_factor, normal_max_nn : float, int
        Target normals: hybrid search within ``factor * voxel`` mm, at most ``max_nn`` neighbours, oriented
        towards the camera.
    box_margin_px : int
        The box is grown by this before cropping the observed cloud (ours: ``ICPConfig.box_margin_px``).
    depth_margin_mm : float
        Observed points farther than the model's bounding sphere at the initial pose plus this are dropped.
    """

    scales: tuple[PeerScale, ...] = (PeerScale(8.0, 40.0), PeerScale(4.0, 20.0), PeerScale(2.0, 6.0),
                                     PeerScale(1.0, 2.0))
    visible_only: bool = False
    model_points: int = 20000
    normal_radius_factor: float = 2.5
    normal_max_nn: int = 30
    box_margin_px: int = 8
    depth_margin_mm: float = 30.0

    def __post_init__(self) -> None:
        if not self.scales:
            raise ConfigError("PeerICPConfig.scales must hold at least one PeerScale")
        for s in self.scales:
            if s.voxel_mm <= 0 or s.max_corr_mm <= 0 or s.max_iterations < 1:
                raise ConfigError(f"PeerICPConfig.scales: each needs voxel_mm > 0, max_corr_mm > 0, "
                                  f"max_iterations >= 1, got {s}")
        if self.model_points < 10 or self.normal_max_nn < 3 or self.normal_radius_factor <= 0:
            raise ConfigError(f"PeerICPConfig: model_points >= 10, normal_max_nn >= 3 and normal_radius_factor > 0 "
                              f"expected, got {self.model_points}, {self.normal_max_nn}, {self.normal_radius_factor}")

    @classmethod
    def like(cls, config: ICPConfig, visible_only: bool = False, max_iterations: int = 30) -> PeerICPConfig:
        """The peer with the voxel sizes, correspondence distances and box margin of our ``config``."""
        return cls(tuple(PeerScale(s.voxel_mm, s.max_corr_mm, max_iterations) for s in config.scales),
                   visible_only=visible_only, box_margin_px=config.box_margin_px,
                   depth_margin_mm=config.depth_margin_mm)


@dataclass(frozen=True)
class PeerResult:
    """What a peer returned: the pose (None when it gave none), its own fit figures, and the time it took.

    Attributes
    ----------
    pose : Pose or None
        Model-to-camera pose (mm).
    fitness : float
        Open3D's fitness (inlier fraction of the source) of the last scale, or the matcher's score.
    rmse_mm : float
        Inlier RMSE (Open3D) or the matcher's residual.
    time_ms : float
        Wall time of the call (cropping, normals and matching included; one-time model set-up excluded).
    """

    pose: Pose | None
    fitness: float
    rmse_mm: float
    time_ms: float


@dataclass(frozen=True, eq=False)
class ModelCloud:
    """Model surface samples (model frame, mm) with outward normals, the one-time set-up of the peers.

    Attributes
    ----------
    points, normals : (n, 3) float64
    radius_mm : float
        Largest distance of a sample from the samples' centre (the bounding sphere's radius).
    """

    points: np.ndarray
    normals: np.ndarray
    radius_mm: float
    centre: np.ndarray = field(repr=False)


def model_cloud(model: TwinModel, n: int = 20000, seed: int = 0) -> ModelCloud:
    """``n`` area-uniform surface samples of ``model`` with their face normals (model frame, mm)."""
    if n < 10:
        raise ConfigError(f"model_cloud needs n >= 10 samples, got {n}")
    pts, nrm = model.sample_surface(int(n), seed)
    centre = pts.mean(0)
    return ModelCloud(pts, nrm, float(np.linalg.norm(pts - centre, axis=1).max()), centre)


def _open3d() -> Any:
    try:
        import open3d as o3d
    except ImportError as exc:  # open3d-cpu is a core dependency; libusb-1.0 may be missing on a bare machine
        raise BackendUnavailableError(f"the Open3D peers need open3d (pip install open3d-cpu; apt libusb-1.0-0): "
                                      f"{exc}") from None
    return o3d


def observed_points(frame: RGBDFrame, box: Box, depth_range_mm: tuple[float, float] | None = None) -> np.ndarray:
    """(n, 3) float64 camera-space points (mm) of the valid depth pixels inside ``box`` (x0, y0, x1, y1), OpenCV
    pixel centres, optionally only those with z in ``depth_range_mm``."""
    x0, y0, x1, y1 = check_box(box, frame.intrinsics.shape, "peer box", RegistrationError)
    vs, us = np.nonzero(frame.depth_mm[y0:y1, x0:x1] > 0)
    pts = backproject_pixels(frame.depth_mm, frame.intrinsics, vs + y0, us + x0)
    if depth_range_mm is not None:
        pts = pts[(pts[:, 2] >= depth_range_mm[0]) & (pts[:, 2] <= depth_range_mm[1])]
    return pts


def _cloud(o3d: Any, points: np.ndarray, normals: np.ndarray | None = None) -> Any:
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, np.float64)))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.ascontiguousarray(normals, np.float64))
    return pc


def _visible_samples(o3d: Any, cloud: ModelCloud, pose: Pose) -> np.ndarray:
    """The samples Open3D's hidden point removal sees from the camera centre at ``pose`` (model frame)."""
    cam = cloud.points @ pose.R.T + pose.t_mm
    dist = float(np.linalg.norm(pose.R @ cloud.centre + pose.t_mm))
    _, idx = _cloud(o3d, cam).hidden_point_removal(np.zeros(3), 100.0 * max(dist, cloud.radius_mm))
    return cloud.points[np.asarray(idx, np.int64)]


def open3d_icp(frame: RGBDFrame, cloud: ModelCloud, initial_pose: Pose, box: Box,
               config: PeerICPConfig = PeerICPConfig()) -> PeerResult:
    """Refine ``initial_pose`` by Open3D's multi-scale point-to-plane ICP of model samples onto the frame's depth.

    Parameters
    ----------
    frame : RGBDFrame
        The observation (depth mm, 0 = invalid).
    cloud : ModelCloud
        Model samples (:func:`model_cloud`, made once per model).
    initial_pose : Pose
        Start, model-to-camera (mm).
    box : (x0, y0, x1, y1)
        The object's box (end exclusive), grown by ``config.box_margin_px``.
    config : PeerICPConfig

    Returns
    -------
    PeerResult
        The pose after the last scale (Open3D gives no failure flag: its fitness and RMSE are returned).

    Raises
    ------
    RegistrationError
        When no observed point is left in the crop.
    """
    o3d = _open3d()
    reg = o3d.pipelines.registration
    t0 = time.perf_counter()
    centre_z = float((initial_pose.R @ cloud.centre + initial_pose.t_mm)[2])
    reach = cloud.radius_mm + config.depth_margin_mm
    crop = grow_box(check_box(box, frame.intrinsics.shape, "peer box", RegistrationError), config.box_margin_px,
                    frame.intrinsics.shape)
    pts = observed_points(frame, crop, (centre_z - reach, centre_z + reach))
    if len(pts) < 10:
        raise RegistrationError(f"open3d_icp: only {len(pts)} observed points in the box {crop} near the model")
    target_full = _cloud(o3d, pts)
    src_pts = _visible_samples(o3d, cloud, initial_pose) if config.visible_only else cloud.points
    source_full = _cloud(o3d, src_pts)
    T = initial_pose.matrix
    res = None
    for s in config.scales:
        target = target_full.voxel_down_sample(s.voxel_mm)
        target.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=config.normal_radius_factor * s.voxel_mm,
                                                                     max_nn=config.normal_max_nn))
        target.orient_normals_towards_camera_location(np.zeros(3))
        source = source_full.voxel_down_sample(s.voxel_mm)
        res = reg.registration_icp(source, target, s.max_corr_mm, T, reg.TransformationEstimationPointToPlane(),
                                   reg.ICPConvergenceCriteria(max_iteration=s.max_iterations))
        T = np.asarray(res.transformation)
    assert res is not None  # config.scales is not empty (checked by PeerICPConfig)
    pose = Pose.from_matrix(T) if np.all(np.isfinite(T)) else None
    return PeerResult(pose, float(res.fitness), float(res.inlier_rmse), (time.perf_counter() - t0) * 1e3)


def object_points_above_table(frame: RGBDFrame, box: Box, above_mm: float = 5.0, plane_distance_mm: float = 4.0,
                              max_height_mm: float | None = None, seed: int = 0) -> np.ndarray:
    """(n, 3) camera-space points (mm) in ``box`` standing more than ``above_mm`` above the frame's dominant plane.

    The plane is Open3D's RANSAC ``segment_plane`` on the whole frame (voxel-downsampled to 5 mm), as a user
    removes the table before matching features; points higher than ``max_height_mm`` above it are dropped too.
    Without a plane (fewer than 100 valid pixels), every point of the box is returned.
    """
    o3d = _open3d()
    h, w = frame.intrinsics.shape
    every = observed_points(frame, (0, 0, w, h))
    pts = observed_points(frame, box)
    if len(every) < 100:
        return pts
    down = _cloud(o3d, every).voxel_down_sample(5.0)
    o3d.utility.random.seed(int(seed))
    (a, b, c, d), _ = down.segment_plane(plane_distance_mm, 3, 1000)
    n = np.array([a, b, c], np.float64)
    scale = np.linalg.norm(n)
    sign = 1.0 if d > 0 else -1.0  # normal towards the camera (the origin lies on the positive side)
    height = sign * (pts @ n + d) / max(scale, 1e-12)
    keep = height > above_mm
    if max_height_mm is not None:
        keep &= height < max_height_mm
    return pts[keep]


@dataclass(frozen=True)
class FPFHConfig:
    """Settings of :func:`fpfh_ransac_pose` (mm); defaults those of our ``InitialPoseConfig`` global generator
    (the probe's 3 mm voxel, 15 mm radius, 200k RANSAC iterations).

    Attributes
    ----------
    voxel_mm, feature_radius_mm : float
        Downsampling of model and scene; FPFH search radius (at most 100 neighbours). Normals within 2.5 voxels.
    ransac_iterations, ransac_confidence : int, float
        ``RANSACConvergenceCriteria``.
    distance_factor : float
        RANSAC inlier distance and correspondence check: ``factor * voxel_mm``.
    icp : PeerICPConfig or None
        The refinement after RANSAC (:func:`open3d_icp`); None keeps the RANSAC pose.
    above_mm : float
        Scene points are those this far above the dominant plane (:func:`object_points_above_table`).
    """

    voxel_mm: float = 3.0
    feature_radius_mm: float = 15.0
    ransac_iterations: int = 200_000
    ransac_confidence: float = 0.999
    distance_factor: float = 1.5
    icp: PeerICPConfig | None = field(default_factory=lambda: PeerICPConfig(visible_only=True))
    above_mm: float = 5.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.voxel_mm <= 0 or self.feature_radius_mm <= 0 or self.distance_factor <= 0:
            raise ConfigError(f"FPFHConfig: voxel_mm, feature_radius_mm and distance_factor must be > 0, got "
                              f"{self.voxel_mm}, {self.feature_radius_mm}, {self.distance_factor}")
        if self.ransac_iterations < 1 or not 0 < self.ransac_confidence <= 1:
            raise ConfigError(f"FPFHConfig: ransac_iterations >= 1 and ransac_confidence in (0, 1] expected, got "
                              f"{self.ransac_iterations}, {self.ransac_confidence}")


@dataclass(eq=False)
class FPFHModel:
    """The model side of :func:`fpfh_ransac_pose`, computed once: downsampled cloud and its FPFH features."""

    cloud: ModelCloud
    down: Any
    features: Any
    setup_ms: float


def fpfh_model(cloud: ModelCloud, config: FPFHConfig = FPFHConfig()) -> FPFHModel:
    """Downsample the model samples (normals kept) and compute their FPFH features."""
    o3d = _open3d()
    t0 = time.perf_counter()
    down = _cloud(o3d, cloud.points, cloud.normals).voxel_down_sample(config.voxel_mm)
    param = o3d.geometry.KDTreeSearchParamHybrid(radius=config.feature_radius_mm, max_nn=100)
    feats = o3d.pipelines.registration.compute_fpfh_feature(down, param)
    return FPFHModel(cloud, down, feats, (time.perf_counter() - t0) * 1e3)


def fpfh_ransac_pose(frame: RGBDFrame, model: FPFHModel, box: Box, config: FPFHConfig = FPFHConfig()) -> PeerResult:
    """Initial pose from scratch: FPFH features of model and scene, RANSAC on their matches, then ICP.

    Parameters
    ----------
    frame : RGBDFrame
    model : FPFHModel
        From :func:`fpfh_model` (one-time, not timed here).
    box : (x0, y0, x1, y1)
        The detection box; the scene is its points above the table.
    config : FPFHConfig

    Returns
    -------
    PeerResult
        ``pose`` None when too few scene points or RANSAC found no match; ``fitness``, ``rmse_mm`` of the final
        step (ICP, else RANSAC).
    """
    o3d = _open3d()
    reg = o3d.pipelines.registration
    t0 = time.perf_counter()
    pts = object_points_above_table(frame, box, config.above_mm, max_height_mm=2 * model.cloud.radius_mm,
                                    seed=config.seed)
    v = config.voxel_mm
    scene = _cloud(o3d, pts).voxel_down_sample(v)
    if len(scene.points) < 10:
        return PeerResult(None, 0.0, float("nan"), (time.perf_counter() - t0) * 1e3)
    scene.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * v, max_nn=30))
    scene.orient_normals_towards_camera_location(np.zeros(3))
    feats = reg.compute_fpfh_feature(
        scene, o3d.geometry.KDTreeSearchParamHybrid(radius=config.feature_radius_mm, max_nn=100))
    o3d.utility.random.seed(int(config.seed))
    dist = config.distance_factor * v
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        res = reg.registration_ransac_based_on_feature_matching(
            model.down, scene, model.features, feats, True, dist, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(dist)],
            reg.RANSACConvergenceCriteria(config.ransac_iterations, config.ransac_confidence))
    T = np.asarray(res.transformation)
    if res.fitness <= 0 or not np.all(np.isfinite(T)):
        return PeerResult(None, 0.0, float("nan"), (time.perf_counter() - t0) * 1e3)
    pose, fitness, rmse = Pose.from_matrix(T), float(res.fitness), float(res.inlier_rmse)
    if config.icp is not None:
        try:
            r = open3d_icp(frame, model.cloud, pose, box, config.icp)
        except RegistrationError:
            r = None
        if r is not None and r.pose is not None:
            pose, fitness, rmse = r.pose, r.fitness, r.rmse_mm
    return PeerResult(pose, fitness, rmse, (time.perf_counter() - t0) * 1e3)


@dataclass(frozen=True)
class PPFConfig:
    """Settings of :class:`PPFMatcher` (``cv2.ppf_match_3d``); defaults those of OpenCV's sample but a coarser
    training step: ``trainModel`` hashes every pair of sampled model points, and on the flat motor (its 20 mm
    height sampled in twentieths too) 0.05 on 2000 samples trains in about 30 s on this 2-core machine, while
    0.05 on 20000 samples had not finished after 6 min.

    Attributes
    ----------
    relative_sampling_step, relative_distance_step : float
        Training: model sampling and point-pair distance step, relative to the model's diameter.
    scene_sample_step, scene_distance : float
        Matching: the fraction of (sampled) scene points used as reference points; scene sampling relative to
        the diameter.
    top_k : int
        The best-voted poses refined by ``cv2.ppf_match_3d_ICP``; the one with the lowest residual is kept.
    icp_iterations, icp_tolerance, icp_rejection_scale, icp_levels
        ``cv2.ppf_match_3d_ICP(iterations, tolerance, rejectionScale, numLevels)``.
    model_points, normal_neighbours : int
        Model samples (with face normals) trained on; neighbours of the scene normals (``computeNormalsPC3d``).
    above_mm : float
        Scene points are those this far above the dominant plane (:func:`object_points_above_table`).
    """

    relative_sampling_step: float = 0.05
    relative_distance_step: float = 0.05
    scene_sample_step: float = 1.0 / 40.0
    scene_distance: float = 0.05
    top_k: int = 5
    icp_iterations: int = 100
    icp_tolerance: float = 0.005
    icp_rejection_scale: float = 2.5
    icp_levels: int = 8
    model_points: int = 2000
    normal_neighbours: int = 10
    above_mm: float = 5.0
    seed: int = 0

    def __post_init__(self) -> None:
        steps = (self.relative_sampling_step, self.relative_distance_step, self.scene_sample_step, self.scene_distance)
        if not all(0 < s <= 1 for s in steps):
            raise ConfigError(f"PPFConfig: the relative steps must lie in (0, 1], got {steps}")
        if self.top_k < 1 or self.icp_iterations < 1 or self.icp_levels < 1 or self.normal_neighbours < 3:
            raise ConfigError(f"PPFConfig: top_k, icp_iterations, icp_levels >= 1 and normal_neighbours >= 3 "
                              f"expected, got {self.top_k}, {self.icp_iterations}, {self.icp_levels}, "
                              f"{self.normal_neighbours}")


def _ppf_module() -> Any:
    import cv2

    ppf = getattr(cv2, "ppf_match_3d", None)
    if ppf is None:
        raise BackendUnavailableError(f"cv2 {cv2.__version__} has no ppf_match_3d: install opencv-contrib-python-"
                                      f"headless (the one opencv distribution; see scripts/setup.sh)")
    return cv2


class PPFMatcher:
    """OpenCV's point-pair-feature detector trained on a model, with its ICP (Drost et al., CVPR 2010).

    Holds the trained hash table (the state), so build one per model and call :meth:`estimate` per frame.
    ``setup_ms`` is the training time.
    """

    def __init__(self, model: TwinModel, config: PPFConfig = PPFConfig()) -> None:
        cv2 = _ppf_module()
        self.config = config
        t0 = time.perf_counter()
        pts, nrm = model.sample_surface(config.model_points, config.seed)
        self.model_pc = np.ascontiguousarray(np.hstack([pts, nrm]), np.float32)
        self.radius_mm = float(np.linalg.norm(pts - pts.mean(0), axis=1).max())
        self.detector = cv2.ppf_match_3d.PPF3DDetector(config.relative_sampling_step, config.relative_distance_step)
        self.detector.trainModel(self.model_pc)
        icp_cls = getattr(cv2, "ppf_match_3d_ICP", None) or cv2.ppf_match_3d.ICP
        self.icp = icp_cls(config.icp_iterations, config.icp_tolerance, config.icp_rejection_scale, config.icp_levels)
        self.setup_ms = (time.perf_counter() - t0) * 1e3

    def estimate(self, frame: RGBDFrame, box: Box) -> PeerResult:
        """Match the trained model on the box's points above the table, refine the ``top_k`` poses by ICP.

        Returns
        -------
        PeerResult
            ``fitness`` = the votes of the kept pose's match, ``rmse_mm`` = its ICP residual; ``pose`` None
            when too few scene points or no match.
        """
        cv2 = _ppf_module()
        c = self.config
        t0 = time.perf_counter()
        pts = object_points_above_table(frame, box, c.above_mm, max_height_mm=2 * self.radius_mm, seed=c.seed)
        if len(pts) < 3 * c.normal_neighbours:
            return PeerResult(None, 0.0, float("nan"), (time.perf_counter() - t0) * 1e3)
        _, scene = cv2.ppf_match_3d.computeNormalsPC3d(np.ascontiguousarray(pts, np.float32), c.normal_neighbours,
                                                       True, (0.0, 0.0, 0.0))
        scene = np.ascontiguousarray(scene, np.float32)
        matches = self.detector.match(scene, c.scene_sample_step, c.scene_distance)
        if not matches:
            return PeerResult(None, 0.0, float("nan"), (time.perf_counter() - t0) * 1e3)
        top = list(matches[: c.top_k])
        _, refined = self.icp.registerModelToScene(self.model_pc, scene, top)
        best = min(refined, key=lambda p: p.residual)
        T = np.asarray(best.pose, np.float64)
        pose = Pose.from_matrix(T) if np.all(np.isfinite(T)) else None
        return PeerResult(pose, float(best.numVotes), float(best.residual), (time.perf_counter() - t0) * 1e3)
