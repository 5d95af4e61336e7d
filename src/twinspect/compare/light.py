"""The frame's dominant light and the twin's cast shadows: a part in shadow is not a wrong colour.

A part that another part (a housing over a bearing, a tray's wall over its pocket) keeps out of the light reads
its own albedo times the ambient light only: two to four times darker than the lit surfaces, with the same
chromaticity. One shading gain for the whole assembly (:mod:`~twinspect.compare.shading`) turns that into a
false colour defect. This module measures, from the frame itself:

* the *shading ratio* of every twin pixel, frame luminance over twin albedo luminance (in the colour check's
  working space);
* a dominant directional light: the ratio is modelled as ``ambient + n . b`` on lit pixels (Lambert: ``b`` is
  the light's direction times its diffuse strength, ``n`` the twin's surface normal) and ``ambient`` on pixels in
  shadow, fitted robustly, alternating with ray casting the twin towards the light (which pixels it shadows);
* the frame's *shadow level* (median ratio of the pixels in shadow) and *lit level* (of the lit ones). The
  estimate is only used when the frame shows shadows: enough pixels in shadow, clearly darker than the lit ones.

The colour rules (:func:`~twinspect.inspect.colors.judge_colors`) then ask, of a part whose colour fails,
whether its lit pixels show its own colour, or whether all of it reads its own colour darkened to the frame's
shadow level. A repaint changes the chromaticity or stays off the shadow level, so it is still found.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.core.errors import FrameError
from twinspect.core.pose import Pose
from twinspect.core.stats import median

__all__ = ["LUMA", "LightFit", "ShadowCaster", "fit_light", "shading_ratio"]

# luminance weights of the working space's channels (Rec. 709, as CIELAB's L)
LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)


def shading_ratio(frame_values: np.ndarray, albedo_values: np.ndarray, min_albedo: float = 0.04) -> np.ndarray:
    """(n,) frame luminance over twin albedo luminance (NaN where the albedo is darker than ``min_albedo``).

    Parameters
    ----------
    frame_values, albedo_values : (n, 3) float
        Values in [0, 1] of the colour check's working space.
    """
    f = np.asarray(frame_values, np.float32)
    a = np.asarray(albedo_values, np.float32)
    if f.shape != a.shape or f.ndim != 2 or f.shape[1] != 3:
        raise FrameError(f"frame and albedo values must both be (n, 3), got {f.shape} and {a.shape}")
    ya = a @ LUMA
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ya >= min_albedo, (f @ LUMA) / ya, np.float32(np.nan))


class ShadowCaster:
    """Ray casting against the assembly (Open3D Embree scene, built once): which points the twin shadows.

    Parameters
    ----------
    model : TwinModel
        The assembly (a decimated copy does: shadows need no fine detail).
    """

    def __init__(self, model: TwinModel) -> None:
        from twinspect.render.raycast import _import_o3d

        o3d = self._o3d = _import_o3d()
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(model.vertices_mm, np.float32)),
                                  o3d.core.Tensor(np.ascontiguousarray(model.faces, np.uint32)))

    def occluded(self, points_cam: np.ndarray, direction_cam: np.ndarray, pose: Pose) -> np.ndarray:
        """(n,) bool: the twin at ``pose`` lies between each camera-space point (mm) and a light at infinity
        in ``direction_cam`` (unit, camera frame, from the surface towards the light)."""
        inv = pose.inverse()
        pts = inv.apply(np.asarray(points_cam, np.float64))
        d = inv.R @ np.asarray(direction_cam, np.float64)
        rays = np.concatenate([pts, np.broadcast_to(d, pts.shape)], axis=1).astype(np.float32)
        return self._scene.test_occlusions(self._o3d.core.Tensor(rays), tnear=0.0).numpy().astype(bool)


@dataclass(frozen=True)
class LightFit:
    """A dominant directional light fitted to a frame, and the shadows it casts on the twin.

    Attributes
    ----------
    direction : (3,) float
        Unit vector towards the light, camera frame.
    ambient, diffuse : float
        Shading ratio in shadow, and the diffuse strength (ratio of a surface facing the light, minus ambient).
    shadow_level, lit_level : float
        Median shading ratio of the sampled pixels in shadow and of the lit ones.
    shadow_px, lit_px : int
        Sampled pixels in shadow (cast, or facing away from the light) and lit.
    shadowed : (n,) bool
        Per sampled pixel, in shadow.
    """

    direction: np.ndarray
    ambient: float
    diffuse: float
    shadow_level: float
    lit_level: float
    shadow_px: int
    lit_px: int
    shadowed: np.ndarray

    def shows_shadows(self, min_px: int = 100, max_level_ratio: float = 0.75) -> bool:  # the fit's defaults
        """Whether the frame shows shadows: at least ``min_px`` sampled pixels in shadow (and as many lit), whose
        level is at most ``max_level_ratio`` of the lit level."""
        return bool(self.shadow_px >= min_px and self.lit_px >= min_px and np.isfinite(self.shadow_level)
                    and self.shadow_level <= max_level_ratio * self.lit_level)

    def to_dict(self) -> dict[str, object]:
        return {"direction": [round(float(v), 4) for v in self.direction], "ambient": round(self.ambient, 4),
                "diffuse": round(self.diffuse, 4), "shadow_level": round(self.shadow_level, 4),
                "lit_level": round(self.lit_level, 4), "shadow_px": self.shadow_px, "lit_px": self.lit_px}


def _hemisphere(k: int) -> np.ndarray:
    """(k, 3) unit directions spread evenly (Fibonacci) over the half space towards the camera (z <= 0)."""
    i = np.arange(k) + 0.5
    z = -i / k
    phi = np.pi * (1.0 + np.sqrt(5.0)) * i
    rho = np.sqrt(1.0 - z * z)
    return np.c_[rho * np.cos(phi), rho * np.sin(phi), z]


def _shows(ratio: np.ndarray, shadowed: np.ndarray, min_px: int, max_level_ratio: float) -> bool:
    """Whether at least ``min_px`` pixels are in shadow and as many lit, and those in shadow are darker (median
    ratio at most ``max_level_ratio`` of the lit ones')."""
    k = int(shadowed.sum())
    if k < min_px or len(ratio) - k < min_px:
        return False
    return float(median(ratio[shadowed])) <= max_level_ratio * float(median(ratio[~shadowed]))


def _tukey(residual: np.ndarray, weights: np.ndarray, k: float = 4.0) -> np.ndarray:
    live = weights > 0
    scale = 1.4826 * float(median(np.abs(residual[live]))) if live.any() else 0.0
    u = residual / (k * max(scale, 1e-3))
    return np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)


