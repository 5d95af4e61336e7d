"""The digital-twin renderer protocol, its result type and the backend factory."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.core.camera import CameraIntrinsics
from twinspect.core.errors import BackendUnavailableError, ConfigError, RenderError
from twinspect.core.pose import Pose

__all__ = [
    "Render",
    "Renderer",
    "BACKENDS",
    "create_renderer",
    "available_backends",
    "clip_range",
    "projected_box",
    "render_depth",
    "render_variant",
]

BACKENDS = ("moderngl", "pyrender", "open3d")


@dataclass(frozen=True, eq=False)
class Render:
    """What the twin looks like from a camera.

    Attributes
    ----------
    rgb : (H, W, 3) uint8
        Unlit albedo; 0 on the background.
    depth_mm : (H, W) float32
        Camera-space Z of the nearest surface in mm; 0 on the background.
    part_id : (H, W) int16
        Index of the visible part (``TwinModel.parts``); -1 on the background.
    """

    rgb: np.ndarray
    depth_mm: np.ndarray
    part_id: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool: pixels covered by the model."""
        return self.part_id >= 0


@runtime_checkable
class Renderer(Protocol):
    """Renders one uploaded :class:`TwinModel` at any model-to-camera pose."""

    name: str
    model: TwinModel

    def render(self, pose: Pose, intrinsics: CameraIntrinsics) -> Render: ...

    def close(self) -> None: ...

    def __enter__(self) -> Renderer: ...

    def __exit__(self, *exc: object) -> None: ...


def render_depth(renderer: Renderer, pose: Pose, intrinsics: CameraIntrinsics) -> np.ndarray:
    """(H, W) float32 Z-buffer depth in mm (0 = background) of ``renderer`` at ``pose``.

    Uses the backend's depth-only path when it has one (``render_depth``: no colour or part read-back), else
    :meth:`Renderer.render`.
    """
    fast = getattr(renderer, "render_depth", None)
    if fast is not None:
        return fast(pose, intrinsics)
    return renderer.render(pose, intrinsics).depth_mm


def render_variant(renderer: Renderer, variant: TwinModel, pose: Pose, intrinsics: CameraIntrinsics) -> Render:
    """Render ``variant`` (the renderer's model with moved vertices: same faces, colours and parts, e.g. from
    :meth:`~twinspect.cad.TwinModel.with_part_transforms`) at ``pose``.

    Backends that can swap their vertex buffer in place do (``render_variant``); the others render it with a
    renderer made for it and released at once.
    """
    if variant is renderer.model:
        return renderer.render(pose, intrinsics)
    base = renderer.model
    if variant.faces.shape != base.faces.shape or len(variant.vertices_mm) != len(base.vertices_mm):
        raise RenderError(f"variant of model '{base.name}' has another topology ({len(variant.vertices_mm)} "
                          f"vertices, {len(variant.faces)} faces; expected {len(base.vertices_mm)}, {len(base.faces)})")
    fast = getattr(renderer, "render_variant", None)
    if fast is not None:
        out: Render = fast(variant, pose, intrinsics)
        return out
    with create_renderer(variant, renderer.name) as other:
        return other.render(pose, intrinsics)


def box_corners(model: TwinModel, pose: Pose) -> np.ndarray:
    """(8, 3) camera-space corners (mm) of the model's bounding box at ``pose``."""
    lo, hi = model.bounds_mm
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    out: np.ndarray = pose.apply(corners)
    return out


def clip_range(model: TwinModel, pose: Pose) -> tuple[float, float]:
    """Tight near/far planes (mm) around the model's bounding box at ``pose``.

    Tight planes keep quantised depth buffers (pyrender reads depth from one) precise; backends that write
    camera-space Z directly do not depend on them beyond depth ordering.
    """
    lo, hi = model.bounds_mm
    z = box_corners(model, pose)[:, 2]
    pad = 1e-3 * float(np.linalg.norm(hi - lo)) + 0.5
    far = float(z.max()) + pad
    if far <= 0:
        raise RenderError(f"the model is entirely behind the camera (farthest corner at z = {z.max():.1f} mm)")
    near = max(float(z.min()) - pad, far * 1e-4, 0.1)
    return near, far


def projected_box(
    model: TwinModel, pose: Pose, intrinsics: CameraIntrinsics, margin_px: int = 2
) -> tuple[int, int, int, int] | None:
    """Pixel rectangle ``(x0, y0, x1, y1)`` (exclusive end) that contains the model's projection.

    Returns ``None`` when the model's box crosses the camera plane (then the whole image is used), and an
    empty rectangle ``(0, 0, 0, 0)`` when it projects outside the image.
    """
    pc = box_corners(model, pose)
    if np.any(pc[:, 2] <= 1e-3):
        return None
    uv = intrinsics.project(pc)
    x0 = int(np.floor(uv[:, 0].min())) - margin_px
    y0 = int(np.floor(uv[:, 1].min())) - margin_px
    x1 = int(np.ceil(uv[:, 0].max())) + margin_px + 1
    y1 = int(np.ceil(uv[:, 1].max())) + margin_px + 1
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, intrinsics.width), min(y1, intrinsics.height)
    if x1 <= x0 or y1 <= y0:
        return (0, 0, 0, 0)
    return (x0, y0, x1, y1)


def empty_render(intrinsics: CameraIntrinsics) -> Render:
    h, w = intrinsics.shape
    return Render(
        np.zeros((h, w, 3), np.uint8), np.zeros((h, w), np.float32), np.full((h, w), -1, np.int16)
    )


def available_backends() -> list[str]:
    """Names of the backends whose dependencies import and whose context starts here."""
    out = []
    for name in BACKENDS:
        try:
            _backend_class(name).probe()
        except (BackendUnavailableError, RenderError):
            continue
        out.append(name)
    return out


def _backend_class(name: str):
    if name == "moderngl":
        from twinspect.render.gl import ModernGLRenderer

        return ModernGLRenderer
    if name == "pyrender":
        from twinspect.render.pyrender_backend import PyrenderRenderer

        return PyrenderRenderer
    if name == "open3d":
        from twinspect.render.raycast import Open3DRenderer

        return Open3DRenderer
    raise ConfigError(f"unknown render backend {name!r}; expected one of {BACKENDS}")


def create_renderer(model: TwinModel, backend: str = "moderngl", **kwargs) -> Renderer:
    """Upload ``model`` to a renderer of the named backend (imported only now).

    Parameters
    ----------
    model : TwinModel
        The geometry to render; uploaded once, rendered at any pose afterwards.
    backend : {"moderngl", "pyrender", "open3d"}
        ``moderngl``: OpenGL 3.3 via EGL (Mesa llvmpipe on a CPU, the GPU driver elsewhere), the default;
        ``pyrender``: the paper's choice (extra ``twinspect[pyrender]``), OSMesa with MSAA off;
        ``open3d``: Embree ray casting on the CPU, for very large meshes.
    """
    if not isinstance(model, TwinModel):
        raise RenderError(f"create_renderer expects a TwinModel, got {type(model).__name__}")
    return _backend_class(backend)(model, **kwargs)
