"""Checks of an assembly before data is made from it; what they find goes into ``dataset_info.json`` as notes.

Overlapping parts, a declared ``symmetry_order`` the geometry does not have, and parts too small for the sensor
to judge are reported and the generation carries on. (Errors that stop it — a file that does not validate, a
part with no faces, an assembly too large or too small for the sensor — are raised where they are found.)
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from twinspect.synth.surface import symmetry_error_mm

if TYPE_CHECKING:
    from twinspect.core.camera import CameraIntrinsics
    from twinspect.synth.layout import Layout
    from twinspect.synth.parts import SynthPart

__all__ = ["overlap_notes", "symmetry_check", "small_part_notes", "MIN_PART_PX", "OVERLAP_MM3"]

MIN_PART_PX = 8.0  # a part spanning fewer pixels than this cannot be judged by the sensor
OVERLAP_MM3 = 1.0  # shared volume above which two parts are reported as overlapping


def overlap_notes(parts: list[SynthPart]) -> list[dict]:
    """Pairs of parts whose solids share more than :data:`OVERLAP_MM3` (interpenetrating CAD)."""
    out = []
    solids = [(i, p) for i, p in enumerate(parts) if p.solid is not None]
    boxes = {i: (np.asarray(p.solid.bounding_box()[:3]), np.asarray(p.solid.bounding_box()[3:]))
             for i, p in solids if p.solid is not None}
    for a, (i, pi) in enumerate(solids):
        for j, pj in solids[a + 1:]:
            (lo_i, hi_i), (lo_j, hi_j) = boxes[i], boxes[j]
            if np.any(lo_i > hi_j) or np.any(lo_j > hi_i):
                continue
            assert pi.solid is not None and pj.solid is not None
            shared = (pi.solid ^ pj.solid).volume()
            if shared > OVERLAP_MM3:
                out.append({"parts": [pi.name, pj.name], "shared_cm3": round(shared / 1000.0, 4),
                            "note": f"parts {pi.name!r} and {pj.name!r} overlap by {shared / 1000.0:.3f} cm^3 (the "
                                    "CAD interpenetrates): rendered as they are, the nearer surface wins"})
    return out


def symmetry_check(parts: list[SynthPart], declared: int) -> dict:
    """Whether the geometry (all parts, model z axis through the origin) repeats every 360/``declared`` deg."""
    if declared <= 1:
        return {"declared": declared, "found": True}
    v = np.concatenate([np.asarray(p.vertices) for p in parts if p.present])
    offset = 0
    faces = []
    for p in parts:
        if p.present:
            faces.append(np.asarray(p.faces) + offset)
            offset += len(np.asarray(p.vertices))
    f = np.concatenate(faces)
    size = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    tol = max(1.0, 0.01 * size)
    err = symmetry_error_mm(v, f, np.zeros(3), np.array([0.0, 0.0, 1.0]), 360.0 / declared)
    out: dict = {"declared": declared, "found": bool(err <= tol), "error_mm_p95": round(err, 3), "tolerance_mm": tol}
    if not out["found"]:
        out["note"] = (f"symmetry_order {declared} is declared but the geometry does not repeat every "
                       f"{360.0 / declared:g} deg about the model z axis (95 % of the surface within {err:.1f} mm "
                       f"of itself after the turn, expected within {tol:.1f} mm); the dataset is made as declared")
    return out


def small_part_notes(parts: list[SynthPart], layout: Layout, intr: CameraIntrinsics) -> list[dict]:
    """Parts that span fewer than :data:`MIN_PART_PX` pixels at the far camera distance."""
    out = []
    px_per_mm = min(intr.fx, intr.fy) / layout.distance_mm[1]
    for i, p in enumerate(parts):
        if not p.present:
            continue
        v = np.asarray(p.vertices)
        ext = np.sort(v.max(axis=0) - v.min(axis=0))
        span = float(ext[1]) * px_per_mm  # the middle extent: a thin long part still spans its width
        if span < MIN_PART_PX:
            out.append({"part": i, "name": p.name, "span_px": round(span, 1),
                        "note": f"part {p.name!r} spans about {span:.1f} px at {layout.distance_mm[1]:.0f} mm "
                                f"({intr.width}x{intr.height}): too small for the sensor to judge, expect 'unknown'"})
    return out
