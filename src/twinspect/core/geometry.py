"""Depth-image geometry used by every stage: pixel boxes, crops back-projected, normals, planes.

Pixel centres sit at integer coordinates (OpenCV), as in :meth:`CameraIntrinsics.backproject` and the renderers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twinspect.core.camera import CameraIntrinsics
from twinspect.core.errors import FrameError, TwinspectError
from twinspect.core.typed import Box, Mask, Shape2

__all__ = [
    "comparable_extents",
    "extent_ratio",
    "Plane",
    "fit_plane",
    "point_map",
    "depth_normals",
    "fill_speckles",
    "backproject",
    "backproject_pixels",
    "moved_pixels",
    "ring_mask",
    "check_box",
    "box_mask",
    "grow_box",
    "tangent_basis",
]


def extent_ratio(a: np.ndarray, b: np.ndarray) -> float:
    """The largest ratio between two shapes' sorted extents (mm, any order in): 1 for the same size."""
    ea, eb = np.sort(np.asarray(a, np.float64)), np.sort(np.asarray(b, np.float64))
    return float(np.max(np.maximum(ea, eb) / np.maximum(np.minimum(ea, eb), 1e-6)))


def comparable_extents(a: np.ndarray, b: np.ndarray, ratio: float) -> bool:
    """Whether two shapes could be taken for each other by size: each of their sorted extents (mm, any order in)
    within ``ratio`` of the other's (:func:`extent_ratio`). A ratio <= 0 accepts any pair."""
    return ratio <= 0 or extent_ratio(a, b) <= ratio


def check_box(box: object, shape: Shape2, where: str = "box", error: type[TwinspectError] = FrameError) -> Box:
    """Clip a pixel box ``(x0, y0, x1, y1)`` (end exclusive) to an image of ``shape`` (H, W); raise when empty.

    Raises
    ------
    error
        (default :class:`FrameError`) when ``box`` is not 4 numbers or has no pixel inside the image.
    """
    try:
        x0, y0, x1, y1 = (int(round(float(v))) for v in box)  # type: ignore[attr-defined]
    except (TypeError, ValueError, OverflowError):
        raise error(f"{where} must be 4 numbers (x0, y0, x1, y1), got {box!r}") from None
    h, w = shape
    cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if cx1 <= cx0 or cy1 <= cy0:
        raise error(f"{where} {(x0, y0, x1, y1)} has no pixel inside the {w}x{h} image")
    return cx0, cy0, cx1, cy1


def box_mask(box: Box, shape: Shape2) -> Mask:
    """(H, W) bool mask that is true inside ``box`` (end exclusive)."""
    m = np.zeros(shape, bool)
    x0, y0, x1, y1 = box
    m[y0:y1, x0:x1] = True
    return m


def grow_box(box: Box, margin_px: int, shape: Shape2) -> Box:
    """``box`` grown by ``margin_px`` on every side, clipped to an image of ``shape`` (H, W)."""
    h, w = shape
    x0, y0, x1, y1 = box
    return max(x0 - margin_px, 0), max(y0 - margin_px, 0), min(x1 + margin_px, w), min(y1 + margin_px, h)


@dataclass(frozen=True, eq=False)
class Plane:
    """A plane ``normal . x + d_mm = 0`` in the camera frame, normal towards the camera (``d_mm > 0``).

    Attributes
    ----------
    normal : (3,) float64
        Unit normal, pointing to the camera's side.
    d_mm : float
        Offset in mm (the camera's distance to the plane).
    n_inliers : int
        Points within the RANSAC threshold.
    inlier_fraction : float
        ``n_inliers`` over the points given.
    rms_mm : float
        RMS distance of the inliers to the plane (about the sensor noise on a flat table).
    """

    normal: np.ndarray
    d_mm: float
    n_inliers: int
    inlier_fraction: float
    rms_mm: float = 0.0

    def signed_distance(self, points_mm: np.ndarray) -> np.ndarray:
        """(n,) mm above the plane (positive on the camera's side) of (n, 3) camera-space points."""
        out: np.ndarray = np.asarray(points_mm, np.float64) @ self.normal + self.d_mm
        return out

    def project(self, points_mm: np.ndarray) -> np.ndarray:
        """(n, 3) orthogonal projections of (n, 3) points onto the plane."""
        p = np.asarray(points_mm, np.float64)
        out: np.ndarray = p - self.signed_distance(p)[:, None] * self.normal
        return out


