"""Depth-sensor models of the camera simulator and named profiles of real sensor classes.

A :class:`SensorConfig` says how the simulated camera turns the true range ``z`` of every pixel into the depth it
reports (:func:`sense_depth`): noise growing with range, quantisation of the disparity and of the stored value,
edges that bleed or fly, shadows of the projector or the second imager, holes on dark or shiny surfaces and at
grazing angles. The profiles follow published noise models (cited at each); ``ensenso`` is the default and
reproduces the simulator as it was before the profiles existed, value for value.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from twinspect.core.config import check_fractions, check_non_negative, check_positive
from twinspect.core.errors import ConfigError

__all__ = ["SensorConfig", "SENSOR_PROFILES", "sensor_profile", "sense_depth"]


@dataclass(frozen=True)
class SensorConfig:
    """Noise model of the simulated sensor (defaults: an Ensenso C-57M class structured-light camera).

    Attributes
    ----------
    name : str
        Profile name (reported in ``dataset_info.json``).
    sigma_mm, ref_distance_mm, noise_exponent : float
        Depth noise: standard deviation ``sigma_mm * (z / ref_distance_mm) ** noise_exponent``.
    noise_correlation_px : float
        Spatial correlation of the noise (Gaussian, px): a correlation-window stereo matcher makes neighbouring
        pixels err together (0 = independent pixels).
    depth_step_mm : float
        Storage step of the depth values (the BOP ``depth_scale`` the dataset is written with), mm.
    disparity_step_mm : float
        Quantisation step of a triangulating sensor at ``ref_distance_mm`` (one disparity level), growing with
        ``z ** 2``; 0 = none.
    bleed_px : int
        Depth edges bleed: up to this many pixels on the near side of a depth step report the far surface.
    flying_pixel_p : float
        Time of flight: probability that a pixel on a depth step reports a mix of both depths.
    projector_baseline_mm : float
        Distance of the projector (structured light) or second imager (stereo) from the camera along its x axis:
        surface points it cannot see have no depth (shadows); 0 = none.
    grazing_deg : float
        Surfaces seen at a larger incidence have no depth.
    edge_jump_mm, edge_dropout_p : float
        Pixels next to a depth step larger than ``edge_jump_mm`` drop out with this probability.
    speckle_dropout_p : float
        Random dropouts anywhere.
    dark_dropout_below, dark_dropout_p : float
        Surfaces of albedo luminance below this (0-1) drop out with this probability (little returned light).
    specular_dropout_above : float or None
        Pixels whose specular highlight exceeds this (relative intensity) drop out (saturated pattern); None = no.
    rgb_noise_sigma, white_balance_jitter, exposure_jitter : float
        Colour: Gaussian noise (0-255 units), per-view white-balance and exposure jitter (relative).
    min_depth_mm, max_depth_mm : float
        Working range: no depth outside.
    distance_mm : (float, float)
        Camera distances the synthetic datasets use for this sensor (its working range).
    """

    name: str = "ensenso"
    sigma_mm: float = 0.2
    ref_distance_mm: float = 450.0
    noise_exponent: float = 2.0
    noise_correlation_px: float = 0.0
    depth_step_mm: float = 0.1
    disparity_step_mm: float = 0.0
    bleed_px: int = 0
    flying_pixel_p: float = 0.0
    projector_baseline_mm: float = 0.0
    grazing_deg: float = 78.0
    edge_jump_mm: float = 6.0
    edge_dropout_p: float = 0.5
    speckle_dropout_p: float = 0.002
    dark_dropout_below: float = 0.0
    dark_dropout_p: float = 0.0
    specular_dropout_above: float | None = None
    rgb_noise_sigma: float = 2.0
    white_balance_jitter: float = 0.06
    exposure_jitter: float = 0.12
    min_depth_mm: float = 0.0
    max_depth_mm: float = 2000.0
    distance_mm: tuple[float, float] = (420.0, 480.0)

    def __post_init__(self) -> None:
        check_positive(self, "ref_distance_mm", "depth_step_mm", "grazing_deg", "edge_jump_mm", "max_depth_mm")
        check_non_negative(self, "sigma_mm", "noise_exponent", "noise_correlation_px", "disparity_step_mm",
                           "projector_baseline_mm", "rgb_noise_sigma", "white_balance_jitter", "exposure_jitter",
                           "min_depth_mm", "dark_dropout_below")
        check_non_negative(self, "specular_dropout_above", allow_none=True)
        check_fractions(self, "flying_pixel_p", "edge_dropout_p", "speckle_dropout_p", "dark_dropout_p")
        if isinstance(self.bleed_px, bool) or not isinstance(self.bleed_px, int) or self.bleed_px < 0:
            raise ConfigError(f"SensorConfig.bleed_px must be an integer >= 0, got {self.bleed_px!r}")
        lo, hi = self.distance_mm
        if not 0 < lo <= hi:
            raise ConfigError(f"SensorConfig.distance_mm must be (near, far) with 0 < near <= far, got "
                              f"{self.distance_mm}")


SENSOR_PROFILES: dict[str, SensorConfig] = {
    # Ensenso C-57M (the paper's camera): 0.2 mm at the working distance, fine storage step, sharp edges.
    "ensenso": SensorConfig(),
    # Kinect v1 (Primesense structured light). Random error sigma = 1.425e-3 z^2 (z in m; Khoshelham & Elberink,
    # "Accuracy and resolution of Kinect depth data", Sensors 12(2), 2012, eq. 10); depth resolution of one
    # disparity level 2.85e-3 z^2 (ibid., 1/8 px disparity, f 580 px, baseline 75 mm: 2.85 mm at 1 m); noise
    # correlated over the matcher's window and edges blurred by a few pixels (Nguyen, Izadi & Lovell, "Modeling
    # Kinect sensor noise", 3DIMPVT 2012: lateral sigma ~0.8-1 px plus edge effects); the projector 75 mm beside
    # the IR camera casts shadows; millimetre storage (BOP LM-O); working range from 0.5 m.
    "kinect_v1": SensorConfig(
        name="kinect_v1", sigma_mm=1.425, ref_distance_mm=1000.0, noise_exponent=2.0, noise_correlation_px=1.5,
        depth_step_mm=1.0, disparity_step_mm=2.85, bleed_px=2, projector_baseline_mm=75.0, grazing_deg=72.0,
        edge_jump_mm=10.0, edge_dropout_p=0.3, speckle_dropout_p=0.004, dark_dropout_below=0.06,
        dark_dropout_p=0.5, rgb_noise_sigma=3.5, white_balance_jitter=0.1, exposure_jitter=0.15,
        min_depth_mm=500.0, max_depth_mm=4000.0, distance_mm=(550.0, 650.0)),
    # Intel RealSense D415 (active stereo, 55 mm baseline, ~1000 px focal length at 1280x720). RMS error
    # z^2 * subpixel / (f * baseline) with subpixel 0.08 (Grunnet-Jepsen, Sweetser & Woodfill, "Best-Known-Methods
    # for tuning Intel RealSense D400 depth cameras", Intel whitepaper, 2018): 1.45 mm at 1 m; 1 mm depth units;
    # left-imager shadows; holes on dark and shiny surfaces; edge fattening of about a pixel.
    "realsense_d415": SensorConfig(
        name="realsense_d415", sigma_mm=1.45, ref_distance_mm=1000.0, noise_exponent=2.0,
        noise_correlation_px=1.0, depth_step_mm=1.0, disparity_step_mm=0.57, bleed_px=1,
        projector_baseline_mm=55.0, grazing_deg=75.0, edge_jump_mm=8.0, edge_dropout_p=0.3,
        speckle_dropout_p=0.003, dark_dropout_below=0.05, dark_dropout_p=0.6, specular_dropout_above=0.6,
        rgb_noise_sigma=3.0, white_balance_jitter=0.08, exposure_jitter=0.15, min_depth_mm=300.0,
        max_depth_mm=3000.0, distance_mm=(420.0, 480.0)),
    # Azure Kinect DK, NFOV unbinned (time of flight). Random error well below the 17 mm specification:
    # about 1 mm standard deviation at 1 m, growing roughly linearly with range (Toelgyessy et al., "Evaluation
    # of the Azure Kinect and its comparison to Kinect V1 and Kinect V2", Sensors 21(2), 2021); no projector
    # shadows (illumination beside the lens), flying pixels on depth steps, dark surfaces noisy and lost; working
    # range 0.5-3.86 m.
    "azure_kinect": SensorConfig(
        name="azure_kinect", sigma_mm=1.0, ref_distance_mm=1000.0, noise_exponent=1.0, depth_step_mm=1.0,
        flying_pixel_p=0.5, grazing_deg=80.0, edge_jump_mm=10.0, edge_dropout_p=0.1, speckle_dropout_p=0.002,
        dark_dropout_below=0.04, dark_dropout_p=0.5, rgb_noise_sigma=2.5, white_balance_jitter=0.08,
        exposure_jitter=0.12, min_depth_mm=500.0, max_depth_mm=3860.0, distance_mm=(550.0, 650.0)),
}


def sensor_profile(name: str, **overrides: object) -> SensorConfig:
    """The named profile (:data:`SENSOR_PROFILES`), optionally with some fields replaced."""
    if name not in SENSOR_PROFILES:
        raise ConfigError(f"unknown sensor profile {name!r}; expected one of {sorted(SENSOR_PROFILES)}")
    return replace(SENSOR_PROFILES[name], **overrides)  # type: ignore[arg-type]


def _edges(z: np.ndarray, jump_mm: float) -> np.ndarray:
    """(H, W) bool: pixels next to a step of more than ``jump_mm`` to a 4-neighbour."""
    jump = np.zeros(z.shape, bool)
    dz_x = np.abs(np.diff(z, axis=1)) > jump_mm
    dz_y = np.abs(np.diff(z, axis=0)) > jump_mm
    jump[:, 1:] |= dz_x
    jump[:, :-1] |= dz_x
    jump[1:, :] |= dz_y
    jump[:-1, :] |= dz_y
    return jump


def _bleed(z: np.ndarray, jump: np.ndarray, bleed_px: int, rng: np.random.Generator) -> np.ndarray:
    """Near-side pixels within a random 0..``bleed_px`` of a depth step take the far surface's depth."""
    import cv2

    far = z.copy()
    far[z <= 0] = 0
    out = z.copy()
    band = np.zeros(z.shape, bool)
    width = rng.integers(0, bleed_px + 1, z.shape)
    for r in range(1, bleed_px + 1):
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        near_edge = cv2.dilate(jump.astype(np.uint8), k) > 0
        band |= near_edge & (width >= r) & ~band
        hi = cv2.dilate(far, k)
        take = band & (hi > out + 1.0)
        out[take] = hi[take]
    return out


