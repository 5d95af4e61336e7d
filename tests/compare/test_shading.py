import numpy as np
import pytest

from tests.compare.scenes import COIL_COLORS
from twinspect.compare import (
    ShadingFit,
    cofacing_mask,
    fit_shading,
    measure_part_colors,
    shading_delta_e,
    surface_normals,
)
from twinspect.core import CameraIntrinsics, FrameError

CAM = CameraIntrinsics(fx=500.0, fy=500.0, cx=31.5, cy=23.5, width=64, height=48)


def _plane_depth(normal, d0=400.0):
    """Depth (mm) of the plane n . X = n . (0, 0, d0) seen by CAM."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    rays = CAM.pixel_rays()
    return (n @ [0.0, 0.0, d0] / (rays @ n)).astype(np.float32)


def _albedo(colors) -> np.ndarray:
    return np.asarray(colors, np.float64) / 255.0


def _observe(alb, gain, highlight):
    """Display-space model of the simulator: clip(gain * (albedo + highlight)), saturated flags."""
    raw = np.asarray(gain) * (alb + highlight)
    return np.minimum(raw, 1.0), raw >= 1.0


def test_surface_normals_of_a_tilted_plane_and_a_window():
    n_true = np.array([0.0, -0.5, -1.0]) / np.linalg.norm([0.0, -0.5, -1.0])  # towards the camera
    depth = _plane_depth(n_true)
    n = surface_normals(depth, CAM)
    assert n.shape == (48, 64, 3) and n.dtype == np.float32
    inner = n[2:-2, 2:-2].reshape(-1, 3)
    assert np.allclose(inner, n_true, atol=1e-3)
    assert np.isnan(n[0]).all() and np.isnan(n[:, -1]).all()  # no central difference on the border
    win = surface_normals(depth[10:30, 20:50], CAM, offset=(10, 20))
    assert np.allclose(win[2:-2, 2:-2], n[12:28, 22:48], atol=1e-5)
    holed = depth.copy()
    holed[20, 30] = 0.0
    assert np.isnan(surface_normals(holed, CAM)[20, 29:32]).all()
    with pytest.raises(FrameError, match="does not fit"):
        surface_normals(depth[:, :40], CAM, offset=(0, 30))


def test_cofacing_mask_keeps_the_dominant_orientation():
    depth = _plane_depth([0.0, 0.0, -1.0])
    depth[:, 40:] = _plane_depth([0.8, 0.0, -0.6])[:, 40:]  # a side face on a third of the image
    n = surface_normals(depth, CAM)
    co, dom = cofacing_mask(n, np.ones(depth.shape, bool), tolerance_deg=10.0)
    assert np.allclose(dom, [0.0, 0.0, -1.0], atol=1e-3)
    assert co[5:-5, 5:35].all() and not co[5:-5, 45:-5].any()
    empty, dom = cofacing_mask(n, np.zeros(depth.shape, bool), 10.0)
    assert not empty.any() and np.isnan(dom).all()
    with pytest.raises(FrameError):
        cofacing_mask(n[..., :2], np.ones(depth.shape, bool), 10.0)


def test_measure_part_colors_medians_saturation_and_small_parts():
    pid = np.full((10, 20), -1, np.int16)
    pid[:, :8] = 0
    pid[:, 8:16] = 1
    pid[0, 16] = 2  # one pixel only
    render = np.zeros((10, 20, 3), np.uint8)
    render[pid == 0] = (100, 50, 25)
    render[pid == 1] = (200, 200, 200)
    render[pid == 2] = (10, 10, 10)
    frame = render.copy()
    frame[pid == 1] = (255, 240, 255)  # R and B clipped
    frame[0, 0] = (0, 0, 0)  # one outlier pixel: the median ignores it
    cols = np.array([(100, 50, 25), (200, 200, 200), (10, 10, 10)], np.uint8)
    m = measure_part_colors(frame, render, pid, np.ones(pid.shape, bool), cols, "srgb", min_pixels=5)
    assert m.pixels.tolist() == [80, 80, 1]
    assert m.observed[0] == pytest.approx(np.array([100, 50, 25]) / 255)
    assert m.saturated[1].tolist() == [True, False, True] and not m.saturated[0].any()
    assert np.isnan(m.observed[2]).all() and m.albedo[2] == pytest.approx(np.full(3, 10 / 255))
    lin = measure_part_colors(frame, render, pid, np.ones(pid.shape, bool), cols, "linear", min_pixels=5)
    assert lin.observed[0, 0] == pytest.approx(((100 / 255 + 0.055) / 1.055) ** 2.4, rel=1e-4)
    with pytest.raises(FrameError, match="must agree"):
        measure_part_colors(frame, render, pid[:5], np.ones(pid.shape, bool), cols)
    with pytest.raises(ValueError, match="colour space"):
        measure_part_colors(frame, render, pid, np.ones(pid.shape, bool), cols, "hsv")


def test_fit_shading_recovers_gain_and_highlight_with_saturation_and_an_outlier():
    alb = _albedo(COIL_COLORS)
    gain, highlight = np.array([1.1, 0.8, 0.85]), 0.15
    obs, sat = _observe(alb, gain, highlight)
    assert sat.any()  # the bright coils clip
    obs[3] = _albedo((20, 20, 20)) * gain  # a coil of a wrong colour
    sat[3] = False
    fit = fit_shading(alb, obs, sat)
    assert isinstance(fit, ShadingFit) and fit.space == "srgb"
    assert fit.gain == pytest.approx(gain, rel=0.01)
    assert fit.highlight == pytest.approx(highlight, abs=0.011)
    assert fit.weights[3] == 0.0 and (np.delete(fit.weights, 3) > 0.5).all()
    assert fit.residual < 0.01
    i = next(q for q in range(len(alb)) if q != 3 and not sat[q].any())
    assert fit.apparent_albedo(obs[i]) == pytest.approx(alb[i], abs=0.01)


_SHAFT_LINE = [(70, 74, 80), (46, 92, 140), (176, 178, 182), (38, 38, 42), (38, 38, 42), (38, 38, 42),
               (150, 40, 40), (150, 40, 40), (60, 150, 90), (214, 120, 30), (196, 186, 120)]


@pytest.mark.parametrize("shadowed, pixels", [
    # seven parts lit, three small ones in the housing's shadow, one of the lit ones repainted: least squares
    # over all parts alike once gave a 0.25 gain with a 0.5 highlight (every part 15-90 ΔE off its own colour)
    ([2, 4, 6], [17867, 11648, 291, 98, 92, 95, 59, 57, 206, 555, 69]),
    # the plate and the housing lit, five small parts in shadow: the most parts are not the most surface
    ([4, 5, 6, 7, 9, 10], [17052, 9147, 270, 65, 105, 60, 63, 60, 200, 2117, 69]),
])
def test_fit_shading_keeps_the_gain_of_most_of_the_seen_surface_where_parts_lie_in_shadow(shadowed, pixels):
    alb = _albedo(_SHAFT_LINE)
    light = np.array([0.72, 0.74, 0.74])
    level = np.ones((len(alb), 1))
    level[shadowed] = 0.27
    nominal = alb.copy()
    alb[3] = _albedo([(51, 153, 204)])[0]  # a dark grey bolt repainted light blue, lit
    obs = alb * light * level
    fit = fit_shading(nominal, obs, np.zeros(obs.shape, bool), pixels=np.array(pixels), delta_e_tolerance=20.0)
    assert fit.gain == pytest.approx(light, rel=0.03)
    assert fit.highlight <= 0.02
    lit = [q for q in range(len(alb)) if q not in shadowed and q != 3]
    assert fit.weights[3] == 0 and (fit.weights[lit] > 0.5).all()
    assert shading_delta_e(fit, obs[3], np.zeros(3, bool), nominal[[3]])[0] > 40  # the repaint stands out
    assert max(shading_delta_e(fit, obs[q], np.zeros(3, bool), nominal[[q]])[0] for q in lit) < 2.0
    # without pixel counts every part is one vote (the first case still holds: most parts are lit)
    if len(shadowed) == 3:
        assert fit_shading(nominal, obs, np.zeros(obs.shape, bool)).gain == pytest.approx(light, rel=0.03)
    with pytest.raises(FrameError, match="pixels"):
        fit_shading(nominal, obs, pixels=np.ones(3))


def test_fit_shading_keeps_the_compromise_where_the_dark_parts_shine_more():
    # measured on an over-exposed view of the shaft line: the dark grey bolts carry more sheen than the plate,
    # so no one highlight fits all; the fit of the plate alone leaves two bolts 19-20 ΔE off, the compromise
    # every part within 13 (the plate, housing, bracket, shaft, four dark bolts, two brass bolts, bearing, pulley)
    alb = _albedo([(70, 74, 80), (46, 92, 140), (214, 120, 30), (176, 178, 182), (38, 38, 42), (38, 38, 42),
                   (38, 38, 42), (38, 38, 42), (196, 186, 120), (196, 186, 120), (150, 40, 40), (60, 150, 90)])
    obs = _albedo([(110, 116, 112), (124, 185, 223), (255, 179, 56), (255, 255, 241), (127, 129, 120),
                   (130, 132, 124), (97, 97, 93), (99, 100, 95), (255, 255, 162), (255, 255, 163), (229, 91, 81),
                   (135, 248, 155)])
    sat = obs >= 250 / 255
    pixels = np.array([15850, 9739, 1170, 253, 43, 97, 76, 109, 42, 60, 52, 150])
    fit = fit_shading(alb, obs, sat, pixels=pixels, delta_e_tolerance=20.0)
    de = [shading_delta_e(fit, obs[q], sat[q], alb[[q]])[0] for q in range(len(alb))]
    assert max(de) < 15.0


def test_fit_shading_gain_only_with_few_parts_and_not_measured_rows():
    alb = _albedo(COIL_COLORS[:3])
    obs, sat = _observe(alb, [0.8, 0.9, 1.0], 0.0)
    obs[2] = np.nan  # not measured
    fit = fit_shading(alb, obs, sat)
    assert fit.highlight == 0.0 and fit.weights[2] == 0.0
    assert fit.gain == pytest.approx([0.8, 0.9, 1.0], rel=0.01)
    none = fit_shading(alb, np.full((3, 3), np.nan))
    assert none.gain.tolist() == [1.0, 1.0, 1.0] and not none.weights.any()
    with pytest.raises(FrameError, match=r"\(n, 3\)"):
        fit_shading(alb[:, :2], obs[:, :2])
    with pytest.raises(FrameError, match="saturated"):
        fit_shading(alb, obs, np.zeros((2, 3), bool))
    with pytest.raises(ValueError, match="colour space"):
        fit_shading(alb, obs, space="hsv")


def test_shading_delta_e_censors_saturated_channels():
    fit = ShadingFit(np.array([2.0, 2.0, 2.0]), 0.0, np.ones(1), 0.0, "srgb")
    white = fit.white_albedo  # 0.5: any albedo above saturates
    refs = np.array([[0.9, 0.2, 0.1], [0.3, 0.2, 0.1]])
    obs = np.array([1.0, 0.4, 0.2])  # red clipped
    de = shading_delta_e(fit, obs, np.array([True, False, False]), refs)
    assert white == pytest.approx([0.5, 0.5, 0.5])
    assert de[0] == pytest.approx(0.0, abs=1e-4)  # a bright red reference explains the clipped channel
    assert de[1] > 10.0  # a dark red one cannot reach the white level
    plain = shading_delta_e(fit, obs, np.zeros(3, bool), refs[:1])
    assert plain[0] > de[0] + 10.0  # without censoring the clipped value counts as a colour change
    with pytest.raises(FrameError, match=r"\(m, 3\)"):
        shading_delta_e(fit, obs, np.zeros(3, bool), np.zeros((2, 2)))
