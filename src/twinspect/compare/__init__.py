"""Twin-vs-frame comparison (paper §3.1 steps 4-5): depth and colour deviations, occluders, defect regions."""

from twinspect.compare.comparison import CompareConfig, Comparison, compare_frame
from twinspect.compare.deviation import (
    ColorMode,
    DepthDeviation,
    color_deviation,
    delta_e,
    depth_deviation,
    deviation_volume_mm3,
    fit_channel_gain,
    linear_to_srgb,
    occlusion_mask,
    rgb_to_lab,
    srgb_to_linear,
)
from twinspect.compare.regions import (
    DefectRegion,
    RegionKind,
    clean_mask,
    find_regions,
    local_depth_range_mm,
    part_interiors,
    robust_threshold,
)

__all__ = [
    "ColorMode",
    "CompareConfig",
    "Comparison",
    "DefectRegion",
    "DepthDeviation",
    "RegionKind",
    "clean_mask",
    "color_deviation",
    "compare_frame",
    "delta_e",
    "depth_deviation",
    "deviation_volume_mm3",
    "find_regions",
    "fit_channel_gain",
    "linear_to_srgb",
    "local_depth_range_mm",
    "occlusion_mask",
    "part_interiors",
    "rgb_to_lab",
    "robust_threshold",
    "srgb_to_linear",
]
