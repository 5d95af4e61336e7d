"""Geometric defects for any assembly, made in the geometry (manifold3d booleans), never painted on images.

* deformation: a box of extra material fused on a visible face; its protruding height is solved so that the
  added volume (union minus part, from the manifold volumes) is the asked 1 or 4 cm^3 within 1 %;
* crack: a groove ``width_mm`` (2 mm) wide and 3 or 10 mm deep cut into a visible face;
* position: the part translated along its support (the table plane) or turned about the table normal through its
  centre; a move that would push it into another part is tried the other way, shorter, then as a lift;
* type: two parts of different types exchange type and colour (identical geometry), trade places (different
  geometry that fits) or one part is replaced by the other type's mesh;
* colour and existence: a new flat colour, or the part is taken away.

All functions work in the assembly frame (mm); ``up`` is the table normal in that frame.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from twinspect.synth.surface import tangent_basis

if TYPE_CHECKING:
    from manifold3d import Manifold

    from twinspect.synth.parts import SynthPart

__all__ = ["frame_matrix", "blob_tolerance_mm", "add_blob", "cut_groove", "interference_mm3", "turn_about",
           "shift_by", "move_part", "placement_into", "fit_mm3", "BLOB_RADIUS_FACTOR"]

BLOB_RADIUS_FACTOR = 0.75
LIFTS_MM = (1.0, 2.0, 5.0, 10.0, 20.0, 40.0)  # first steps of the search for where a lifted part rests
REST_STEP_MM = 0.25  # how exactly a lifted part rests on what is below it
TOUCH_MM3 = 1.0  # interference of a part that rests on another (meshes touching, not sunk into each other)


def frame_matrix(origin: np.ndarray, normal: np.ndarray, yaw: float) -> np.ndarray:
    """4x4: local x, y in the tangent plane (turned by ``yaw``), local z along ``normal``, origin at ``origin``."""
    t1, t2 = tangent_basis(normal)
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, 0] = c * t1[0] + s * t2[0]
    T[:3, 1] = -s * t1[0] + c * t2[0]
    T[:3, 2] = normal / np.linalg.norm(normal)
    T[:3, 3] = origin
    return T


def _box(size: tuple[float, float, float], T: np.ndarray, z0: float) -> Manifold:
    """A box ``size`` whose local z runs from ``z0`` to ``z0 + size[2]``, placed by ``T``."""
    from manifold3d import Manifold

    box = Manifold.cube(list(size), center=True).translate([0.0, 0.0, z0 + size[2] / 2])
    return box.transform(np.asarray(T[:3, :4], np.float64))


def blob_tolerance_mm(volume_cm3: float) -> float:
    """How far a face may depart from flat under a blob of this volume (its sink into the face)."""
    return max(0.5, 0.25 * BLOB_RADIUS_FACTOR * (volume_cm3 * 1000.0) ** (1 / 3))


def add_blob(part: SynthPart, point: np.ndarray, normal: np.ndarray, volume_cm3: float,
             rng: np.random.Generator) -> tuple[SynthPart, dict]:
    """Fuse extra material of ``volume_cm3`` on the face at ``point``; returns the part and what was measured."""
    assert part.solid is not None
    vol = volume_cm3 * 1000.0
    side = vol ** (1 / 3)
    a = side * rng.uniform(0.9, 1.1)
    b = side * rng.uniform(0.8, 1.0)
    T = frame_matrix(point, normal, float(rng.uniform(0, 2 * np.pi)))
    sink = blob_tolerance_mm(volume_cm3) + 0.5
    before = part.solid.volume()
    h, solid, added = vol / (a * b), part.solid, 0.0
    for _ in range(6):
        solid = part.solid + _box((a, b, h + sink), T, -sink)
        added = solid.volume() - before
        if abs(added - vol) <= 0.01 * vol:
            break
        h = max(0.2, h + (vol - added) / (a * b))
    new = part.with_solid(solid, blob_mm=[round(a, 3), round(b, 3), round(h, 3)],
                          blob_at_mm=[round(float(x), 3) for x in point])
    return new, {"volume_cm3": added / 1000.0}


def cut_groove(part: SynthPart, point: np.ndarray, normal: np.ndarray, depth_mm: float, length_mm: float,
               rng: np.random.Generator, width_mm: float = 2.0) -> tuple[SynthPart, dict]:
    """Cut a groove ``width_mm`` x ``length_mm``, ``depth_mm`` below the face at ``point``."""
    assert part.solid is not None
    T = frame_matrix(point, normal, float(rng.uniform(0, 2 * np.pi)))
    cutter = _box((length_mm, width_mm, 2 * depth_mm), T, -depth_mm)
    solid = part.solid - cutter
    removed = part.solid ^ cutter
    depth = 0.0
    if not removed.is_empty():
        from twinspect.synth.parts import manifold_arrays

        along = manifold_arrays(removed)[0] @ (normal / np.linalg.norm(normal))
        depth = float(along.max() - along.min())
    new = part.with_solid(solid, crack_at_mm=[round(float(x), 3) for x in point], crack_length_mm=length_mm)
    return new, {"depth_mm": depth, "width_mm": float(width_mm),
                 "volume_cm3": (part.solid.volume() - solid.volume()) / 1000.0}


def fit_mm3(volume_mm3: float) -> float:
    """Interference a moved or swapped part may have with the rest and still count as fitting (mm^3)."""
    return max(20.0, 0.005 * volume_mm3)


def interference_mm3(solid: Manifold | None, others: list[SynthPart]) -> float:
    """Volume (mm^3) that ``solid`` shares with the solids of ``others`` (0 where a solid is unknown)."""
    if solid is None or solid.is_empty():
        return 0.0
    lo, hi = np.asarray(solid.bounding_box()[:3]), np.asarray(solid.bounding_box()[3:])
    total = 0.0
    for o in others:
        if o.solid is None:
            continue
        bb = o.solid.bounding_box()
        if np.any(np.asarray(bb[:3]) > hi) or np.any(np.asarray(bb[3:]) < lo):
            continue
        total += (solid ^ o.solid).volume()
    return total


def _centre(part: SynthPart) -> np.ndarray:
    v = np.asarray(part.vertices)
    c: np.ndarray = (v.min(axis=0) + v.max(axis=0)) / 2
    return c


def turn_about(centre: np.ndarray, axis: np.ndarray, angle_deg: float) -> np.ndarray:
    """4x4 rotation by ``angle_deg`` about ``axis`` through ``centre``."""
    import cv2

    R, _ = cv2.Rodrigues(np.asarray(axis, np.float64).reshape(3, 1) * np.deg2rad(angle_deg))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = centre - R @ centre
    return T


def shift_by(offset: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = offset
    return T


def _candidates(part: SynthPart, d: dict, up: np.ndarray, lo_mm: float, lo_deg: float
                ) -> list[tuple[str, np.ndarray, float, float]]:
    """(how, transform, offset mm, rotation deg): the asked move first, then gentler or other ones."""
    out = []
    rot = float(d.get("rotation_deg", 0.0))
    off = np.asarray(d.get("offset_mm", [0.0, 0.0, 0.0]), np.float64)
    c = _centre(part)
    if rot:
        half = float(np.sign(rot) * max(lo_deg, abs(rot) / 2))
        for a in (rot, -rot, half, -half):
            out.append(("turned", turn_about(c, up, a), 0.0, abs(a)))
    mag = float(np.linalg.norm(off)) or lo_mm
    first = off / np.linalg.norm(off) if np.linalg.norm(off) > 0 else tangent_basis(up)[0][0]
    e1, e2 = tangent_basis(up)
    for direction in (first, e1[0], e2[0]):  # the asked direction, then along the table's axes
        for m in (mag, max(lo_mm, mag / 2), lo_mm):
            for s in (1.0, -1.0):
                out.append(("translated", shift_by(s * m * direction), m, 0.0))
    out.append(("lifted", shift_by(up * mag), mag, 0.0))
    return out


def move_part(parts: list[SynthPart], i: int, d: dict, up: np.ndarray, lo_mm: float = 3.0, lo_deg: float = 5.0
              ) -> tuple[SynthPart, dict]:
    """Displace part ``i`` as ``d`` asks (``offset_mm`` 3-vector or ``rotation_deg``), avoiding other parts.

    When the asked move collides, the other direction, shorter moves down to ``lo_mm`` / ``lo_deg``, moves along
    the table's axes (a bearing slides along its shaft), then a lift along ``up`` are tried; the first that adds
    at most 0.5 % of the part's volume (20 mm^3 at least) of interference is kept, else the one that adds least."""
    part = parts[i]
    others = [p for k, p in enumerate(parts) if k != i and p.present]
    base = interference_mm3(part.solid, others)
    allowed = base + fit_mm3(part.solid.volume() if part.solid is not None else 0.0)
    best: tuple[float, SynthPart, dict] | None = None
    for how, T, m, a in _candidates(part, d, up, lo_mm, lo_deg):
        moved = part.transformed(T, moved=how)
        extra = interference_mm3(moved.solid, others)
        meas = {"offset_mm": m, "rotation_deg": a, "applied": how, "interference_cm3": round(extra / 1000.0, 4)}
        if extra <= allowed:
            return moved, meas
        if best is None or extra < best[0]:
            best = (extra, moved, meas)
    assert best is not None
    return best[1], best[2]


