"""Open3D backend: Embree ray casting (``RaycastingScene``) on the CPU; cost grows with pixels, not triangles.

Rays are built as ``K^-1 [u, v, 1]`` at integer pixel centres (OpenCV convention), so the hit distance
along a ray of unit z is the camera-space Z. Only the model's projected box is cast.
"""

from __future__ import annotations

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.core.camera import CameraIntrinsics
from twinspect.core.errors import BackendUnavailableError
from twinspect.core.pose import Pose
from twinspect.render.base import Render, empty_render, projected_box

__all__ = ["Open3DRenderer"]


def _import_o3d():
    try:
        import open3d as o3d
    except ImportError as exc:
        raise BackendUnavailableError(
            f"the open3d backend needs the 'open3d' package (on Linux also the system library libusb-1.0): {exc}"
        ) from exc
    return o3d


class Open3DRenderer:
    """Ray-casting renderer; the mesh is put into one Embree scene at construction."""

    name = "open3d"

    def __init__(self, model: TwinModel, n_threads: int = 0) -> None:
        o3d = _import_o3d()
        self.model = model
        self._scene = o3d.t.geometry.RaycastingScene(nthreads=n_threads)
        self._scene.add_triangles(
            o3d.core.Tensor(model.vertices_mm.astype(np.float32)), o3d.core.Tensor(model.faces.astype(np.uint32))
        )
        self._colors = model.vertex_colors.astype(np.float32)
        self._o3d = o3d

    @classmethod
    def probe(cls) -> None:
        _import_o3d()

    def render(self, pose: Pose, intrinsics: CameraIntrinsics) -> Render:
        box = projected_box(self.model, pose, intrinsics)
        if box == (0, 0, 0, 0):
            return empty_render(intrinsics)
        w, h = intrinsics.width, intrinsics.height
        x0, y0, x1, y1 = box if box is not None else (0, 0, w, h)
        u = (np.arange(x0, x1, dtype=np.float32) - intrinsics.cx) / intrinsics.fx
        v = (np.arange(y0, y1, dtype=np.float32) - intrinsics.cy) / intrinsics.fy
        bh, bw = len(v), len(u)
        dirs_cam = np.empty((bh, bw, 3), np.float32)
        dirs_cam[..., 0] = u[None, :]
        dirs_cam[..., 1] = v[:, None]
        dirs_cam[..., 2] = 1.0
        R = pose.R.astype(np.float32)
        origin = (-pose.R.T @ pose.t_mm).astype(np.float32)
        rays = np.empty((bh, bw, 6), np.float32)
        rays[..., :3] = origin
        rays[..., 3:] = dirs_cam @ R  # R^T d for row vectors
        ans = self._scene.cast_rays(self._o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy()
        hit = np.isfinite(t)
        prim = ans["primitive_ids"].numpy()
        uvs = ans["primitive_uvs"].numpy()
        rgb = np.zeros((h, w, 3), np.uint8)
        depth = np.zeros((h, w), np.float32)
        part = np.full((h, w), -1, np.int16)
        if np.any(hit):
            ids = prim[hit].astype(np.int64)
            tri = self.model.faces[ids]
            b1, b2 = uvs[hit][:, 0:1], uvs[hit][:, 1:2]
            col = (1 - b1 - b2) * self._colors[tri[:, 0]] + b1 * self._colors[tri[:, 1]] + b2 * self._colors[tri[:, 2]]
            sub_rgb = np.zeros((bh, bw, 3), np.uint8)
            sub_rgb[hit] = np.clip(np.rint(col), 0, 255).astype(np.uint8)
            sub_part = np.full((bh, bw), -1, np.int16)
            sub_part[hit] = self.model.face_part[ids]
            rgb[y0:y1, x0:x1] = sub_rgb
            depth[y0:y1, x0:x1] = np.where(hit, t, 0)
            part[y0:y1, x0:x1] = sub_part
        return Render(rgb, depth, part)

    def close(self) -> None:
        self._scene = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
