"""The two point sets of ICP: the frame's depth in the box (target) and the model's rendered visible surface
(source), with normals from image-space differences (OpenCV pixel centres, as the renderers)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from twinspect.core.camera import CameraIntrinsics
from twinspect.core.errors import RegistrationError
from twinspect.core.frame import RGBDFrame, check_frame
from twinspect.core.geometry import check_box, depth_normals
from twinspect.core.pose import Pose
from twinspect.core.stats import median

__all__ = ["ICPTarget", "prepare_target", "visible_source", "stride_for"]


@dataclass(eq=False)
class ICPTarget:
    """Frame points with normals (camera frame, mm), reusable for many refinements against one frame.

    Attributes
    ----------
    box : (x0, y0, x1, y1)
        The crop; ``point_map``/``normal_map``/``ok`` are its full-resolution maps (for projective association).
    subpixel : bool
        Projective association interpolates ``point_map`` at the exact projection (see :meth:`associate`).
    points, normals : (n, 3) float64
        Every ``kd_stride``-th valid pixel of the crop, for nearest-neighbour association (KD-tree built lazily,
        once, and shared by all scales and iterations).
    """

    box: tuple[int, int, int, int]
    intrinsics: CameraIntrinsics
    point_map: np.ndarray
    normal_map: np.ndarray
    ok: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    kd_stride: int
    subpixel: bool = False
    _tree: object = field(default=None, repr=False)
    _o3d: object = field(default=None, repr=False)

    @property
    def tree(self):
        if self._tree is None:
            from scipy.spatial import cKDTree

            # built once per frame and queried a few dozen times: the unbalanced, uncompacted tree builds in
            # half the time and answers the same nearest neighbours as fast
            self._tree = cKDTree(self.points, balanced_tree=False, compact_nodes=False)
        return self._tree

    def open3d_cloud(self):
        if self._o3d is None:
            import open3d as o3d

            pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.points))
            pc.normals = o3d.utility.Vector3dVector(self.normals)
            self._o3d = pc
        return self._o3d

    def __len__(self) -> int:
        return int(np.count_nonzero(self.ok))

    def associate(self, p: np.ndarray, max_corr_mm: float, projective: bool):
        """Correspondences of camera-space points ``p`` (n, 3): (index into p, target points, target normals).

        ``projective``: the pixel each point projects to (the nearest; with ``subpixel``, its target point
        interpolated bilinearly at the exact projection where the four pixels around it are valid), within
        ``max_corr_mm``; else the nearest target point."""
        if projective:
            i = self.intrinsics
            x0, y0, x1, y1 = self.box
            with np.errstate(divide="ignore", invalid="ignore"):
                uf = i.fx * p[:, 0] / p[:, 2] + i.cx - x0
                vf = i.fy * p[:, 1] / p[:, 2] + i.cy - y0
            u, v = np.rint(uf), np.rint(vf)
            inside = (p[:, 2] > 0) & (u >= 0) & (v >= 0) & (u < x1 - x0) & (v < y1 - y0)
            sel = np.nonzero(inside)[0]
            uu, vv = u[sel].astype(np.int64), v[sel].astype(np.int64)
            good = self.ok[vv, uu]
            sel, uu, vv = sel[good], uu[good], vv[good]
            q = self.point_map[vv, uu].astype(np.float64)
            if self.subpixel:
                _interpolate_points(self.point_map, self.ok, uf[sel], vf[sel], q)
            near = np.einsum("ij,ij->i", p[sel] - q, p[sel] - q) < max_corr_mm**2
            return sel[near], q[near], self.normal_map[vv[near], uu[near]].astype(np.float64)
        d, idx = self.tree.query(p, distance_upper_bound=max_corr_mm)
        sel = np.nonzero(np.isfinite(d))[0]
        return sel, self.points[idx[sel]], self.normals[idx[sel]]


def _interpolate_points(point_map: np.ndarray, ok: np.ndarray, u: np.ndarray, v: np.ndarray, q: np.ndarray) -> None:
    """``q`` (n, 3) replaced by ``point_map`` interpolated bilinearly at pixel coordinates ``(u, v)`` (n,) where the
    four pixels around them are ``ok`` (the others keep their value)."""
    h, w = ok.shape
    a, b = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    idx = np.nonzero((a >= 0) & (b >= 0) & (a + 1 < w) & (b + 1 < h))[0]
    a, b = a[idx], b[idx]
    four = ok[b, a] & ok[b, a + 1] & ok[b + 1, a] & ok[b + 1, a + 1]
    idx, a, b = idx[four], a[four], b[four]
    fu, fv = (u[idx] - a)[:, None], (v[idx] - b)[:, None]
    q[idx] = ((1 - fv) * ((1 - fu) * point_map[b, a] + fu * point_map[b, a + 1])
              + fv * ((1 - fu) * point_map[b + 1, a] + fu * point_map[b + 1, a + 1]))


def prepare_target(
    frame: RGBDFrame,
    box: tuple[int, int, int, int],
    depth_range_mm: tuple[float, float] | None = None,
    keep: np.ndarray | None = None,
    max_target_points: int = 12000,
    smooth_px: int = 1,
    max_bend_deg: float | None = None,
    subpixel: bool = False,
) -> ICPTarget:
    """Back-project the frame's depth inside ``box`` into an ICP target with image-space normals.

    Parameters
    ----------
    frame : RGBDFrame
        The observation.
    box : (x0, y0, x1, y1)
        Crop (end exclusive), already grown as wanted.
    depth_range_mm : (float, float), optional
        Keep only points with camera z in this range.
    keep : (H, W) bool, optional
        Keep only these pixels (e.g. those off the support plane).
    max_target_points : int
        Budget of the nearest-neighbour set (the full-resolution maps are kept for projective association).
    smooth_px, max_bend_deg
        Box filter before the normals; drop crease pixels (see :func:`depth_normals`).
    subpixel : bool
        Projective association at the exact projection (:attr:`ICPTarget.subpixel`).

    Raises
    ------
    FrameError
        Bad depth (see :func:`check_frame`).
    RegistrationError
        When no valid point is left after cropping.
    """
    depth = check_frame(frame, "prepare_target")
    intr = frame.intrinsics
    box = check_box(box, intr.shape, "target box", RegistrationError)
    x0, y0, x1, y1 = box
    crop = depth[y0:y1, x0:x1]
    z_med = float(median(crop[crop > 0])) if np.any(crop > 0) else 0.0
    # a step between adjacent pixels larger than a surface at 80 deg incidence would make is a discontinuity
    jump_mm = max(3.0, z_med / intr.fx * np.tan(np.deg2rad(80.0)))
    pts, nrm, ok = depth_normals(depth, intr, box, stride=1, step=2, smooth=smooth_px,
                                 max_jump_mm=jump_mm, max_bend_deg=max_bend_deg, fill_px=1)
    if depth_range_mm is not None:
        ok &= (pts[..., 2] >= depth_range_mm[0]) & (pts[..., 2] <= depth_range_mm[1])
    if keep is not None:
        ok &= keep[y0:y1, x0:x1]
    n_ok = int(np.count_nonzero(ok))
    if n_ok == 0:
        raise RegistrationError(
            f"the target point cloud is empty after cropping to the box {box}"
            + (f" and depth {depth_range_mm[0]:.0f}-{depth_range_mm[1]:.0f} mm" if depth_range_mm else "")
        )
    st = max(1, int(np.ceil(np.sqrt(n_ok / max_target_points))))
    sub = ok[::st, ::st]
    return ICPTarget(box, intr, pts, nrm, ok, pts[::st, ::st][sub].astype(np.float64),
                     nrm[::st, ::st][sub].astype(np.float64), st, subpixel)


def stride_for(voxel_mm: float, intr: CameraIntrinsics, z_mm: float) -> int:
    return max(1, int(round(voxel_mm * intr.fx / max(z_mm, 1.0))))


def visible_source(
    render_depth: np.ndarray, intr: CameraIntrinsics, pose: Pose, box: tuple[int, int, int, int], stride: int,
    max_incidence_deg: float, max_points: int, balanced: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) model-frame points and unit normals of the rendered visible surface, every ``stride`` px, grazing
    points dropped.

    The stride grows when the rendered area holds more than ``max_points`` samples (no normals wasted on points
    that the budget would drop). ``balanced``: from :data:`_POOL` times as many candidates, the points are drawn
    evenly over the directions of their normals (:func:`_normal_space_sample`).
    """
    x0, y0, x1, y1 = box
    n_px = int(np.count_nonzero(render_depth[y0:y1, x0:x1]))
    stride = max(int(stride), int(np.sqrt(n_px / max(max_points * (_POOL if balanced else 1), 1))))
    pts, nrm, ok = depth_normals(render_depth, intr, box, stride=stride, step=1, smooth=1, max_jump_mm=6.0,
                                 max_bend_deg=10.0)
    p = pts[ok].astype(np.float64)
    n = nrm[ok].astype(np.float64)
    if len(p):
        keep = -np.einsum("ij,ij->i", n, p) / np.linalg.norm(p, axis=1) > np.cos(np.deg2rad(max_incidence_deg))
        p, n = p[keep], n[keep]
    if len(p) > max_points:
        idx = (_normal_space_sample(n @ pose.R, max_points) if balanced
               else np.linspace(0, len(p) - 1, max_points).astype(np.int64))
        p, n = p[idx], n[idx]
    return (p - pose.t_mm) @ pose.R, n @ pose.R  # R^T (p - t), R^T n