def _rest_lift(src: SynthPart, T: np.ndarray, up: np.ndarray, others: list[SynthPart], allowed: float
               ) -> tuple[float, float]:
    """The lift (mm, along ``up``) at which ``src`` placed by ``T`` rests among ``others``, and its interference
    (mm^3); the least interfering lift where it rests nowhere.

    Unlifted where it fits there (interference at most ``allowed``). Otherwise lifts grow in steps
    (:data:`LIFTS_MM`, then doubling) up to where ``src`` clears every other part from above; between the last
    step that collides and the first that only touches (:data:`TOUCH_MM3`), bisection to :data:`REST_STEP_MM`:
    the part rests on what is below it, not a step above it nor sunk into it."""
    def extra(lift: float) -> float:
        return interference_mm3(src.transformed(shift_by(up * lift) @ T).solid, others)

    e0 = extra(0.0)
    if e0 <= allowed:
        return 0.0, e0
    hs = np.asarray(src.vertices, np.float64) @ T[:3, :3].T @ up + float(T[:3, 3] @ up)
    tops = [float(np.max(np.asarray(o.vertices, np.float64) @ up)) for o in others if o.present]
    clear = max(0.0, max(tops, default=0.0) - float(hs.min())) + 1.0
    steps = [x for x in LIFTS_MM if x < clear]
    while steps and steps[-1] * 2 < clear:
        steps.append(steps[-1] * 2)
    steps.append(clear)
    best, prev = (e0, 0.0), 0.0
    for lift in steps:
        e = extra(lift)
        if e < best[0] - 1e-6:
            best = (e, lift)
        if e <= TOUCH_MM3:
            lo, hi, ehi = prev, lift, e
            while hi - lo > REST_STEP_MM:
                mid = 0.5 * (lo + hi)
                em = extra(mid)
                lo, hi, ehi = (lo, mid, em) if em <= TOUCH_MM3 else (mid, hi, ehi)
            return hi, ehi
        prev = lift
    return best[1], best[0]


