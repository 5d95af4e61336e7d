"""pyrender backend (the paper's engine), headless through OSMesa, flat-shaded albedo, MSAA off.

Install with ``pip install twinspect[pyrender]`` and then ``PyOpenGL==3.1.10`` (pyrender pins 3.1.0, which
breaks OSMesa). ``PYOPENGL_PLATFORM`` is set to ``osmesa`` when unset, at construction, before the first
import of PyOpenGL; EGL would force 4x MSAA and off-centre depth samples.

All of pyrender's GL work runs on one private thread: GL contexts are current per thread, and Mesa's OSMesa
and EGL share one dispatch table, so sharing a thread with the moderngl backend corrupts both.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.core.camera import CameraIntrinsics
from twinspect.core.errors import BackendUnavailableError, RenderError
from twinspect.core.pose import Pose
from twinspect.render.base import Render, clip_range

__all__ = ["PyrenderRenderer"]

_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def _import_pyrender():
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    if not hasattr(np, "infty"):  # pyrender still uses the alias numpy 2 removed
        setattr(np, "infty", np.inf)  # noqa: B010 - a literal ``np.infty`` would be rewritten by ruff's NPY201
    try:
        import pyrender
    except Exception as exc:
        raise BackendUnavailableError(
            "the pyrender backend needs 'pip install twinspect[pyrender]' plus PyOpenGL==3.1.10 and the "
            f"system OSMesa library (Debian: libosmesa6): {type(exc).__name__}: {exc}"
        ) from exc
    return pyrender


class PyrenderRenderer:
    """pyrender with one mesh node per part; part ids from a segmentation pass (skipped for one part)."""

    name = "pyrender"

    def __init__(self, model: TwinModel) -> None:
        pyrender = _import_pyrender()
        self._pr = pyrender
        self.model = model
        self._scene = pyrender.Scene(bg_color=[0, 0, 0, 0], ambient_light=[1.0, 1.0, 1.0])
        self._seg_map = {}
        mat = pyrender.MetallicRoughnessMaterial(doubleSided=model.orientation <= 0)
        for part in model.parts:
            faces = model.faces[model.face_part == part.index]
            if len(faces) == 0:
                continue
            tri = faces.reshape(-1)
            prim = pyrender.Primitive(
                positions=model.vertices_mm[tri].astype(np.float32),
                color_0=(model.vertex_colors[tri].astype(np.float32) / 255.0),
                mode=pyrender.constants.GLTF.TRIANGLES,
                material=mat,
            )
            node = self._scene.add(pyrender.Mesh([prim]))
            self._seg_map[node] = self._encode(part.index)
        self._cam_node = None
        self._renderer = None
        self._size: tuple[int, int] | None = None
        self._thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="twinspect-pyrender")

    @staticmethod
    def _encode(index: int) -> np.ndarray:
        k = index + 1
        return np.array([k & 255, (k >> 8) & 255, 0], np.uint8)

    @classmethod
    def probe(cls) -> None:
        _import_pyrender()

    def _offscreen(self, w: int, h: int):
        if self._size != (w, h):
            if self._renderer is not None:
                self._renderer.delete()
            try:
                self._renderer = self._pr.OffscreenRenderer(w, h)
            except Exception as exc:
                raise RenderError(f"pyrender could not open an offscreen context ({exc})") from None
            self._size = (w, h)
        return self._renderer

    def render(self, pose: Pose, intrinsics: CameraIntrinsics) -> Render:
        return self._thread.submit(self._render, pose, intrinsics).result()

    def _render(self, pose: Pose, intrinsics: CameraIntrinsics) -> Render:
        pr = self._pr
        w, h = intrinsics.width, intrinsics.height
        near, far = clip_range(self.model, pose)
        cam = pr.IntrinsicsCamera(
            intrinsics.fx, intrinsics.fy, intrinsics.cx + 0.5, intrinsics.cy + 0.5, znear=near, zfar=far
        )
        if self._cam_node is not None:
            self._scene.remove_node(self._cam_node)
        self._cam_node = self._scene.add(cam, pose=np.linalg.inv(pose.matrix) @ _CV_TO_GL)
        r = self._offscreen(w, h)
        flags = pr.RenderFlags.FLAT
        if self.model.orientation <= 0:  # back-face culling only on closed, outward-oriented meshes
            flags |= pr.RenderFlags.SKIP_CULL_FACES
        color, depth = r.render(self._scene, flags=flags)
        depth = np.asarray(depth, np.float32)
        hit = depth > 0
        rgb = np.where(hit[..., None], color[..., :3], 0).astype(np.uint8)
        if len(self._seg_map) == 1:
            part = np.where(hit, 0, -1).astype(np.int16)
        else:
            seg, _ = r.render(self._scene, flags=pr.RenderFlags.SEG, seg_node_map=self._seg_map)
            code = seg[..., 0].astype(np.int32) + (seg[..., 1].astype(np.int32) << 8)
            part = np.where(hit, code - 1, -1).astype(np.int16)
        return Render(rgb, np.where(hit, depth, 0).astype(np.float32), part)

    def close(self) -> None:
        if self._renderer is not None:
            self._thread.submit(self._renderer.delete).result()
            self._renderer = None
        self._thread.shutdown(wait=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
