"""Writing inspection results: result JSON, defect annotations, masks, heatmaps and the overlay."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from twinspect.core.frame import RGBDFrame
from twinspect.inspect.pipeline import InspectionResult

__all__ = ["write_frame_images", "result_record", "twin_rgb", "write_heatmaps"]


def result_record(res: InspectionResult, extra: dict | None = None) -> dict:
    d = res.to_dict()
    if extra:
        d.update(extra)
    return d


def twin_rgb(res: InspectionResult) -> np.ndarray | None:
    """The twin's colour render as a full-frame image (H, W, 3) uint8, black where there is no twin, made from the
    window's render (without pasting its depth and part maps), or None without a render."""
    from twinspect.inspect.upsample import upsample_nearest
    from twinspect.inspect.window import paste

    r = res.window_render
    if r is None:
        return None
    rgb = r.rgb if (shape := res.window_shape) is None else upsample_nearest(r.rgb, res.window_stride, shape)
    if res.window is None or res.frame_shape is None:
        return rgb
    return paste(rgb, res.window, res.frame_shape, 0)


def write_heatmaps(res: InspectionResult, frame: RGBDFrame, depth_path: str | os.PathLike[str],
                   color_path: str | os.PathLike[str]) -> list[Path]:
    """The depth (mm) and colour (ΔE) deviation heatmaps over the dimmed camera image, with the thresholds in
    their titles, drawn from the part's window (no full-frame deviation maps are made); [] without a comparison.
    """
    from twinspect.inspect.upsample import upsample_nearest
    from twinspect.report.figures import heatmap_fast_png

    c = res.window_comparison
    if c is None:
        return []
    win = res.window  # None: the comparison covers the whole frame
    shape = res.window_shape or c.usable.shape
    depth = upsample_nearest(np.where(c.usable, c.depth.abs_mm, np.nan), res.window_stride, shape)
    delta_e = upsample_nearest(c.delta_e, res.window_stride, shape)
    # drawn with OpenCV: matplotlib would add ~40 MB and ~0.1 s per figure to every frame
    return [heatmap_fast_png(depth, depth_path, "|dz| mm", vmax=max(3 * float(c.depth_threshold_mm), 3.0),
                             background=frame.rgb, window=win,
                             title=f"depth deviation, threshold {c.depth_threshold_mm:.2f} mm"),
            heatmap_fast_png(delta_e, color_path, "dE Lab", vmax=max(2 * float(c.delta_e_threshold), 20.0),
                             background=frame.rgb, cmap="viridis", window=win,
                             title=f"colour deviation, threshold dE {c.delta_e_threshold:.1f}")]


def write_frame_images(res: InspectionResult, frame: RGBDFrame, out_dir: str | os.PathLike[str], stem: str,
                       masks: bool = True) -> list[Path]:
    """Camera RGB, twin render, depth / colour deviation heatmaps (colour bars in mm / ΔE), overlay, masks."""
    from twinspect.io.images import write_rgb
    from twinspect.report.figures import overlay_png

    out_dir = Path(out_dir)
    paths = [write_rgb(out_dir / f"{stem}_rgb.png", frame.rgb)]
    render_rgb = twin_rgb(res)
    if render_rgb is not None:
        paths.append(write_rgb(out_dir / f"{stem}_render.png", render_rgb))
    paths += write_heatmaps(res, frame, out_dir / f"{stem}_depth_dev.png", out_dir / f"{stem}_color_dev.png")
    regions = [(v.mask, v.verdict, v.part_name) for v in res.defects if v.mask is not None]
    title = None if res.pose is not None else f"pose failed: {res.reason}"
    paths.append(overlay_png(frame.rgb, regions, out_dir / f"{stem}_overlay.png", title=title))
    if masks:
        for v in res.defects:
            if v.mask is not None:
                m = (np.asarray(v.mask, bool).astype(np.uint8) * 255)
                paths.append(write_rgb(out_dir / f"{stem}_mask_{v.part_name}_{v.verdict}.png",
                                       np.repeat(m[..., None], 3, axis=2)))
    return paths
