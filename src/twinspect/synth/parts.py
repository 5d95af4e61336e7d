"""The parts of an assembly as the synthetic-data generator sees them: triangles, a solid for booleans, identity.

:func:`load_synth_parts` reads an ``assembly.json`` (see :mod:`twinspect.cad.assembly`) into one
:class:`SynthPart` per part, in the assembly frame (mm): the triangles that are rendered and, where the mesh is
watertight, a manifold solid that the defect booleans (extra material, cracks) and the interference checks use.
A mesh that is not watertight keeps its triangles (it is rendered and can be removed, moved, swapped or
repainted) and gets ``solid = None`` with the reason in ``notes``.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from twinspect.core.errors import ModelError

if TYPE_CHECKING:
    from manifold3d import Manifold

    from twinspect.cad.assembly import AssemblySpec, PartSpec

__all__ = ["SynthPart", "AssemblyParts", "load_synth_parts", "to_manifold", "manifold_arrays", "transform_points"]


@dataclass(frozen=True, eq=False)
class SynthPart:
    """One part in the assembly frame.

    Attributes
    ----------
    name, type : str
        As in the assembly file.
    color : tuple of 3 int
        Albedo (sRGB 0-255) the camera simulator paints the part with.
    vertices, faces : ndarray or None
        Triangles in the assembly frame (mm); None when the part is absent.
    solid : manifold3d.Manifold or None
        The same geometry as a closed solid; None for an absent part or a mesh that is not watertight.
    pose : (4, 4) ndarray
        Part-to-assembly transform of the assembly file (the part's own frame).
    geometry_key : str
        Hash of the part's own (local) triangles: equal keys mean interchangeable geometry.
    watertight : bool
        Whether the mesh closed into a solid.
    tolerance : (float, float) or None
        The part's (or the assembly's default) tolerance: position mm, rotation deg.
    meta : dict
        What a defect did to it (JSON-ready).
    """

    name: str
    type: str
    color: tuple[int, int, int]
    vertices: np.ndarray | None
    faces: np.ndarray | None
    solid: Manifold | None
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))
    geometry_key: str = ""
    watertight: bool = True
    meta: dict = field(default_factory=dict)
    tolerance: tuple[float, float] | None = None  # (position mm, rotation deg) the part may be off and be ok

    @property
    def present(self) -> bool:
        return self.vertices is not None and self.faces is not None and len(self.faces) > 0

    def removed(self) -> SynthPart:
        """The part taken away (the existence defect)."""
        return replace(self, vertices=None, faces=None, solid=None)

    def with_solid(self, solid: Manifold, **meta: Any) -> SynthPart:
        """The part with new geometry from a manifold (after a boolean)."""
        v, f = manifold_arrays(solid)
        return replace(self, vertices=v, faces=f, solid=solid, meta={**self.meta, **meta})

    def transformed(self, T: np.ndarray, **meta: Any) -> SynthPart:
        """The part moved by the 4x4 assembly-frame transform ``T``."""
        if not self.present:
            return self
        solid = None if self.solid is None else self.solid.transform(np.asarray(T[:3, :4], np.float64))
        if solid is not None:
            return replace(self, pose=T @ self.pose).with_solid(solid, **meta)
        v = transform_points(T, cast(np.ndarray, self.vertices))
        return replace(self, vertices=v, pose=T @ self.pose, meta={**self.meta, **meta})


@dataclass(frozen=True, eq=False)
class AssemblyParts:
    """An assembly file read for the generator: its spec, parts, mesh files and what did not load cleanly."""

    spec: AssemblySpec
    path: Path
    parts: list[SynthPart]
    mesh_files: dict[str, Path]  # the mesh path as written in the file -> the file on disk
    notes: list[str] = field(default_factory=list)


def transform_points(T: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(n, 3) points through a 4x4 transform, float64."""
    return np.asarray(v, np.float64) @ np.asarray(T[:3, :3]).T + np.asarray(T[:3, 3])


def cylinder(height: float, radius: float, segments: int) -> Manifold:
    """A manifold cylinder (base at z = 0, axis z) of ``segments`` sides, mm.

    The segment count is passed by position: manifold3d 3.x names it ``circular_segments``, 4.x ``quality``.
    """
    from manifold3d import Manifold

    return Manifold.cylinder(float(height), float(radius), -1.0, int(segments))


