"""A parametric axial-flux motor: a slotted base plate and 12 coils of distinct types, plus geometric defects.

All lengths in mm; the model frame has z up, the plate's underside at z = 0 and its axis on z. Coil ``i`` sits
in slot ``i`` at azimuth ``i * 360/n`` degrees. Defects are made in the geometry with mesh booleans
(manifold3d), never painted on images.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from twinspect.cad.model import Part, TwinModel

if TYPE_CHECKING:
    from manifold3d import Manifold

__all__ = ["MotorParams", "COIL_COLORS", "WRONG_COLORS", "PartGeometry", "motor_parts", "assemble",
           "write_motor_assembly", "add_blob", "cut_crack", "crack_depth_mm", "CRACK_WIDTH_MM", "motor_defective_parts"]

# 12 coil albedos, far apart in CIELAB (sRGB 0-255)
COIL_COLORS = (
    (200, 40, 40), (230, 130, 30), (225, 205, 40), (120, 190, 40), (30, 150, 70), (40, 190, 180),
    (40, 120, 210), (60, 60, 180), (140, 60, 190), (210, 70, 170), (150, 100, 60), (235, 235, 235),
)
# colours that belong to no coil, for the colour defect
WRONG_COLORS = ((20, 20, 20), (255, 150, 150), (110, 130, 100), (170, 220, 255))
PLATE_COLOR = (105, 110, 118)


@dataclass(frozen=True)
class MotorParams:
    """Dimensions of the motor (mm)."""

    n_coils: int = 12
    plate_radius_mm: float = 75.0
    plate_height_mm: float = 8.0
    hub_radius_mm: float = 18.0
    hub_height_mm: float = 6.0
    slot_depth_mm: float = 2.0
    coil_radius_mm: float = 52.0  # slot centre distance from the axis
    coil_size_mm: tuple[float, float, float] = (26.0, 18.0, 14.0)  # radial, tangential, height
    coil_hole_mm: tuple[float, float] = (12.0, 6.0)  # radial, tangential through-hole (winding window)
    slot_clearance_mm: float = 0.5


@dataclass(frozen=True, eq=False)
class PartGeometry:
    """One part as a manifold in the motor frame, with its identity."""

    name: str
    type: str
    color: tuple[int, int, int]
    solid: Manifold | None  # None: the part is missing
    meta: dict = field(default_factory=dict)


def _coil_solid(p: MotorParams):
    from manifold3d import Manifold

    a, b, h = p.coil_size_mm
    ha, hb = p.coil_hole_mm
    coil = Manifold.cube([a, b, h], center=True) - Manifold.cube([ha, hb, h * 2], center=True)
    return coil.translate([0, 0, h / 2])  # base on z = 0


def coil_pose(p: MotorParams, slot: int, offset_mm=(0.0, 0.0), rotation_deg: float = 0.0) -> np.ndarray:
    """4x4 coil-to-motor transform for slot ``slot``; offset (radial, tangential) and extra yaw."""
    ang = np.deg2rad(360.0 * slot / p.n_coils)
    yaw = ang + np.deg2rad(rotation_deg)
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    radial = np.array([np.cos(ang), np.sin(ang), 0.0])
    tang = np.array([-np.sin(ang), np.cos(ang), 0.0])
    base_z = p.plate_height_mm - p.slot_depth_mm
    T[:3, 3] = radial * (p.coil_radius_mm + offset_mm[0]) + tang * offset_mm[1] + [0, 0, base_z]
    return T


def _transform(solid, T: np.ndarray):
    return solid.transform(np.asarray(T[:3, :4], dtype=np.float64))


def plate_solid(p: MotorParams):
    from manifold3d import Manifold

    from twinspect.synth.parts import cylinder

    plate = cylinder(p.plate_height_mm, p.plate_radius_mm, 96)
    hub = cylinder(p.hub_height_mm, p.hub_radius_mm, 48).translate(
        [0, 0, p.plate_height_mm])
    a, b, _ = p.coil_size_mm
    cl = p.slot_clearance_mm
    slot = Manifold.cube([a + 2 * cl, b + 2 * cl, p.slot_depth_mm + 1.0], center=True).translate(
        [0, 0, (p.slot_depth_mm + 1.0) / 2])
    for i in range(p.n_coils):
        plate = plate - _transform(slot, coil_pose(p, i))
    # an asymmetric key notch at the rim (like a mounting flat) so the plate itself is not perfectly symmetric
    notch = Manifold.cube([6.0, 10.0, p.plate_height_mm * 3], center=True).translate([p.plate_radius_mm, 0, 0])
    return (plate + hub) - _transform(notch, coil_pose(p, 0, rotation_deg=15.0) @ _shift(-p.coil_radius_mm))


def _shift(dx: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = dx
    return T


def motor_parts(p: MotorParams | None = None) -> list[PartGeometry]:
    """The nominal motor: ``base_plate`` then ``coil_00`` .. ``coil_11`` (types ``coil_A`` .. ``coil_L``)."""
    p = p or MotorParams()
    parts = [PartGeometry("base_plate", "plate", PLATE_COLOR, plate_solid(p))]
    coil = _coil_solid(p)
    for i in range(p.n_coils):
        parts.append(PartGeometry(
            f"coil_{i:02d}", f"coil_{chr(ord('A') + i)}", COIL_COLORS[i % len(COIL_COLORS)],
            _transform(coil, coil_pose(p, i)), {"slot": i},
        ))
    return parts


def _arrays(solid) -> tuple[np.ndarray, np.ndarray]:
    m = solid.to_mesh()
    return np.asarray(m.vert_properties[:, :3], np.float64), np.asarray(m.tri_verts, np.int64)


def assemble(parts: list[PartGeometry], name: str = "axial_flux_motor", symmetry_order: int = 12) -> TwinModel:
    """Turn part solids into one :class:`TwinModel` (flat albedo per part)."""
    items = []
    for i, pg in enumerate(parts):
        if pg.solid is None or pg.solid.is_empty():
            continue
        v, f = _arrays(pg.solid)
        rgb = cast("tuple[int, int, int]", tuple(pg.color))
        items.append((Part(i, pg.name, pg.type, rgb), v, f, np.tile(np.array(pg.color, np.uint8), (len(v), 1))))
    return TwinModel.merge(items, name=name, symmetry_order=symmetry_order)


def write_motor_assembly(models_dir: str | os.PathLike[str], p: MotorParams | None = None) -> Path:
    """Write ``assembly.json`` + one PLY per distinct mesh (mm) + ``models_info.json``; return the assembly path."""
    import trimesh

    from twinspect.cad.assembly import AssemblySpec
    from twinspect.io.atomic import atomic_write_bytes
    from twinspect.io.bop import write_models_info

    p = p or MotorParams()
    models_dir = Path(models_dir)
    (models_dir / "meshes").mkdir(parents=True, exist_ok=True)
    plate_v, plate_f = _arrays(plate_solid(p))
    coil_v, coil_f = _arrays(_coil_solid(p))
    for name, v, f in (("base_plate", plate_v, plate_f), ("coil", coil_v, coil_f)):
        mesh = trimesh.Trimesh(v, f, process=False)
        data = cast(bytes, mesh.export(file_type="ply", encoding="binary"))  # a binary PLY export is bytes
        atomic_write_bytes(models_dir / "meshes" / f"{name}.ply", data)
    parts: list[dict[str, Any]] = [
        {"name": "base_plate", "type": "plate", "color": list(PLATE_COLOR), "mesh": "meshes/base_plate.ply"}
    ]
    for i in range(p.n_coils):
        T = coil_pose(p, i)
        parts.append({"name": f"coil_{i:02d}", "type": f"coil_{chr(ord('A') + i)}",
                      "color": list(COIL_COLORS[i % len(COIL_COLORS)]), "mesh": "meshes/coil.ply",
                      "pose": {"R": T[:3, :3].reshape(-1).tolist(), "t_mm": T[:3, 3].tolist()}})
    spec = AssemblySpec.model_validate({"name": "axial_flux_motor", "mesh_unit": "mm", "symmetry_order": p.n_coils,
                                        "parts": parts})
    path = spec.to_file(models_dir / "assembly.json")
    model = assemble(motor_parts(p))
    lo, hi = model.bounds_mm
    write_models_info(models_dir / "models_info.json", {1: {
        "diameter": round(model.diameter_mm, 4), "min_x": lo[0], "min_y": lo[1], "min_z": lo[2],
        "size_x": hi[0] - lo[0], "size_y": hi[1] - lo[1], "size_z": hi[2] - lo[2]}})
    return path


# ------------------------------------------------------------------------------------------------- defects
def add_blob(coil: PartGeometry, p: MotorParams, slot: int, volume_cm3: float, rng: np.random.Generator):
    """Extra material of ``volume_cm3`` on top of a coil (a box standing on its top face); returns the new part.

    The blob stands on the coil's top plane over the coil's solid ring, so union volume - coil volume equals
    the blob volume exactly (checked by the caller through manifold volumes).
    """
    from manifold3d import Manifold

    vol = volume_cm3 * 1000.0
    a, b, h = p.coil_size_mm
    foot_a = min(a - 2.0, max(8.0, (vol / 1.0) ** (1 / 3) * rng.uniform(0.9, 1.1)))
    foot_b = min(b - 2.0, max(6.0, vol ** (1 / 3) * rng.uniform(0.8, 1.0)))
    height = vol / (foot_a * foot_b)
    local_x = rng.uniform(-(a - foot_a) / 2, (a - foot_a) / 2)
    local_y = rng.uniform(-(b - foot_b) / 2, (b - foot_b) / 2)
    blob = Manifold.cube([foot_a, foot_b, height], center=True).translate([local_x, local_y, h + height / 2])
    solid = coil.solid + _transform(blob, coil_pose(p, slot))
    return PartGeometry(coil.name, coil.type, coil.color, solid, {**coil.meta, "blob_mm": [foot_a, foot_b, height]})


CRACK_WIDTH_MM = 2.0  # the paper's fractures: a couple of millimetres wide


def cut_crack(coil: PartGeometry, p: MotorParams, slot: int, depth_mm: float, rng: np.random.Generator,
              width_mm: float = CRACK_WIDTH_MM):
    """A straight fracture ``width_mm`` wide and ``depth_mm`` deep cut from the coil's top across one side."""
    from manifold3d import Manifold

    a, b, h = p.coil_size_mm
    length = b + 4.0
    # across the coil (tangential direction) on the outer or inner solid band, slightly slanted
    band = (a - p.coil_hole_mm[0]) / 4 + p.coil_hole_mm[0] / 2
    x = band * rng.choice([-1.0, 1.0]) + rng.uniform(-1.0, 1.0)
    slab = Manifold.cube([width_mm, length, depth_mm * 2], center=True).rotate([0, 0, float(rng.uniform(-12, 12))])
    slab = slab.translate([x, 0, h])
    cutter = _transform(slab, coil_pose(p, slot))
    solid = coil.solid - cutter
    return PartGeometry(coil.name, coil.type, coil.color, solid, {**coil.meta, "crack_x_mm": x}), cutter


