"""Settings of the inspection: one slot per pipeline stage (:class:`InspectConfig`) and the verdict rules'
thresholds (:class:`VerdictConfig`)."""

from __future__ import annotations

from dataclasses import dataclass, field

from twinspect.compare.comparison import CompareConfig
from twinspect.compare.shading import ColorSpace
from twinspect.core.config import check_choice, check_fractions, check_ints, check_non_negative, check_positive
from twinspect.core.errors import ConfigError
from twinspect.detect.clutter import ClutterDetectorConfig
from twinspect.detect.plane import PlaneDetectorConfig
from twinspect.pose.local import LocalFitConfig
from twinspect.pose.settings import ICPConfig, InitialPoseConfig

__all__ = ["InspectConfig", "PaperMethodConfig", "SwapConfig", "VerdictConfig"]


@dataclass(frozen=True)
class VerdictConfig:
    """Thresholds of :func:`judge_parts` (units in the names; fractions are of a part's valid pixels).

    Parameters
    ----------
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
        ~36 mm^2 in view; noise and pose error leave single pixels), and never fewer than 4 pixels (on a coarse
        grid, a QVGA Kinect-class camera at 2.2 mm per pixel, 4 mm^2 is under one pixel).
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
    color_spread_factor : float
        The colour tolerance grows to this many times the median ΔE of the measured parts from their own colours
        (with three or more parts): how well this frame's colours agree with the twin at all (0 = fixed).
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
    color_spread_factor: float = 2.0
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
        check_fractions(self, "min_valid_fraction", "min_assembly_agreement", "existence_min_far_fraction",
                        "existence_min_relief_fraction", "position_min_near_ratio", "position_min_height_fraction",
                        "type_match_ratio", "max_defective_fraction")
        check_non_negative(self, "position_max_near_ratio", "position_min_area_mm2", "position_search_mm",
                           "position_close_mm", "deformation_min_volume_cm3", "deformation_min_height_mm",
                           "deformation_grow_mm", "deformation_continuity_mm", "crack_min_area_mm2",
                           "crack_min_depth_mm", "crack_max_width_mm", "crack_grow_mm", "defect_grow_mm",
                           "color_tolerance_delta_e", "color_spread_factor", "color_lightness_weight",
                           "color_normal_tolerance_deg", "color_max_highlight", "type_area_tolerance")
        if self.position_max_near_ratio < self.position_min_near_ratio:
            raise ConfigError(f"VerdictConfig.position_max_near_ratio {self.position_max_near_ratio!r} is below "
                              f"position_min_near_ratio {self.position_min_near_ratio!r}")
        check_ints(self, "min_expected_px", "min_color_px", minimum=1)
        check_ints(self, "min_parts_for_sanity")
        check_ints(self, "gain_reference_part", allow_none=True)
        check_choice(self, "color_space", ("srgb", "linear"))


@dataclass(frozen=True)
class SwapConfig:
    """Settings of :func:`~twinspect.inspect.swaps.resolve_swaps`.

    Attributes
    ----------
    min_agreement : float
        Share of the place's pixels whose depth the other part's shape must explain.
    min_gain : float
        ... by at least this much more than the part's own shape.
    max_size_ratio : float
        Only parts a fitter could mistake for the one in the place are tried: each of their sorted extents
        within this factor of the part's (a base plate never stands where a bracket goes; without this, the
        plate's shape put in a missing bracket's place "explains" the plate surface the gap reveals). 0 tries
        every part.
    max_trade_size_ratio : float
        The same for two parts tried as a trade (each in the other's place): a wrong object laid over a small
        one's pocket may be larger than one a fitter could mistake for it. 0 tries every pair.
    """

    min_agreement: float = 0.7
    min_gain: float = 0.2
    max_size_ratio: float = 2.0
    max_trade_size_ratio: float = 3.0

    def __post_init__(self) -> None:
        check_fractions(self, "min_agreement", "min_gain")
        check_non_negative(self, "max_size_ratio", "max_trade_size_ratio")
        for name in ("max_size_ratio", "max_trade_size_ratio"):
            if 0 < getattr(self, name) < 1:
                raise ConfigError(f"SwapConfig.{name} must be 0 (off) or >= 1, got {getattr(self, name)}")


@dataclass(frozen=True)
class PaperMethodConfig:
    """Fixed thresholds of the paper's method (our reading: the paper gives none).

    Attributes
    ----------
    depth_mm : float
        A pixel deviates in depth when ``|D_render - D_real|`` exceeds this (eq. 1), mm.
    delta_e : float
        A pixel deviates in colour when the CIELAB distance exceeds this (eq. 2).
    part_fraction : float
        Share of a part's pixels that must deviate for ``existence`` / ``color``.
    min_region_px : int
        Fewest pixels of a deviating region for ``deformation`` / ``crack``.
    """

    depth_mm: float = 5.0
    delta_e: float = 25.0
    part_fraction: float = 0.5
    min_region_px: int = 20

    def __post_init__(self) -> None:
        check_positive(self, "depth_mm", "delta_e")
        check_fractions(self, "part_fraction")
        check_ints(self, "min_region_px", minimum=1)


# the least budget of InspectConfig.window_max_pixels (a decimated window keeps at least a quarter of it)
MIN_WINDOW_PIXELS = 100_000


@dataclass(frozen=True)
class InspectConfig:
    """Settings of the whole pipeline, one slot per stage in the order they run.

    Attributes
    ----------
    method : {"twinspect", "paper"}
        How parts are judged: this package's verdict rules, or the paper's fixed-threshold disparity images
        (:mod:`~twinspect.inspect.paper`, a baseline for ``evaluate``; the pose stages are the same).
    renderer : {"moderngl", "pyrender", "open3d"}
        Twin render backend.
    detector : str
        ``"auto"`` (training-free: the support-plane detector, and the clutter detector when it finds nothing
        or no pose fits its best box; the clutter detector first in clutter, see ``auto_rival``), ``"plane"``,
        ``"clutter"`` (training-free, for objects among others: :mod:`~twinspect.detect.clutter`) or
        ``"onnx:PATH"`` (:func:`~twinspect.detect.create_detector`).
    auto_rival : float
        With ``detector="auto"``: when a candidate of the support-plane detector at another place (not a piece of
        its best box, :func:`~twinspect.detect.base.rivals`) scores at least this share of its best (a rival, as
        for the clutter detector's ``rival``), several things of the model's size stand on
        the plane and its size match cannot tell them apart; the clutter detector (shape, colour,
        render-and-compare) then goes first and the plane detector's best box is tried after it.
    trained_box_margin : float or None
        A trained detector's box (a box without a pose) is first made into a pose by the clutter detector
        searching the box grown by this fraction of its longer side, then tried as a box; None: the box alone.
    detect : PlaneDetectorConfig
        Settings of the support-plane detector (ignored by a trained one).
    clutter : ClutterDetectorConfig
        Settings of the clutter detector; its best ``keep`` detections are tried in turn.
    initial : InitialPoseConfig
        Zero-shot initial pose from a detection.
    icp : ICPConfig
        Refinement of an external, carried or estimated pose.
    local : LocalFitConfig
        The local best-fit of parts with a declared tolerance (:mod:`~twinspect.pose.local`).
    compare : CompareConfig
        Deviation maps, thresholds, occluders and the edge bands of the twin-vs-frame comparison.
    verdicts : VerdictConfig
        The per-part verdict rules.
    swaps : SwapConfig
        When another part's shape in a part's place makes it ``type`` (:mod:`~twinspect.inspect.swaps`).
    refine_external : bool
        Refine an external / carried pose with ICP (else take it as given).
    paper : PaperMethodConfig
        The fixed thresholds of ``method="paper"``.
    close_icp_scales : int
        A pose known to within a few mm (carried from the scene's first view through the recorded camera motion,
        off by the hand-eye error; or found on the decimated frame) is refined by only the last this-many scales of
        ``icp`` (the projective ones); an external pose and a pose from scratch by all. 0 = always all.
    search_max_pixels : int
        Detection and the from-scratch initial pose run on the frame decimated by the smallest integer stride that
        leaves at most this many pixels (about VGA, what the detectors are made for: a 2 MP frame every third
        pixel); the refinement, the comparison and the verdicts then run on the part's window (see
        ``window_max_pixels``). 0 = always at full resolution. VGA is below it.
    pose_search_min_px : int
        The from-scratch pose search runs on the frame decimated by the largest integer stride that keeps the
        detection box's shorter side at least this many pixels, and at least the search frame's stride (a VGA
        view of the motor, 150-200 px across: every second pixel; a small or distant part: the search frame
        itself); the pose is then refined in the part's window as a carried one is. 0 = on the search frame.
    window_max_pixels : int
        The refinement and the comparison and verdicts each run on the part's window (the whole frame when there
        is none) decimated by the smallest integer stride that leaves at most this many pixels, and the verdicts'
        masks are brought back to every pixel of the frame (:func:`~twinspect.inspect.upsample.upsample_mask`,
        guided by the twin's full-resolution render of the masks' box and the frame's depth there). About a VGA
        frame: a 2 MP view of the motor (windows of 0.4-1 million pixels) is refined and judged on every second
        pixel, which resolves more than VGA does; VGA windows are below it and judged on every pixel. The
        detection limits in the verdicts' evidence are those of the grid judged. 0 = always every pixel; else at
        least 100,000 (a decimated window keeps at least a quarter of the budget, and a coarser grid leaves small
        parts too few pixels to judge).
    window : bool
        Refine, compare and judge in the part's window only (:mod:`~twinspect.inspect.window`: the frame cropped
        to the twin's projection with room for every stage's reach; the same answers on fewer pixels). False
        works on the whole frame.
    """

    method: str = "twinspect"
    renderer: str = "moderngl"
    detector: str = "auto"
    auto_rival: float = 0.8
    trained_box_margin: float | None = 0.1
    detect: PlaneDetectorConfig = field(default_factory=PlaneDetectorConfig)
    clutter: ClutterDetectorConfig = field(default_factory=ClutterDetectorConfig)
    initial: InitialPoseConfig = field(default_factory=InitialPoseConfig)
    icp: ICPConfig = field(default_factory=ICPConfig)
    local: LocalFitConfig = field(default_factory=LocalFitConfig)
    compare: CompareConfig = field(default_factory=CompareConfig)
    verdicts: VerdictConfig = field(default_factory=VerdictConfig)
    swaps: SwapConfig = field(default_factory=SwapConfig)
    refine_external: bool = True
    paper: PaperMethodConfig = field(default_factory=PaperMethodConfig)
    close_icp_scales: int = 0
    search_max_pixels: int = 320_000
    pose_search_min_px: int = 72
    window_max_pixels: int = 320_000
    window: bool = True

    def __post_init__(self) -> None:
        for name, kind in (("detect", PlaneDetectorConfig), ("clutter", ClutterDetectorConfig),
                           ("initial", InitialPoseConfig), ("icp", ICPConfig),
                           ("local", LocalFitConfig), ("compare", CompareConfig), ("verdicts", VerdictConfig),
                           ("swaps", SwapConfig)):
            if not isinstance(getattr(self, name), kind):
                raise ConfigError(f"InspectConfig.{name} must be a {kind.__name__}, got "
                                  f"{type(getattr(self, name)).__name__}")
        check_choice(self, "method", ("twinspect", "paper"))
        check_ints(self, "search_max_pixels", "close_icp_scales", "pose_search_min_px", "window_max_pixels")
        if 0 < self.window_max_pixels < MIN_WINDOW_PIXELS:
            raise ConfigError(f"InspectConfig.window_max_pixels must be 0 (every pixel) or at least "
                              f"{MIN_WINDOW_PIXELS:,}, got {self.window_max_pixels:,}: a coarser grid leaves small "
                              "parts too few pixels to judge")
        check_fractions(self, "auto_rival")
        if self.trained_box_margin is not None and not 0.0 <= self.trained_box_margin <= 1.0:
            raise ConfigError(f"InspectConfig.trained_box_margin must be None or a fraction of the box in [0, 1], got "
                              f"{self.trained_box_margin!r}")
        if not isinstance(self.window, bool):
            raise ConfigError(f"InspectConfig.window must be true or false, got {self.window!r}")
        if not isinstance(self.detector, str):
            raise ConfigError("InspectConfig.detector must be a spec string ('auto', 'plane', 'clutter', "
                              f"'onnx:PATH'), got {self.detector!r}")