def placement_into(src: SynthPart, dst: SynthPart, up: np.ndarray, others: list[SynthPart]
                   ) -> tuple[np.ndarray, float]:
    """4x4 that puts ``src``'s geometry in ``dst``'s place, and the interference (mm^3) with ``others``.

    Two readings of "in its place" are tried and the one that collides less with the rest is kept: ``src`` in
    ``dst``'s own frame (CAD parts drawn in a shared mounting frame), or ``src`` as it is, slid so that its
    footprint centre and its lowest point match ``dst``'s (parts drawn in arbitrary frames), lifted where it does
    not fit down there until it rests on what is below it (a wrong object laid on a pocket too small for it rests
    on the rim, a bolt too thick for a hole stands on it): :func:`_rest_lift`.
    """
    mount = dst.pose @ np.linalg.inv(src.pose)
    vs, vd = np.asarray(src.vertices), np.asarray(dst.vertices)
    e1, e2 = tangent_basis(up)
    basis = np.stack([e1[0], e2[0], up])
    ps, pd = vs @ basis.T, vd @ basis.T
    cs = np.array([(ps[:, 0].min() + ps[:, 0].max()) / 2, (ps[:, 1].min() + ps[:, 1].max()) / 2, ps[:, 2].min()])
    cd = np.array([(pd[:, 0].min() + pd[:, 0].max()) / 2, (pd[:, 1].min() + pd[:, 1].max()) / 2, pd[:, 2].min()])
    slide = shift_by(basis.T @ (cd - cs))
    vol = src.solid.volume() if src.solid is not None else 0.0
    allowed = fit_mm3(vol)
    extra = interference_mm3(src.transformed(mount).solid, others)
    lift, extra_slid = _rest_lift(src, slide, up, others, allowed)
    if extra_slid < extra - 1e-6:
        return shift_by(up * lift) @ slide, extra_slid
    return mount, extra
