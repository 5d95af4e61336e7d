"""Placing a model on a support plane: the plane around a detection, turning an axis onto a normal, and sliding a
pose along a plane until what the twin shows is centred on what the camera sees.

Shared by the zero-shot initial pose (:mod:`twinspect.pose.initial`) and the ICP rescue
(:mod:`twinspect.pose.refine`).
"""

from __future__ import annotations

import numpy as np

from twinspect.core.camera import CameraIntrinsics
from twinspect.core.errors import RenderError
from twinspect.core.frame import RGBDFrame
from twinspect.core.geometry import Plane, backproject_pixels, fit_plane, ring_mask
from twinspect.core.pose import Pose
from twinspect.render.base import Renderer, render_depth

__all__ = ["rotation_between", "align_z", "fit_support_plane", "slide_to_observation"]


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) smallest rotation that maps unit vector ``a`` onto unit vector ``b`` (half a turn about an axis
    normal to ``a`` when they are opposite)."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    v = np.cross(a, b)
    s, c = float(np.linalg.norm(v)), float(a @ b)
    if s < 1e-9:
        if c > 0:
            return np.eye(3)
        k = np.cross(a, [0.0, 1.0, 0.0] if abs(a[1]) < 0.9 else [1.0, 0.0, 0.0])
        k /= np.linalg.norm(k)
        return 2.0 * np.outer(k, k) - np.eye(3)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]]) / s
    ang = np.arctan2(s, c)
    return np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * (K @ K)


def align_z(n: np.ndarray) -> np.ndarray:
    """(3, 3) smallest rotation that maps the z axis onto unit vector ``n``."""
    return rotation_between(np.array([0.0, 0.0, 1.0]), n)


def fit_support_plane(frame: RGBDFrame, box: tuple[int, int, int, int], ring_px: int = 20,
                      distance_mm: float = 4.0, seed: int = 0) -> Plane | None:
    """The plane the object in ``box`` stands on: RANSAC on a ring of valid pixels outside the box, at least
    ``ring_px`` wide and grown to 30 % of the box size (inside the box RANSAC would find the object's top).

    None when the ring holds fewer than 50 valid pixels or no plane holds 30 % of them.
    """
    x0, y0, x1, y1 = box
    margin = max(ring_px, int(0.3 * max(x1 - x0, y1 - y0)))
    ring = ring_mask(box, frame.intrinsics.shape, margin) & (frame.depth_mm > 0)
    if np.count_nonzero(ring) < 50:
        return None
    vs, us = np.nonzero(ring)
    return fit_plane(backproject_pixels(frame.depth_mm, frame.intrinsics, vs, us), distance_mm, seed=seed,
                     min_inlier_fraction=0.3)


def slide_to_observation(renderer: Renderer, pose: Pose, intrinsics: CameraIntrinsics, plane: Plane,
                         observed_centroid: np.ndarray, above_mm: float, max_height_mm: float = np.inf,
                         valid: np.ndarray | None = None, iterations: int = 2) -> Pose:
    """Slide ``pose`` along ``plane`` until the centroid of the model surface the camera would see (rendered,
    between ``above_mm`` and ``max_height_mm`` above the plane, projected onto it) matches ``observed_centroid``
    (the observed points' centroid projected onto the plane).

    The observed points lie on the camera-facing side, so their centroid is not the object's centre; comparing
    two camera-visible sets is unbiased. ``valid`` (H, W) restricts the rendered pixels (e.g. to those where the
    frame has depth). Stops once a shift is below 0.2 mm, or when fewer than 50 rendered points qualify.
    """
    for _ in range(iterations):
        try:
            depth = render_depth(renderer, pose, intrinsics)
        except RenderError:
            break
        pts = intrinsics.backproject(depth, valid).astype(np.float64)
        h = plane.signed_distance(pts)
        pts = pts[(h > above_mm) & (h < max_height_mm)]
        if len(pts) < 50:
            break
        shift = observed_centroid - plane.project(pts).mean(0)
        if np.linalg.norm(shift) < 0.2:
            break
        pose = Pose(pose.R, pose.t_mm + shift)
    return pose
