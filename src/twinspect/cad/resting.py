"""How an assembly rests on the line: the stable face it lies on (trimesh's stable poses of its convex hull).

One rule for the generator (which lays the assembly down, :func:`twinspect.synth.layout.resting_pose`) and the
inspector (which needs the assembly's up to drop a wrong part into a place, :mod:`twinspect.inspect.placing`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from twinspect.cad.model import TwinModel

__all__ = ["resting_rotation", "resting_up"]


def resting_rotation(points_mm: np.ndarray, center_mass: np.ndarray | None = None) -> tuple[np.ndarray, str]:
    """(3, 3) rotation that lays points (the assembly's vertices) on a stable face of their hull, and how it was
    chosen: as drawn when the drawn z already stands up in one of the stable poses or none exists, else the most
    probable stable pose."""
    import trimesh

    tm: Any = trimesh  # untyped
    hull = tm.PointCloud(np.asarray(points_mm, np.float64)).convex_hull
    try:
        poses, prob = tm.poses.compute_stable_poses(hull, center_mass=center_mass)
    except Exception:  # degenerate hulls (flat parts) have no stable poses; keep the frame
        return np.eye(3), "as drawn (no stable pose found)"
    for T in poses:
        if float(np.asarray(T)[2, 2]) > 0.999:  # the drawn z stays up: stands as drawn
            return np.eye(3), "as drawn (a stable pose)"
    if len(poses) == 0:
        return np.eye(3), "as drawn (no stable pose found)"
    return np.asarray(poses[0])[:3, :3], f"most probable stable pose (p = {float(prob[0]):.2f})"


def resting_up(model: TwinModel) -> np.ndarray:
    """(3,) unit vector: the assembly's up in its own frame, as it rests (:func:`resting_rotation`, with the centre
    of mass of its watertight parts, volume-weighted, as the generator lays it down)."""
    masses, centres = [], []
    for p in range(len(model.parts)):
        mesh = model.to_trimesh(p)
        if len(mesh.faces) and mesh.is_watertight:
            vol = abs(float(mesh.volume))
            if vol > 0:
                masses.append(vol)
                centres.append(mesh.center_mass)
    pts = np.asarray(model.vertices_mm, np.float64)
    com = np.average(np.asarray(centres), axis=0, weights=np.asarray(masses)) if masses else pts.mean(axis=0)
    R, _ = resting_rotation(pts, com)
    up: np.ndarray = R.T @ np.array([0.0, 0.0, 1.0])
    return up