def sense_depth(z: np.ndarray, cos_incidence: np.ndarray, luminance: np.ndarray, specular: np.ndarray,
                shadowed: np.ndarray | None, rng: np.random.Generator, sensor: SensorConfig) -> np.ndarray:
    """The depth a sensor reports for true camera Z ``z`` (H, W) float32 mm (0 = nothing hit).

    Parameters
    ----------
    z : (H, W) float32
        Noiseless Z of the first surface per pixel, mm.
    cos_incidence : (H, W) float
        Cosine of the angle between the surface normal and the viewing ray.
    luminance, specular : (H, W) float
        Albedo luminance (0-1) and specular highlight intensity of the surface per pixel.
    shadowed : (H, W) bool or None
        Surface points the projector / second imager cannot see.
    rng : numpy Generator
        Draws only what the enabled effects need, in a fixed order (the default profile draws exactly the
        noise, edge and speckle samples of the simulator before profiles existed).
    """
    depth = z.copy()
    jump = _edges(z, sensor.edge_jump_mm)
    if sensor.bleed_px > 0:
        depth = _bleed(depth, jump, sensor.bleed_px, rng)
    sigma = sensor.sigma_mm * (depth / sensor.ref_distance_mm) ** sensor.noise_exponent
    noise = rng.normal(0, 1, z.shape)
    if sensor.noise_correlation_px > 0:
        import cv2

        s = float(sensor.noise_correlation_px)
        noise = cv2.GaussianBlur(noise.astype(np.float32), (0, 0), s).astype(np.float64)
        noise /= max(float(noise.std()), 1e-9)
    depth += (noise * sigma).astype(np.float32)
    if sensor.flying_pixel_p > 0:
        import cv2

        k = np.ones((3, 3), np.uint8)
        lo = cv2.erode(np.where(z > 0, z, np.float32(1e9)).astype(np.float32), k)
        hi = cv2.dilate(z.astype(np.float32), k)
        fly = jump & (rng.random(z.shape) < sensor.flying_pixel_p) & (lo < 1e8)
        mix = rng.random(z.shape).astype(np.float32)
        depth[fly] = (lo + mix * (hi - lo))[fly]
    drop = (cos_incidence < np.cos(np.deg2rad(sensor.grazing_deg))) | (z <= 0) | (z > sensor.max_depth_mm)
    drop |= jump & (rng.random(z.shape) < sensor.edge_dropout_p)
    drop |= rng.random(z.shape) < sensor.speckle_dropout_p
    if shadowed is not None:
        drop |= shadowed
    if sensor.dark_dropout_p > 0:
        drop |= (luminance < sensor.dark_dropout_below) & (rng.random(z.shape) < sensor.dark_dropout_p)
    if sensor.specular_dropout_above is not None:
        drop |= specular > sensor.specular_dropout_above
    if sensor.min_depth_mm > 0:
        drop |= z < sensor.min_depth_mm
    if sensor.disparity_step_mm > 0:  # one disparity level = step at the reference range, growing with z^2
        k_disp = sensor.ref_distance_mm ** 2 / sensor.disparity_step_mm
        with np.errstate(divide="ignore", invalid="ignore"):
            levels = np.rint(k_disp / np.where(depth > 0, depth, 1.0))
            depth = np.where(levels > 0, k_disp / np.maximum(levels, 1.0), 0.0).astype(np.float32)
    depth[drop] = 0
    depth = (np.rint(depth / sensor.depth_step_mm) * sensor.depth_step_mm).astype(np.float32)
    depth[depth < 0] = 0
    return depth
