"""A lighter copy of a twin model for the pose search: the same parts and colours in fewer triangles.

Industrial CAD and scanned objects come with 10^5-10^6 triangles; a software rasteriser pays for every one of
them in each of the few hundred renders of a from-scratch pose search, where a few millimetres of tessellation
change no hypothesis' score. The pose search therefore runs on a copy decimated per part (Open3D's quadric error
decimation, which keeps the vertex colours), and the final refinement and the inspection on the model itself.
"""

from __future__ import annotations

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.core.errors import ModelError

__all__ = ["simplified", "simplification_error_mm"]


def _part_mesh(model: TwinModel, part: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices, faces (re-indexed) and colours of one part's triangles."""
    faces = model.faces[model.face_part == part]
    used, inverse = np.unique(faces, return_inverse=True)
    return model.vertices_mm[used], inverse.reshape(-1, 3).astype(np.int32), model.vertex_colors[used]


def _decimate(v: np.ndarray, f: np.ndarray, c: np.ndarray, target: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v.astype(np.float64)),
                                     o3d.utility.Vector3iVector(f))
    mesh.vertex_colors = o3d.utility.Vector3dVector(c.astype(np.float64) / 255.0)
    out = mesh.simplify_quadric_decimation(int(target))
    out.remove_unreferenced_vertices()
    out.remove_degenerate_triangles()
    vv, ff = np.asarray(out.vertices), np.asarray(out.triangles)
    if len(ff) == 0:  # decimation collapsed the part: keep it as it was
        return v, f, c
    cc = np.clip(np.rint(np.asarray(out.vertex_colors) * 255.0), 0, 255).astype(np.uint8)
    return vv.astype(np.float32), ff.astype(np.int32), cc


def simplified(model: TwinModel, max_faces: int, min_part_faces: int = 200) -> TwinModel:
    """``model`` with at most about ``max_faces`` triangles: each part decimated in proportion to its share of the
    triangles (never below ``min_part_faces``, nor above what it has). ``model`` itself when it is small enough.

    Parameters
    ----------
    model : TwinModel
        The twin.
    max_faces : int
        Triangle budget of the copy (> 0).
    min_part_faces : int
        No part is decimated below this many triangles (small parts stay as they are).

    Returns
    -------
    TwinModel
        Same parts (names, types, colours, tolerances, frames), symmetry order and don't-care regions.
    """
    if max_faces <= 0:
        raise ModelError(f"max_faces must be > 0, got {max_faces}")
    if model.n_faces <= max_faces:
        return model
    counts = np.bincount(model.face_part, minlength=len(model.parts))
    meshes = []
    for part in model.parts:
        n = int(counts[part.index])
        v, f, c = _part_mesh(model, part.index)
        target = max(min_part_faces, int(max_faces * n / model.n_faces))
        if n > target:
            v, f, c = _decimate(v, f, c, target)
        meshes.append((part, v, f, c))
    return TwinModel.merge(meshes, model.name, model.symmetry_order, model.ignore_regions)


def simplification_error_mm(model: TwinModel, light: TwinModel, n: int = 4000, seed: int = 0) -> float:
    """95th percentile distance (mm) from points sampled on ``model`` to the surface of ``light``."""
    import open3d as o3d

    pts = model.sample_points(n, seed=seed).astype(np.float32)
    scene = o3d.t.geometry.RaycastingScene()
    # open3d's stub makes Tensor's dtype and device required; at runtime they default to the array's / CPU
    tensor = o3d.core.Tensor
    scene.add_triangles(tensor(np.asarray(light.vertices_mm, np.float32)),  # type: ignore[call-overload]
                        tensor(light.faces.astype(np.uint32)))  # type: ignore[call-overload]
    d = scene.compute_distance(tensor(pts)).numpy()  # type: ignore[call-overload]
    return float(np.percentile(d, 95))
