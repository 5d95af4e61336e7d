"""The assembly file (``assembly.json``): parts, their meshes or primitives, poses, colours and types.

Example::

    {
      "name": "axial_flux_motor",
      "mesh_unit": "mm",
      "symmetry_order": 12,
      "parts": [
        {"name": "base_plate", "type": "plate", "color": [90, 90, 95],
         "mesh": "meshes/base_plate.ply"},
        {"name": "coil_00", "type": "coil_A", "color": [200, 60, 40],
         "primitive": {"kind": "box", "size_mm": [20, 12, 8]},
         "pose": {"R": [1, 0, 0, 0, 1, 0, 0, 0, 1], "t_mm": [60, 0, 9]}}
      ],
      "ignore_regions": [{"name": "cable exit", "min_mm": [70, -5, 0], "max_mm": [80, 5, 10]}]
    }

Lengths in the file itself carry their unit in the name (``t_mm``, ``size_mm``); ``mesh_unit`` declares the
unit of the coordinates inside mesh files (``mm``, ``cm``, ``m`` or ``inch``) and is required when a part
uses a mesh. ``ignore_regions`` (optional) are don't-care boxes in the assembly frame (or, with ``"part"``, in
that part's own frame) that the inspection does not judge. ``tolerance`` (top level: the default; or per part)
says how far a part may sit from its place and still be ``ok``: ``{"position_mm": 2, "rotation_deg": 5}``; a part
with a tolerance is refined locally after the global fit (a local best-fit) and judged by its measured offset.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from twinspect.cad.model import UNIT_TO_MM
from twinspect.core.errors import ModelError, TwinspectError
from twinspect.core.pose import check_rotation

__all__ = ["AssemblySpec", "IgnoreBoxSpec", "PartSpec", "PoseSpec", "primitive_mesh", "Primitive"]

Unit = Literal["mm", "cm", "m", "inch"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PoseSpec(_Strict):
    """Part-to-assembly pose: row-major rotation (9 values) and translation in mm."""

    R: list[float] = Field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
    t_mm: list[float] = Field(default_factory=lambda: [0.0, 0.0, 0.0])

    @field_validator("R", mode="before")
    @classmethod
    def _flatten(cls, v: Any) -> Any:
        if not isinstance(v, list):
            return v
        try:
            return np.asarray(v, dtype=float).reshape(-1).tolist()
        except (TypeError, ValueError, OverflowError):
            raise ModelError(f"R must be 9 numbers (row-major) or 3 rows of 3, got {_short(v)}") from None

    @field_validator("R")
    @classmethod
    def _rotation(cls, v: list[float]) -> list[float]:
        try:
            with np.errstate(all="ignore"):  # absurd values (1e308) fail the check, without numpy warnings first
                check_rotation(v, name="R")
        except TwinspectError as exc:
            raise ModelError(str(exc)) from None
        return v

    @field_validator("t_mm")
    @classmethod
    def _three(cls, v: list[float]) -> list[float]:
        if len(v) != 3:
            raise ModelError(f"t_mm must have 3 values, got {len(v)}")
        if not all(np.isfinite(v)):
            raise ModelError(f"t_mm must be 3 finite numbers (mm), got {v}")
        return v


class BoxPrimitive(_Strict):
    kind: Literal["box"]
    size_mm: list[float]

    @field_validator("size_mm")
    @classmethod
    def _size(cls, v: list[float]) -> list[float]:
        if len(v) != 3 or min(v) <= 0:
            raise ModelError(f"size_mm must be 3 positive lengths, got {v}")
        return v


class CylinderPrimitive(_Strict):
    kind: Literal["cylinder"]
    radius_mm: float = Field(gt=0)
    height_mm: float = Field(gt=0)
    sections: int = Field(default=48, ge=3)


class AnnulusPrimitive(_Strict):
    kind: Literal["annulus"]
    inner_radius_mm: float = Field(ge=0)
    outer_radius_mm: float = Field(gt=0)
    height_mm: float = Field(gt=0)
    sections: int = Field(default=64, ge=3)

    @model_validator(mode="after")
    def _radii(self) -> AnnulusPrimitive:
        if self.inner_radius_mm >= self.outer_radius_mm:
            raise ModelError("inner_radius_mm must be smaller than outer_radius_mm")
        return self


class SpherePrimitive(_Strict):
    kind: Literal["sphere"]
    radius_mm: float = Field(gt=0)
    subdivisions: int = Field(default=3, ge=1, le=6)


Primitive = Annotated[
    BoxPrimitive | CylinderPrimitive | AnnulusPrimitive | SpherePrimitive, Field(discriminator="kind")
]


class ToleranceSpec(_Strict):
    """How far a part may sit from its CAD place and still be ``ok``: displacement (mm) and rotation (deg)."""

    position_mm: float = Field(default=2.0, gt=0, allow_inf_nan=False)
    rotation_deg: float = Field(default=5.0, gt=0, allow_inf_nan=False)


class PartSpec(_Strict):
    """One part: exactly one of ``mesh`` (path relative to the assembly file) or ``primitive``."""

    name: str = Field(min_length=1)
    type: str = Field(min_length=1)
    color: list[int]
    mesh: str | None = None
    unit: Unit | None = None
    keep_mesh_colors: bool = False
    primitive: Primitive | None = None
    pose: PoseSpec = Field(default_factory=PoseSpec)
    tolerance: ToleranceSpec | None = None

    @field_validator("color")
    @classmethod
    def _color(cls, v: list[int]) -> list[int]:
        if len(v) != 3 or min(v) < 0 or max(v) > 255:
            raise ModelError(f"color must be 3 integers in 0..255, got {v}")
        return v

    @model_validator(mode="after")
    def _one_geometry(self) -> PartSpec:
        if (self.mesh is None) == (self.primitive is None):
            raise ModelError("give exactly one of 'mesh' or 'primitive'")
        return self


class IgnoreBoxSpec(_Strict):
    """A don't-care box (mm): where the CAD knowingly differs from the real part. In the assembly frame, or in the
    own frame of the part named ``part`` (its mesh's coordinates, before its pose)."""

    name: str = ""
    min_mm: list[float]
    max_mm: list[float]
    part: str | None = None

    @model_validator(mode="after")
    def _box(self) -> IgnoreBoxSpec:
        if len(self.min_mm) != 3 or len(self.max_mm) != 3:
            raise ModelError(f"ignore box {self.name!r}: 'min_mm' and 'max_mm' need 3 numbers each")
        if not all(a < b for a, b in zip(self.min_mm, self.max_mm, strict=True)):
            raise ModelError(f"ignore box {self.name!r}: 'min_mm' {self.min_mm} must be below 'max_mm' {self.max_mm}")
        return self


class AssemblySpec(_Strict):
    """Top level of ``assembly.json``."""

    format_version: str = "1.0"
    name: str = Field(min_length=1)
    mesh_unit: Unit | None = None
    symmetry_order: int = Field(default=1, ge=1)
    parts: list[PartSpec] = Field(min_length=1)
    ignore_regions: list[IgnoreBoxSpec] = Field(default_factory=list)
    tolerance: ToleranceSpec | None = None

    @property
    def unit(self) -> str | None:
        return self.mesh_unit

    @model_validator(mode="after")
    def _check(self) -> AssemblySpec:
        names = [p.name for p in self.parts]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ModelError(f"part names must be unique, duplicated: {dup}")
        for i, p in enumerate(self.parts):
            if p.mesh is not None and p.unit is None and self.mesh_unit is None:
                raise ModelError(
                    f"parts[{i}] ({p.name!r}) uses a mesh file but no unit is declared: set 'mesh_unit' "
                    f"(one of {sorted(UNIT_TO_MM)}) at the top or 'unit' in the part"
                )
        for i, b in enumerate(self.ignore_regions):
            if b.part is not None and b.part not in names:
                raise ModelError(f"ignore_regions[{i}] ({b.name!r}): part {b.part!r} is not a part of the assembly; "
                                 f"parts: {names}")
        return self

    @classmethod
    def from_file(cls, path: str | os.PathLike[str]) -> AssemblySpec:
        """Read and validate an ``assembly.json``; every problem raises :class:`ModelError` naming the file, the
        field and, for a part's field, the part (``parts[3] ('coil_02').pose.t_mm: ...``)."""
        from twinspect.io.jsonio import load_json

        path = Path(path)
        if not path.is_file():
            raise ModelError(f"{path}: assembly file not found")
        data = load_json(path, error=ModelError, what="assembly file")
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            lines = []
            for err in exc.errors():
                got = err.get("input")
                got_s = f" (got {_short(got)})" if not isinstance(got, dict | list) else ""
                lines.append(f"{_where(data, err['loc'])}: {err['msg']}{got_s}")
            raise ModelError(f"{path}: invalid assembly file: " + "; ".join(lines)) from None

    def to_file(self, path: str | os.PathLike[str]) -> Path:
        from twinspect.io.atomic import atomic_write_text

        return atomic_write_text(path, self.model_dump_json(indent=2, exclude_none=True) + "\n")


def _short(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _where(data: Any, loc: tuple[int | str, ...]) -> str:
    """A pydantic error location as ``parts[3] ('coil_02').pose.t_mm`` (the part named when the file names it)."""
    out = ""
    for i, key in enumerate(loc):
        if isinstance(key, int):
            out += f"[{key}]"
            if loc[:i] == ("parts",) and isinstance(data, dict) and isinstance(data.get("parts"), list):
                part = data["parts"][key] if key < len(data["parts"]) else None
                name = part.get("name") if isinstance(part, dict) else None
                out += f" ({_short(name, 40)})" if isinstance(name, str) else ""
        else:
            out += f".{key}" if out else str(key)
    return out or "(top level)"


def primitive_mesh(prim: Primitive) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate a primitive centred at the origin (z up for cylinders/annuli).

    Returns
    -------
    vertices_mm : (V, 3) float64
    faces : (F, 3) int64
    """
    import trimesh

    if prim.kind == "box":
        m = trimesh.creation.box(extents=prim.size_mm)
    elif prim.kind == "cylinder":
        m = trimesh.creation.cylinder(radius=prim.radius_mm, height=prim.height_mm, sections=prim.sections)
    elif prim.kind == "annulus":
        m = trimesh.creation.annulus(
            r_min=prim.inner_radius_mm, r_max=prim.outer_radius_mm, height=prim.height_mm, sections=prim.sections
        )
    elif prim.kind == "sphere":
        m = trimesh.creation.icosphere(subdivisions=prim.subdivisions, radius=prim.radius_mm)
    else:  # pragma: no cover - the schema admits no other kind
        raise ModelError(f"unknown primitive kind {prim.kind!r}")
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
