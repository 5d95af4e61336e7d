"""Figures for results and reports (matplotlib, Agg): heatmaps with unit colour bars, overlays, histograms."""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = ["heatmap_png", "overlay_png", "histogram_png", "save_png_bytes"]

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

    out: np.ndarray = rgb.astype(np.float32).copy()
    for mask, verdict, _ in regions:
        tint = np.array(VERDICT_COLORS.get(verdict, (255, 255, 255)), np.float32)
        out[mask] = 0.45 * out[mask] + 0.55 * tint
    out = out.astype(np.uint8)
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
