"""Reports: figures (matplotlib) and the self-contained HTML report (Jinja2)."""

from twinspect.report.figures import heatmap_png, histogram_png, overlay_png
from twinspect.report.html import build_report

__all__ = ["build_report", "heatmap_png", "histogram_png", "overlay_png"]