def manifold_arrays(solid: Manifold) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (float64, mm) and faces (int64) of a manifold."""
    m = solid.to_mesh()
    return np.asarray(m.vert_properties[:, :3], np.float64), np.asarray(m.tri_verts, np.int64)


def _solid(vertices: np.ndarray, faces: np.ndarray) -> Manifold | None:
    import manifold3d
    from manifold3d import Error, Manifold, Mesh

    mesh = Mesh(vert_properties=np.asarray(vertices, np.float32), tri_verts=np.asarray(faces, np.uint32))
    try:
        solid = Manifold(mesh)
    except getattr(manifold3d, "ManifoldError", ()):  # 4.x raises where 3.x sets a status
        return None
    return solid if solid.status() == Error.NoError and not solid.is_empty() else None


def to_manifold(vertices: np.ndarray, faces: np.ndarray) -> Manifold | None:
    """A closed solid of the triangles, or None when they do not close (not watertight or not manifold).

    Tried as they come, then with coincident vertices merged and the winding made consistent (a closed scan
    whose triangles disagree on which side is out is still a solid); never otherwise repaired.
    """
    import trimesh

    if len(faces) == 0:
        return None
    solid = _solid(vertices, faces)
    if solid is not None:
        return solid
    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=True)
    if len(mesh.faces) == 0 or not mesh.is_watertight:
        return None
    if not mesh.is_winding_consistent or mesh.volume < 0:
        trimesh.repair.fix_normals(mesh)
    return _solid(np.asarray(mesh.vertices), np.asarray(mesh.faces))


def _local_geometry(ps: PartSpec, spec: AssemblySpec, root: Path, where: str
                    ) -> tuple[np.ndarray, np.ndarray, Path | None]:
    from twinspect.cad.assembly import primitive_mesh
    from twinspect.cad.loaders import load_mesh_arrays

    if ps.mesh is not None:
        unit = cast(str, ps.unit or spec.unit)  # the schema guarantees a unit for mesh parts
        mesh_path = (root / ps.mesh).resolve()
        try:
            v, f, _ = load_mesh_arrays(mesh_path, unit, default_color=cast("tuple[int, int, int]", tuple(ps.color)))
        except ModelError as exc:
            raise ModelError(f"{where}: {exc}") from None
        return np.asarray(v, np.float64), np.asarray(f, np.int64), mesh_path
    from twinspect.cad.assembly import Primitive

    v, f = primitive_mesh(cast("Primitive", ps.primitive))
    return v, f, None


def _median_mesh_color(ps: PartSpec, spec: AssemblySpec, root: Path) -> tuple[int, int, int]:
    """The part's flat colour: its own, or the median of its mesh colours when it keeps them."""
    if not ps.keep_mesh_colors or ps.mesh is None:
        return cast("tuple[int, int, int]", tuple(int(c) for c in ps.color))
    from twinspect.cad.loaders import load_mesh_arrays

    _, _, c = load_mesh_arrays((root / ps.mesh).resolve(), cast(str, ps.unit or spec.unit))
    return cast("tuple[int, int, int]", tuple(int(x) for x in np.median(c, axis=0)))


def load_synth_parts(path: str | os.PathLike[str]) -> AssemblyParts:
    """Read ``assembly.json`` into :class:`SynthPart` s (assembly frame, mm).

    Raises
    ------
    ModelError
        The file does not validate, a mesh is missing or has no faces (the message names the part).
    """
    from twinspect.cad.assembly import AssemblySpec

    path = Path(path)
    spec = AssemblySpec.from_file(path)
    parts, notes, files = [], [], {}
    for n, ps in enumerate(spec.parts):
        where = f"{path}: parts[{n}] ({ps.name!r})"
        v_local, f, mesh_path = _local_geometry(ps, spec, path.parent, where)
        if mesh_path is not None and ps.mesh is not None:
            files[ps.mesh] = mesh_path
        T = np.eye(4)
        T[:3, :3] = np.asarray(ps.pose.R, np.float64).reshape(3, 3)
        T[:3, 3] = ps.pose.t_mm
        v = transform_points(T, v_local)
        key = hashlib.sha256(np.round(v_local, 4).tobytes() + np.asarray(f, np.int64).tobytes()).hexdigest()[:16]
        solid = to_manifold(v, f)
        if solid is None:
            notes.append(f"part {n} ({ps.name!r}): mesh is not watertight (it does not close into a solid); "
                         "kept for rendering, but the defects that need booleans (deformation, crack) and its "
                         "interference checks are skipped for it")
        tol = ps.tolerance or spec.tolerance
        parts.append(SynthPart(ps.name, ps.type, _median_mesh_color(ps, spec, path.parent), v, f, solid, T, key,
                               solid is not None, {}, None if tol is None else (tol.position_mm, tol.rotation_deg)))
    return AssemblyParts(spec, path, parts, files, notes)
