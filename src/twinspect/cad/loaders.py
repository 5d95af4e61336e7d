"""Load CAD models: a single mesh file (PLY, OBJ, STL, GLB, ...) or an assembly file (``assembly.json``)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, cast

import numpy as np

from twinspect.cad.assembly import AssemblySpec, PartSpec, Primitive, primitive_mesh
from twinspect.cad.model import UNIT_TO_MM, IgnoreBox, Part, Tolerance, TwinModel
from twinspect.core.errors import ModelError, TwinspectError
from twinspect.core.pose import Pose

__all__ = ["load_mesh_arrays", "read_mesh", "load_mesh", "load_assembly", "load_model"]

_DEFAULT_GREY = (180, 180, 180)


def _rgb(color: list[int]) -> tuple[int, int, int]:
    """``tuple(color)``, typed as the 3 values the assembly schema has already checked."""
    return cast("tuple[int, int, int]", tuple(color))


def _xyz(values: list[float]) -> tuple[float, float, float]:
    """``tuple(values)``, typed as the 3 values the assembly schema has already checked."""
    return cast("tuple[float, float, float]", tuple(values))


def _unit_scale(unit: str, where: str) -> float:
    if unit not in UNIT_TO_MM:
        raise ModelError(f"{where}: unknown unit {unit!r}; expected one of {sorted(UNIT_TO_MM)}")
    return UNIT_TO_MM[unit]


def load_mesh_arrays(
    path: str | os.PathLike[str], unit: str, default_color: tuple[int, int, int] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a mesh file with trimesh; return vertices (mm), faces and per-vertex RGB colours.

    Parameters
    ----------
    path : path
        Any format trimesh reads (PLY with vertex colours, OBJ, STL, GLB/GLTF, OFF). Scenes are flattened.
    unit : {"mm", "cm", "m", "inch"}
        Unit of the coordinates in the file. Declared by the caller, never guessed.
    default_color : (3,) int, optional
        Colour used when the file carries none (or overrides it when given explicitly by an assembly); grey
        when neither is there.

    Returns
    -------
    vertices_mm : (V, 3) float32
    faces : (F, 3) int64
    vertex_colors : (V, 3) uint8
    """
    v, f, c = read_mesh(path, unit, read_colors=default_color is None)
    if c is None:
        c = np.tile(np.asarray(default_color or _DEFAULT_GREY, np.uint8), (len(v), 1))
    return v, f, c


def read_mesh(path: str | os.PathLike[str], unit: str, read_colors: bool = True
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """:func:`load_mesh_arrays` without a default colour: the vertex colours are None where the file carries none
    (an STL, a PLY of geometry only) or ``read_colors`` is False."""
    import trimesh

    path = Path(path)
    scale = _unit_scale(unit, str(path))
    if not path.is_file():
        raise ModelError(f"{path}: mesh file not found")
    if path.stat().st_size == 0:
        raise ModelError(f"{path}: mesh file is empty")
    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as exc:  # trimesh raises many types on malformed files
        raise ModelError(f"{path}: could not read mesh ({type(exc).__name__}: {exc})") from None
    if isinstance(loaded, trimesh.Scene):
        meshes = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)] if loaded.geometry else []
        if not meshes:
            raise ModelError(f"{path}: file contains no triangle mesh")
        mesh = trimesh.util.concatenate(meshes)
    else:
        mesh = loaded
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise ModelError(f"{path}: file contains no triangles")
    colors = None
    if read_colors:
        visual: Any = mesh.visual  # ColorVisuals or TextureVisuals, told apart by ``kind`` (the stub's union cannot)
        if getattr(visual, "kind", None) == "face":
            mesh.unmerge_vertices()  # one colour per face -> one per (duplicated) vertex
            face_visual: Any = mesh.visual
            colors = np.repeat(np.asarray(face_visual.face_colors)[:, :3], 3, axis=0)
        elif getattr(visual, "kind", None) == "vertex":
            colors = np.asarray(visual.vertex_colors)[:, :3]
        elif getattr(visual, "kind", None) == "texture":
            try:
                colors = np.asarray(visual.to_color().vertex_colors)[:, :3]
            except Exception:
                colors = None
    verts = np.asarray(mesh.vertices, dtype=np.float64) * scale
    bad = ~np.isfinite(verts).all(axis=1)
    if bad.any():
        raise ModelError(f"{path}: {int(bad.sum())} of {len(verts)} vertices are not finite (NaN or inf), the first "
                         f"is vertex {int(np.argmax(bad))}; expected finite coordinates")
    return (verts.astype(np.float32), np.asarray(mesh.faces, np.int64),
            None if colors is None else np.asarray(colors, np.uint8))


