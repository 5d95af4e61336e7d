"""The sensor model: measured on frames of known noise and quantisation, detection limits, round trips."""

import numpy as np
import pytest

from twinspect.core import CameraIntrinsics, ConfigError, FrameError, RGBDFrame
from twinspect.sensor import SensorModel, band_figures, detection_limits, measure_sensor


def _plane_frame(z0: float, sigma: float, step: float, rng, tilt: float = 0.3) -> RGBDFrame:
    intr = CameraIntrinsics(570.0, 570.0, 159.5, 119.5, 320, 240)
    u = np.arange(intr.width)[None, :] - intr.cx
    z = z0 + tilt * u + np.zeros((intr.height, 1))
    d = z + rng.normal(0, sigma, z.shape)
    d = np.rint(d / step) * step
    return RGBDFrame(np.zeros(z.shape + (3,), np.uint8), d.astype(np.float32), intr)


@pytest.mark.parametrize(("sigma", "step"), [(0.2, 0.1), (1.0, 1.0), (0.5, 3.0)])
def test_measured_noise_and_step(rng, sigma, step):
    f = _plane_frame(800.0, sigma, step, rng)
    s = measure_sensor(f)
    # quantisation adds up to step^2 / 12 to the variance (less on a slow ramp, whose rounding error is smooth)
    assert sigma * 0.9 <= s.noise_at(800.0) <= 1.15 * np.sqrt(sigma**2 + step**2 / 12)
    assert s.step_at(800.0) == pytest.approx(step, rel=0.05)
    assert s.dropout_fraction == 0.0 and s.source == "measured"


@pytest.mark.parametrize(("sigma", "step"), [(0.2, 0.1), (1.0, 1.0)])
def test_a_large_box_is_measured_on_row_triplets(rng, sigma, step):
    """Over the pixel budget (a part's window at 2 MP) the same estimators run on row triplets spread over the
    box: the same figures within their sampling spread, on a fraction of the pixels."""
    f = _plane_frame(800.0, sigma, step, rng)
    full = measure_sensor(f, max_pixels=f.depth_mm.size)  # within the budget: every pixel
    for sparse in (measure_sensor(f), measure_sensor(f, max_pixels=20_000)):  # the default budget, and less
        assert sparse.noise_at(800.0) == pytest.approx(full.noise_at(800.0), rel=0.05)
        assert sparse.step_at(800.0) == pytest.approx(full.step_at(800.0), rel=0.05)
        assert sparse.ref_mm == pytest.approx(full.ref_mm, abs=2 * step) and sparse.dropout_fraction == 0.0
    assert measure_sensor(f, max_pixels=f.depth_mm.size + 1).to_dict() == full.to_dict()


def test_noise_grows_with_range(rng):
    intr = CameraIntrinsics(570.0, 570.0, 159.5, 119.5, 320, 240)
    z = np.linspace(600.0, 1200.0, intr.width)[None, :] + np.zeros((intr.height, 1))
    d = z + rng.normal(0, 1, z.shape) * 0.4 * (z / 600.0) ** 2
    s = measure_sensor(RGBDFrame(np.zeros(z.shape + (3,), np.uint8), d.astype(np.float32), intr))
    assert s.noise_exponent == pytest.approx(2.0, abs=0.4)
    assert s.noise_at(600.0) == pytest.approx(0.4, rel=0.2)


def test_round_trip_and_bad_values():
    s = SensorModel(1.2, 2.0, 3.0, 2.0, 1000.0, 0.05, 2, (900.0, 1100.0), "measured")
    back = SensorModel.from_dict(s.to_dict(), source="station")
    assert back.noise_at(1100.0) == pytest.approx(s.noise_at(1100.0)) and back.bleed_px == 2
    with pytest.raises(ConfigError, match="noise_mm"):
        SensorModel(noise_mm=-1.0)
    with pytest.raises(ConfigError, match="missing"):
        SensorModel.from_dict({"noise_mm": 1.0})
    with pytest.raises(FrameError):
        measure_sensor(object())


def test_detection_limits_follow_range_and_bleed():
    sharp = SensorModel(0.2, step_mm=0.1)
    near = detection_limits(sharp, 450.0, 572.0, 1.2)
    assert near.footprint_mm == pytest.approx(450 / 572) and near.lateral_px == 1.0
    assert near.crack_width_mm == pytest.approx(near.footprint_mm)
    bleeding = detection_limits(sharp.with_bleed(3), 1000.0, 572.0, 10.0)
    assert bleeding.lateral_px == 4.0 and bleeding.crack_width_mm == pytest.approx(4 * 1000 / 572)
    assert bleeding.blob_height_mm == 10.0 and bleeding.blob_volume_cm3 > 50 * near.blob_volume_cm3
    with pytest.raises(ConfigError):
        detection_limits(sharp, 0.0, 572.0, 1.0)


def test_band_figures_need_samples():
    z = np.full((10, 10), 500.0, np.float32)
    noise, step, n = band_figures(z, 400.0, 600.0)
    assert np.isnan(noise) and n < 200