def crack_depth_mm(coil_solid, cutter) -> float:
    """Depth of the removed material (top of the coil minus the lowest removed point), mm."""
    removed = coil_solid ^ cutter
    if removed.is_empty():
        return 0.0
    lo, hi = np.asarray(removed.bounding_box()[:3]), np.asarray(removed.bounding_box()[3:])
    return float(hi[2] - lo[2])


def motor_defective_parts(plan: dict, p: MotorParams, rng: np.random.Generator):
    """Apply a scene's defects (``plan["defects"]``, motor keys) to the nominal motor; return (parts, measured).

    The motor's own defects: a blob on a coil's top (:func:`add_blob`), a crack across its winding band
    (:func:`cut_crack`), a coil moved in its slot (radial / tangential offset or a turn), a type swap that
    exchanges type and colour between two slots of identical coils, a repaint from :data:`WRONG_COLORS`.
    """
    parts = motor_parts(p)
    measured = []
    for d in plan["defects"]:
        i = d["coil"] + 1  # part index (0 = plate)
        cat = d["category"]
        m = {}
        if cat == "deformation":
            before = parts[i].solid.volume()
            parts[i] = add_blob(parts[i], p, d["coil"], d["volume_cm3"], rng)
            m["volume_cm3"] = (parts[i].solid.volume() - before) / 1000.0
        elif cat == "crack":
            nominal = parts[i].solid
            width = float(d.get("width_mm", CRACK_WIDTH_MM))
            parts[i], cutter = cut_crack(parts[i], p, d["coil"], d["depth_mm"], rng, width)
            m["depth_mm"] = crack_depth_mm(nominal, cutter)
            m["width_mm"] = width
            m["volume_cm3"] = (nominal.volume() - parts[i].solid.volume()) / 1000.0
        elif cat == "existence":
            parts[i] = PartGeometry(parts[i].name, parts[i].type, parts[i].color, None, parts[i].meta)
        elif cat == "position":
            T = coil_pose(p, d["coil"], offset_mm=d["offset_mm"], rotation_deg=d["rotation_deg"])
            parts[i] = PartGeometry(parts[i].name, parts[i].type, parts[i].color, _transform(_coil_solid(p), T),
                                    parts[i].meta)
            m["offset_mm"] = float(np.hypot(*d["offset_mm"]))
            m["rotation_deg"] = abs(d["rotation_deg"])
        elif cat == "type":
            j = d["swapped_with"] + 1
            a, b = parts[i], parts[j]  # identical geometry: the swap exchanges type and colour between slots
            parts[i] = PartGeometry(a.name, b.type, b.color, a.solid, a.meta)
            parts[j] = PartGeometry(b.name, a.type, a.color, b.solid, b.meta)
        elif cat == "color":
            parts[i] = PartGeometry(parts[i].name, parts[i].type, tuple(d["color_rgb"]), parts[i].solid, parts[i].meta)
        measured.append(m)
    return parts, measured
