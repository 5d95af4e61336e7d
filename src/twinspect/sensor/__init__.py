"""The depth sensor: its noise, quantisation, edge bleeding and dropouts measured on each frame, and the detection
limits that follow from them for a part at its range."""

from twinspect.sensor.measure import band_figures, measure_sensor
from twinspect.sensor.model import DetectionLimits, SensorModel, detection_limits

__all__ = ["DetectionLimits", "SensorModel", "band_figures", "detection_limits", "measure_sensor"]
