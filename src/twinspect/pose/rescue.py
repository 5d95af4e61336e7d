"""The ICP rescue: when a symmetric part's fit is poor, level it on its support plane, re-centre it on what the
camera sees, scan its yaw over one symmetry period, and check its neighbouring symmetric twins by colour.

Used by :func:`~twinspect.pose.refine.refine_pose`; every function renders and compares, none runs ICP itself.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.core.errors import RenderError
from twinspect.core.frame import RGBDFrame
from twinspect.core.geometry import Plane
from twinspect.core.pose import Pose
from twinspect.core.typed import Box
from twinspect.pose.placement import fit_support_plane, rotation_between, slide_to_observation
from twinspect.pose.scores import colour_distance, render_check, rot_z
from twinspect.render.base import Renderer, render_depth

if TYPE_CHECKING:
    from twinspect.pose.settings import ICPConfig

__all__ = ["on_support_plane", "recentre", "yaw_rescue", "yaw_moved_deg", "better_coloured_twin"]


def on_support_plane(frame: RGBDFrame, model: TwinModel, pose: Pose, box: Box, max_tilt_deg: float = 25.0
                      ) -> Pose | None:
    """``pose`` turned so the model's z axis is the normal of the support plane around ``box``
    (:func:`~twinspect.pose.placement.fit_support_plane`) and moved along it until the model's base
    (``bounds_mm[0, 2]``) lies on the plane.

    None when no plane is found or its normal is more than ``max_tilt_deg`` from the model's z axis (the object
    does not stand on it).
    """
    plane = fit_support_plane(frame, box)
    if plane is None:
        return None
    up, n = pose.R[:, 2], plane.normal
    if float(up @ n) < np.cos(np.deg2rad(max_tilt_deg)):
        return None
    out = Pose(rotation_between(up, n) @ pose.R, pose.t_mm)
    base = out.apply(np.array([[0.0, 0.0, float(model.bounds_mm[0, 2])]]))[0]
    return Pose(out.R, out.t_mm - float(plane.signed_distance(base[None])[0]) * n)


def recentre(frame: RGBDFrame, renderer: Renderer, model: TwinModel, pose: Pose, box: Box, above_mm: float = 3.0
              ) -> Pose | None:
    """Slide ``pose`` in the plane of the model's base (normal = model z axis) until the model surface the camera
    would see above that plane is centred on the frame's points above it in ``box``
    (:func:`~twinspect.pose.placement.slide_to_observation`, rendered pixels only where the frame has depth).

    ICP of a ring of identical coils can stall a slot pitch off in translation (the plate's top holds only the
    tilt, the coils repeat); the centroids of what is seen do not repeat. None when fewer than 50 frame points
    stand above the base.
    """
    up = pose.R[:, 2]
    base = pose.apply(np.array([[0.0, 0.0, float(model.bounds_mm[0, 2])]]))[0]
    plane = Plane(up, -float(up @ base), 0, 0.0)
    intr = frame.intrinsics
    x0, y0, x1, y1 = box
    inside = np.zeros(intr.shape, bool)
    inside[y0:y1, x0:x1] = True
    valid = frame.depth_mm > 0
    pts = intr.backproject(frame.depth_mm, inside & valid).astype(np.float64)
    h = plane.signed_distance(pts)
    pts = pts[(h > above_mm) & (h < float(model.diameter_mm))]
    if len(pts) < 50:
        return None
    return slide_to_observation(renderer, pose, intr, plane, plane.project(pts).mean(0), above_mm,
                                float(model.diameter_mm), valid)


def yaw_rescue(frame: RGBDFrame, renderer: Renderer, starts: list[tuple[Pose, float]], order: int, config: ICPConfig
                ) -> Pose | None:
    """Scan the yaw about the model z axis over one symmetry period around each start by render-and-compare
    (depth support); the best pose when it beats every start's own support by 0.02, else None.

    A nearly symmetric part (a ring of coils) has ICP minima half a period off, where the robust kernel ignores
    the repeated features; the scan finds the yaw where they line up again. ``starts`` holds (pose, support).
    """
    period = 360.0 / order
    best = max(sup for _, sup in starts)
    best_pose = None
    for start, _ in starts:
        for d in np.arange(-period / 2, period / 2 + 1e-9, config.yaw_rescue_step_deg):
            pose = Pose(start.R @ rot_z(float(d)), start.t_mm)
            try:
                depth = render_depth(renderer, pose, frame.intrinsics)
            except RenderError:
                continue
            sup, _, n = render_check(frame, depth, config.check_tolerance_mm, config.check_erode_px)
            if n > 0 and sup > best + 0.02:
                best, best_pose = sup, pose
    return best_pose


def yaw_moved_deg(a: Pose, b: Pose) -> float:
    """Rotation about the model z axis between two poses, degrees in [0, 180]."""
    d = a.R.T @ b.R
    return float(abs(np.degrees(np.arctan2(d[1, 0] - d[0, 1], d[0, 0] + d[1, 1]))))


def better_coloured_twin(frame: RGBDFrame, renderer: Renderer, estimate: Pose, n: int, config: ICPConfig
                         ) -> Pose | None:
    """The neighbouring symmetric twin of ``estimate`` when its colours match the frame clearly better, else None."""
    try:
        render = renderer.render(estimate, frame.intrinsics)
    except RenderError:
        return None
    d0 = colour_distance(frame, render.rgb, render.depth_mm, config.check_tolerance_mm, stride=2)
    best, best_d = None, config.symmetry_colour_ratio * d0
    for k in (1, -1):
        twin = Pose(estimate.R @ rot_z(k * 360.0 / n), estimate.t_mm)
        try:
            r = renderer.render(twin, frame.intrinsics)
        except RenderError:
            continue
        d = colour_distance(frame, r.rgb, r.depth_mm, config.check_tolerance_mm, stride=2)
        if d < best_d:
            best, best_d = twin, d
    return best
