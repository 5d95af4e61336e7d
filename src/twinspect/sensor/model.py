"""What a depth sensor can resolve: noise and quantisation against range, edge bleeding, dropouts, and the
detection limits that follow from them for a part at a given range.

The figures are measured on every frame (:func:`~twinspect.sensor.measure.measure_sensor`), or learnt from good
frames by ``twinspect calibrate`` (a station file); every threshold of pose acceptance and judging that depends
on the sensor reads them from here instead of a constant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

from twinspect.core.config import check_non_negative, check_positive
from twinspect.core.errors import ConfigError

__all__ = ["SensorModel", "DetectionLimits", "blob_side_px", "detection_limits"]


@dataclass(frozen=True)
class SensorModel:
    """Depth figures of one sensor (mm), as functions of the range ``z``.

    Attributes
    ----------
    noise_mm : float
        Depth noise (standard deviation, quantisation included) at ``ref_mm``.
    noise_exponent : float
        ``noise(z) = noise_mm * (z / ref_mm) ** noise_exponent`` (2 for triangulation: structured light, stereo;
        about 1 for time of flight; 0 for a constant).
    step_mm : float
        Quantisation step of the depth values at ``ref_mm`` (the storage step, or the disparity step).
    step_exponent : float
        ``step(z) = step_mm * (z / ref_mm) ** step_exponent`` (2 for disparity quantisation, 0 for a fixed step).
    ref_mm : float
        Reference range of the figures.
    dropout_fraction : float
        Pixels without depth where a surface was expected (or in the measured region).
    bleed_px : int
        Width of the band along depth edges where the sensor reports the surface behind (0 = sharp edges);
        measured against the twin (:func:`~twinspect.compare.regions.silhouette_bleed_band_px`).
    range_mm : (float, float)
        Ranges the figures were measured over (extrapolated outside).
    source : str
        ``"measured"`` (this frame), ``"station"`` (a calibration file) or ``"profile"`` (a named profile).
    """

    noise_mm: float
    noise_exponent: float = 2.0
    step_mm: float = 0.0
    step_exponent: float = 0.0
    ref_mm: float = 1000.0
    dropout_fraction: float = 0.0
    bleed_px: int = 0
    range_mm: tuple[float, float] = (0.0, 0.0)
    source: str = "measured"

    def __post_init__(self) -> None:
        check_non_negative(self, "noise_mm", "noise_exponent", "step_mm", "step_exponent", "dropout_fraction")
        check_positive(self, "ref_mm")
        if isinstance(self.bleed_px, bool) or not isinstance(self.bleed_px, int) or self.bleed_px < 0:
            raise ConfigError(f"SensorModel.bleed_px must be an integer >= 0, got {self.bleed_px!r}")

    def noise_at(self, z_mm: float) -> float:
        """Depth noise (standard deviation) at range ``z_mm``, mm."""
        return float(self.noise_mm * (max(z_mm, 1.0) / self.ref_mm) ** self.noise_exponent)

    def step_at(self, z_mm: float) -> float:
        """Quantisation step of the depth values at range ``z_mm``, mm."""
        return float(self.step_mm * (max(z_mm, 1.0) / self.ref_mm) ** self.step_exponent)

    def with_bleed(self, bleed_px: int) -> SensorModel:
        """This model with the measured edge band."""
        return replace(self, bleed_px=int(bleed_px))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready figures (also at the measured range's middle, for reading)."""
        z = 0.5 * (self.range_mm[0] + self.range_mm[1]) or self.ref_mm
        return {"noise_mm": round(self.noise_mm, 4), "noise_exponent": round(self.noise_exponent, 3),
                "step_mm": round(self.step_mm, 4), "step_exponent": round(self.step_exponent, 3),
                "ref_mm": round(self.ref_mm, 1), "dropout_fraction": round(self.dropout_fraction, 4),
                "bleed_px": self.bleed_px, "range_mm": [round(float(r), 1) for r in self.range_mm],
                "source": self.source,
                "at_mid_range": {"range_mm": round(z, 1), "noise_mm": round(self.noise_at(z), 3),
                                 "step_mm": round(self.step_at(z), 3)}}

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "station") -> SensorModel:
        keys = ("noise_mm", "noise_exponent", "step_mm", "step_exponent", "ref_mm", "dropout_fraction", "bleed_px")
        missing = [k for k in keys if k not in data]
        if missing:
            raise ConfigError(f"sensor model: missing {missing} (expected the fields of SensorModel.to_dict)")
        try:
            f = {k: float(data[k]) for k in keys if k != "bleed_px"}
            bleed = int(data["bleed_px"])
            rng = tuple(float(v) for v in data.get("range_mm", (0.0, 0.0)))
        except (TypeError, ValueError, OverflowError) as exc:
            raise ConfigError(f"sensor model: fields must be numbers ({exc})") from None
        if len(rng) != 2:
            raise ConfigError(f"sensor model: range_mm must be 2 numbers, got {data.get('range_mm')!r}")
        return cls(f["noise_mm"], f["noise_exponent"], f["step_mm"], f["step_exponent"], f["ref_mm"],
                   f["dropout_fraction"], bleed, (rng[0], rng[1]), source)


