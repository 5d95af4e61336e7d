"""moderngl backend: OpenGL 3.3 core through a headless EGL context.

Camera-space Z is written to a float32 colour attachment (exact, unlike a quantised depth buffer), part ids
to a second channel. The projection maps OpenCV pixel centres (integers) to GL pixel centres (+0.5) and
keeps rows top-down, so the read-back needs no flip. Only the model's projected box is rasterised and read.

Renderers of one thread share one standalone context (created on first use, kept for the thread's life): every
EGL context created and released leaks about 40 kB in Mesa, and the swap check makes a renderer per candidate
part, so a context per renderer grew a 1,000-frame run by ~400 MB. Each renderer owns (and releases) its
program, buffers and framebuffers.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.core.camera import CameraIntrinsics
from twinspect.core.errors import BackendUnavailableError, RenderError
from twinspect.core.pose import Pose
from twinspect.render.base import Render, clip_range, empty_render, projected_box

__all__ = ["ModernGLRenderer", "gl_projection"]

_VS = """
#version 330
uniform mat4 mv;
uniform mat4 proj;
in vec3 in_pos;
in vec3 in_color;
in float in_part;
out vec3 v_color;
out float v_z;
flat out float v_part;
void main() {
    vec4 pc = mv * vec4(in_pos, 1.0);
    v_z = pc.z;
    v_color = in_color;
    v_part = in_part + 1.0;  // 0 = background (the clear value)
    gl_Position = proj * pc;
}
"""

_FS = """
#version 330
in vec3 v_color;
in float v_z;
flat in float v_part;
layout(location = 0) out vec4 f_color;
layout(location = 1) out vec2 f_zp;
void main() {
    f_color = vec4(v_color, 1.0);
    f_zp = vec2(v_z, v_part);
}
"""


def gl_projection(intrinsics: CameraIntrinsics, near: float, far: float) -> np.ndarray:
    """(4, 4) float64 projection from OpenCV camera space to GL clip space.

    Pixel ``u`` (OpenCV, centre at integer u) lands on GL window coordinate ``u + 0.5``; image row ``v``
    on window row ``v`` (read-back row order = image row order).
    """
    w, h = intrinsics.width, intrinsics.height
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * intrinsics.fx / w
    P[0, 2] = 2.0 * (intrinsics.cx + 0.5) / w - 1.0
    P[1, 1] = 2.0 * intrinsics.fy / h
    P[1, 2] = 2.0 * (intrinsics.cy + 0.5) / h - 1.0
    P[2, 2] = (far + near) / (far - near)
    P[2, 3] = -2.0 * far * near / (far - near)
    P[3, 2] = 1.0
    return P


_SHARED = threading.local()


def _shared_context(egl: bool) -> Any:
    """This thread's standalone context for ``egl`` (created once; see the module docstring)."""
    contexts = getattr(_SHARED, "contexts", None)
    if contexts is None:
        contexts = _SHARED.contexts = {}
    if egl not in contexts:
        contexts[egl] = ModernGLRenderer._create_context(egl)
    return contexts[egl]


