"""Settings of the pose stages: :class:`ICPConfig` (refinement, :func:`~twinspect.pose.refine.refine_pose`) and
:class:`InitialPoseConfig` (the zero-shot initial pose, :func:`~twinspect.pose.initial.estimate_initial_pose`).

Frozen dataclasses, checked on construction (a :class:`~twinspect.core.errors.ConfigError` names the field).
"""

from __future__ import annotations

from dataclasses import dataclass

from twinspect.core.config import check_choice, check_fractions, check_ints, check_non_negative, check_positive
from twinspect.core.errors import ConfigError
from twinspect.pose.icp import ICPScale

__all__ = ["ICPConfig", "InitialPoseConfig", "GENERATORS"]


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
    polish_above_violation : float
        A fit that leaves more of its rendered pixels than this seeing the frame behind the model is refined once
        more over the finest two scales, from source points drawn evenly over the directions of their normals
        (:func:`~twinspect.pose.cloud.visible_source` ``balanced``), and that fit is kept where it leaves fewer
        such pixels and supports at least as many. The tops of a plate and a housing outweigh their walls in
        the plain sample, which barely holds an assembly along them (a shaft line's carried pose stayed 1.3 mm
        off along its length, 0.6 % of its pixels in violation; 0.04 mm and 0.08 % polished). A well-fitted frame
        leaves under 0.1 %, so the trigger costs nothing there (1 disables). The initial pose's hypotheses are
        polished too (their ranking decides which pose a scene starts from): a shaft line's first frame takes
        0.9-1.2 s longer for it (1.4 -> 2.3-2.6 s median; the motor's 0.32 s is unchanged).
    target_smooth_px : int
        Box filter (px) on the depth before the target's normals (with ``plane="source"`` they only gate pairs).
    target_max_bend_deg : float or None
        Target pixels on creases (bend above this) are dropped; None keeps them.
    subpixel_association : bool
        Projective association takes the target point at the source point's exact projection (bilinear between
        the four pixels around it, where all four are valid) instead of the nearest pixel's. On a frame
        decimated by ``k`` (a 2 MP window refined on every second pixel) the nearest grid point is up to ``k / 2``
        of the camera's pixels away; the pipeline turns this on there, and every pixel keeps the nearest.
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
    sensor_corr_factor : float
        Every scale's ``max_corr_mm`` is at least this times the sensor's noise plus its quantisation step at the
        object's range (measured on the frame, :func:`~twinspect.sensor.measure_sensor`, unless given), so a coarse
        real sensor (Kinect v1 at 1 m: 3 mm depth steps) keeps its correspondences; 0 = the scales as written.
    check_spread_factor, check_max_spread_ratio : float
        The render-and-compare tolerance grows to ``check_spread_factor`` times the robust spread of frame - twin,
        counted up to ``check_max_spread_ratio`` times the sensor's noise at the object's range
        (:func:`~twinspect.pose.scores.depth_check`): a real part and sensor differ from the CAD by a few times the
        noise everywhere, a wrong pose by the part's relief on a large share of it.
    check_occlusion_mm : float
        Where the frame is nearer than the twin by more than this (grown through pixels nearer than
        ``check_tolerance_mm``), another object stands in front: those pixels, like the model's don't-care
        regions, are left out of the check.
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
    polish_above_violation: float = 0.001
    target_smooth_px: int = 1
    target_max_bend_deg: float | None = None
    subpixel_association: bool = False
    converge_rad: float = 2e-5
    converge_mm: float = 2e-3
    converge_scale_power: float = 2.0
    resolve_symmetry: bool = False
    yaw_rescue_below_support: float = 0.93
    yaw_rescue_step_deg: float = 2.0
    symmetry_colour_ratio: float = 0.8
    twin_check_yaw_fraction: float = 0.2
    sensor_corr_factor: float = 3.0
    check_spread_factor: float = 3.0
    check_max_spread_ratio: float = 4.0
    check_occlusion_mm: float = 60.0

    def __post_init__(self) -> None:
        if not self.scales:
            raise ConfigError("ICPConfig.scales must hold at least one ICPScale")
        for s in self.scales:
            if not isinstance(s, ICPScale) or s.voxel_mm <= 0 or s.max_corr_mm <= 0 or s.iterations < 1:
                raise ConfigError(f"ICPConfig.scales: each needs voxel_mm > 0, max_corr_mm > 0, iterations >= 1, "
                                  f"got {s}")
        check_choice(self, "kernel", ("tukey", "none"))
        check_choice(self, "plane", ("source", "target"))
        check_choice(self, "solver", ("numpy", "open3d"))
        check_fractions(self, "min_fitness", "min_support", "max_violation", "yaw_rescue_below_support",
                        "twin_check_yaw_fraction", "polish_above_violation")
        check_positive(self, "kernel_scale", "max_incidence_deg", "max_normal_angle_deg", "check_tolerance_mm",
                       "yaw_rescue_step_deg")
        check_positive(self, "max_rmse_mm", "target_max_bend_deg", allow_none=True)
        check_non_negative(self, "point_weight", "rerender_mm", "depth_margin_mm", "converge_rad", "converge_mm",
                           "converge_scale_power", "symmetry_colour_ratio", "sensor_corr_factor",
                           "check_spread_factor", "check_max_spread_ratio")
        check_positive(self, "check_occlusion_mm")
        check_ints(self, "max_source_points", "max_target_points", "target_smooth_px", minimum=1)
        check_ints(self, "box_margin_px", "check_erode_px")