def load_mesh(path: str | os.PathLike[str], unit: str, name: str | None = None, type: str = "part") -> TwinModel:
    """Load one mesh file as a single-part :class:`TwinModel` (see :func:`load_mesh_arrays`). A file without
    colours gives a grey part whose colour is not known (:attr:`Part.color_known`: not judged)."""
    path = Path(path)
    v, f, c = read_mesh(path, unit)
    known = c is not None
    if c is None:
        c = np.tile(np.asarray(_DEFAULT_GREY, np.uint8), (len(v), 1))
    nm = name or path.stem
    mean = cast("tuple[int, int, int]", tuple(int(x) for x in np.median(c, axis=0)))
    return TwinModel(v, f, c, np.zeros(len(f), np.int16), (Part(0, nm, type, mean, color_known=known),), name=nm)


def load_assembly(path: str | os.PathLike[str]) -> TwinModel:
    """Load an ``assembly.json`` (see :class:`twinspect.cad.assembly.AssemblySpec`) into one model.

    Mesh paths are relative to the assembly file. Part poses map part to assembly frame (mm).
    """
    path = Path(path)
    spec = AssemblySpec.from_file(path)
    items = []
    poses: dict[str, Pose] = {}
    for n, ps in enumerate(spec.parts):
        where = f"{path}: parts[{n}] ({ps.name!r})"
        with np.errstate(all="ignore"):  # absurd sizes (1e308) are refused below, without numpy warnings first
            v, f, c = _part_geometry(ps, spec, path.parent, where)
            try:
                pose = Pose(np.asarray(ps.pose.R, dtype=np.float64).reshape(3, 3),
                            np.asarray(ps.pose.t_mm, dtype=np.float64))
            except TwinspectError as exc:
                raise ModelError(f"{where}: pose: {exc}") from None
            v = pose.apply(v).astype(np.float32)
        if not np.isfinite(v).all():
            raise ModelError(f"{where}: vertices placed at its pose are not finite in float32 (a size or t_mm "
                             "beyond 3e38 mm?); expected finite coordinates")
        poses[ps.name] = pose
        tol = ps.tolerance or spec.tolerance
        tolerance = None if tol is None else Tolerance(tol.position_mm, tol.rotation_deg)
        frame = tuple(tuple(float(x) for x in row) for row in pose.matrix)
        items.append((Part(n, ps.name, ps.type, _rgb(ps.color), tolerance, frame), v, f, c))
    ignore = []
    for b in spec.ignore_regions:
        box_frame = None
        if b.part is not None:
            box_frame = tuple(tuple(float(x) for x in row) for row in poses[b.part].matrix)
        ignore.append(IgnoreBox(_xyz(b.min_mm), _xyz(b.max_mm), b.name, box_frame))
    return TwinModel.merge(items, name=spec.name, symmetry_order=spec.symmetry_order, ignore_regions=tuple(ignore))


def _part_geometry(
    ps: PartSpec, spec: AssemblySpec, root: Path, where: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if ps.mesh is not None:
        # AssemblySpec validation guarantees a unit for every mesh part (an unchecked None fails in _unit_scale)
        unit = cast(str, ps.unit or spec.unit)
        mesh_path = (root / ps.mesh).resolve()
        try:
            v, f, c = read_mesh(mesh_path, unit, read_colors=ps.keep_mesh_colors)
        except ModelError as exc:
            raise ModelError(f"{where}: {exc}") from None
        # the declared colour, or the mesh's own where asked for and there (a mesh without any: the declared one)
        return v, f, np.tile(np.asarray(ps.color, np.uint8), (len(v), 1)) if c is None else c
    # PartSpec validation guarantees exactly one of mesh / primitive
    v, f = primitive_mesh(cast("Primitive", ps.primitive))
    return v.astype(np.float32), f, np.tile(np.asarray(ps.color, np.uint8), (len(v), 1))


def load_model(path: str | os.PathLike[str], unit: str | None = None) -> TwinModel:
    """Load an assembly file (``*.json``) or a single mesh file (``unit`` required for a mesh)."""
    path = Path(path)
    if path.suffix.lower() == ".json":
        return load_assembly(path)
    if unit is None:
        raise ModelError(
            f"{path}: the unit of a mesh file must be declared (mm, cm, m or inch); "
            "pass unit=... (CLI: --mesh-unit) or describe the model in an assembly.json"
        )
    return load_mesh(path, unit)