def fit_plane(
    points_mm: np.ndarray,
    distance_mm: float = 2.0,
    iterations: int = 300,
    max_points: int = 6000,
    min_inlier_fraction: float = 0.2,
    seed: int = 0,
) -> Plane | None:
    """RANSAC plane (seeded) refined by least squares on its inliers.

    The hypotheses are scored in vectorised batches with numpy rather than by Open3D's ``segment_plane``: the
    per-frame path then never imports Open3D (its import alone holds some 70 MB: the library and its web
    visualiser's dash/plotly), and the refinement below makes the answer the inliers' least-squares plane.

    Parameters
    ----------
    points_mm : (n, 3) float
        Camera-space points, mm.
    distance_mm : float
        RANSAC inlier threshold.
    iterations : int
        RANSAC hypotheses (three points each).
    max_points : int
        Points are subsampled (evenly, deterministically) to at most this many before RANSAC.
    min_inlier_fraction : float
        Below this fraction of inliers no plane is returned.
    seed : int
        Seed of the hypotheses' samples.

    Returns
    -------
    Plane or None
        None when there are fewer than 3 points or too few inliers.
    """
    p = np.asarray(points_mm, np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 10:
        return None
    if len(p) > max_points:
        p = p[np.linspace(0, len(p) - 1, max_points).astype(np.int64)]
    found = _ransac_plane(p, float(distance_mm), int(iterations), np.random.default_rng(int(seed)))
    if found is None:
        return None
    n, d, n_inliers = found
    if n_inliers < max(3, min_inlier_fraction * len(p)):
        return None
    # least squares on the inliers (SVD of the centred points), then re-collect inliers once
    for _ in range(2):
        inl = p[np.abs(p @ n + d) < distance_mm]
        if len(inl) < 3:
            return None
        c = inl.mean(0)
        _, _, vt = np.linalg.svd(inl - c, full_matrices=False)
        n_new = vt[2]
        n = n_new if n_new @ n > 0 else -n_new
        d = float(-n @ c)
    if d < 0:  # orient towards the camera (the origin)
        n, d = -n, -d
    dist = np.abs(p @ n + d)
    in_mask = dist < distance_mm
    n_in = int(np.count_nonzero(in_mask))
    return Plane(n, d, n_in, n_in / len(p), float(np.sqrt(np.mean(dist[in_mask] ** 2))) if n_in else 0.0)


def _inlier_counts(p: np.ndarray, normals: np.ndarray, offsets: np.ndarray, distance_mm: float) -> np.ndarray:
    """(k,) points of ``p`` (n, 3) within ``distance_mm`` of each of the k planes, in batches of 64 planes."""
    pt = np.ascontiguousarray(p.T)
    counts = np.empty(len(normals), np.int64)
    for i in range(0, len(normals), 64):
        nb, ob = normals[i:i + 64], offsets[i:i + 64, None]
        # three broadcast products, not a (64 x 3) @ (3 x n) BLAS call (slower at an inner size of 3)
        d = nb[:, 0:1] * pt[0] + nb[:, 1:2] * pt[1] + nb[:, 2:3] * pt[2] + ob
        counts[i:i + 64] = np.count_nonzero(np.abs(d) < distance_mm, axis=1)
    return counts


def _ransac_plane(p: np.ndarray, distance_mm: float, iterations: int, rng: np.random.Generator, keep: int = 16,
                  preview: int = 600) -> tuple[np.ndarray, float, int] | None:
    """The (unit normal, offset, inliers) of the three-point hypothesis with the most points within
    ``distance_mm`` (the first such on a tie); None when every sample was degenerate.

    Preemptive scoring: every hypothesis is counted on an even ``preview`` of the points, the ``keep`` best on
    all of them.
    """
    idx = rng.integers(0, len(p), size=(max(iterations, 1), 3))
    a = p[idx[:, 0]]
    normals = np.cross(p[idx[:, 1]] - a, p[idx[:, 2]] - a)
    length = np.linalg.norm(normals, axis=1)
    ok = length > 1e-9
    if not ok.any():
        return None
    normals = normals[ok] / length[ok, None]
    offsets = -np.einsum("ij,ij->i", normals, a[ok])
    if len(normals) > keep and len(p) > preview:
        few = p[np.linspace(0, len(p) - 1, preview).astype(np.int64)]
        top = np.argsort(-_inlier_counts(few, normals, offsets, distance_mm), kind="stable")[:keep]
        normals, offsets = normals[top], offsets[top]
    counts = _inlier_counts(p, normals, offsets, distance_mm)
    best = int(np.argmax(counts))
    return normals[best], float(offsets[best]), int(counts[best])


def backproject_pixels(
    depth_mm: np.ndarray, intrinsics: CameraIntrinsics, vs: np.ndarray, us: np.ndarray
) -> np.ndarray:
    """(n, 3) float64 camera-space points of pixels ``(vs, us)`` (their depth must be valid), mm."""
    return backproject(intrinsics, vs, us, depth_mm[vs, us])


def backproject(intrinsics: CameraIntrinsics, vs: np.ndarray, us: np.ndarray, z_mm: np.ndarray) -> np.ndarray:
    """(n, 3) float64 camera-space points of pixel coordinates ``(vs, us)`` (any real values) at depths ``z_mm``."""
    z = np.asarray(z_mm).astype(np.float64)
    x = (us - intrinsics.cx) * z / intrinsics.fx
    y = (vs - intrinsics.cy) * z / intrinsics.fy
    return np.stack([x, y, z], axis=1)


def moved_pixels(depth_mm: np.ndarray, intrinsics: CameraIntrinsics, vs: np.ndarray, us: np.ndarray,
                 motion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where pixels ``(vs, us)`` of a depth map are seen after a rigid motion of what they show.

    Parameters
    ----------
    depth_mm : (H, W) float
        The depth the pixels are back-projected with (valid there), mm.
    intrinsics : CameraIntrinsics
    vs, us : (n,) int
    motion : (4, 4) float
        Camera-frame rigid transform applied to the back-projected points.

    Returns
    -------
    uv : (m, 2) int64
        Pixels ``(u, v)`` of the moved points that land in front of the camera and inside the image.
    z_mm : (m,) float64
        Their depth after the motion.
    """
    T = np.asarray(motion, np.float64)
    pts = backproject_pixels(depth_mm, intrinsics, vs, us) @ T[:3, :3].T + T[:3, 3]
    pts = pts[pts[:, 2] > 0]
    uv = np.rint(intrinsics.project(pts)).astype(np.int64)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < intrinsics.width) & (uv[:, 1] >= 0) & (uv[:, 1] < intrinsics.height)
    return uv[inside], pts[inside, 2]


def point_map(depth_mm: np.ndarray, intrinsics: CameraIntrinsics, box: tuple[int, int, int, int]) -> np.ndarray:
    """(h, w, 3) float32 camera-space points of the pixels inside ``box`` (x0, y0, x1, y1); z = 0 where invalid."""
    x0, y0, x1, y1 = box
    return _crop_points(depth_mm[y0:y1, x0:x1], intrinsics, x0, y0)


def _crop_points(z: np.ndarray, intrinsics: CameraIntrinsics, x0: int, y0: int) -> np.ndarray:
    z = z.astype(np.float32, copy=False)
    h, w = z.shape
    u = (np.arange(x0, x0 + w, dtype=np.float32) - np.float32(intrinsics.cx)) / np.float32(intrinsics.fx)
    v = (np.arange(y0, y0 + h, dtype=np.float32) - np.float32(intrinsics.cy)) / np.float32(intrinsics.fy)
    out = np.empty(z.shape + (3,), np.float32)
    out[..., 0] = u[None, :] * z
    out[..., 1] = v[:, None] * z
    out[..., 2] = z
    return out


def depth_normals(
    depth_mm: np.ndarray,
    intrinsics: CameraIntrinsics,
    box: tuple[int, int, int, int],
    stride: int = 1,
    step: int = 1,
    smooth: int = 1,
    max_jump_mm: float = 3.0,
    max_bend_deg: float | None = None,
    fill_px: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points and surface normals of a depth crop sampled every ``stride`` pixels.

    Normals come from central differences of the (optionally box-filtered) point map on the sampled grid.

    Parameters
    ----------
    depth_mm : (H, W) float
        Depth in mm, 0 = invalid.
    box : (x0, y0, x1, y1)
        Crop, end exclusive; sample ``(i, j)`` is pixel ``(y0 + stride * i, x0 + stride * j)``.
    stride : int
        Sampling step in pixels.
    step : int
        Offset of the central differences in full-resolution pixels (baseline ``2 * step`` pixels).
    smooth : int
        Box-filter size (full-resolution pixels) applied to the depth before the differences (1 = none);
        windows touching invalid pixels give no normal.
    max_jump_mm : float
        Depth steps larger than this between adjacent pixels are discontinuities: no smoothing window may hold one,
        and samples whose differences jump by more than this per pixel get no normal.
    max_bend_deg : float, optional
        Samples where the surface bends by more than this between the backward and forward differences (creases,
        where a normal mixes two faces) get no normal.
    fill_px : int
        Dropout speckles are bridged for the differences and the smoothing (:func:`fill_speckles`, this radius):
        a sensor's scattered invalid pixels do not take the normals of their valid neighbours away. They get no
        point or normal themselves. 0: no bridging.

    Returns
    -------
    points : (h, w, 3) float32
        Camera-space points of the samples (unsmoothed depth), mm; z = 0 where invalid.
    normals : (h, w, 3) float32
        Unit normals towards the camera; 0 where undefined.
    ok : (h, w) bool
        Where the sample is valid and has a normal.
    """

    x0, y0, x1, y1 = box
    st = max(int(stride), 1)
    z = depth_mm[y0:y1, x0:x1].astype(np.float32)
    h, w = z.shape
    zs, full = _box_smoothed(fill_speckles(z, fill_px, max_jump_mm) if fill_px > 0 else z, smooth, max_jump_mm)
    sub = CameraIntrinsics(intrinsics.fx / st, intrinsics.fy / st, (intrinsics.cx - x0) / st,
                           (intrinsics.cy - y0) / st, max(-(-w // st), 1), max(-(-h // st), 1))
    points = _crop_points(z[::st, ::st], sub, 0, 0)
    hs, ws = points.shape[:2]
    normals = np.zeros((hs, ws, 3), np.float32)
    ok = np.zeros((hs, ws), bool)
    s = max(int(step), 1)
    if h <= 2 * s or w <= 2 * s:
        return points, normals, ok
    normals[:], ok[:] = _plane_normals(zs, full, intrinsics, (x0, y0), st, s, points[..., 2] > 0, max_jump_mm,
                                       max_bend_deg)
    return points, normals, ok


def _plane_normals(zs: np.ndarray, full: np.ndarray, intrinsics: CameraIntrinsics, origin: tuple[int, int], st: int,
                   s: int, sampled: np.ndarray, max_jump_mm: float, max_bend_deg: float | None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (towards the camera) and their validity on the ``st``-strided grid of the depth crop ``zs``,
    from central differences ``s`` pixels apart of its full-resolution coordinate planes."""
    x0, y0 = origin
    h, w = zs.shape
    # full-resolution depth padded by the difference step; samples read their neighbours s pixels away. The x
    # and y coordinates are formed only at the samples read (the same products as full planes, on st^2 fewer
    # pixels when strided)
    zp = np.zeros((h + 2 * s, w + 2 * s), np.float32)
    zp[s:s + h, s:s + w] = zs
    ur = (np.arange(x0 - s, x0 + w + s, dtype=np.float32) - np.float32(intrinsics.cx)) / np.float32(intrinsics.fx)
    vr = (np.arange(y0 - s, y0 + h + s, dtype=np.float32) - np.float32(intrinsics.cy)) / np.float32(intrinsics.fy)
    fv_ = np.zeros((h + 2 * s, w + 2 * s), bool)
    fv_[s:s + h, s:s + w] = full

    hs, ws = sampled.shape
    normals = np.empty((hs, ws, 3), np.float32)
    inner = np.empty((hs, ws), bool)
    # in bands of sample rows: the same element-wise products, on a working set of ~64k samples instead of the
    # whole window (~30 arrays of it at 2 MP: 100 MB)
    band = max(1, _NORMALS_BAND // max(ws, 1))
    for i0 in range(0, hs, band):
        i1 = min(i0 + band, hs)
        normals[i0:i1], inner[i0:i1] = _normals_band(zp, fv_, ur, vr, s, st, w, i0, i1, sampled[i0:i1],
                                                     max_jump_mm, max_bend_deg)
    return normals, inner


_NORMALS_BAND = 1 << 16  # samples per band of _plane_normals


def _normals_band(zp: np.ndarray, fv_: np.ndarray, ur: np.ndarray, vr: np.ndarray, s: int, st: int, w: int,
                  i0: int, i1: int, sampled: np.ndarray, max_jump_mm: float, max_bend_deg: float | None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_plane_normals` for the sample rows ``i0:i1`` (padded planes ``zp``, ``fv_``; coordinates ``ur``,
    ``vr``)."""
    r0, r1 = i0 * st, (i1 - 1) * st + 1  # the crop's rows of these samples

    def at(dy: int, dx: int, arr: np.ndarray) -> np.ndarray:
        return arr[s + dy + r0:s + dy + r1:st, s + dx:s + dx + w:st]

    def xyz(dy: int, dx: int) -> list[np.ndarray]:
        """The x, y, z coordinates of the samples' neighbours (dy, dx) pixels away."""
        z = at(dy, dx, zp)
        return [z * ur[s + dx:s + dx + w:st][None, :], z * vr[s + dy + r0:s + dy + r1:st][:, None], z]

    c = xyz(0, 0)
    right, left, down, up = xyz(0, s), xyz(0, -s), xyz(s, 0), xyz(-s, 0)
    du = [a - b for a, b in zip(right, left, strict=True)]  # central differences along u and v (baseline 2 s)
    dv = [a - b for a, b in zip(down, up, strict=True)]
    n = (du[1] * dv[2] - du[2] * dv[1], du[2] * dv[0] - du[0] * dv[2], du[0] * dv[1] - du[1] * dv[0])
    norm = np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    inner = at(0, 0, fv_) & at(0, s, fv_) & at(0, -s, fv_) & at(s, 0, fv_) & at(-s, 0, fv_) & sampled
    jump = max_jump_mm * 2 * s
    inner &= (np.abs(du[2]) < jump) & (np.abs(dv[2]) < jump) & (norm > 1e-9)
    if max_bend_deg is not None:
        inner &= _straight(c, ((right, left), (down, up)), max_bend_deg)
    towards = n[0] * c[0] + n[1] * c[1] + n[2] * c[2] > 0  # orient towards the camera (the origin)
    scale = np.where(inner, np.where(towards, -1.0, 1.0) / np.maximum(norm, 1e-12), 0.0).astype(np.float32)
    normals = np.stack([n[k] * scale for k in range(3)], axis=-1).astype(np.float32)
    return normals, inner


def fill_speckles(depth_mm: np.ndarray, radius_px: int, max_jump_mm: float) -> np.ndarray:
    """(H, W) float32: ``depth_mm`` with each invalid pixel (0) that has valid depth on at least half of the
    ``2 * radius_px + 1`` square around it, all on one surface (their range within ``max_jump_mm`` per pixel of
    the square's side), set to their mean: scattered dropouts bridged, holes and silhouettes left as they are."""
    import cv2

    z = np.asarray(depth_mm, np.float32)
    k = 2 * int(radius_px) + 1
    valid = z > 0
    if radius_px <= 0 or valid.all() or not valid.any():
        return z
    kernel = np.ones((k, k), np.uint8)
    cnt = cv2.boxFilter(valid.astype(np.float32), -1, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT)
    total = cv2.boxFilter(z, -1, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT)
    hi = cv2.dilate(z, kernel)
    lo = cv2.erode(np.where(valid, z, np.float32(np.finfo(np.float32).max)), kernel)
    fill = ~valid & (cnt >= 0.5 * k * k) & (hi - lo <= max_jump_mm * (k - 1))
    out = z.copy()
    out[fill] = total[fill] / cnt[fill]
    return out


def _box_smoothed(z: np.ndarray, smooth: int, max_jump_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Depth box-filtered over ``smooth`` px and where that is defined (full window of valid pixels, no jump)."""
    import cv2

    if smooth <= 1:
        return z, z > 0
    valid = (z > 0).astype(np.float32)
    zs = cv2.boxFilter(z, -1, (smooth, smooth), normalize=False, borderType=cv2.BORDER_CONSTANT)
    cnt = cv2.boxFilter(valid, -1, (smooth, smooth), normalize=False, borderType=cv2.BORDER_CONSTANT)
    full = cnt > smooth * smooth - 0.5
    zs = np.where(full, zs / np.maximum(cnt, 1.0), 0.0).astype(np.float32)
    # no smoothing across a depth discontinuity: windows holding a jump between adjacent pixels are dropped
    jump = np.zeros(z.shape, np.uint8)
    jump[:, 1:] |= np.abs(np.diff(z, axis=1)) > max_jump_mm
    jump[1:, :] |= np.abs(np.diff(z, axis=0)) > max_jump_mm
    full &= cv2.dilate(jump, np.ones((smooth + 1, smooth + 1), np.uint8)) == 0
    return zs, full


def _straight(
    c: list[np.ndarray],
    pairs: tuple[tuple[list[np.ndarray], list[np.ndarray]], ...],
    max_bend_deg: float,
) -> np.ndarray:
    """Samples (coordinates ``c``) where the surface bends by at most ``max_bend_deg`` between the backward and
    forward differences, for each (forward neighbour, backward neighbour) pair of coordinate lists."""
    cos_min = np.float32(np.cos(np.deg2rad(max_bend_deg)))
    ok = np.ones(c[0].shape, bool)
    for fwd, bwd in pairs:
        f = [a - ci for a, ci in zip(fwd, c, strict=True)]
        b = [ci - a for a, ci in zip(bwd, c, strict=True)]
        fb = f[0] * b[0] + f[1] * b[1] + f[2] * b[2]
        ff = f[0] * f[0] + f[1] * f[1] + f[2] * f[2]
        bb = b[0] * b[0] + b[1] * b[1] + b[2] * b[2]
        ok &= (fb > 0) & (fb * fb >= cos_min * cos_min * ff * bb)
    return ok


def ring_mask(box: tuple[int, int, int, int], shape: tuple[int, int], margin_px: int) -> np.ndarray:
    """(H, W) bool: the band of ``margin_px`` pixels around ``box`` (the box itself excluded)."""
    h, w = shape
    x0, y0, x1, y1 = box
    m = np.zeros(shape, bool)
    m[max(y0 - margin_px, 0):min(y1 + margin_px, h), max(x0 - margin_px, 0):min(x1 + margin_px, w)] = True
    m[y0:y1, x0:x1] = False
    return m


def tangent_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane normal to each row of ``n`` (n, 3)."""
    n = np.atleast_2d(np.asarray(n, np.float64))
    a = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    t1 = np.cross(n, a)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return t1, np.cross(n, t1)
