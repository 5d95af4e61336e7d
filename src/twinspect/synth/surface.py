"""Where on an assembly a defect can go: visible faces, flat enough for a blob, thick enough for a crack.

Ray casting (Open3D) over the nominal assembly in its own frame. ``up`` is the table normal in the assembly
frame: the camera looks from the hemisphere above, so a face is *visible* when its normal leans up (within 60
degrees) and nothing lies above it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from twinspect.core.geometry import tangent_basis

if TYPE_CHECKING:
    from twinspect.synth.parts import SynthPart

__all__ = ["PartRays", "tangent_basis", "visible_samples", "fits", "symmetry_error_mm", "ring"]

VISIBLE_COS = 0.5


class PartRays:
    """Ray casts and distances against the present parts; hits report the part index (-1: nothing)."""

    def __init__(self, parts: list[SynthPart]) -> None:
        import open3d as o3d

        self._o3d = o3d
        self._scene = o3d.t.geometry.RaycastingScene(nthreads=1)
        ids = []
        for i, p in enumerate(parts):
            if p.present:
                self._scene.add_triangles(o3d.core.Tensor(np.asarray(p.vertices, np.float32)),  # type: ignore[call-overload]
                                          o3d.core.Tensor(np.asarray(p.faces, np.uint32)))  # type: ignore[call-overload]
                ids.append(i)
        self._part_of = np.array([*ids, -1], np.int64)

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(distance to the first hit (inf: none), part index of the hit (-1: none)) per ray."""
        rays = np.concatenate([origins, dirs], axis=1).astype(np.float32)
        ans = self._scene.cast_rays(self._o3d.core.Tensor(rays))  # type: ignore[call-overload]
        t = ans["t_hit"].numpy().astype(np.float64)
        gid = ans["geometry_ids"].numpy().astype(np.int64)
        gid = np.where(np.isfinite(t), np.minimum(gid, len(self._part_of) - 1), len(self._part_of) - 1)
        return t, self._part_of[gid]


def visible_samples(part: SynthPart, index: int, up: np.ndarray, rays: PartRays, n: int = 1500
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Surface points and outward normals of ``part`` that the camera can see from above (seeded per part)."""
    import trimesh

    from twinspect.synth.parts import manifold_arrays

    v, f = manifold_arrays(part.solid) if part.solid is not None else (part.vertices, part.faces)
    mesh = trimesh.Trimesh(v, f, process=False)
    pts, face = trimesh.sample.sample_surface(mesh, n, seed=int(index) + 1)
    normals = np.asarray(mesh.face_normals)[face]
    keep = normals @ up >= VISIBLE_COS
    pts, normals = np.asarray(pts)[keep], normals[keep]
    t, _ = rays.cast(pts + normals * 0.05, np.broadcast_to(up, pts.shape))
    free = ~np.isfinite(t)
    return pts[free], normals[free]


def ring(pts: np.ndarray, normals: np.ndarray, radius: float, k: int = 8) -> np.ndarray:
    """(n, k + 1, 3): each point and ``k`` points at ``radius`` around it in its tangent plane."""
    t1, t2 = tangent_basis(normals)
    ang = np.linspace(0, 2 * np.pi, k, endpoint=False)
    off = radius * (np.cos(ang)[None, :, None] * t1[:, None] + np.sin(ang)[None, :, None] * t2[:, None])
    return np.concatenate([pts[:, None], pts[:, None] + off], axis=1)


def fits(rays: PartRays, index: int, pts: np.ndarray, normals: np.ndarray, radius: float, tol_mm: float,
         thickness_mm: float = 0.0) -> np.ndarray:
    """(n,) bool: the disc of ``radius`` around each point lies on part ``index`` within ``tol_mm`` of its
    tangent plane, and (``thickness_mm`` > 0) the part is at least that thick under every point of it."""
    if not len(pts):
        return np.zeros(0, bool)
    q = ring(pts, normals, radius)
    m = q.shape[1]
    nn = np.repeat(normals, m, axis=0)
    start = q.reshape(-1, 3) + nn * (tol_mm + 1.0)
    t, who = rays.cast(start, -nn)
    ok = (who == index) & (np.abs(t - (tol_mm + 1.0)) <= tol_mm)
    if thickness_mm > 0:
        hit = start - nn * np.where(np.isfinite(t), t, 0)[:, None]
        t2, _ = rays.cast(hit - nn * 0.02, -nn)
        ok &= np.isfinite(t2) & (t2 >= thickness_mm)
    result: np.ndarray = ok.reshape(-1, m).all(axis=1)
    return result


def symmetry_error_mm(vertices: np.ndarray, faces: np.ndarray, centre: np.ndarray, axis: np.ndarray,
                      angle_deg: float, n: int = 2000) -> float:
    """95th percentile distance (mm) from the surface turned by ``angle_deg`` about ``axis`` through ``centre``
    to the surface itself: about 0 when the geometry has that rotational symmetry."""
    import cv2
    import open3d as o3d
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=5)
    R, _ = cv2.Rodrigues(np.asarray(axis, np.float64).reshape(3, 1) / np.linalg.norm(axis) * np.deg2rad(angle_deg))
    turned = (np.asarray(pts) - centre) @ R.T + centre
    scene = o3d.t.geometry.RaycastingScene(nthreads=1)
    scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, np.float32)),  # type: ignore[call-overload]
                        o3d.core.Tensor(np.asarray(faces, np.uint32)))  # type: ignore[call-overload]
    d = scene.compute_distance(o3d.core.Tensor(turned.astype(np.float32))).numpy()  # type: ignore[call-overload]
    return float(np.percentile(d, 95))