GENERATORS = ("plane", "global")

_SHORT_ICP = ICPConfig(scales=(ICPScale(4.0, 20.0, 8), ICPScale(2.0, 6.0, 4, projective=True)), max_source_points=1200)


@dataclass(frozen=True)
class InitialPoseConfig:
    """Settings of :func:`estimate_initial_pose` (lengths in mm).

    Attributes
    ----------
    methods : tuple of {"plane", "global"}
        Hypothesis generators, run in this order.
    global_if_score_below : float
        ``global`` runs only when no earlier candidate scored this well (1.0 = always run it).
    yaw_step_deg : float
        Yaw grid of the plane prior; over one symmetry period (360 / symmetry_order), at least 3 yaws.
    ring_px : int
        Minimum width of the ring outside the box where the table is fitted (grown to 30 % of the box size).
    plane_distance_mm, above_mm : float
        RANSAC threshold of the table; object points are those more than ``above_mm`` above it.
    keep_best : int
        Candidates fully refined after the short ICP.
    short_icp, final_icp : ICPConfig
        ICP for every hypothesis / for the best few.
    score_tolerance_mm : float
        Depth agreement of render-and-compare.
    min_score : float
        Below this render-and-compare score the result is ``failed``.
    fpfh_voxel_mm, fpfh_radius_mm, ransac_iterations, ransac_confidence
        FPFH + RANSAC settings (probe: 3 mm voxel, 15 mm radius, 200k iterations).
    resolve_symmetry : bool
        Choose among the ``symmetry_order`` rotations about the model z axis by colour.
    colour_ambiguity_ratio : float
        When the chosen rotation's colour distance is more than this fraction of the runner-up's, the colours do
        not choose (synthetic motor: 0.31-0.54 with colour, 0.99-1.0 on a white or grey image): the result is
        ``ambiguous`` rather than a guess.
    yaw_scan_step_deg : float
        After the refinement, the best pose's yaw about the model z axis is scanned over one symmetry period
        (360 / symmetry_order, at most 60 deg) in this step by render-and-compare alone, and the best yaw refined:
        ICP on a nearly symmetric part can settle half a period off (e.g. coils between their slots), where its
        robust kernel ignores the parts that disagree. 0 disables the scan.
    lightness_weight : float
        Weight of CIELAB L* in the colour distance (shading changes lightness more than hue).
    seed : int
        Seeds RANSAC (Open3D's global RNG); results are deterministic for the plane prior.
    search_max_faces : int
        A model with more triangles is searched on a copy decimated to about this many
        (:func:`twinspect.cad.simplify.simplified`; the callers that hold renderers, such as the ``Inspector``, make
        it); the final refinement runs on the model itself. 0: always search on the model.
    """

    methods: tuple[str, ...] = GENERATORS
    global_if_score_below: float = 0.6
    yaw_step_deg: float = 10.0
    ring_px: int = 20
    plane_distance_mm: float = 4.0
    above_mm: float = 5.0
    keep_best: int = 3
    short_icp: ICPConfig = _SHORT_ICP
    final_icp: ICPConfig = ICPConfig()
    score_tolerance_mm: float = 5.0
    min_score: float = 0.3
    fpfh_voxel_mm: float = 3.0
    fpfh_radius_mm: float = 15.0
    ransac_iterations: int = 200_000
    ransac_confidence: float = 0.999
    resolve_symmetry: bool = True
    colour_ambiguity_ratio: float = 0.9
    yaw_scan_step_deg: float = 2.0
    lightness_weight: float = 0.3
    seed: int = 0
    search_max_faces: int = 20_000

    def __post_init__(self) -> None:
        bad = [m for m in self.methods if m not in GENERATORS]
        if bad or not self.methods:
            raise ConfigError(f"InitialPoseConfig.methods: unknown pose generator(s) {bad}; expected some of "
                              f"{GENERATORS}")
        check_positive(self, "yaw_step_deg", "plane_distance_mm", "score_tolerance_mm", "fpfh_voxel_mm",
                       "fpfh_radius_mm")
        check_non_negative(self, "above_mm", "yaw_scan_step_deg", "lightness_weight")
        check_fractions(self, "global_if_score_below", "min_score", "ransac_confidence", "colour_ambiguity_ratio")
        check_ints(self, "keep_best", "ransac_iterations", minimum=1)
        check_ints(self, "ring_px", "seed")
        check_ints(self, "search_max_faces", minimum=0)
