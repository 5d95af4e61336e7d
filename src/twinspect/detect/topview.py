"""The scene seen from above its support plane: a height map of the frame's points, and the CAD model's footprint
matched against it at every place and yaw (pure numpy + OpenCV).

An object resting on the table, seen by a camera at any angle, leaves its top surfaces in a height map of the
back-projected points over a grid on the plane: touching neighbours stay apart where their heights differ, an
occluded part only leaves cells unobserved (neutral), and the model's own height map (its *footprint*, one per
yaw) is compared cell by cell. The match is a sum of correlations (``cv2.filter2D``), so every place and yaw of
the grid is scored at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twinspect.core.geometry import Plane
from twinspect.pose.placement import align_z
from twinspect.pose.scores import rot_z

__all__ = ["HeightMap", "Footprint", "height_map", "footprints", "match_footprint", "colour_likelihood", "grid_peaks"]


@dataclass(frozen=True, eq=False)
class HeightMap:
    """Heights of the frame's points above a plane, on a square grid in the plane.

    Attributes
    ----------
    height_mm : (H, W) float32
        Highest point per cell above the plane (0 where ``observed`` is False).
    observed : (H, W) bool
        Cells that hold at least one point.
    colour : (H, W) float32 or None
        Mean per-point colour likelihood of the cell (:func:`colour_likelihood`), when given.
    plane : Plane
    axes : (3, 3) float64
        Columns: the grid's u and v axes in the plane and the plane normal (camera frame).
    origin_uv_mm : (2,) float64
        Plane coordinates of the corner of cell (0, 0).
    cell_mm : float
    """

    height_mm: np.ndarray
    observed: np.ndarray
    colour: np.ndarray | None
    plane: Plane
    axes: np.ndarray
    origin_uv_mm: np.ndarray
    cell_mm: float

    def cell_point(self, row, col) -> np.ndarray:
        """(3,) camera-frame point on the plane at the centre of cell (row, col), mm; (..., 3) for arrays of
        rows and columns."""
        u = self.origin_uv_mm[0] + (np.asarray(col, np.float64) + 0.5) * self.cell_mm
        v = self.origin_uv_mm[1] + (np.asarray(row, np.float64) + 0.5) * self.cell_mm
        return u[..., None] * self.axes[:, 0] + v[..., None] * self.axes[:, 1] - self.plane.d_mm * self.plane.normal

    def cell_of(self, point_mm: np.ndarray) -> tuple[float, float]:
        """(row, col) of a camera-frame point (fractional)."""
        p = np.asarray(point_mm, np.float64)
        return ((p @ self.axes[:, 1] - self.origin_uv_mm[1]) / self.cell_mm - 0.5,
                (p @ self.axes[:, 0] - self.origin_uv_mm[0]) / self.cell_mm - 0.5)


def height_map(points_mm: np.ndarray, plane: Plane, cell_mm: float, max_height_mm: float,
               below_mm: float = 4.0, weights: np.ndarray | None = None) -> HeightMap:
    """Grid the points from ``below_mm`` under the plane to ``max_height_mm`` above it.

    Parameters
    ----------
    points_mm : (N, 3) float
        Camera-frame points.
    plane : Plane
    cell_mm : float
        Side of a grid cell.
    max_height_mm : float
        Higher points (the room behind the table) are left out.
    weights : (N,) float, optional
        Per-point values averaged per cell into ``colour``.
    """
    axes = align_z(plane.normal)
    p = np.asarray(points_mm, np.float64)
    h = plane.signed_distance(p)
    sel = (h > -below_mm) & (h < max_height_mm)
    if not np.any(sel):
        return HeightMap(np.zeros((1, 1), np.float32), np.zeros((1, 1), bool), None, plane, axes, np.zeros(2),
                         float(cell_mm))
    uv = p[sel] @ axes[:, :2]
    origin = uv.min(0)
    ij = ((uv - origin) / cell_mm).astype(np.int64)
    shape = (int(ij[:, 1].max()) + 1, int(ij[:, 0].max()) + 1)
    flat = ij[:, 1] * shape[1] + ij[:, 0]
    top = np.full(shape[0] * shape[1], -np.inf, np.float32)
    np.maximum.at(top, flat, np.maximum(h[sel], 0.0).astype(np.float32))
    observed = np.isfinite(top)
    top[~observed] = 0.0
    colour = None
    if weights is not None:
        n = np.bincount(flat, minlength=top.size)
        s = np.bincount(flat, weights=np.asarray(weights, np.float64)[sel], minlength=top.size)
        colour = (s / np.maximum(n, 1)).astype(np.float32).reshape(shape)
    return HeightMap(top.reshape(shape), observed.reshape(shape), colour, plane, axes, origin, float(cell_mm))


@dataclass(frozen=True, eq=False)
class Footprint:
    """The model's height map at one yaw, centred on the middle cell.

    Attributes
    ----------
    height_mm : (S, S) float32
        Model height above its base per cell (0 outside).
    inside : (S, S) float32
        1 where the model has surface.
    ring : (S, S) float32
        1 on a band just outside the footprint.
    yaw_deg : float
    """

    height_mm: np.ndarray
    inside: np.ndarray
    ring: np.ndarray
    yaw_deg: float


def footprints(local_points_mm: np.ndarray, cell_mm: float, yaw_step_deg: float, period_deg: float = 360.0,
               ring_cells: int = 2, dont_care: np.ndarray | None = None) -> list[Footprint]:
    """Footprints of model surface points given relative to the base centre (z up, z = 0 on the table), one per
    yaw step over ``period_deg``; a cell whose top point is ``dont_care`` (a don't-care region of the model) is
    left out of the footprint (and of its ring)."""
    import cv2

    pts = np.asarray(local_points_mm, np.float64)
    skip = np.zeros(len(pts), bool) if dont_care is None else np.asarray(dont_care, bool)
    r = float(np.linalg.norm(pts[:, :2], axis=1).max())
    n = int(np.ceil(r / cell_mm)) + ring_cells + 1
    size = 2 * n + 1
    out = []
    n_yaw = max(1, int(round(period_deg / yaw_step_deg)))
    k = np.ones((2 * ring_cells + 1, 2 * ring_cells + 1), np.uint8)
    for i in range(n_yaw):
        yaw = i * period_deg / n_yaw
        q = pts @ rot_z(yaw).T
        cols = np.floor(q[:, 0] / cell_mm + 0.5).astype(np.int64) + n
        rows = np.floor(q[:, 1] / cell_mm + 0.5).astype(np.int64) + n
        flat = rows * size + cols
        z = np.maximum(q[:, 2], 0.0).astype(np.float32)
        t = np.full(size * size, -np.inf, np.float32)
        np.maximum.at(t, flat[~skip], z[~skip])
        hidden = np.full(size * size, -np.inf, np.float32)
        np.maximum.at(hidden, flat[skip], z[skip])
        surface = np.isfinite(t) | np.isfinite(hidden)
        inside = np.isfinite(t) & (t >= hidden)
        t[~inside] = 0.0
        f = inside.reshape(size, size).astype(np.float32)
        ring = ((cv2.dilate(surface.reshape(size, size).astype(np.uint8), k) > 0) & ~surface.reshape(size, size))
        ring = ring.astype(np.float32)
        out.append(Footprint(t.reshape(size, size), f, ring, float(yaw)))
    return out


def match_footprint(hmap: HeightMap, fp: Footprint, model_height_mm: float, min_coverage: float = 0.3
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Score of ``fp`` centred on every cell of ``hmap``: (geometry, colour), each (H, W) float32.

    geometry = (1 - RMS height error over the observed footprint cells / model height) x coverage (observed
    footprint cells over ``min_coverage`` of the footprint, capped at 1) - the excess over one half of the ring
    cells that are higher than half the model (the place lies inside a larger object). Observed heights are capped
    at the model height plus a tenth, so a taller neighbour costs no more than a missing surface. colour = mean
    colour likelihood over the observed footprint cells (zeros without ``hmap.colour``).
    """
    import cv2

    def corr(img: np.ndarray, ker: np.ndarray) -> np.ndarray:
        return cv2.filter2D(img, cv2.CV_32F, ker, borderType=cv2.BORDER_CONSTANT)

    v = hmap.observed.astype(np.float32)
    o = np.minimum(hmap.height_mm, 1.1 * model_height_mm).astype(np.float32) * v
    t, f = fp.height_mm, fp.inside
    n_obs = corr(v, f)
    sse = corr(o * o, f) - 2.0 * corr(o, t) + corr(v, t * t)
    rms = np.sqrt(np.maximum(sse, 0.0) / np.maximum(n_obs, 1.0))
    coverage = np.minimum(n_obs / (float(f.sum()) * min_coverage), 1.0)
    high = corr(v * (o > 0.5 * model_height_mm), fp.ring) / np.maximum(corr(v, fp.ring), 1.0)
    geometry = (1.0 - rms / model_height_mm) * coverage - np.maximum(high - 0.5, 0.0)
    geometry[n_obs < 1] = 0.0
    if hmap.colour is None:
        return geometry, np.zeros_like(geometry)
    colour = corr(hmap.colour * v, f) / np.maximum(n_obs, 1.0)
    return geometry, colour


def colour_likelihood(frame_rgb: np.ndarray, model_rgb: np.ndarray, bins: int = 16) -> np.ndarray:
    """Per-pixel likelihood in [0, 1] that a pixel's chroma belongs to the model (a ratio histogram over CIELAB
    a*, b*: the model's share of a bin over the frame's, scaled so the model's median bin is 1).

    Parameters
    ----------
    frame_rgb : (H, W, 3) uint8
    model_rgb : (N, 3) uint8
        The model's surface colours (e.g. vertex colours).
    """
    import cv2

    lab = cv2.cvtColor(np.ascontiguousarray(frame_rgb), cv2.COLOR_RGB2LAB)
    ia = lab[..., 1].astype(np.int64) * bins // 256
    ib = lab[..., 2].astype(np.int64) * bins // 256
    frame_h = np.bincount((ia * bins + ib).ravel(), minlength=bins * bins).astype(np.float64)
    mlab = cv2.cvtColor(np.ascontiguousarray(model_rgb, np.uint8).reshape(-1, 1, 3), cv2.COLOR_RGB2LAB).reshape(-1, 3)
    mi = mlab[:, 1].astype(np.int64) * bins // 256 * bins + mlab[:, 2].astype(np.int64) * bins // 256
    model_h = np.bincount(mi, minlength=bins * bins).astype(np.float64)
    frame_h /= max(frame_h.sum(), 1.0)
    model_h /= max(model_h.sum(), 1.0)
    ratio = model_h / np.maximum(frame_h, 1e-6)
    ref = float(np.median(ratio[model_h > 0])) if np.any(model_h > 0) else 1.0
    ratio = np.minimum(ratio / max(ref, 1e-12), 1.0)
    return ratio[ia * bins + ib].astype(np.float32)


def grid_peaks(score: np.ndarray, radius_cells: int, min_score: float, limit: int) -> list[tuple[int, int]]:
    """(row, col) of local maxima of ``score`` at least ``radius_cells`` apart, best first (at most ``limit``)."""
    import cv2

    r = max(1, int(radius_cells))
    dil = cv2.dilate(score, np.ones((2 * r + 1, 2 * r + 1), np.uint8))
    rows, cols = np.nonzero((score >= dil) & (score > min_score))
    order = np.argsort(-score[rows, cols], kind="stable")
    out: list[tuple[int, int]] = []
    for i in order:
        rc = (int(rows[i]), int(cols[i]))
        if all(max(abs(rc[0] - a), abs(rc[1] - b)) > r for a, b in out):
            out.append(rc)
        if len(out) >= limit:
            break
    return out
