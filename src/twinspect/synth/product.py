"""What the dataset writer images: a *product* — nominal parts, the defects they can carry, and how to make them.

:class:`AssemblyProduct` is any ``assembly.json``: its defect space is derived from the geometry
(:mod:`twinspect.synth.space`) and the defects are made by :mod:`twinspect.synth.defects`.
:class:`MotorProduct` is the built-in axial-flux motor with its own hand-made defects (blobs on a coil's top,
cracks across its winding band, slot offsets; :mod:`twinspect.synth.motor`); an ``assembly.json`` that is
byte for byte the motor example (``twinspect example motor``) is imaged as the motor, so the example gives the
datasets ``twinspect synth`` has always made.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from twinspect.synth.motor import WRONG_COLORS, MotorParams, motor_defective_parts, motor_parts, write_motor_assembly
from twinspect.synth.parts import SynthPart, load_synth_parts, manifold_arrays
from twinspect.synth.space import kind_key

if TYPE_CHECKING:
    from twinspect.synth.space import DefectSpace

__all__ = ["MotorProduct", "AssemblyProduct", "product_for", "remember", "is_motor_example"]


def _from_motor(pg: Any) -> SynthPart:
    v, f = (None, None) if pg.solid is None or pg.solid.is_empty() else manifold_arrays(pg.solid)
    return SynthPart(pg.name, pg.type, tuple(pg.color), v, f, pg.solid, meta=dict(pg.meta))


class MotorProduct:
    """The built-in motor: part 0 the base plate, parts 1..12 the coils; defects as the motor has always had."""

    name = "axial_flux_motor"
    base: int | None = 0
    source = "built-in axial-flux motor (twinspect example motor)"

    def __init__(self, params: MotorParams | None = None) -> None:
        self.p = params or MotorParams()
        self.targets = list(range(1, self.p.n_coils + 1))
        self.notes: list[str] = []

    def eligible(self, category: str, size: float | None) -> list[int]:
        return self.targets

    def partners(self, part: int) -> list[int]:
        return [t for t in self.targets if t != part]

    def draw(self, category: str, size: float | None, part: int, partner: int | None,
             rng: np.random.Generator) -> dict:
        d: dict[str, Any] = {"category": category, "coil": part - 1}
        if category == "deformation":
            d["volume_cm3"] = size
        elif category == "crack":
            d["depth_mm"] = size
        elif category == "position":
            if rng.random() < 0.5:
                d["offset_mm"] = [float(rng.choice([-1, 1]) * rng.uniform(3.0, 5.0)),
                                  float(rng.choice([-1, 1]) * rng.uniform(3.0, 5.0))]
                d["rotation_deg"] = 0.0
            else:
                d["offset_mm"] = [0.0, 0.0]
                d["rotation_deg"] = float(rng.choice([-1, 1]) * rng.uniform(12.0, 25.0))
        elif category == "type":
            assert partner is not None
            d["swapped_with"] = partner - 1
        elif category == "color":
            d["color_rgb"] = list(WRONG_COLORS[int(rng.integers(len(WRONG_COLORS)))])
        d["part"] = part
        if partner is not None:
            d["swapped_with_part"] = partner
        return d

    def nominal(self) -> list[SynthPart]:
        return [_from_motor(pg) for pg in motor_parts(self.p)]

    def apply(self, defects: list[dict], rng: np.random.Generator) -> tuple[list[SynthPart], list[dict]]:
        parts, measured = motor_defective_parts({"defects": defects}, self.p, rng)
        return [_from_motor(pg) for pg in parts], measured

    def write_models(self, models_dir: Path) -> None:
        write_motor_assembly(models_dir, self.p)

    def ref(self) -> tuple:
        return ("motor",)


class AssemblyProduct:
    """Any assembly file; the defect space is derived once (pass it on to worker processes with :meth:`ref`)."""

    def __init__(self, path: str | os.PathLike[str], space: DefectSpace | None = None) -> None:
        from twinspect.synth.layout import resting_pose
        from twinspect.synth.space import analyse

        self.path = Path(path)
        self.loaded = load_synth_parts(self.path)
        self.name = self.loaded.spec.name
        self.source = str(self.path)
        parts = self.loaded.parts
        R, _ = resting_pose(parts)
        self.up = R.T @ np.array([0.0, 0.0, 1.0])
        self.space = space if space is not None else analyse(parts, self.up)
        self.base = self.space.base
        self.targets = self.space.targets
        self.notes = list(self.loaded.notes)

    def eligible(self, category: str, size: float | None) -> list[int]:
        return self.space.eligible.get(kind_key(category, size), [])

    def partners(self, part: int) -> list[int]:
        return sorted(self.space.pairs.get(part, {}))

    def draw(self, category: str, size: float | None, part: int, partner: int | None,
             rng: np.random.Generator) -> dict:
        from twinspect.synth.surface import tangent_basis

        parts = self.loaded.parts
        d: dict[str, Any] = {"category": category, "part": part, "part_name": parts[part].name}
        if category == "deformation":
            d["volume_cm3"] = size
        elif category == "crack":
            d["depth_mm"] = size
        elif category == "position":
            turn = rng.random() < 0.5 and part in self.space.turn_deg or part not in self.space.move_mm
            if turn:
                d["offset_mm"] = [0.0, 0.0, 0.0]
                d["rotation_deg"] = float(rng.choice([-1, 1]) * rng.uniform(*self.space.turn_deg[part]))
            else:
                e1, e2 = tangent_basis(self.up)
                a, m = rng.uniform(0, 2 * np.pi), rng.uniform(*self.space.move_mm[part])
                d["offset_mm"] = [float(x) for x in m * (np.cos(a) * e1[0] + np.sin(a) * e2[0])]
                d["rotation_deg"] = 0.0
        elif category == "type":
            assert partner is not None
            d["swapped_with_part"] = partner
            d["swapped_with_name"] = parts[partner].name
            d["mode"] = self.space.pairs[part][partner]
        elif category == "color":
            pal = self.space.palettes[part]
            d["color_rgb"] = list(pal[int(rng.integers(len(pal)))])
        return d

    def nominal(self) -> list[SynthPart]:
        return list(self.loaded.parts)

    def apply(self, defects: list[dict], rng: np.random.Generator) -> tuple[list[SynthPart], list[dict]]:
        from twinspect.synth.defects import add_blob, cut_groove, move_part

        parts = self.nominal()
        measured = []
        for d in defects:
            i, cat = d["part"], d["category"]
            m: dict = {}
            if cat in ("deformation", "crack"):
                key = kind_key(cat, d.get("volume_cm3", d.get("depth_mm")))
                pts, nrm = self.space.anchors[key][i]
                k = int(rng.integers(len(pts)))
                if cat == "deformation":
                    parts[i], m = add_blob(parts[i], pts[k], nrm[k], d["volume_cm3"], rng)
                else:
                    length = self.space.crack_length_mm[key][i]
                    parts[i], m = cut_groove(parts[i], pts[k], nrm[k], d["depth_mm"], length, rng)
            elif cat == "existence":
                parts[i] = parts[i].removed()
            elif cat == "position":
                lo_mm = self.space.move_mm.get(i, (3.0, 15.0))[0]
                lo_deg = self.space.turn_deg.get(i, (5.0, 30.0))[0]
                parts[i], m = move_part(parts, i, d, self.up, lo_mm, lo_deg)
            elif cat == "type":
                m = self._swap(parts, i, d["swapped_with_part"], d["mode"])
            elif cat == "color":
                parts[i] = replace(parts[i], color=tuple(d["color_rgb"]))
            measured.append(m)
        return parts, measured

    def _swap(self, parts: list[SynthPart], i: int, j: int, mode: str) -> dict:
        a, b = parts[i], parts[j]
        if mode == "exchange":  # identical geometry: the slots exchange type and colour
            parts[i] = replace(a, type=b.type, color=b.color)
            parts[j] = replace(b, type=a.type, color=a.color)
            return {"mode": mode}
        parts[i] = replace(b.transformed(self.space.placements[(j, i)], swapped_from=b.name), name=a.name)
        if mode == "trade":
            parts[j] = replace(a.transformed(self.space.placements[(i, j)], swapped_from=a.name), name=b.name)
        return {"mode": mode}

    def write_models(self, models_dir: Path) -> None:
        """Copy the assembly file and its meshes into ``models_dir`` (meshes under ``meshes/``)."""
        from twinspect.cad.assembly import AssemblySpec
        from twinspect.io.atomic import atomic_write_bytes

        spec = self.loaded.spec
        renamed: dict[str, str] = {}
        for k, (written, src) in enumerate(sorted(self.loaded.mesh_files.items())):
            dst = f"meshes/{k:02d}_{src.name}"
            atomic_write_bytes(models_dir / dst, src.read_bytes())
            renamed[written] = dst
        data = spec.model_dump(exclude_none=True)
        for p in data["parts"]:
            if "mesh" in p:
                p["mesh"] = renamed[p["mesh"]]
        AssemblySpec.model_validate(data).to_file(models_dir / "assembly.json")

    def ref(self) -> tuple:
        return ("assembly", str(self.path), self.space)


def is_motor_example(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` and its meshes are byte for byte what ``twinspect example motor`` writes."""
    path = Path(path)
    with tempfile.TemporaryDirectory(prefix="twinspect-motor-") as tmp:
        ref = write_motor_assembly(Path(tmp))
        for name in ("assembly.json", "meshes/base_plate.ply", "meshes/coil.ply"):
            mine, theirs = path.parent / name, ref.parent / name
            if not mine.is_file() or mine.read_bytes() != theirs.read_bytes():
                return False
    return True


_CACHE: dict[tuple, Any] = {}


def remember(product: MotorProduct | AssemblyProduct) -> None:
    """Let :func:`product_for` hand out ``product`` in this process (no second load of its meshes)."""
    _CACHE.clear()
    _CACHE[product.ref()[:2]] = product


def product_for(ref: tuple) -> MotorProduct | AssemblyProduct:
    """The product a :meth:`ref` names (built once per process)."""
    key = ref[:2]
    if key not in _CACHE:
        _CACHE.clear()
        _CACHE[key] = MotorProduct() if ref[0] == "motor" else AssemblyProduct(ref[1], ref[2])
    product: MotorProduct | AssemblyProduct = _CACHE[key]
    return product

