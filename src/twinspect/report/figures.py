"""Figures for results and reports (matplotlib, Agg): heatmaps with unit colour bars, overlays, histograms."""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = ["heatmap_png", "heatmap_fast_png", "overlay_png", "histogram_png", "save_png_bytes", "defect_crop",
           "defect_crop_png"]

VERDICT_COLORS = {
    "existence": (255, 60, 60), "position": (255, 160, 0), "type": (200, 80, 255), "color": (255, 0, 200),
    "deformation": (0, 200, 255), "crack": (255, 255, 0), "unknown": (150, 150, 150),
}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_png_bytes(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    _plt().close(fig)
    return buf.getvalue()


def heatmap_png(values: np.ndarray, path: str | os.PathLike[str], label: str, vmax: float | None = None,
                background: np.ndarray | None = None, cmap: str = "inferno", title: str | None = None) -> Path:
    """Write a heatmap of ``values`` (NaN = not judged, shown as the dimmed background) with a colour bar.

    Parameters
    ----------
    values : (H, W) float
        Deviation per pixel in the unit named by ``label`` (e.g. "|Δdepth| [mm]", "ΔE (CIELAB)").
    """
    from twinspect.io.atomic import atomic_write_bytes

    plt = _plt()
    h, w = values.shape
    fig, ax = plt.subplots(figsize=(6.4 * w / max(w, h) + 1.2, 6.4 * h / max(w, h)))
    if background is not None:
        ax.imshow((background.astype(np.float32) * 0.35).astype(np.uint8))
    finite = values[np.isfinite(values)]
    vmax = vmax if vmax is not None else (float(np.percentile(finite, 99)) if finite.size else 1.0)
    im = ax.imshow(np.ma.masked_invalid(values), cmap=cmap, vmin=0, vmax=max(vmax, 1e-6))
    cb = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
    cb.set_label(label)
    ax.set_axis_off()
    if title:
        ax.set_title(title, fontsize=9)
    return atomic_write_bytes(path, save_png_bytes(fig))


def overlay_png(rgb: np.ndarray, regions: Sequence[tuple[np.ndarray, str, str]], path: str | os.PathLike[str],
                title: str | None = None) -> Path:
    """Camera image with defect masks tinted by verdict and labelled with the part name.

    ``regions``: (mask, verdict, part_name) triples.
    """
    import cv2

    from twinspect.io.images import write_rgb

    out = np.array(rgb, np.uint8)  # tinted box by box: no float copy of the whole frame
    regions = [(np.asarray(mask, bool), verdict, name) for mask, verdict, name in regions]
    for mask, verdict, _ in regions:
        ys, xs = np.nonzero(np.any(mask, axis=1))[0], np.nonzero(np.any(mask, axis=0))[0]
        if ys.size == 0:
            continue
        box = (slice(int(ys[0]), int(ys[-1]) + 1), slice(int(xs[0]), int(xs[-1]) + 1))
        sub, m = out[box], mask[box]
        tint = np.array(VERDICT_COLORS.get(verdict, (255, 255, 255)), np.float32)
        sub[m] = (0.45 * sub[m].astype(np.float32) + 0.55 * tint).astype(np.uint8)
    for mask, verdict, name in regions:
        if not mask.any():
            continue
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        col = tuple(int(c) for c in VERDICT_COLORS.get(verdict, (255, 255, 255)))
        cv2.drawContours(out, contours, -1, col, 1)
        ys, xs = np.nonzero(mask)
        x, y = int(xs.min()), max(int(ys.min()) - 4, 10)
        text = f"{name}: {verdict}"
        cv2.putText(out, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(out, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, col, 1, cv2.LINE_AA)
    if title:
        cv2.putText(out, title, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return write_rgb(path, out)


def histogram_png(series: dict[str, np.ndarray], path: str | os.PathLike[str], xlabel: str, title: str = "",
                  log_x: bool = True) -> Path:
    """Overlaid histograms (e.g. ADD before / after refinement)."""
    from twinspect.io.atomic import atomic_write_bytes

    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.4))
    allv = np.concatenate([np.asarray(v, float)[np.isfinite(v)] for v in series.values() if len(v)] or [[1.0]])
    lo, hi = max(allv.min(), 1e-3), max(allv.max(), 1e-2)
    bins = np.geomspace(lo, hi * 1.01, 40) if log_x else np.linspace(0, hi, 40)
    for name, v in series.items():
        v = np.asarray(v, float)
        ax.hist(v[np.isfinite(v)], bins=bins, alpha=0.6, label=name)
    if log_x:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("count")
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    return atomic_write_bytes(path, save_png_bytes(fig))


def _colour_bar(height: int, vmax: float, label: str, cmap: int) -> np.ndarray:
    """A vertical colour bar (RGB uint8, 70 px wide) from 0 at the bottom to ``vmax`` at the top, labelled."""
    import cv2

    bar = np.full((height, 70, 3), 255, np.uint8)
    top, bottom = 24, height - 12
    ramp = np.linspace(255, 0, max(bottom - top, 2)).astype(np.uint8)[:, None]
    colours = cv2.cvtColor(cv2.applyColorMap(ramp, cmap), cv2.COLOR_BGR2RGB)
    bar[top:bottom, 4:18] = colours[: bottom - top]
    for frac in (0.0, 0.5, 1.0):
        y = int(round(bottom - frac * (bottom - top - 1)))
        cv2.putText(bar, f"{frac * vmax:.3g}", (21, min(max(y + 4, top + 8), bottom)), cv2.FONT_HERSHEY_SIMPLEX,
                    0.35, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(bar, label, (2, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.33, (0, 0, 0), 1, cv2.LINE_AA)
    return bar


# the background of a heatmap: the camera image at 35 %, as ``(rgb.astype(float32) * 0.35).astype(uint8)``
_DIM = (np.arange(256, dtype=np.float32) * np.float32(0.35)).astype(np.uint8)


def heatmap_fast_png(values: np.ndarray, path: str | os.PathLike[str], label: str, vmax: float,
                     background: np.ndarray | None = None, cmap: str = "inferno", title: str | None = None,
                     window: tuple[int, int, int, int] | None = None) -> Path:
    """:func:`heatmap_png` drawn with OpenCV in milliseconds (for the station service): the same colour maps,
    NaN shown as the dimmed background, a colour bar in the unit of ``label`` (ASCII only).

    ``window`` ``(x0, y0, x1, y1)``: ``values`` covers only that box of ``background`` (H, W, 3), the rest of the
    image is the dimmed background, as if ``values`` were NaN there (no full-frame float map is made).
    """
    import cv2

    from twinspect.io.images import write_rgb

    cv_map = {"inferno": cv2.COLORMAP_INFERNO, "viridis": cv2.COLORMAP_VIRIDIS}.get(cmap, cv2.COLORMAP_INFERNO)
    vmax = max(float(vmax), 1e-6)
    if window is not None and background is None:
        raise ValueError("heatmap_fast_png: a window needs the background it lies in")
    x0, y0, x1, y1 = window if window is not None else (0, 0, values.shape[1], values.shape[0])
    if values.shape[:2] != (y1 - y0, x1 - x0):
        raise ValueError(f"heatmap_fast_png: values of shape {values.shape[:2]} do not fill the window "
                         f"{(x0, y0, x1, y1)}")
    finite = np.isfinite(values)
    scaled = np.clip(np.where(finite, values, 0.0) / vmax * 255.0, 0, 255).astype(np.uint8)
    img = cv2.cvtColor(cv2.applyColorMap(scaled, cv_map), cv2.COLOR_BGR2RGB)
    base = _DIM[background] if background is not None else np.zeros_like(img)  # a fresh uint8 image
    crop = base[y0:y1, x0:x1]
    crop[...] = np.where(finite[..., None], img, crop)
    img = base
    if title:
        cv2.putText(img, title, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    out = np.concatenate([img, _colour_bar(img.shape[0], vmax, label, cv_map)], axis=1)
    return write_rgb(path, np.ascontiguousarray(out))


def defect_crop(rgb: np.ndarray, mask: np.ndarray, verdict: str, size: int = 240, margin: float = 0.6,
                min_px: int = 24) -> tuple[np.ndarray, float]:
    """A zoomed crop of the camera image around one defect, its outline drawn in the verdict's colour.

    Parameters
    ----------
    rgb : (H, W, 3) uint8
    mask : (H, W) bool
        The defect's pixels (empty: the crop is the whole image).
    verdict : str
        Picks the outline colour (as in :func:`overlay_png`).
    size : int
        The longer side of the crop, px.
    margin : float
        Context around the defect's box, as a fraction of its longer side (at least 12 px).
    min_px : int
        Smallest box side shown (a tiny defect is shown with its surroundings).

    Returns
    -------
    crop : (h, w, 3) uint8
    zoom : float
        Crop pixels per camera pixel.
    """
    import cv2

    h, w = mask.shape
    ys, xs = np.nonzero(mask)
    if ys.size == 0:
        y0, y1, x0, x1 = 0, h, 0, w
    else:
        side = max(int(ys.max() - ys.min() + 1), int(xs.max() - xs.min() + 1), min_px)
        pad = max(int(margin * side), 12)
        cy, cx = (int(ys.min()) + int(ys.max())) // 2, (int(xs.min()) + int(xs.max())) // 2
        half = side // 2 + pad
        y0, y1 = max(cy - half, 0), min(cy + half + 1, h)
        x0, x1 = max(cx - half, 0), min(cx + half + 1, w)
    crop = np.ascontiguousarray(rgb[y0:y1, x0:x1])
    zoom = size / max(y1 - y0, x1 - x0)
    big = cv2.resize(crop, (max(int(round((x1 - x0) * zoom)), 1), max(int(round((y1 - y0) * zoom)), 1)),
                     interpolation=cv2.INTER_NEAREST if zoom >= 2 else cv2.INTER_AREA)
    small = np.ascontiguousarray(mask[y0:y1, x0:x1]).astype(np.uint8)
    sub = cv2.resize(small, (big.shape[1], big.shape[0]), interpolation=cv2.INTER_NEAREST)
    contours, _ = cv2.findContours(sub, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    col = tuple(int(c) for c in VERDICT_COLORS.get(verdict, (255, 255, 255)))
    cv2.drawContours(big, contours, -1, col, 2)
    return big, float(zoom)


def defect_crop_png(rgb: np.ndarray, mask: np.ndarray, verdict: str, path: str | os.PathLike[str],
                    size: int = 240) -> tuple[Path, float]:
    """Write :func:`defect_crop` as a PNG; returns the path and the zoom."""
    from twinspect.io.images import write_rgb

    crop, zoom = defect_crop(rgb, mask, verdict, size)
    return write_rgb(path, crop), zoom
