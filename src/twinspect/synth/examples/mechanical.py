"""Example assembly: a shaft line on a base plate — housing, bearings, pulley, end bracket and their bolts.

Thirteen parts of eight types (mm, z up, the plate's underside at z = 0; the shaft axis along x at z = 45):

* ``base_plate`` (350 x 180 x 12, with tapped holes) carries a ``housing`` (a 120 x 90 x 56 block with a 22 mm
  bore, on a 170 x 130 x 12 flange) held by four M10 hex bolts, and an L-shaped end ``bracket`` held by two M8
  hex bolts;
* a 20 mm ``shaft`` runs through the housing bore and the bracket; two 6204-size ``bearing`` s (20 / 40 mm, 11
  wide) sit on it either side of the housing, and a ``pulley`` (60 mm, 18 wide) at its free end.

Bolts, bearings and the pulley have tolerances (a bolt may be turned any way, a bearing or the pulley may slide
a little on the shaft). Meshes are built with manifold3d; the plate, shaft, bearings and pulley are primitives
or meshes as their shape needs.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, cast

import numpy as np

__all__ = ["write_mechanical"]

PLATE = (350.0, 180.0, 12.0)
PLATE_X0 = -165.0
SHAFT_Z = 45.0
SHAFT_R = 10.0
FLANGE = (-115.0, 55.0, 65.0, 12.0)  # x0, x1, half width y, thickness
BODY = (-90.0, 30.0, 45.0, 80.0)  # x0, x1, half width y, top z
BOLT_M10 = (16.0, 7.0, 5.0, 20.0)  # across flats, head height, shank radius, shank length
BOLT_M8 = (13.0, 5.5, 4.0, 16.0)
M10_AT = [(-105.0, -55.0), (-105.0, 55.0), (45.0, -55.0), (45.0, 55.0)]
BRACKET = (120.0, 130.0, 170.0, 35.0, 85.0, 10.0)  # x upright 0..1, foot end x, half width, top z, foot thickness
M8_AT = [(152.0, -20.0), (152.0, 20.0)]


def _hex_bolt(across_flats: float, head_h: float, shank_r: float, shank_len: float):
    """A hex bolt, its own frame at the underside of the head, axis +z (head up)."""

    from twinspect.synth.parts import cylinder

    head = cylinder(head_h, across_flats / np.sqrt(3.0), 6)
    shank = cylinder(shank_len, shank_r, 32).translate([0, 0, -shank_len])
    return head + shank


def _plate():
    from manifold3d import Manifold

    from twinspect.synth.parts import cylinder

    x, y, h = PLATE
    plate = Manifold.cube([x, y, h], center=True).translate([PLATE_X0 + x / 2, 0, h / 2])
    for (bx, by), (_, _, r, _) in [*((p, BOLT_M10) for p in M10_AT), *((p, BOLT_M8) for p in M8_AT)]:
        hole = cylinder(h, r + 0.3, 32).translate([bx, by, 3.0])
        plate = plate - hole
    return plate


def _housing():
    from manifold3d import Manifold

    from twinspect.synth.parts import cylinder

    fx0, fx1, fy, ft = FLANGE
    bx0, bx1, by, top = BODY
    base_z = PLATE[2]
    flange = Manifold.cube([fx1 - fx0, 2 * fy, ft], center=True).translate([(fx0 + fx1) / 2, 0, base_z + ft / 2])
    body_h = top - base_z - ft
    body = Manifold.cube([bx1 - bx0, 2 * by, body_h], center=True).translate(
        [(bx0 + bx1) / 2, 0, base_z + ft + body_h / 2])
    bore = cylinder(400.0, SHAFT_R + 1.0, 64).rotate([0, 90, 0]).translate(
        [-200.0, 0, SHAFT_Z])
    housing = flange + body - bore
    for bx, by_ in M10_AT:
        housing = housing - cylinder(ft + 2, BOLT_M10[2] + 0.5, 32).translate(
            [bx, by_, base_z - 1])
    return housing


def _bracket():
    from manifold3d import Manifold

    from twinspect.synth.parts import cylinder

    x0, x1, x2, hw, top, t = BRACKET
    z0 = PLATE[2]
    upright = Manifold.cube([x1 - x0, 2 * hw, top - z0], center=True).translate([(x0 + x1) / 2, 0, (top + z0) / 2])
    foot = Manifold.cube([x2 - x1, 2 * hw, t], center=True).translate([(x1 + x2) / 2, 0, z0 + t / 2])
    hole = cylinder(40.0, SHAFT_R + 0.5, 64).rotate([0, 90, 0]).translate(
        [x0 - 20, 0, SHAFT_Z])
    bracket = upright + foot - hole
    for bx, by in M8_AT:
        bracket = bracket - cylinder(t + 2, BOLT_M8[2] + 0.5, 32).translate(
            [bx, by, z0 - 1])
    return bracket


def _pose(t: tuple[float, float, float], R: np.ndarray | None = None) -> dict:
    R = np.eye(3) if R is None else R
    return {"R": R.reshape(-1).tolist(), "t_mm": [float(x) for x in t]}


_ALONG_X = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # local z -> assembly x


def _write_mesh(solid, path: Path) -> None:
    import trimesh

    from twinspect.io.atomic import atomic_write_bytes
    from twinspect.synth.parts import manifold_arrays

    v, f = manifold_arrays(solid)
    data = cast(bytes, trimesh.Trimesh(v, f, process=False).export(file_type="ply", encoding="binary"))
    atomic_write_bytes(path, data)


def write_mechanical(out: str | os.PathLike[str]) -> Path:
    """Write ``out/assembly.json`` and its meshes (``out/meshes/*.ply``); return the assembly path."""
    from twinspect.cad.assembly import AssemblySpec

    out = Path(out)
    for name, solid in (("base_plate", _plate()), ("housing", _housing()), ("bracket", _bracket()),
                        ("bolt_m10", _hex_bolt(*BOLT_M10)), ("bolt_m8", _hex_bolt(*BOLT_M8))):
        _write_mesh(solid, out / "meshes" / f"{name}.ply")
    bolt_tol = {"position_mm": 0.5, "rotation_deg": 30.0}  # a hex head repeats every 60 deg: any turn is ok
    slide_tol = {"position_mm": 1.0, "rotation_deg": 180.0}  # turns freely on the shaft
    flange_top = PLATE[2] + FLANGE[3]
    foot_top = PLATE[2] + BRACKET[5]
    parts: list[dict[str, Any]] = [
        {"name": "base_plate", "type": "base_plate", "color": [70, 74, 80], "mesh": "meshes/base_plate.ply"},
        {"name": "housing", "type": "housing", "color": [46, 92, 140], "mesh": "meshes/housing.ply"},
        {"name": "bracket", "type": "bracket", "color": [214, 120, 30], "mesh": "meshes/bracket.ply"},
        {"name": "shaft", "type": "shaft", "color": [176, 178, 182],
         "primitive": {"kind": "cylinder", "radius_mm": SHAFT_R, "height_mm": 290.0, "sections": 48},
         "pose": _pose((-5.0, 0.0, SHAFT_Z), _ALONG_X)},
    ]
    for k, (bx, by) in enumerate(M10_AT):
        parts.append({"name": f"bolt_m10_{k}", "type": "bolt_m10", "color": [38, 38, 42],
                      "mesh": "meshes/bolt_m10.ply", "pose": _pose((bx, by, flange_top)), "tolerance": bolt_tol})
    for k, (bx, by) in enumerate(M8_AT):
        parts.append({"name": f"bolt_m8_{k}", "type": "bolt_m8", "color": [196, 186, 120],
                      "mesh": "meshes/bolt_m8.ply", "pose": _pose((bx, by, foot_top)), "tolerance": bolt_tol})
    bearing = {"kind": "annulus", "inner_radius_mm": SHAFT_R + 0.1, "outer_radius_mm": 20.0, "height_mm": 11.0,
               "sections": 64}
    for name, x in (("bearing_drive", BODY[0] - 12.5), ("bearing_free", BODY[1] + 12.5)):
        parts.append({"name": name, "type": "bearing_6204", "color": [150, 40, 40], "primitive": bearing,
                      "pose": _pose((x, 0.0, SHAFT_Z), _ALONG_X), "tolerance": slide_tol})
    parts.append({"name": "pulley", "type": "pulley", "color": [60, 150, 90],
                  "primitive": {"kind": "annulus", "inner_radius_mm": SHAFT_R + 0.1, "outer_radius_mm": 30.0,
                                "height_mm": 18.0, "sections": 64},
                  "pose": _pose((-131.0, 0.0, SHAFT_Z), _ALONG_X), "tolerance": slide_tol})
    spec = AssemblySpec.model_validate({"name": "shaft_line", "mesh_unit": "mm", "symmetry_order": 1,
                                        "parts": parts})
    return spec.to_file(out / "assembly.json")