class ModernGLRenderer:
    """Renderer on a standalone moderngl context (EGL), shared by the renderers of a thread; the mesh is uploaded
    once per renderer and released by :meth:`close`."""

    name = "moderngl"

    def __init__(self, model: TwinModel, egl: bool = True, cull_back_faces: bool | None = None) -> None:
        """``cull_back_faces``: None = cull when the model is closed and consistently oriented."""
        self.model = model
        self._cull = model.orientation != 0 if cull_back_faces is None else bool(cull_back_faces)
        # indexed geometry; a vertex shared by two parts is duplicated so each copy carries one part id
        key = model.faces.astype(np.int64) * len(model.parts) + model.face_part[:, None]
        uniq, index = np.unique(key.reshape(-1), return_inverse=True)
        src, part = uniq // len(model.parts), (uniq % len(model.parts)).astype(np.float32)
        self._src = src
        self._ctx = ctx = _shared_context(egl)
        with ctx:  # current while the objects are made: another renderer or GL user may have switched
            self._prog = ctx.program(vertex_shader=_VS, fragment_shader=_FS)
            self._vbo_pos = ctx.buffer(model.vertices_mm[src].astype(np.float32).tobytes())
            self._vbo_col = ctx.buffer(model.vertex_colors[src].astype(np.uint8).tobytes())
            self._vbo_part = ctx.buffer(part.tobytes())
            self._ibo = ctx.buffer(index.astype(np.uint32).tobytes())
            attributes = [(self._vbo_pos, "3f", "in_pos"), (self._vbo_col, "3f1", "in_color"),
                          (self._vbo_part, "1f", "in_part")]
            self._vao = ctx.vertex_array(self._prog, attributes, index_buffer=self._ibo, index_element_size=4)
        self._fbos: dict[tuple[int, int], object] = {}  # one framebuffer, keyed by its size

    @staticmethod
    def _create_context(egl: bool = True):
        try:
            import moderngl
        except ImportError as exc:
            raise BackendUnavailableError("the moderngl backend needs the 'moderngl' package") from exc
        try:
            if egl:
                # moderngl's stub types **settings as dict values; the backend name is a str
                return moderngl.create_standalone_context(require=330, backend="egl")  # type: ignore[arg-type]
            return moderngl.create_standalone_context(require=330)
        except Exception as exc:
            raise RenderError(f"could not create a headless OpenGL 3.3 context with EGL: {exc}") from None

    @classmethod
    def probe(cls) -> None:
        cls._create_context().release()

    def _fbo(self, w: int, h: int):
        """A framebuffer of at least ``w`` x ``h``: one, grown to the largest size asked so far (a render uses its
        lower-left ``w`` x ``h`` through the viewport, rasterised exactly as in a buffer of that size). One buffer
        per size would hold tens of them at 2 MP, where the part's window takes many sizes."""
        (have_w, have_h), fbo = next(iter(self._fbos.items()), ((0, 0), None))
        if fbo is not None and w <= have_w and h <= have_h:
            return fbo
        w, h = max(w, have_w), max(h, have_h)
        self._release_fbos()
        ctx = self._ctx
        color = ctx.renderbuffer((w, h), components=4, dtype="f1")
        zp = ctx.renderbuffer((w, h), components=2, dtype="f4")
        depth = ctx.depth_renderbuffer((w, h))
        fbo = self._fbos[(w, h)] = ctx.framebuffer(color_attachments=[color, zp], depth_attachment=depth)
        return fbo

    def _release_fbos(self) -> None:
        for fbo in self._fbos.values():
            for att in (*fbo.color_attachments, fbo.depth_attachment):  # type: ignore[attr-defined]
                if att is not None:
                    att.release()
            fbo.release()  # type: ignore[attr-defined]
        self._fbos = {}

    def _setup(self, pose: Pose, intrinsics: CameraIntrinsics):
        """The projected box and a framebuffer-sized projection for it; None when the model is out of view."""
        box = projected_box(self.model, pose, intrinsics)
        if box == (0, 0, 0, 0):
            return None
        w, h = intrinsics.width, intrinsics.height
        x0, y0, x1, y1 = box if box is not None else (0, 0, w, h)
        near, far = clip_range(self.model, pose)
        # rasterise into a framebuffer just big enough for the box (sizes bucketed to 64 px so a few
        # buffers serve all poses); the principal point moves with the crop
        bw, bh = x1 - x0, y1 - y0
        fw, fh = min(-(-bw // 64) * 64, max(w, 64)), min(-(-bh // 64) * 64, max(h, 64))
        crop = CameraIntrinsics(intrinsics.fx, intrinsics.fy, intrinsics.cx - x0, intrinsics.cy - y0, fw, fh)
        return (x0, y0, x1, y1), fw, fh, gl_projection(crop, near, far)

    def render(self, pose: Pose, intrinsics: CameraIntrinsics) -> Render:
        """Render albedo, Z-buffer depth (mm) and part ids at ``pose`` (model-to-camera)."""
        setup = self._setup(pose, intrinsics)
        if setup is None:
            return empty_render(intrinsics)
        (x0, y0, x1, y1), fw, fh, proj = setup
        with self._ctx:  # make this context current: another GL user (a GUI, a second renderer) may have switched
            rgba, zp = self._draw(fw, fh, x1 - x0, y1 - y0, proj, pose)
        # the clear value (0) already encodes the background in every channel: copy, no masking
        w, h = intrinsics.width, intrinsics.height
        rgb = np.zeros((h, w, 3), np.uint8)
        depth = np.zeros((h, w), np.float32)
        part = np.full((h, w), -1, np.int16)
        rgb[y0:y1, x0:x1] = rgba[..., :3]
        depth[y0:y1, x0:x1] = zp[..., 0]
        part[y0:y1, x0:x1] = (zp[..., 1] + 0.5).astype(np.int16) - 1
        return Render(rgb, depth, part)

    def render_variant(self, variant: TwinModel, pose: Pose, intrinsics: CameraIntrinsics) -> Render:
        """Render ``variant`` (this model with moved vertices) by swapping the vertex buffer for one draw."""
        base = self.model
        with self._ctx:
            self._vbo_pos.write(variant.vertices_mm[self._src].astype(np.float32).tobytes())
        self.model = variant
        try:
            return self.render(pose, intrinsics)
        finally:
            self.model = base
            with self._ctx:
                self._vbo_pos.write(base.vertices_mm[self._src].astype(np.float32).tobytes())

    def render_depth(self, pose: Pose, intrinsics: CameraIntrinsics) -> np.ndarray:
        """Only the Z-buffer depth, (H, W) float32 mm (0 = background): what ICP needs, with half the read-back."""
        w, h = intrinsics.width, intrinsics.height
        depth = np.zeros((h, w), np.float32)
        setup = self._setup(pose, intrinsics)
        if setup is None:
            return depth
        (x0, y0, x1, y1), fw, fh, proj = setup
        with self._ctx:
            _, z = self._draw(fw, fh, x1 - x0, y1 - y0, proj, pose, depth_only=True)
        depth[y0:y1, x0:x1] = z
        return depth

    def _draw(self, fw: int, fh: int, bw: int, bh: int, proj: np.ndarray, pose: Pose, depth_only: bool = False):
        import moderngl

        ctx = self._ctx
        fbo = self._fbo(fw, fh)
        fbo.use()
        self._prog["mv"].write(pose.matrix.astype("f4").T.tobytes())
        self._prog["proj"].write(proj.astype("f4").T.tobytes())
        ctx.enable(moderngl.DEPTH_TEST)
        if self._cull:
            # image rows run top-down in window space, which mirrors the winding: outward faces are CW
            ctx.enable(moderngl.CULL_FACE)
            ctx.front_face = "cw" if self.model.orientation > 0 else "ccw"
        else:
            ctx.disable(moderngl.CULL_FACE)
        vp = (0, 0, bw, bh)
        fbo.viewport = (0, 0, fw, fh)
        fbo.scissor = vp
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)  # every attachment: Z = 0 marks background
        self._vao.render(moderngl.TRIANGLES)
        if depth_only:
            z = np.empty((bh, bw), np.float32)
            fbo.read_into(z, viewport=vp, components=1, attachment=1, dtype="f4")
            fbo.scissor = None
            return None, z
        rgba = np.empty((bh, bw, 4), np.uint8)
        zp = np.empty((bh, bw, 2), np.float32)
        fbo.read_into(rgba, viewport=vp, components=4, attachment=0, dtype="f1")
        fbo.read_into(zp, viewport=vp, components=2, attachment=1, dtype="f4")
        fbo.scissor = None
        return rgba, zp

    def close(self) -> None:
        """Release this renderer's GL objects (the shared context stays for the next renderer)."""
        if self._ctx is None:
            return
        with self._ctx:
            self._release_fbos()
            for obj in (self._vao, self._vbo_pos, self._vbo_col, self._vbo_part, self._ibo, self._prog):
                obj.release()
        self._ctx = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
