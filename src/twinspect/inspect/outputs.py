"""Writing inspection results: result JSON, defect annotations, masks, heatmaps and the overlay."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from twinspect.core.frame import RGBDFrame
from twinspect.inspect.pipeline import InspectionResult

__all__ = ["write_frame_images", "result_record"]


def result_record(res: InspectionResult, extra: dict | None = None) -> dict:
    d = res.to_dict()
    if extra:
        d.update(extra)
    return d


def write_frame_images(res: InspectionResult, frame: RGBDFrame, out_dir: str | os.PathLike[str], stem: str,
                       masks: bool = True) -> list[Path]:
    """Camera RGB, twin render, depth / colour deviation heatmaps (colour bars in mm / ΔE), overlay, masks."""
    from twinspect.io.images import write_rgb
    from twinspect.report.figures import heatmap_fast_png, overlay_png

    out_dir = Path(out_dir)
    paths = [write_rgb(out_dir / f"{stem}_rgb.png", frame.rgb)]
    if res.render is not None:
        paths.append(write_rgb(out_dir / f"{stem}_render.png", res.render.rgb))
    c = res.comparison
    if c is not None:
        depth = np.where(c.usable, c.depth.abs_mm, np.nan)
        # drawn with OpenCV: matplotlib would add ~40 MB and ~0.1 s per figure to every frame
        paths.append(heatmap_fast_png(depth, out_dir / f"{stem}_depth_dev.png", "|dz| mm",
                                      vmax=max(3 * float(c.depth_threshold_mm), 3.0), background=frame.rgb,
                                      title=f"depth deviation, threshold {c.depth_threshold_mm:.2f} mm"))
        paths.append(heatmap_fast_png(c.delta_e, out_dir / f"{stem}_color_dev.png", "dE Lab",
                                      vmax=max(2 * float(c.delta_e_threshold), 20.0), background=frame.rgb,
                                      cmap="viridis",
                                      title=f"colour deviation, threshold dE {c.delta_e_threshold:.1f}"))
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
