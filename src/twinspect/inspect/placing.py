"""Where a wrong part would stand in another part's place: the readings the swap check tries (internal).

A part of the wrong type put in a place stands there in one of two ways, depending on how the CAD was drawn:

* *mounted*: carried from its own frame into the place's (:attr:`~twinspect.cad.Part.frame`): parts drawn in
  a shared mounting frame, a bolt in another bolt's hole;
* *dropped*: as it lies, slid across the assembly's up so that its footprint is centred on the place's, and
  lowered along up until it rests on what is there (the rest of the assembly, by ray casting) or on the place's
  floor: an object in another object's pocket of a kitting tray, resting on the rim where it does not fit.

The assembly's up is the normal of the face it rests on (:func:`resting_up`: trimesh's stable poses of its
convex hull), a property of the CAD, not of the frame.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from twinspect.cad.model import TwinModel

__all__ = ["resting_up", "mounted", "dropped"]

# vertices cast down per dropped part (evenly chosen), and the clearance it is lifted to before the drop
_MAX_DROP_RAYS = 4000
_CLEARANCE_MM = 1.0


def resting_up(model: TwinModel) -> np.ndarray:
    """(3,) unit vector: the assembly's up in its own frame (its most probable stable pose's; +z when it has none
    or stands as drawn)."""
    import trimesh

    try:
        hull = trimesh.PointCloud(np.asarray(model.vertices_mm, np.float64)).convex_hull
        poses, _ = trimesh.poses.compute_stable_poses(hull)
    except Exception:  # a flat or degenerate hull has no stable pose: keep the drawn z
        return np.array([0.0, 0.0, 1.0])
    for T in poses:
        if float(np.asarray(T)[2, 2]) > 0.999:  # the drawn z stays up
            return np.array([0.0, 0.0, 1.0])
    if len(poses) == 0:
        return np.array([0.0, 0.0, 1.0])
    R = np.asarray(poses[0])[:3, :3]
    return R.T @ np.array([0.0, 0.0, 1.0])


def mounted(model: TwinModel, part: int, other: int) -> np.ndarray | None:
    """4x4 that carries ``other``'s geometry from its frame into ``part``'s (None when either has no frame)."""
    a, b = model.parts[part], model.parts[other]
    if a.frame is None or b.frame is None:
        return None
    return a.frame_matrix @ np.linalg.inv(b.frame_matrix)


def _basis(up: np.ndarray) -> np.ndarray:
    """(3, 3) rows: two unit vectors across ``up`` and ``up``."""
    u = np.asarray(up, np.float64) / np.linalg.norm(up)
    a = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(u, a)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(u, e1), u])


def _part_vertices(model: TwinModel, part: int) -> np.ndarray:
    return np.asarray(model.vertices_mm[np.unique(model.faces[model.face_part == part])], np.float64)


def dropped(model: TwinModel, part: int, other: int, up: np.ndarray, gone: Iterable[int] = ()) -> np.ndarray:
    """4x4 that puts ``other``'s geometry, as it lies, over ``part``'s footprint and lowers it along ``up`` until
    it rests on the assembly without the parts in ``gone`` (and without ``part`` and ``other``), or on
    ``part``'s lowest point when nothing holds it higher."""
    from twinspect.render.raycast import _import_o3d

    o3d = _import_o3d()
    B = _basis(up)
    src, dst = _part_vertices(model, other) @ B.T, _part_vertices(model, part) @ B.T
    centre = lambda p: np.array([(p[:, 0].min() + p[:, 0].max()) / 2, (p[:, 1].min() + p[:, 1].max()) / 2])  # noqa: E731
    skip = {part, other, *gone}
    keep = ~np.isin(model.face_part, list(skip))
    floor = float(dst[:, 2].min())
    lift = floor - float(src[:, 2].min())
    if keep.any():
        rest = np.asarray(model.vertices_mm, np.float64) @ B.T
        top = float(rest[np.unique(model.faces[keep]), 2].max())
        start = top + _CLEARANCE_MM - float(src[:, 2].min())  # the part held clear above everything
        moved = src.copy()
        moved[:, :2] += centre(dst) - centre(src)
        moved[:, 2] += start
        pts = moved[np.linspace(0, len(moved) - 1, min(len(moved), _MAX_DROP_RAYS)).astype(np.intp)] @ B
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(np.asarray(model.vertices_mm, np.float32)),
                            o3d.core.Tensor(np.ascontiguousarray(model.faces[keep], np.uint32)))
        down = np.broadcast_to(-B[2], pts.shape)
        t = scene.cast_rays(o3d.core.Tensor(np.c_[pts, down].astype(np.float32)))["t_hit"].numpy()
        t = t[np.isfinite(t)]
        if t.size:
            lift = max(lift, start - float(t.min()))
    shift = np.zeros(3)
    shift[:2] = centre(dst) - centre(src)
    shift[2] = lift
    T = np.eye(4)
    T[:3, 3] = B.T @ shift
    return T