_POOL = 4  # candidates per kept source point, for the normal-space draw


def _normal_space_sample(normals: np.ndarray, k: int) -> np.ndarray:
    """Indices of ``k`` of the points, drawn evenly over the six directions of their normals (the model's axes,
    both ways), every direction as much as it has up to an equal share (normal-space sampling, Rusinkiewicz and
    Levoy 2001).

    A plate and a housing's tops hold most of an assembly's visible surface, and a point-to-plane fit of their
    normals hardly holds the assembly along them: a carried pose 1.3 mm off along a shaft line's length stayed
    there (the walls and end faces, drawn as often as the tops, took it to 0.2 mm).
    """
    n = np.asarray(normals)
    axis = np.argmax(np.abs(n), axis=1)
    sign = np.take_along_axis(n, axis[:, None], axis=1)[:, 0] > 0
    bins = [b for b in (np.flatnonzero(2 * axis + sign == d) for d in range(6)) if len(b)]
    quota = [0] * len(bins)
    left = k
    for j, i in enumerate(np.argsort([len(b) for b in bins], kind="stable")):
        quota[i] = min(len(bins[i]), left // (len(bins) - j))
        left -= quota[i]
    picks = [b[np.linspace(0, len(b) - 1, q).astype(np.int64)] for b, q in zip(bins, quota, strict=True) if q > 0]
    return np.sort(np.concatenate(picks))
