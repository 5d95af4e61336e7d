"""Where a wrong part would stand in another part's place: the readings the swap check tries (internal).

A part of the wrong type put in a place stands there in one of two ways, depending on how the CAD was drawn:

* *mounted*: carried from its own frame into the place's (:attr:`~twinspect.cad.Part.frame`): parts drawn in
  a shared mounting frame, a bolt in another bolt's hole;
* *dropped*: as it lies, slid across the assembly's up so that its footprint is centred on the place's, and
  lowered along up until it rests on what is there (the rest of the assembly: vertical rays from its vertices)
  or on the place's floor: an object in another object's pocket of a kitting tray, on the rim where it does not
  fit.

The assembly's up is the normal of the face it rests on (:func:`~twinspect.cad.resting.resting_up`, the rule the
generator lays it down by), a property of the CAD, not of the frame.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.cad.resting import resting_up
from twinspect.core.geometry import tangent_basis

__all__ = ["resting_up", "mounted", "dropped"]

# vertices cast down per dropped part (evenly chosen)
_MAX_DROP_RAYS = 1500


def mounted(model: TwinModel, part: int, other: int) -> np.ndarray | None:
    """4x4 that carries ``other``'s geometry from its frame into ``part``'s (None when either has no frame)."""
    a, b = model.parts[part], model.parts[other]
    if a.frame is None or b.frame is None:
        return None
    return a.frame_matrix @ np.linalg.inv(b.frame_matrix)


def _basis(up: np.ndarray) -> np.ndarray:
    """(3, 3) rows: two unit vectors across ``up`` (:func:`~twinspect.core.geometry.tangent_basis`) and ``up``."""
    u = np.asarray(up, np.float64) / np.linalg.norm(up)
    e1, e2 = tangent_basis(u)
    return np.stack([e1[0], e2[0], u])


def _part_vertices(model: TwinModel, part: int) -> np.ndarray:
    return np.asarray(model.vertices_mm[np.unique(model.faces[model.face_part == part])], np.float64)


def _heights_below(pts: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(m,) the highest surface of triangles ``tri`` (k, 3, 3: across, across, up) straight below each point of
    ``pts`` (m, 2: across, across); -inf where none is. Vertical rays against triangles, in numpy: no ray-casting
    library for one drop."""
    out = np.full(len(pts), -np.inf)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    e1, e2 = b[:, :2] - a[:, :2], c[:, :2] - a[:, :2]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    keep = np.abs(det) > 1e-12  # triangles seen edge-on from above hold nothing
    a, b, c, e1, e2, det = a[keep], b[keep], c[keep], e1[keep], e2[keep], det[keep]
    step = max(1, 2_000_000 // max(len(pts), 1))
    for i in range(0, len(a), step):
        d = pts[:, None, :] - a[None, i:i + step, :2]
        u = (d[..., 0] * e2[None, i:i + step, 1] - d[..., 1] * e2[None, i:i + step, 0]) / det[None, i:i + step]
        v = (e1[None, i:i + step, 0] * d[..., 1] - e1[None, i:i + step, 1] * d[..., 0]) / det[None, i:i + step]
        inside = (u >= 0) & (v >= 0) & (u + v <= 1)
        h = (1 - u - v) * a[None, i:i + step, 2] + u * b[None, i:i + step, 2] + v * c[None, i:i + step, 2]
        out = np.maximum(out, np.where(inside, h, -np.inf).max(axis=1))
    return out


def dropped(model: TwinModel, part: int, other: int, up: np.ndarray, gone: Iterable[int] = ()) -> np.ndarray:
    """4x4 that puts ``other``'s geometry, as it lies, over ``part``'s footprint and lowers it along ``up`` until
    it rests on the assembly without the parts in ``gone`` (and without ``part`` and ``other``), or on
    ``part``'s lowest point when nothing is below it."""
    B = _basis(up)
    src, dst = _part_vertices(model, other) @ B.T, _part_vertices(model, part) @ B.T

    def centre(p: np.ndarray) -> np.ndarray:
        return np.array([(p[:, 0].min() + p[:, 0].max()) / 2, (p[:, 1].min() + p[:, 1].max()) / 2])

    slide = centre(dst) - centre(src)
    lift = float(dst[:, 2].min() - src[:, 2].min())  # on the place's floor
    keep = ~np.isin(model.face_part, [part, other, *gone])
    if keep.any():
        moved = src[np.linspace(0, len(src) - 1, min(len(src), _MAX_DROP_RAYS)).astype(np.intp)]
        moved = moved + np.array([slide[0], slide[1], 0.0])
        tri = (np.asarray(model.vertices_mm, np.float64) @ B.T)[model.faces[keep]]
        lo, hi = moved[:, :2].min(0), moved[:, :2].max(0)
        near = np.all((tri[:, :, :2].max(1) >= lo) & (tri[:, :, :2].min(1) <= hi), axis=1)
        below = _heights_below(moved[:, :2], tri[near]) if near.any() else np.full(len(moved), -np.inf)
        held = np.isfinite(below)
        if held.any():  # lowered until the first vertex touches what is below it
            lift = float(np.max(below[held] - moved[held, 2]))
    T = np.eye(4)
    T[:3, 3] = B.T @ np.array([slide[0], slide[1], lift])
    return T
