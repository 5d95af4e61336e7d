"""The digital-twin renderer: albedo, exact Z-buffer depth and part ids at a pose."""

from twinspect.render.base import (
    BACKENDS,
    Render,
    Renderer,
    available_backends,
    clip_range,
    create_renderer,
    projected_box,
    render_depth,
)

__all__ = ["BACKENDS", "Render", "Renderer", "available_backends", "clip_range", "create_renderer", "projected_box",
           "render_depth"]