def _robust_linear(X: np.ndarray, y: np.ndarray, iterations: int) -> np.ndarray:
    w = np.ones(len(y))
    coef = np.zeros(X.shape[1])
    for _ in range(iterations):
        sw = np.sqrt(w)[:, None]
        coef = np.linalg.lstsq(X * sw, y * sw[:, 0], rcond=None)[0]
        w = _tukey(y - X @ coef, w)
        if not w.any():
            break
    return coef


def fit_light(ratio: np.ndarray, normals: np.ndarray, points_cam: np.ndarray,
              occluded: Callable[[np.ndarray, np.ndarray], np.ndarray], rounds: int = 3,
              iterations: int = 6, offset_mm: float = 0.5, starts_n: int = 24, min_px: int = 100,
              max_level_ratio: float = 0.75) -> LightFit | None:
    """Fit a directional light and ambient term to shading ratios over the twin's surface, with cast shadows.

    Parameters
    ----------
    ratio : (n,) float
        Shading ratio per pixel (:func:`shading_ratio`), finite.
    normals : (n, 3) float
        The twin's unit surface normals there (camera frame, towards the camera).
    points_cam : (n, 3) float
        The twin's surface points there, camera frame, mm.
    occluded : callable
        ``occluded(points, direction) -> (n,) bool``: whether the twin blocks the way to the light
        (:meth:`ShadowCaster.occluded` at the frame's pose).
    rounds : int
        Alternations of fitting on the lit pixels and casting the shadows of the fitted light.
    iterations : int
        Reweighting rounds of each robust fit.
    offset_mm : float
        Shadow rays start this far off the surface (along the normal), clear of its own triangles.
    starts_n : int
        Lights tried as first guesses besides the fit without shadows (evenly spread over the half space in
        front of the camera); the one whose fit leaves the least (truncated) residual among those that show
        shadows is refined.
    min_px, max_level_ratio : float
        What showing shadows means (:meth:`LightFit.shows_shadows`).

    Returns
    -------
    LightFit or None
        None with fewer than 30 pixels or no diffuse light at all.
    """
    r = np.asarray(ratio, np.float64)
    n = np.asarray(normals, np.float64)
    if len(r) < 30:
        return None
    start = np.asarray(points_cam, np.float64) + offset_mm * n
    clip = 0.1 * max(float(median(r)), 1e-3)  # residuals beyond this (highlights, wrong shadows) count as this

    def refit(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        shadowed = (n @ direction <= 0) | occluded(start, direction)
        # lit pixels: ambient + n . b; pixels in shadow: the ambient alone
        X = np.c_[np.ones(len(r)), n * ~shadowed[:, None]]
        coef = _robust_linear(X, r, iterations)
        cost = float(np.mean(np.minimum((r - X @ coef) ** 2, clip * clip)))
        return coef, shadowed, cost, direction

    # first guesses: the fit without shadows (ratio = ambient + n . b over all pixels, shadowed ones outliers),
    # and lights spread over the half space that lights the visible surfaces; the cheapest start wins
    coef0 = _robust_linear(np.c_[np.ones(len(r)), n], r, iterations)
    starts = [coef0[1:] / max(float(np.linalg.norm(coef0[1:])), 1e-12)] + list(_hemisphere(starts_n))
    tried = [refit(d) for d in starts if np.isfinite(d).all()]
    # a start whose shadows are not darker than its lit pixels has put them in the wrong place (its ambient
    # took the lit level): such starts are taken only when no start shows shadows
    showing = [t for t in tried if _shows(r, t[1], min_px, max_level_ratio)]
    coef, shadowed, cost, direction = min(showing or tried, key=lambda t: t[2])
    # refine: the direction of the fitted b, while that casts shadows that still fit better
    for _ in range(max(int(rounds), 1)):
        b = coef[1:]
        if not np.isfinite(coef).all() or float(np.linalg.norm(b)) < 1e-6:
            break
        nxt = refit(b / np.linalg.norm(b))
        if nxt[2] > cost or (showing and not _shows(r, nxt[1], min_px, max_level_ratio)):
            break
        coef, shadowed, cost, direction = nxt
    if not np.isfinite(coef).all():
        return None
    diffuse = float(np.linalg.norm(coef[1:]))
    shadow_level = float(median(r[shadowed])) if shadowed.any() else float("nan")
    lit_level = float(median(r[~shadowed])) if (~shadowed).any() else float("nan")
    return LightFit(direction, float(coef[0]), diffuse, shadow_level, lit_level, int(shadowed.sum()),
                    int((~shadowed).sum()), shadowed)
