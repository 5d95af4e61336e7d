"""Which ground-truth defects a frame can resolve at all.

A frame from a coarse sensor cannot show a 2 mm crack or a part turned so little that its rim moves by less than a
pixel's footprint and the edge band; the pipeline does not report such a defect (the verdict's evidence gives
the part's detection limits, :class:`~twinspect.sensor.DetectionLimits`). :func:`evaluate_dataset
<twinspect.evaluate.evaluate_dataset>` reports its figures over every defect and, beside them, over the defects
whose *true* size (from the dataset's ``scene_info.json``) reaches the limits recorded for that part in that
frame. The split only moves a defect out of the second set when both its size and the limit are known.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["defect_part", "defect_size", "part_radii_mm", "resolvable"]


def defect_part(d: dict[str, Any]) -> int:
    """Part index of a ``scene_info.json`` defect: ``part`` when given, else ``coil`` + 1 (the motor's layout,
    part 0 the plate)."""
    return int(d["part"]) if "part" in d else int(d["coil"]) + 1


def part_radii_mm(model: Any) -> list[float]:
    """Per part, the largest distance of its vertices from their centroid (what a turn moves its rim by), mm."""
    out = []
    for p in range(len(model.parts)):
        v = np.asarray(model.vertices_mm)[np.asarray(model.vertex_part) == p]
        out.append(float(np.linalg.norm(v - v.mean(0), axis=1).max()) if len(v) else 0.0)
    return out


def defect_size(d: dict[str, Any], radius_mm: float) -> dict[str, float]:
    """The physical size of a defect that its category's limit compares with (empty when not recorded).

    ``crack``: ``width_mm`` and ``depth_mm``; ``deformation``: ``volume_cm3``; ``position``: ``rim_mm``, the
    offset plus what the turn moves the part's rim by (chord ``2 r sin(angle / 2)``).
    """
    measured = d.get("measured")
    m = {**d, **(measured if isinstance(measured, dict) else {})}
    cat = d.get("category")
    out: dict[str, float] = {}
    if cat == "crack":
        for k in ("width_mm", "depth_mm"):
            if isinstance(m.get(k), (int, float)):
                out[k] = float(m[k])
    elif cat == "deformation" and isinstance(m.get("volume_cm3"), (int, float)):
        out["volume_cm3"] = abs(float(m["volume_cm3"]))
    elif cat == "position":
        off = m.get("offset_mm", 0.0)
        if isinstance(off, (list, tuple)) and all(_is_num(x) for x in off):
            off = float(np.linalg.norm(np.asarray(off, dtype=float)))
        rot = m.get("rotation_deg", 0.0)
        if _is_num(off) and _is_num(rot) and math.isfinite(float(off)) and math.isfinite(float(rot)):
            out["rim_mm"] = abs(float(off)) + 2.0 * radius_mm * abs(math.sin(math.radians(float(rot)) / 2.0))
    return out


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def resolvable(category: str, size: dict[str, float], limits: dict[str, Any] | None) -> bool:
    """Whether a defect of ``size`` reaches the frame's ``limits`` for its part (True when either is unknown,
    and for the logical categories, which no depth resolution bounds)."""
    if not limits or not size:
        return True
    checks = {"crack": (("width_mm", "crack_width_mm"), ("depth_mm", "crack_depth_mm")),
              "deformation": (("volume_cm3", "blob_volume_cm3"),),
              "position": (("rim_mm", "offset_mm"),)}.get(category, ())
    for key, lim in checks:
        if key in size and isinstance(limits.get(lim), (int, float)) and size[key] < float(limits[lim]):
            return False
    return True