@dataclass(frozen=True)
class DetectionLimits:
    """The smallest defects a frame can resolve on a part at ``range_mm`` (what the sensor model implies).

    Attributes
    ----------
    range_mm, footprint_mm : float
        The part's range and the size of one pixel on it (fronto-parallel), mm.
    depth_mm : float
        Smallest depth deviation told apart from noise (the comparison's threshold), mm.
    lateral_px : float
        Effective lateral resolution of the depth, px (1 + the edge band).
    crack_width_mm, crack_depth_mm : float
        Narrowest and shallowest missing material (a groove, a crack) the frame resolves.
    blob_height_mm, blob_area_mm2, blob_volume_cm3 : float
        Lowest, smallest (seen area) and least voluminous extra material it resolves.
    offset_mm : float
        Smallest displacement of a part it resolves laterally.
    """

    range_mm: float
    footprint_mm: float
    depth_mm: float
    lateral_px: float
    crack_width_mm: float
    crack_depth_mm: float
    blob_height_mm: float
    blob_area_mm2: float
    blob_volume_cm3: float
    offset_mm: float
    extra: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, float]:
        keys = ("range_mm", "footprint_mm", "depth_mm", "lateral_px", "crack_width_mm", "crack_depth_mm",
                "blob_height_mm", "blob_area_mm2", "blob_volume_cm3", "offset_mm")
        return {k: round(float(getattr(self, k)), 4) for k in keys}


def blob_side_px(bleed_px: float) -> float:
    """Side (px) of the smallest extra material a frame resolves whose edges bleed ``bleed_px``: one pixel more
    than its lateral resolution of ``1 + bleed_px``."""
    return 1.0 + float(bleed_px) + 1.0


def detection_limits(sensor: SensorModel, range_mm: float, focal_px: float, depth_threshold_mm: float
                     ) -> DetectionLimits:
    """Detection limits on a part at ``range_mm`` seen with ``focal_px`` (px), given the comparison's depth
    threshold (mm).

    A crack must be at least ``max(1, bleed + 1)`` pixels wide to show its bottom (narrower, the sensor's edge
    band fills or widens it into an edge artefact); extra material must cover at least ``lateral + 1`` pixels
    square and stand above the depth threshold; a part must move by at least the lateral resolution.
    """
    if not (math.isfinite(range_mm) and range_mm > 0 and focal_px > 0):
        raise ConfigError(f"detection limits need a range > 0 mm and a focal length > 0 px, got {range_mm}, "
                          f"{focal_px}")
    foot = range_mm / focal_px
    lateral = 1.0 + float(sensor.bleed_px)
    depth = max(float(depth_threshold_mm), 0.0)
    side_mm = blob_side_px(sensor.bleed_px) * foot
    area = side_mm * side_mm
    return DetectionLimits(range_mm=range_mm, footprint_mm=foot, depth_mm=depth, lateral_px=lateral,
                           crack_width_mm=lateral * foot, crack_depth_mm=depth, blob_height_mm=depth,
                           blob_area_mm2=area, blob_volume_cm3=area * depth / 1000.0, offset_mm=lateral * foot)
