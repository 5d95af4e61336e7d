"""Sensor profiles of the simulator: the default reproduces the former simulator, each profile its noise model."""

import numpy as np
import pytest

from twinspect.core import ConfigError
from twinspect.synth.sensors import SENSOR_PROFILES, SensorConfig, sense_depth, sensor_profile


def _legacy(z, cos_inc, rng, s):
    """The simulator's depth before profiles existed (kept here as the reference)."""
    depth = z.copy()
    depth += (rng.normal(0, 1, z.shape) * s.sigma_mm * (z / s.ref_distance_mm) ** 2).astype(np.float32)
    drop = (cos_inc < np.cos(np.deg2rad(s.grazing_deg))) | (z <= 0) | (z > s.max_depth_mm)
    jump = np.zeros_like(drop)
    dz_x = np.abs(np.diff(z, axis=1)) > s.edge_jump_mm
    dz_y = np.abs(np.diff(z, axis=0)) > s.edge_jump_mm
    jump[:, 1:] |= dz_x
    jump[:, :-1] |= dz_x
    jump[1:, :] |= dz_y
    jump[:-1, :] |= dz_y
    drop |= jump & (rng.random(z.shape) < s.edge_dropout_p)
    drop |= rng.random(z.shape) < s.speckle_dropout_p
    depth[drop] = 0
    depth = (np.rint(depth / s.depth_step_mm) * s.depth_step_mm).astype(np.float32)
    depth[depth < 0] = 0
    return depth


def _scene(h=60, w=80):
    z = np.full((h, w), 450.0, np.float32)
    z[20:40, 30:50] = 430.0  # a box in front: depth steps
    z[:, :5] = 0.0  # nothing hit
    return z, np.full((h, w), 0.9)


def test_default_profile_is_the_former_simulator():
    z, cos_inc = _scene()
    new = sense_depth(z, cos_inc, np.full(z.shape, 0.5), np.zeros(z.shape), None, np.random.default_rng(5),
                      SensorConfig())
    old = _legacy(z, cos_inc, np.random.default_rng(5), SensorConfig())
    assert np.array_equal(new, old)


@pytest.mark.parametrize("name", sorted(SENSOR_PROFILES))
def test_profile_noise_against_its_model(name):
    """On a plane facing the camera the depth error has the profile's standard deviation at that range (noise and
    quantisation of disparity and storage combined)."""
    s = sensor_profile(name)
    z0 = float(np.mean(s.distance_mm))
    z = np.full((200, 200), z0, np.float32)
    d = sense_depth(z, np.ones(z.shape), np.full(z.shape, 0.5), np.zeros(z.shape), None,
                    np.random.default_rng(0), s)
    err = d[d > 0] - z0
    sigma = s.sigma_mm * (z0 / s.ref_distance_mm) ** s.noise_exponent
    disparity = s.disparity_step_mm * (z0 / s.ref_distance_mm) ** 2
    expected = np.sqrt(sigma**2 + (disparity**2 + s.depth_step_mm**2) / 12)
    assert err.std() == pytest.approx(expected, rel=0.25), (name, err.std(), expected)
    assert abs(err.mean()) < 0.25 * expected + 0.5 * s.depth_step_mm


def test_kinect_edges_bleed_and_shadows_drop():
    z, cos_inc = _scene()
    s = sensor_profile("kinect_v1", edge_dropout_p=0.0, speckle_dropout_p=0.0, sigma_mm=0.0, min_depth_mm=0.0,
                       disparity_step_mm=0.0)
    shadow = np.zeros(z.shape, bool)
    shadow[20:40, 50:53] = True
    d = sense_depth(z, cos_inc, np.full(z.shape, 0.5), np.zeros(z.shape), shadow, np.random.default_rng(1), s)
    assert (d[shadow] == 0).all()
    inner = d[22:38, 32:48]
    assert (inner == 430.0).all()  # away from the edges the near surface is kept
    rim = np.r_[d[20, 30:50], d[39, 30:50]]
    assert (rim == 450.0).any()  # on the near side of the step some pixels report the far surface


def test_bad_profiles():
    with pytest.raises(ConfigError, match="unknown sensor profile"):
        sensor_profile("kinect_v9")
    with pytest.raises(ConfigError, match="bleed_px"):
        SensorConfig(bleed_px=-1)
    with pytest.raises(ConfigError, match="distance_mm"):
        SensorConfig(distance_mm=(500.0, 400.0))
